"""Logging set-up shared by the CLI and scripts (rich handler on stderr).

At the default verbosity a command prints what it does and what it wrote, not the start-up
chatter of the libraries under it. Each of those lines is still there under ``-v``:

* PyOpenGL's ``No OpenGL_accelerate module loaded`` (logger ``OpenGL``, INFO);
* Anny's ``Loading cached model data from ...`` once its cache exists (logger ``anny``,
  INFO); the lines Anny writes while it *builds* its cache are kept, they say why the first
  run takes a minute;
* Warp's ``Warp 1.x initialized`` banner (Warp's own ``warp.config.log_level``) and its
  ``Warp CUDA warning: Could not find or load the NVIDIA CUDA driver``, which Warp's native
  library writes straight to file descriptor 2 on every machine without an NVIDIA driver
  (:func:`init_warp_quietly` catches it there; under ``-v`` it is logged at DEBUG).

Warp is imported by Anny (its skinning kernels); lemo-phys itself does not use the GPU.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
from collections.abc import Iterator

log = logging.getLogger(__name__)

#: loggers held at WARNING whatever the verbosity (their DEBUG output is pages long)
ALWAYS_QUIET = ("trimesh", "matplotlib", "PIL", "numba")
#: loggers held at WARNING by default and opened to INFO/DEBUG by ``-v``
QUIET_UNLESS_VERBOSE = ("OpenGL", "warp")

#: lines of Warp's native start-up that are noise on a CPU-only machine
WARP_NOISE = ("Warp CUDA warning: Could not find or load the NVIDIA CUDA driver",)


class _QuietAnnyCache(logging.Filter):
    """Drops Anny's INFO ``Loading cached model data ...`` (a cache hit) at default verbosity."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.name.startswith("anny") or record.levelno > logging.INFO:
            return True
        return not record.getMessage().startswith("Loading cached model data")


def verbose_logging() -> bool:
    """True when the root logger shows DEBUG (``lemo-phys -v``)."""
    return logging.getLogger().isEnabledFor(logging.DEBUG)


def setup_logging(verbose: bool = False) -> None:
    """Configure the root logger once: INFO (DEBUG with ``verbose``) to stderr."""
    from rich.console import Console
    from rich.logging import RichHandler

    level = logging.DEBUG if verbose else logging.INFO
    root = logging.getLogger()
    handler = next((h for h in root.handlers if isinstance(h, RichHandler)), None)
    if handler is None:
        # on stderr (rich's default console is stdout): stdout stays for a command's results
        handler = RichHandler(console=Console(stderr=True), show_path=False, rich_tracebacks=False, markup=False)
        logging.basicConfig(level=level, format="%(message)s", handlers=[handler], force=True)
    root.setLevel(level)
    for noisy in ALWAYS_QUIET:
        logging.getLogger(noisy).setLevel(logging.WARNING)
    for noisy in QUIET_UNLESS_VERBOSE:
        logging.getLogger(noisy).setLevel(logging.NOTSET if verbose else logging.WARNING)
    for f in [f for f in handler.filters if isinstance(f, _QuietAnnyCache)]:
        handler.removeFilter(f)
    if not verbose:
        handler.addFilter(_QuietAnnyCache())


@contextlib.contextmanager
def filtered_native_stderr(drop: tuple[str, ...]) -> Iterator[None]:
    """While inside, file descriptor 2 goes to a temporary file; afterwards its lines that
    start with one of ``drop`` are logged at DEBUG and the others written to stderr again.

    For native libraries that ``fprintf(stderr, ...)`` (Python's ``sys.stderr`` never sees
    them). Keep the block short: output inside it appears only when it ends.
    """
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2 (embedded interpreter): leave it alone
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            with contextlib.suppress(OSError, ValueError):
                sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", "replace")
            kept = []
            for line in text.splitlines():
                if line.strip().startswith(drop):
                    log.debug("%s", line.strip())
                elif line.strip():
                    kept.append(line)
            if kept:
                sys.stderr.write("\n".join(kept) + "\n")
                sys.stderr.flush()


def init_warp_quietly() -> bool:
    """Initialise NVIDIA Warp (if installed) without its banner and CUDA warning, unless ``-v``.

    Anny imports Warp and calls ``wp.init()``, which prints both; once initialised here those
    calls do nothing. Returns whether Warp is available.
    """
    try:
        import warp as wp
    except ImportError:
        return False
    if verbose_logging():
        wp.init()
        return True
    with contextlib.suppress(AttributeError, TypeError, ValueError):
        wp.config.log_level = wp.LOG_WARNING  # Warp >= 1.12: the banner is an INFO message
    with contextlib.suppress(AttributeError):
        wp.config.quiet = True  # older Warp
    with filtered_native_stderr(WARP_NOISE):
        wp.init()
    return True
