"""Shared pieces of the command line: the user-error wrapper every command uses.

Every user error (bad file, missing model files, wrong option) is printed as one
message and exits with status 2; a traceback means a bug.

:func:`user_errors` is the one place that holds this promise for every command:

* before the command runs, every path argument is checked to be valid UTF-8 (a
  non-UTF-8 file name cannot be written into a UTF-8 report) and every output
  folder (``--out`` by default) is checked to be a folder that can be written:
  not an existing file, not under a file, not in a folder without write permission.
  Output folders made by this check are removed again (when still empty) if the
  command fails, so a failed run leaves no empty ``--out`` behind;
* :class:`lemo_phys.errors.LemoError` (bad input, :class:`~lemo_phys.errors.ConfigError`,
  missing model files, a failed fit) -> one ``error: ...`` line and exit 2;
* an operating-system refusal (permission denied, no space left, read-only file
  system, a path through a file) and a damaged zip/npz archive -> one line, exit 2
  (``--verbose`` also logs the traceback);
* Ctrl-C -> exit 130 and SIGTERM -> exit 143, both as :class:`KeyboardInterrupt`
  inside the command so ``finally`` blocks run (a batch stops its worker pool and
  writes its summary).

The module imports nothing heavy (``--help`` stays fast).
"""

from __future__ import annotations

import contextlib
import errno
import functools
import inspect
import logging
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Callable

import typer

from lemo_phys.errors import InputError, LemoError, OptionError

log = logging.getLogger("lemo_phys")

#: exit status of a user error (bad input, bad option, unwritable output)
EXIT_USER_ERROR = 2
#: exit status after Ctrl-C (128 + SIGINT)
EXIT_INTERRUPTED = 130
#: exit status after SIGTERM (128 + SIGTERM)
EXIT_TERMINATED = 143

#: errno values of OSErrors that are the environment's answer, not a bug
_ENV_ERRNOS = frozenset(
    getattr(errno, n) for n in ("EACCES", "EPERM", "EROFS", "ENOSPC", "EDQUOT", "ENOTDIR", "EISDIR", "EEXIST",
                                "ENAMETOOLONG", "ENOENT", "ELOOP", "EMFILE", "EXDEV") if hasattr(errno, n)
)  # fmt: skip


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when the process gets SIGTERM (handled like Ctrl-C)."""


def printable(text: str) -> str:
    """``text`` as one printable line: undecodable file-name bytes as ``\\xNN``, newlines folded."""
    text = str(text).encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return "; ".join(lines)


def fail(message: str, code: int = EXIT_USER_ERROR) -> typer.Exit:
    """Print ``error: message`` (one red line on stderr) and return the :class:`typer.Exit` to raise."""
    typer.secho(f"error: {printable(message)}", fg=typer.colors.RED, err=True)
    return typer.Exit(code)


# ----------------------------------------------------------------------------- path checks


def not_utf8(text: str) -> bool:
    """True when ``text`` holds bytes that are not UTF-8 (decoded by Python as surrogates)."""
    try:
        str(text).encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def check_utf8_name(path: str | os.PathLike[str], flag: str) -> None:
    """:class:`OptionError` when the file name ``path`` is not valid UTF-8."""
    if not_utf8(os.fspath(path)):
        shown = os.fsencode(path)
        raise OptionError(f"{flag} {shown!r}: the file name is not valid UTF-8 (reports are UTF-8); rename it, e.g. with `convmv -f latin1 -t utf8`")


def _writable_probe(folder: Path, flag: str, path: Path) -> None:
    import tempfile

    try:
        fd, name = tempfile.mkstemp(prefix=".lemo-phys-write-test-", dir=folder)
    except OSError as exc:
        raise OptionError(f"{flag} {path}: cannot write into {folder} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(name)


def prepare_out_dir(path: str | os.PathLike[str], flag: str = "--out") -> list[Path]:
    """Make sure ``path`` is (or can be made) a folder this process can write into.

    Creates the folder (and missing parents) and writes and removes a probe file in it.

    Returns:
        The folders this call created, deepest first (for :func:`remove_if_empty`).

    Raises:
        OptionError: ``path`` is an existing file, lies under a file, or cannot be created
            or written (permission, read-only file system, ...).
    """
    path = Path(path).expanduser()
    check_utf8_name(path, flag)
    if path.exists() and not path.is_dir():
        raise OptionError(f"{flag} {path}: is an existing file, not a folder; give a folder path")
    missing: list[Path] = []
    p = path
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    if p.exists() and not p.is_dir():
        raise OptionError(f"{flag} {path}: {p} is a file, so no folder can be made under it")
    created: list[Path] = []
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:
            if not d.is_dir():
                raise OptionError(f"{flag} {path}: {d} is an existing file, not a folder") from None
            continue
        except OSError as exc:
            remove_if_empty(created[::-1])
            raise OptionError(f"{flag} {path}: cannot create the folder {d} ({exc.strerror or exc})") from None
        created.append(d)
    try:
        _writable_probe(path, flag, path)
    except InputError:
        remove_if_empty(created[::-1])
        raise
    return created[::-1]


def prepare_out_file(path: str | os.PathLike[str], flag: str = "--out") -> list[Path]:
    """Make sure the file ``path`` can be written: not a folder, its folder writable (made if missing).

    Returns the folders created (see :func:`prepare_out_dir`).
    """
    path = Path(path).expanduser()
    check_utf8_name(path, flag)
    if path.is_dir():
        raise OptionError(f"{flag} {path}: is a folder; give a file path")
    return prepare_out_dir(path.parent, flag) if str(path.parent) not in ("", ".") else []


def remove_if_empty(folders: list[Path]) -> None:
    """Remove each folder of ``folders`` (deepest first) that is empty; never anything else."""
    for d in folders:
        try:
            d.rmdir()
        except OSError:
            pass


# ----------------------------------------------------------------------------- signals


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While inside, SIGTERM raises :class:`Terminated` (a KeyboardInterrupt) in the main thread."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):  # noqa: ARG001
        raise Terminated(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# ----------------------------------------------------------------------------- the wrapper


def _flag_names(fn: Callable) -> dict[str, str]:
    """Parameter name -> the flag a user types (``--out``) or the argument's metavar (``MOTIONS``)."""
    names: dict[str, str] = {}
    for name, param in inspect.signature(fn).parameters.items():
        default = param.default
        decls = getattr(default, "param_decls", None) or ()
        long = [d for d in decls if d.startswith("--")]
        if type(default).__name__ == "OptionInfo":
            names[name] = (long[0].split("/")[0] if long else "--" + name.replace("_", "-"))
        else:
            names[name] = name.upper()
    return names


def _path_values(value: Any) -> Iterator[str]:
    if isinstance(value, (str, Path)):
        yield os.fspath(value)
    elif isinstance(value, (list, tuple)):
        for v in value:
            if isinstance(v, (str, Path)):
                yield os.fspath(v)


def _os_error_message(exc: OSError) -> str | None:
    """One line for an OSError that is the environment's answer, else None (a bug)."""
    if exc.errno not in _ENV_ERRNOS:
        return None
    where = exc.filename if exc.filename is not None else ""
    if exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    what = exc.strerror or type(exc).__name__
    return f"{where}: {what}" if where else what


def user_errors(fn: Callable | None = None, *, out_dirs: tuple[str, ...] = ("out",), out_files: tuple[str, ...] = ()) -> Callable:
    """Wrap a typer command (see the module docstring).

    Used bare (``@user_errors``) the command's ``out`` parameter, if it has one, is an
    output folder. ``@user_errors(out_dirs=(...), out_files=(...))`` names other
    output folders and output files.
    """
    if fn is None:
        return lambda f: user_errors(f, out_dirs=out_dirs, out_files=out_files)

    flags = _flag_names(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        created: list[Path] = []
        ok = False
        try:
            with sigterm_as_interrupt():
                for name, value in kwargs.items():
                    for text in _path_values(value):
                        if not_utf8(text) and name in flags:
                            check_utf8_name(text, flags[name])
                for name in out_dirs:
                    if kwargs.get(name) is not None:
                        created += prepare_out_dir(kwargs[name], flags.get(name, "--" + name))
                for name in out_files:
                    if kwargs.get(name) is not None:
                        created += prepare_out_file(kwargs[name], flags.get(name, "--" + name))
                result = fn(*args, **kwargs)
            ok = True
            return result
        except LemoError as exc:
            log.debug("user error", exc_info=True)
            raise fail(str(exc)) from None
        except Terminated:
            typer.secho("terminated (SIGTERM); finished outputs are kept and a rerun resumes", err=True)
            raise typer.Exit(EXIT_TERMINATED) from None
        except KeyboardInterrupt:
            typer.secho("interrupted; finished outputs are kept and a rerun resumes", err=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except OSError as exc:
            message = _os_error_message(exc)
            if message is None:
                raise
            log.debug("operating-system error", exc_info=True)
            raise fail(message) from None
        except Exception as exc:
            import zipfile

            if isinstance(exc, zipfile.BadZipFile):
                log.debug("damaged archive", exc_info=True)
                raise fail(f"a .npz/zip file is damaged or truncated ({exc}); run with --verbose to see which") from None
            raise
        finally:
            if not ok:
                remove_if_empty(created)

    return wrapper


# ----------------------------------------------------------------------------- choices
#
# Options with a fixed set of values list them in ``--help`` and reject a bad value while
# the command line is parsed: before the command runs, so before Anny, Warp or MuJoCo load
# (one ``error: ...`` line, exit 2, in well under a second).

BODY_MODELS: tuple[str, ...] = ("anny", "smplx")
GEOMETRIES: tuple[str, ...] = ("primitives", "hulls")
JOINT_TYPES: tuple[str, ...] = ("ball", "hinge3")
SMOOTH_TERMS: tuple[str, ...] = ("latent", "l2_velocity", "l2_acceleration", "dct", "none")
PLACEMENT_MODES: tuple[str, ...] = ("auto", "walk", "sit", "stand")
OCCLUSIONS: tuple[str, ...] = ("none", "partial", "heavy")


def choices_text(choices: tuple[str, ...]) -> str:
    """``a or b``, ``one of a, b or c``."""
    if len(choices) <= 2:
        return " or ".join(choices)
    return "one of " + ", ".join(choices[:-1]) + " or " + choices[-1]


def _reject(flag: str, message: str) -> typer.Exit:
    """Print the one-line error for a bad option value and return the Exit(2) to raise."""
    return fail(f"{flag} {message}")


def choice_option(default: Any, flag: str, choices: tuple[str, ...], help: str, *aliases: str) -> Any:
    """A ``typer.Option`` whose value must be one of ``choices``.

    ``--help`` shows ``<a|b|c>``; a value not in ``choices`` prints ``error: FLAG 'x': choose
    one of a, b or c`` and exits with status 2 while the command line is parsed.
    """

    def parse(value: Any) -> Any:
        if value is None or value in choices:
            return value
        raise _reject(flag, f"{printable(repr(value))}: choose {choices_text(choices)}")

    return typer.Option(default, flag, *aliases, parser=parse, metavar="<" + "|".join(choices) + ">", help=help)


def shipped_robot_names() -> tuple[str, ...]:
    """Robots with a mapping shipped in ``lemo_phys/data/robots`` (no heavy import)."""
    from lemo_phys.paths import PACKAGE_DATA_DIR

    return tuple(sorted(p.stem for p in (PACKAGE_DATA_DIR / "robots").glob("*.yaml")))


def check_robot_name(value: str, flag: str = "--robot") -> str:
    """``value`` when it names a shipped robot or an existing robot YAML file; else one line, exit 2."""
    names = shipped_robot_names()
    if value in names:
        return value
    path = Path(value).expanduser()
    if value.endswith((".yaml", ".yml")):
        if path.is_file():
            return value
        raise _reject(flag, f"{printable(value)}: robot YAML file not found")
    raise _reject(flag, f"{printable(repr(value))}: choose {choices_text(names)}, or give a robot YAML file (PATH.yaml)")


def robot_option(default: Any, help: str, flag: str = "--robot") -> Any:
    """``--robot``: a shipped robot name or a robot mapping YAML path, checked while parsing."""
    names = shipped_robot_names()

    def parse(value: Any) -> Any:
        return value if value is None else check_robot_name(str(value), flag)

    return typer.Option(default, flag, parser=parse, metavar="<" + "|".join(names) + "|PATH.yaml>", help=help)
