"""What a batch runs over: the items found under a batch root.

Two kinds of root:

* a PROX-layout root with ``recordings/<name>/`` folders: one item per recording
  (``kind="recording"``); its scene is ``<root>/scenes/<Scene>.ply`` when present, where
  ``<Scene>`` is the recording name up to the first ``_`` (PROX naming, e.g.
  ``N3OpenArea_00157_01`` -> ``N3OpenArea``) or the ``scene_name`` of a synthetic ``gt.npz``;
* a folder of motion ``*.npz`` files (AMASS-style, world z-up, metres, axis-angle):
  one item per file (``kind="motion"``).

Item names are unique and safe as folder names (they name ``<out>/<name>/``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from lemo_phys.errors import InputFileError

log = logging.getLogger(__name__)

ItemKind = Literal["recording", "motion"]


@dataclass(frozen=True)
class BatchItem:
    """One unit of batch work.

    Attributes:
        name: unique name; the item's outputs go to ``<out>/<name>/``.
        kind: ``recording`` (fit, then physics) or ``motion`` (physics, then retarget).
        path: absolute path of the recording folder or motion ``.npz``.
        scene: absolute path of the scene mesh, or None (floor / ground plane only).
    """

    name: str
    kind: ItemKind
    path: Path
    scene: Path | None = None


def _recording_scene(root: Path, rec: Path) -> Path | None:
    candidates = [rec.name.split("_")[0]]
    gt = rec / "gt.npz"
    if gt.is_file():
        try:
            import numpy as np

            with np.load(gt) as data:
                if "scene_name" in data.files:
                    candidates.insert(0, str(data["scene_name"]))
        except Exception as exc:  # a broken gt.npz is reported when the item runs
            log.debug("%s: cannot read scene_name (%s)", gt, exc)
    for name in candidates:
        ply = root / "scenes" / f"{name}.ply"
        if ply.is_file():
            return ply.resolve()
    return None


def discover_items(root: str | Path, scene: str | Path | None = None) -> list[BatchItem]:
    """Items of a batch root, sorted by name (see the module docstring).

    Args:
        root: PROX-layout root (with ``recordings/``) or a folder of motion ``.npz`` files.
        scene: scene mesh used for every motion item (motion roots only; None = floor only).

    Raises:
        InputError: the root does not exist, or holds neither recordings nor ``.npz`` files.
    """
    root = Path(root).expanduser()
    if not root.is_dir():
        raise InputFileError(f"{root}: batch root not found (give a PROX-layout root with recordings/ or a folder of motion .npz files)")
    root = root.resolve()
    scene_path = Path(scene).expanduser().resolve() if scene is not None else None
    if scene_path is not None and not scene_path.is_file():
        raise InputFileError(f"{scene_path}: scene mesh not found")
    recs_dir = root / "recordings"
    if recs_dir.is_dir():
        recs = sorted(p for p in recs_dir.iterdir() if p.is_dir() and not p.name.startswith("."))
        if not recs:
            raise InputFileError(f"{recs_dir}: no recording folders inside")
        return [BatchItem(p.name, "recording", p, scene_path or _recording_scene(root, p)) for p in recs]
    files = sorted(p for p in root.glob("*.npz") if not p.name.startswith("."))
    if not files:
        raise InputFileError(f"{root}: neither a recordings/ folder nor any motion *.npz file; nothing to process")
    return [BatchItem(p.stem, "motion", p, scene_path) for p in files]
