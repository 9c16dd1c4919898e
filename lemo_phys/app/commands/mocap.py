"""CLI commands of this stage; ``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import typer

from lemo_phys.app.clitools import BODY_MODELS, choice_option, user_errors
from lemo_phys.errors import InputFileError, OptionError

log = logging.getLogger("lemo_phys")


def ingest(
    src: Path = typer.Option(..., "--src", help="Folder of mocap clips (BVH, DeepMimic humanoid3d_*.txt), searched recursively."),
    out: Path = typer.Option(..., "--out", help="Output folder: clips/<subject>/<clip>.npz and manifest.json."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Parallel worker processes (one per core is best)."),
    body_model: str = choice_option("anny", "--body-model", BODY_MODELS, "Body model backend."),
    limit: Optional[int] = typer.Option(None, "--limit", min=1, help="Only the first N clips (for a quick try)."),
) -> None:
    """Turn mocap skeleton clips into body-model motion clips (AMASS-style npz) with a train/val/test manifest."""
    from lemo_phys.mocap.ingest import ingest as run_ingest

    if body_model not in ("anny", "smplx"):
        raise OptionError(f"--body-model must be anny or smplx, got {body_model!r}")
    from lemo_phys.mocap.ingest import load_splits

    summary = run_ingest(src, out, jobs=jobs, body_model=body_model, limit=limit)
    for split, row in summary.table().items():
        log.info(
            "%-5s %3d clips, %3d accepted, %6.2f min, mean joint error %.1f mm, max %.1f mm",
            split, row["clips"], row["accepted"], row["minutes"], 1000 * row["mean_joint_error_m"], 1000 * row["max_joint_error_m"],
        )
    log.info("wrote %s (%.0f s)", out / "manifest.json", summary.seconds)
    listed = load_splits()
    unlisted = sorted({r.subject for r in summary.records} - set(listed))
    if unlisted:
        log.warning("%d subject(s) not named in lemo_phys/mocap/splits.yaml were put in the train split: %s",
                    len(unlisted), ", ".join(unlisted[:20]) + (" ..." if len(unlisted) > 20 else ""))  # fmt: skip
    if summary.records and not any(r.accepted for r in summary.records):
        first = summary.records[0]
        raise InputFileError(f"no clip was accepted: all {len(summary.records)} rejected (e.g. {first.source}: {first.reason[:160]}); "
                         f"every reason is in {out / 'manifest.json'}")  # fmt: skip


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""
    app.command("ingest")(user_errors(ingest))
