"""Shared pieces of the command line: the user-error wrapper every command uses.

Every user error (bad file, missing model files, wrong option) is printed as one
message and exits with status 2; a traceback means a bug.
"""

from __future__ import annotations

import functools
from typing import Callable

import typer

from lemo_phys.errors import LemoError


def user_errors(fn: Callable) -> Callable:
    """Wrap a typer command: :class:`LemoError` -> one red line and exit 2; Ctrl-C -> exit 130."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except LemoError as exc:
            typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            typer.secho("interrupted; finished outputs are kept and a rerun resumes", err=True)
            raise typer.Exit(130) from None

    return wrapper
