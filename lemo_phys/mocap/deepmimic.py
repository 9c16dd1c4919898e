"""DeepMimic humanoid3d clips (JSON ``Frames``) with vectorised forward kinematics.

A clip row is ``[duration, root position (3), root quaternion (w, x, y, z), then per
non-root joint in skeleton order: 4 numbers (quaternion w, x, y, z) for a spherical joint,
1 number (angle, radians) for a revolute joint, nothing for a fixed joint]``.
``duration`` is the time from this frame to the next (the last is usually 0).

Kinematics as in DeepMimic's ``cKinTree``: a joint's frame is its parent's frame
translated by the joint's ``Attach`` offset (metres) and then rotated by the joint
rotation; revolute joints turn about the joint frame's z axis. Source frame: Y up,
+x forward, +z the character's right; converted to world z-up.

The humanoid3d skeleton ships as ``skeletons/deepmimic_humanoid3d_skeleton.json``
(made from ``humanoid3d_character.txt`` by ``scripts/build_deepmimic_skeleton.py``).
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lemo_phys.errors import InputFileError
from lemo_phys.mocap.skeleton import R_ZUP_FROM_YUP, SkeletonMotion, snap_fps
from lemo_phys.mocap.skeletons import detect_skeleton

log = logging.getLogger(__name__)

SKELETON_JSON = Path(__file__).resolve().parent / "skeletons" / "deepmimic_humanoid3d_skeleton.json"

#: Numbers per joint in a frame row; the root (type "none") has position + quaternion.
PARAM_SIZE: dict[str, int] = {"none": 7, "spherical": 4, "revolute": 1, "fixed": 0}
#: Revolute joints rotate about this axis of their joint frame (DeepMimic ``cKinTree``).
REVOLUTE_AXIS = (0.0, 0.0, 1.0)
#: Quaternions whose norm is further than this from 1 are reported (all are normalised).
QUAT_NORM_WARN = 1e-3
#: Frame durations varying more than this (relative) make the clip non-uniform.
DURATION_REL_TOL = 1e-3


@dataclass(frozen=True, eq=False)
class DeepMimicSkeleton:
    """A DeepMimic kinematic tree.

    ``names``/``types`` ``(J,)``; ``parents`` ``(J,)`` (-1 for the root, ``parent < index``);
    ``offsets`` ``(J, 3)`` metres, each joint's attach point in its parent's frame (Y up).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    types: tuple[str, ...]

    @property
    def param_sizes(self) -> tuple[int, ...]:
        """Numbers each joint takes in a frame row (root 7)."""
        return tuple(PARAM_SIZE[t] for t in self.types)

    @property
    def row_length(self) -> int:
        """Numbers in one frame row: 1 (duration) + all joint parameters."""
        return 1 + sum(self.param_sizes)

    def row_layout(self) -> str:
        """Human-readable layout of a frame row, for error messages."""
        parts = ["duration 1", "root position 3", "root quaternion 4"]
        parts += [f"{n} {s}" for n, t, s in zip(self.names, self.types, self.param_sizes) if t != "none" and s]
        return ", ".join(parts)

    def to_json(self) -> dict[str, Any]:
        """The compact committed form (see ``scripts/build_deepmimic_skeleton.py``)."""
        return {
            "format": "lemo-phys deepmimic skeleton v1",
            "units": "metres",
            "up_axis": "y",
            "revolute_axis": list(REVOLUTE_AXIS),
            "joints": [
                {"name": n, "parent": int(p), "type": t, "offset": [float(v) for v in o]}
                for n, p, t, o in zip(self.names, self.parents, self.types, self.offsets)
            ],
        }


def _skeleton_from_joint_list(joints: Sequence[Any], path: str, from_character: bool) -> DeepMimicSkeleton:
    """Validate a list of joint dicts (character-file or committed-JSON form)."""
    if not isinstance(joints, Sequence) or not joints:
        raise InputFileError(f"{path}: no joints")
    names: list[str] = []
    parents: list[int] = []
    types: list[str] = []
    offsets: list[list[float]] = []
    for i, joint in enumerate(joints):
        if not isinstance(joint, Mapping):
            raise InputFileError(f"{path}: joint {i} is not a JSON object")
        try:
            if from_character:
                name, jtype, parent = joint["Name"], joint["Type"], joint["Parent"]
                offset = [joint.get("AttachX", 0.0), joint.get("AttachY", 0.0), joint.get("AttachZ", 0.0)]
                theta = [joint.get(k, 0.0) for k in ("AttachThetaX", "AttachThetaY", "AttachThetaZ")]
                if "ID" in joint and joint["ID"] != i:
                    raise InputFileError(f"{path}: joint {i} ({name!r}) has ID {joint['ID']}; IDs must be 0, 1, 2, ...")
                if any(float(t) != 0.0 for t in theta):
                    raise InputFileError(
                        f"{path}: joint {name!r} has a non-zero AttachTheta {theta}; "
                        "rotated joint frames are not supported"
                    )
            else:
                name, jtype, parent, offset = joint["name"], joint["type"], joint["parent"], joint["offset"]
        except KeyError as exc:
            raise InputFileError(f"{path}: joint {i} lacks the key {exc.args[0]!r}") from None
        if not isinstance(name, str) or not name:
            raise InputFileError(f"{path}: joint {i} has no name")
        if jtype not in PARAM_SIZE:
            raise InputFileError(
                f"{path}: joint {name!r} has unsupported type {jtype!r}; supported: {', '.join(PARAM_SIZE)}"
            )
        if (i == 0) != (jtype == "none") or (i == 0) != (parent == -1):
            raise InputFileError(
                f"{path}: joint {name!r}: the first joint, and only it, must be the root (type 'none', parent -1)"
            )
        if not isinstance(parent, int) or not -1 <= parent < i:
            raise InputFileError(f"{path}: joint {name!r} has parent {parent!r}; parents must come first")
        try:
            offset_arr = [float(v) for v in offset]
        except (TypeError, ValueError):
            raise InputFileError(f"{path}: joint {name!r} has a non-numeric offset {offset!r}") from None
        if len(offset_arr) != 3 or not all(math.isfinite(v) for v in offset_arr):
            raise InputFileError(f"{path}: joint {name!r} offset must be 3 finite numbers, got {offset!r}")
        names.append(name)
        parents.append(parent)
        types.append(jtype)
        offsets.append(offset_arr)
    if len(set(names)) != len(names):
        raise InputFileError(f"{path}: duplicate joint names")
    offsets[0] = [0.0, 0.0, 0.0]  # DeepMimic ignores the root's attach point
    return DeepMimicSkeleton(
        names=tuple(names),
        parents=np.array(parents, dtype=np.int64),
        offsets=np.array(offsets, dtype=np.float64),
        types=tuple(types),
    )


def _read_json(path: str | os.PathLike[str]) -> Any:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{path}: cannot read: {exc}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputFileError(f"{path} line {exc.lineno}: not valid JSON: {exc.msg}") from None


def parse_character_file(path: str | os.PathLike[str]) -> DeepMimicSkeleton:
    """Read the skeleton (``Skeleton.Joints``) of a DeepMimic character file such as ``humanoid3d_character.txt``."""
    raw = _read_json(path)
    try:
        joints = raw["Skeleton"]["Joints"]
    except (KeyError, TypeError):
        raise InputFileError(f"{path}: no 'Skeleton': {{'Joints': [...]}} (is this a DeepMimic character file?)") from None
    return _skeleton_from_joint_list(joints, str(path), from_character=True)


def load_skeleton_json(path: str | os.PathLike[str] | None = None) -> DeepMimicSkeleton:
    """Load the committed humanoid3d skeleton (or another file in the same form)."""
    path = SKELETON_JSON if path is None else Path(path)
    raw = _read_json(path)
    if not isinstance(raw, Mapping) or "joints" not in raw:
        raise InputFileError(f"{path}: expected an object with 'joints' (see scripts/build_deepmimic_skeleton.py)")
    if raw.get("units", "metres") != "metres" or raw.get("up_axis", "y") != "y":
        raise InputFileError(f"{path}: only units 'metres' and up_axis 'y' are supported")
    if tuple(raw.get("revolute_axis", REVOLUTE_AXIS)) != REVOLUTE_AXIS:
        raise InputFileError(f"{path}: only revolute_axis {list(REVOLUTE_AXIS)} is supported")
    return _skeleton_from_joint_list(raw["joints"], str(path), from_character=False)


def quat_wxyz_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices of unit quaternions ``(..., 4)`` in (w, x, y, z) order."""
    w, x, y, z = np.moveaxis(q_wxyz, -1, 0)
    m = np.empty(q_wxyz.shape[:-1] + (3, 3), dtype=np.float64)
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - z * w)
    m[..., 0, 2] = 2 * (x * z + y * w)
    m[..., 1, 0] = 2 * (x * y + z * w)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - x * w)
    m[..., 2, 0] = 2 * (x * z - y * w)
    m[..., 2, 1] = 2 * (y * z + x * w)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def _rot_z(angle_rad: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` rotations about z by ``angle_rad`` ``(T,)``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    m = np.zeros(angle_rad.shape + (3, 3), dtype=np.float64)
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1], m[:, 2, 2] = c, -s, s, c, 1.0
    return m


def _unit_quaternions(q_wxyz: np.ndarray, joint: str, path: str) -> tuple[np.ndarray, np.ndarray]:
    """Normalised ``(T, 4)`` wxyz quaternions and their original norms ``(T,)``; a zero or overflowing one is an error."""
    with np.errstate(over="ignore"):
        norm = np.linalg.norm(q_wxyz, axis=1)
    if not np.isfinite(norm).all():  # e.g. a 1e300 component: normalising would give a zero quaternion
        frame = int(np.argmax(~np.isfinite(norm)))
        raise InputFileError(f"{path}: frame {frame}: quaternion of joint '{joint}' is too large to normalise ({q_wxyz[frame].tolist()})")
    if (norm < 1e-8).any():
        frame = int(np.argmax(norm < 1e-8))
        raise InputFileError(f"{path}: frame {frame}: quaternion of joint '{joint}' is zero")
    return q_wxyz / norm[:, None], norm


def _report_quaternion_norms(norms: dict[str, np.ndarray], path: str) -> None:
    """Log (once per clip) quaternions that were far from unit length before normalising.

    Hand-edited DeepMimic clips often hold interpolated, non-unit quaternions (norms
    0.58-1.12 seen); DeepMimic itself normalises them, and so do we.
    """
    worst_joint = max(norms, key=lambda j: float(np.abs(norms[j] - 1.0).max()))
    deviation = np.abs(norms[worst_joint] - 1.0)
    if deviation.max() <= QUAT_NORM_WARN:
        return
    frame = int(np.argmax(deviation))
    n_bad = sum(int((np.abs(n - 1.0) > QUAT_NORM_WARN).sum()) for n in norms.values())
    log.info(
        "%s: %d non-unit quaternions normalised (worst: joint '%s', frame %d, norm %.4f)",
        path, n_bad, worst_joint, frame, norms[worst_joint][frame],
    )


def forward_kinematics(skeleton: DeepMimicSkeleton, rows: np.ndarray, path: str = "<frames>") -> np.ndarray:
    """Joint positions ``(T, J, 3)`` metres in DeepMimic's Y-up frame from frame rows ``(T, W)``.

    Quaternions are normalised first (logged once when any is off by more than 1e-3).
    """
    n_frames = rows.shape[0]
    p_joint_in_src = np.empty((n_frames, len(skeleton.names), 3), dtype=np.float64)
    r_joint_in_src: list[np.ndarray] = []
    quat_norms: dict[str, np.ndarray] = {}
    col = 1  # skip the duration
    for j, (name, jtype, parent) in enumerate(zip(skeleton.names, skeleton.types, skeleton.parents)):
        if jtype == "none":
            p_joint_in_src[:, j] = rows[:, col : col + 3]
            q_root, quat_norms[name] = _unit_quaternions(rows[:, col + 3 : col + 7], name, path)
            r_joint_in_src.append(quat_wxyz_to_matrix(q_root))
            col += 7
            continue
        r_parent_in_src = r_joint_in_src[parent]
        p_joint_in_src[:, j] = p_joint_in_src[:, parent] + r_parent_in_src @ skeleton.offsets[j]
        if jtype == "spherical":
            q_joint, quat_norms[name] = _unit_quaternions(rows[:, col : col + 4], name, path)
            r_joint_in_src.append(r_parent_in_src @ quat_wxyz_to_matrix(q_joint))
        elif jtype == "revolute":
            r_joint_in_src.append(r_parent_in_src @ _rot_z(rows[:, col]))
        else:  # fixed
            r_joint_in_src.append(r_parent_in_src)
        col += PARAM_SIZE[jtype]
    _report_quaternion_norms(quat_norms, path)
    return p_joint_in_src


def _frame_rows(raw: Any, skeleton: DeepMimicSkeleton, path: str) -> np.ndarray:
    """Validated ``(T, W)`` float64 array of a clip's ``Frames``."""
    if not isinstance(raw, Mapping) or "Frames" not in raw:
        is_character = isinstance(raw, Mapping) and "Skeleton" in raw
        hint = " (this is a character file, not a motion clip)" if is_character else ""
        raise InputFileError(f"{path}: no 'Frames' list; not a DeepMimic motion clip{hint}")
    frames = raw["Frames"]
    if not isinstance(frames, list) or not frames:
        raise InputFileError(f"{path}: 'Frames' must be a non-empty list of frame rows")
    width = skeleton.row_length
    for i, row in enumerate(frames):
        if not isinstance(row, list):
            raise InputFileError(f"{path}: frame {i} is a {type(row).__name__}, not a list of {width} numbers")
        if len(row) != width:
            raise InputFileError(
                f"{path}: frame {i} has {len(row)} numbers, expected {width} ({skeleton.row_layout()})"
            )
    try:
        rows = np.array(frames, dtype=np.float64)
    except (TypeError, ValueError):
        for i, row in enumerate(frames):
            for k, v in enumerate(row):
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise InputFileError(f"{path}: frame {i} value {k} is not a number: {v!r}") from None
        raise InputFileError(f"{path}: 'Frames' holds non-numeric values") from None
    if not np.isfinite(rows).all():
        i, k = (int(v) for v in np.argwhere(~np.isfinite(rows))[0])
        raise InputFileError(f"{path}: frame {i} value {k} is not finite ({rows[i, k]})")
    return rows


def _frame_times(durations: np.ndarray, path: str) -> tuple[np.ndarray, float, bool]:
    """Frame times ``(T,)`` s, the frame rate, and whether the frames are evenly spaced.

    ``durations[i]`` is the time from frame i to i+1; the last one is not used.
    """
    if durations.shape[0] == 1:
        if durations[0] <= 0:
            raise InputFileError(f"{path}: a single frame with duration {durations[0]}: the frame rate is unknown")
        return np.zeros(1), snap_fps(1.0 / durations[0]), True
    steps = durations[:-1]
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0))
        raise InputFileError(f"{path}: frame {i} has duration {steps[i]}; durations before the last frame must be > 0")
    times = np.concatenate([[0.0], np.cumsum(steps)])
    step = float(np.median(steps))
    uniform = bool(np.all(np.abs(steps - step) <= DURATION_REL_TOL * step))
    fps = snap_fps(1.0 / float(steps.mean())) if uniform else snap_fps(1.0 / step)
    return times, fps, uniform


def _resample_uniform(p: np.ndarray, times: np.ndarray, fps: float) -> np.ndarray:
    """Linearly interpolate ``(T, J, 3)`` positions sampled at ``times`` onto ``i / fps``."""
    n_out = int(math.floor(times[-1] * fps + 1e-9)) + 1
    t_out = np.arange(n_out) / fps
    i1 = np.clip(np.searchsorted(times, t_out, side="right"), 1, len(times) - 1)
    i0 = i1 - 1
    w = ((t_out - times[i0]) / (times[i1] - times[i0]))[:, None, None]
    return p[i0] + np.clip(w, 0.0, 1.0) * (p[i1] - p[i0])


def read_deepmimic(
    path: str | os.PathLike[str],
    skeleton: DeepMimicSkeleton | None = None,
    skeleton_id: str | None = None,
) -> SkeletonMotion:
    """Read a DeepMimic clip into joint positions ``(T, J, 3)`` metres, world z-up.

    ``skeleton`` defaults to the committed humanoid3d skeleton; ``skeleton_id`` (the
    mapping id recorded in the result) is detected from its joint names unless given.
    The frame rate comes from the frame durations; a clip with uneven durations is
    resampled (linearly, logged) to its median frame step.
    """
    path_str = str(path)
    skeleton = load_skeleton_json() if skeleton is None else skeleton
    rows = _frame_rows(_read_json(path), skeleton, path_str)
    times, fps, uniform = _frame_times(rows[:, 0], path_str)
    p_joint_in_src = forward_kinematics(skeleton, rows, path_str)
    if not uniform:
        log.warning(
            "%s: frame durations vary (%.6g-%.6g s); resampling linearly to %.6g fps",
            path_str, rows[:-1, 0].min(), rows[:-1, 0].max(), fps,
        )
        p_joint_in_src = _resample_uniform(p_joint_in_src, times, fps)
    return SkeletonMotion(
        name=Path(path_str).stem,
        joint_names=skeleton.names,
        parents=skeleton.parents,
        positions=p_joint_in_src @ R_ZUP_FROM_YUP.T,
        fps=fps,
        skeleton=detect_skeleton(skeleton.names) if skeleton_id is None else skeleton_id,
        source=path_str,
    )


__all__ = [
    "DeepMimicSkeleton",
    "SKELETON_JSON",
    "forward_kinematics",
    "load_skeleton_json",
    "parse_character_file",
    "quat_wxyz_to_matrix",
    "read_deepmimic",
]
