"""CLI commands of this stage; ``lemo_phys.cli`` calls :func:`register`."""

from __future__ import annotations

import typer

from lemo_phys.clitools import user_errors  # noqa: F401  (used by the commands below)


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""
