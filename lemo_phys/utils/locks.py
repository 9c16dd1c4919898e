"""An exclusive lock on an output folder: one writer at a time.

``with folder_lock(out, "fit"):`` takes ``flock(LOCK_EX | LOCK_NB)`` on ``out/.lock``; a second
process that tries the same folder gets :class:`lemo_phys.errors.OptionError` at once, naming the
folder and the holder's pid. The kernel releases the lock when the holder exits in any way
(also SIGKILL), so a killed run never leaves a stale lock; the ``.lock`` file itself stays.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from lemo_phys.errors import OptionError

LOCK_FILE = ".lock"


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike[str], what: str = "lemo-phys") -> Iterator[Path]:
    """Hold the exclusive lock of ``folder`` (created if missing) while inside; yields the lock file."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    try:
        import fcntl
    except ImportError:  # not POSIX: no locking
        yield path
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            except OSError:
                holder = "?"
            raise OptionError(
                f"{folder}: another {what} (pid {holder}) is writing into this folder; wait for it to finish or give another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield path
        finally:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
