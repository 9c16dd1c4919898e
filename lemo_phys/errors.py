"""Exception classes for lemo-phys.

Every error a *user* can cause (bad file, missing model files, wrong argument, invalid
configuration) is a :class:`LemoError`. The CLI catches these and prints the message as
one ``error: ...`` line with exit status 2, without a traceback. Anything else is a bug
and keeps its traceback: a caller inside the package that passes a wrong shape or type,
or an impossible state, raises a plain :class:`ValueError`, :class:`TypeError` or
:class:`AssertionError`.

The hierarchy::

    LemoError
    ├── InputError (ValueError)          bad user input
    │   ├── InputFileError               a file the user gave is missing, unreadable or malformed
    │   │   └── UnknownSkeletonError (KeyError)   a motion file's skeleton has no mapping
    │   ├── OptionError                  a value or option the user set (CLI flag, API argument)
    │   ├── PlacementError               (synth) no placement of the clip fits the scene
    │   └── CameraError                  (synth) no camera pose sees the person
    ├── ConfigError (ValueError)         an invalid configuration (a config value, a config file)
    ├── MissingModelFilesError (FileNotFoundError)   body-model or robot files not on disk
    └── FitError (RuntimeError)          a fit did not reach its stated accuracy

Catch :class:`InputFileError` for "this file is bad" alone, :class:`InputError` for any
bad user input, :class:`LemoError` for everything the user can fix.
Messages say what is wrong, where (file, line, frame) and what to do about it.
"""

from __future__ import annotations


class LemoError(Exception):
    """Base class of all user-facing lemo-phys errors."""


class InputError(LemoError, ValueError):
    """Bad user input: a file, array, value or option that a user gave is unusable."""


class InputFileError(InputError):
    """An input file is missing, unreadable or malformed (wrong shape, NaN, truncated, unknown format)."""


class OptionError(InputError):
    """A value or option the user set (a CLI flag, an API argument) is out of range or inconsistent."""


class ConfigError(LemoError, ValueError):
    """A configuration is invalid: a config dataclass value or a config file."""


class MissingDependencyError(LemoError, RuntimeError):
    """An optional tool this feature needs is not installed or cannot start (a video encoder,
    Chromium, the Rerun viewer, an offscreen GL context); the message says how to get it."""


class MissingModelFilesError(LemoError, FileNotFoundError):
    """A body-model or robot backend needs files that are not on disk."""


class UnknownSkeletonError(InputFileError, KeyError):
    """A motion file uses a skeleton for which no mapping file exists."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable.
        return str(self.args[0]) if self.args else ""


class FitError(LemoError, RuntimeError):
    """A fit could not reach its stated accuracy threshold."""
