"""The exception hierarchy (lemo_phys/errors.py) and how the CLI reports each class."""

from __future__ import annotations

import pytest
import typer
from typer.testing import CliRunner

from tests.cli_errors import assert_one_error_line
from lemo_phys.app.clitools import user_errors
from lemo_phys.errors import (ConfigError, FitError, InputError, InputFileError, LemoError, MissingModelFilesError,
                              OptionError, UnknownSkeletonError)


def test_hierarchy() -> None:
    for cls in (InputError, InputFileError, OptionError, ConfigError, MissingModelFilesError, UnknownSkeletonError, FitError):
        assert issubclass(cls, LemoError)
    assert issubclass(InputFileError, InputError) and issubclass(OptionError, InputError)
    assert issubclass(UnknownSkeletonError, InputFileError) and issubclass(UnknownSkeletonError, KeyError)
    assert not issubclass(ConfigError, InputError) and issubclass(ConfigError, ValueError)
    assert not issubclass(InputFileError, OptionError)
    assert str(UnknownSkeletonError("no mapping")) == "no mapping"  # not KeyError's quoted repr


@pytest.mark.parametrize("exc", [ConfigError("stages must be 1, 1,2 or 1,2,3, got 2"), InputFileError("x.npz: truncated"),
                                 OptionError("--jobs must be >= 1, got 0"), FitError("did not converge")])
def test_user_errors_print_every_lemo_error_as_one_line(exc: LemoError) -> None:
    app = typer.Typer()

    @app.command()
    @user_errors(out_dirs=())
    def cmd() -> None:
        raise exc

    assert_one_error_line(CliRunner().invoke(app, []), str(exc))


def test_programming_errors_keep_their_traceback() -> None:
    app = typer.Typer()

    @app.command()
    @user_errors(out_dirs=())
    def cmd() -> None:
        raise ValueError("qpos has shape (3, 10), expected (T, 91)")

    res = CliRunner().invoke(app, [])
    assert isinstance(res.exception, ValueError) and res.exit_code == 1
