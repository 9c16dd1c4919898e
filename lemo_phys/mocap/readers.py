"""Read a mocap clip of any supported kind into a :class:`~lemo_phys.mocap.skeleton.SkeletonMotion`."""

from __future__ import annotations

import os
from pathlib import Path

from lemo_phys.errors import InputFileError
from lemo_phys.mocap.bvh import load_bvh
from lemo_phys.mocap.deepmimic import read_deepmimic
from lemo_phys.mocap.skeleton import SkeletonMotion

#: file extensions :func:`load_mocap` reads, and their kind
MOCAP_EXTENSIONS: dict[str, str] = {".bvh": "BVH", ".txt": "DeepMimic JSON", ".json": "DeepMimic JSON"}


def load_mocap(path: str | os.PathLike[str]) -> SkeletonMotion:
    """Read a mocap clip into a :class:`SkeletonMotion` (metres, world z-up).

    Dispatches on the extension: ``.bvh`` (skeleton detected from its joint names, scaled
    with the mapping's ``units_to_metres``), ``.txt`` / ``.json`` (DeepMimic humanoid3d
    clip). Raises :class:`InputError` for a missing or malformed file and
    :class:`UnknownSkeletonError` for a BVH skeleton without a mapping file.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MOCAP_EXTENSIONS:
        kinds = ", ".join(f"{e} ({k})" for e, k in MOCAP_EXTENSIONS.items())
        raise InputFileError(f"{path}: unsupported mocap file type '{ext or '(none)'}'; supported: {kinds}")
    if not path.is_file():
        raise InputFileError(f"{path}: no such file")
    if ext == ".bvh":
        return load_bvh(path)
    return read_deepmimic(path)
