"""What there is to show: the files of a lemo-phys run, found by their usual places.

``lemo-phys view DIR`` accepts:

* a ``lemo-phys demo`` output: ``fit/stage{1,2,3}.npz`` (+ ``fit/fit.json``),
  ``physics/refined.npz``, ``retarget/robot_motion.npz`` + ``retarget/robot_scene.xml``;
* any one of those folders on its own (a ``lemo-phys fit``, ``physics --refine`` or
  ``retarget`` output);
* nothing (``-``) when everything is given by options.

The recording (2D keypoints, camera, and ``gt.npz`` of a synthetic recording) is
``--recording``, else the ``inputs.recording_dir`` that ``fit.json`` names when that folder
still exists. The scene mesh is ``--scene``, else the one ``fit.json`` names, else
``<root>/scenes/<Scene>.ply`` of the recording, else the one ``robot_checks.json`` names.
Motion files given with ``--motion`` are added by their file name.

Nothing heavy is imported here.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lemo_phys.errors import InputError, InputFileError

#: stage file -> entity name, in the order they are shown
FIT_STAGES: tuple[tuple[str, str], ...] = (("stage1.npz", "stage1"), ("stage2.npz", "stage2"), ("stage3.npz", "stage3"))


@dataclass(frozen=True)
class MotionSource:
    """A body-model motion file (AMASS-style npz) shown as ``world/<name>``."""

    name: str
    path: Path
    label: str


@dataclass(frozen=True)
class RobotSource:
    """A retargeted robot motion (``robot_motion.npz``: qpos, root quaternion wxyz) and its MJCF."""

    motion: Path
    mjcf: Path


@dataclass
class ViewSources:
    """Everything found to show (see the module docstring)."""

    scene: Path | None = None
    motions: list[MotionSource] = field(default_factory=list)
    robot: RobotSource | None = None
    recording: Path | None = None
    found: list[str] = field(default_factory=list)
    """One line per thing found, for the command's summary."""

    @property
    def empty(self) -> bool:
        return not self.motions and self.robot is None and self.recording is None

    def names(self) -> list[str]:
        return [m.name for m in self.motions]


def entity_name(text: str) -> str:
    """A Rerun entity-path part from a file stem: letters, digits, ``_`` and ``-`` only."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_")
    return name or "motion"


def _read_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _first_dir_with(folder: Path, subdir: str, names: tuple[str, ...]) -> Path | None:
    for d in (folder / subdir, folder):
        if any((d / n).is_file() for n in names):
            return d
    return None


def check_recording_dir(path: Path) -> Path:
    """``path`` when it is a PROX-layout recording folder ``<root>/recordings/<name>``."""
    path = Path(path).expanduser()
    if not path.is_dir():
        raise InputFileError(f"--recording {path}: recording folder not found")
    if path.parent.name != "recordings":
        raise InputFileError(f"--recording {path}: not a PROX-layout recording folder (<root>/recordings/<name>)")
    return path


def find_sources(
    folder: Path | None,
    motions: list[Path] | tuple[Path, ...] = (),
    recording: Path | None = None,
    scene: Path | None = None,
) -> ViewSources:
    """Find what ``folder`` (and the options) hold; :class:`InputFileError` when it is nothing."""
    src = ViewSources()
    fit_doc: dict[str, Any] = {}
    checks_doc: dict[str, Any] = {}
    if folder is not None:
        folder = Path(folder).expanduser()
        if not folder.is_dir():
            raise InputFileError(f"{folder}: folder not found (give a lemo-phys demo, fit, physics or retarget output folder)")
        fit_dir = _first_dir_with(folder, "fit", tuple(f for f, _ in FIT_STAGES))
        if fit_dir is not None:
            fit_doc = _read_json(fit_dir / "fit.json")
            for file, name in FIT_STAGES:
                if (fit_dir / file).is_file():
                    src.motions.append(MotionSource(name, fit_dir / file, f"LEMO {name.replace('stage', 'stage ')}"))
                    src.found.append(f"{name}: {fit_dir / file}")
        phys_dir = _first_dir_with(folder, "physics", ("refined.npz",))
        if phys_dir is not None:
            src.motions.append(MotionSource("refined", phys_dir / "refined.npz", "physically refined"))
            src.found.append(f"refined: {phys_dir / 'refined.npz'}")
        ret_dir = _first_dir_with(folder, "retarget", ("robot_motion.npz",))
        if ret_dir is not None:
            mjcf = ret_dir / "robot_scene.xml"
            if mjcf.is_file():
                src.robot = RobotSource(ret_dir / "robot_motion.npz", mjcf)
                src.found.append(f"robot: {ret_dir / 'robot_motion.npz'} on {mjcf}")
            else:
                src.found.append(f"robot: {ret_dir / 'robot_motion.npz'} skipped (no robot_scene.xml beside it)")
            checks_doc = _read_json(ret_dir / "robot_checks.json")
    for path in motions:
        path = Path(path).expanduser()
        if not path.is_file():
            raise InputFileError(f"--motion {path}: motion file not found")
        name = entity_name(path.stem)
        taken = set(src.names()) | {"ground_truth", "robot", "scene", "camera"}
        base, k = name, 2
        while name in taken:
            name, k = f"{base}_{k}", k + 1
        src.motions.append(MotionSource(name, path, path.name))
        src.found.append(f"{name}: {path}")

    if recording is not None:
        src.recording = check_recording_dir(recording)
    else:
        rec_dir = (fit_doc.get("inputs") or {}).get("recording_dir") if isinstance(fit_doc.get("inputs"), dict) else None
        if rec_dir and Path(rec_dir).is_dir() and Path(rec_dir).parent.name == "recordings":
            src.recording = Path(rec_dir)
    if src.recording is not None:
        src.found.append(f"recording: {src.recording}")
        gt = src.recording / "gt.npz"
        if gt.is_file():
            src.motions.insert(0, MotionSource("ground_truth", gt, "ground truth (synthetic recording)"))
            src.found.append(f"ground_truth: {gt}")

    if scene is not None:
        scene = Path(scene).expanduser()
        if not scene.is_file():
            raise InputFileError(f"--scene {scene}: scene mesh not found")
        src.scene = scene
    else:
        candidates: list[Path] = []
        if isinstance(fit_doc.get("scene"), str) and fit_doc["scene"] != "ground-plane":
            candidates.append(Path(fit_doc["scene"]))
        if src.recording is not None:
            from lemo_phys.io.prox import scene_from_recording

            try:
                candidates.append(src.recording.parent.parent / "scenes" / f"{scene_from_recording(src.recording.name)}.ply")
            except InputError:
                pass  # a recording name without <Scene>_: no default scene
        inputs = checks_doc.get("inputs") if isinstance(checks_doc.get("inputs"), dict) else {}
        if isinstance(inputs.get("scene"), str):
            candidates.append(Path(inputs["scene"]))
        src.scene = next((c for c in candidates if c.is_file()), None)
    if src.scene is not None:
        src.found.append(f"scene: {src.scene}")
    if src.empty:
        where = f"{folder}: " if folder is not None else ""
        raise InputFileError(
            f"{where}nothing to show: no fit stages (stage1-3.npz), physics/refined.npz, retarget/robot_motion.npz or recording found; "
            "give motion files with --motion or a recording with --recording"
        )
    return src
