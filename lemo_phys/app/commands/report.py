"""CLI commands of this stage; ``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import typer

from lemo_phys.app.clitools import BODY_MODELS, choice_option, user_errors

log = logging.getLogger("lemo_phys")


def body_figure(
    out: Path = typer.Option(Path("body_markers.png"), "--out", help="PNG to write."),
    body_model: str = choice_option("anny", "--body-model", BODY_MODELS, "Body model backend."),
    model_path: Optional[Path] = typer.Option(None, "--model-path", help="Folder of SMPL-X model files (smplx only)."),
) -> None:
    """Render the body model with LEMO's markers and contact vertices (PNG, offscreen)."""
    from lemo_phys.body import load_body_model
    from lemo_phys.report.body_figure import render_body_markers_png

    model = load_body_model(body_model, model_path=model_path)
    render_body_markers_png(model, out)
    log.info("wrote %s", out)


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""
    app.command("body-figure")(user_errors(out_dirs=(), out_files=("out",))(body_figure))
