"""CLI commands of this stage; ``lemo_phys.app.cli`` calls :func:`register`."""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from lemo_phys.app.clitools import user_errors

log = logging.getLogger("lemo_phys")


def demo(
    out: Path = typer.Option(Path("demo-output"), "--out", help="Output folder."),
) -> None:
    """Run the demo on the embedded data and print where everything is."""
    from lemo_phys.app.demo import run_demo

    outputs = run_demo(out)
    typer.echo("demo outputs:")
    for label, path in outputs.items():
        typer.echo(f"  {label:<28} {path}")


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""
    app.command("demo")(user_errors(demo))
