"""The ``lemo-phys`` command line.

Every user error (bad file, missing model files, wrong option) is printed as one
message and exits with status 2; a traceback means a bug.
"""

from __future__ import annotations

import logging
import sys

import typer

from lemo_phys.app.commands import batch, demo, fit, mocap, physics, prepare, priors, report, retarget, synth, view
from lemo_phys.utils.logs import setup_logging

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="lemo-phys: capture 4D human motion in 3D scenes (LEMO) and check it against MuJoCo physics.",
)
log = logging.getLogger("lemo_phys")



def _version(value: bool) -> None:
    if value:
        from importlib.metadata import PackageNotFoundError, version

        try:
            typer.echo(f"lemo-phys {version('lemo-phys')}")
        except PackageNotFoundError:  # running from a source tree that was not installed
            typer.echo("lemo-phys (not installed)")
        raise typer.Exit(0)


@app.callback()
def main(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    setup_logging(verbose)


# The commands, one module per stage in lemo_phys/app/commands/; each has ``register(app)``
# and imports its heavy libraries inside the command, so ``--help`` stays fast.
for _module in (mocap, report, synth, demo, priors, prepare, fit, physics, retarget, batch, view):
    _module.register(app)


def run() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
