"""Atomic file writes: a reader never sees a half-written file.

Each writer writes to a temporary file in the destination folder, flushes and fsyncs
it, then renames it over the destination (``os.replace`` is atomic on POSIX). If the
process dies mid-write only a ``.tmp-*`` file is left, which no reader mistakes for a
finished output.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np


@contextlib.contextmanager
def atomic_path(dest: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``dest``; on success rename it to ``dest``.

    ``suffix`` is appended to the temporary name so libraries that infer the format
    from the extension (``cv2.imwrite``, ``np.savez``) see the right one.
    On an exception the temporary file is removed and ``dest`` is left untouched.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".tmp-{dest.name}-", suffix=suffix, dir=dest.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual file mode
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(dest: str | os.PathLike[str], data: bytes) -> Path:
    """Atomically write ``data`` to ``dest``."""
    with atomic_path(dest) as tmp:
        tmp.write_bytes(data)
    return Path(dest)


def write_text(dest: str | os.PathLike[str], text: str) -> Path:
    """Atomically write UTF-8 ``text`` to ``dest``."""
    return write_bytes(dest, text.encode("utf-8"))


def json_default(obj: Any) -> Any:
    """``json.dumps(default=...)`` hook: numpy scalars/arrays and paths to JSON values."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float (NaN, +-inf; Python or numpy) replaced by None.

    JSON has no NaN or infinity: ``json.dumps`` would write the non-standard tokens ``NaN``
    and ``Infinity``, which other JSON readers reject. Mappings, lists, tuples and numpy
    arrays are walked; other values are returned as they are.
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fc" or obj.dtype.kind == "O":
            return json_safe(obj.tolist())
        return obj.tolist()
    if isinstance(obj, np.floating):
        return json_safe(float(obj))
    return obj


def write_json(dest: str | os.PathLike[str], obj: Any, indent: int = 2) -> Path:
    """Atomically write ``obj`` as standard JSON (numpy scalars and arrays are converted).

    NaN and infinities are written as ``null`` (:func:`json_safe`): the file always parses
    with strict JSON readers. Readers treat ``null`` as "not defined".
    """
    text = json.dumps(json_safe(obj), indent=indent, default=json_default, allow_nan=False)
    return write_text(dest, text + "\n")


def write_npz(dest: str | os.PathLike[str], arrays: Mapping[str, Any], compress: bool = True) -> Path:
    """Atomically write a ``.npz`` archive of ``arrays``."""
    buf = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buf, **dict(arrays))
    return write_bytes(dest, buf.getvalue())
