"""Skeleton motion: joint positions over time, in metres, world z-up.

:class:`SkeletonMotion` is what every mocap reader returns (BVH, DeepMimic). World frame:
right-handed, z up, metres. Y-up sources are turned with ``(x, y, z) -> (x, -z, y)``
(a rotation of +90 deg about x, so handedness is kept).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from lemo_phys.errors import InputFileError, OptionError

log = logging.getLogger(__name__)

#: Rotation taking Y-up source coordinates to our z-up world: (x, y, z) -> (x, -z, y).
R_ZUP_FROM_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True, eq=False)
class SkeletonMotion:
    """Joint positions of one mocap clip.

    Attributes:
        name: clip name (the file stem).
        joint_names: ``(J,)`` joint names, parents before children.
        parents: ``(J,)`` int parent index, -1 for the root(s); ``parents[j] < j``.
        positions: ``(T, J, 3)`` float64 metres, world z-up.
        fps: frames per second (> 0); frame ``i`` is at time ``i / fps`` seconds.
        skeleton: mapping id of the skeleton (e.g. ``"cmu_mb2"``), ``"unknown"`` if not detected.
        source: the file it was read from.
    """

    name: str
    joint_names: tuple[str, ...]
    parents: np.ndarray
    positions: np.ndarray
    fps: float
    skeleton: str
    source: str

    def __post_init__(self) -> None:
        where = self.source or self.name or "<motion>"
        names = tuple(self.joint_names)
        if not all(isinstance(n, str) and n for n in names):
            raise InputFileError(f"{where}: joint names must be non-empty strings")
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise InputFileError(f"{where}: duplicate joint names {dup}")
        object.__setattr__(self, "joint_names", names)
        n_joints = len(names)
        parents = np.asarray(self.parents)
        if parents.shape != (n_joints,) or not np.issubdtype(parents.dtype, np.integer):
            raise InputFileError(f"{where}: parents must be ({n_joints},) integers, got {parents.dtype} {parents.shape}")
        parents = parents.astype(np.int64, copy=False)
        bad = [j for j in range(n_joints) if not (-1 <= parents[j] < j)]
        if bad:
            raise InputFileError(
                f"{where}: joint {names[bad[0]]!r} has parent index {parents[bad[0]]}; need -1 <= parent < own index"
            )
        object.__setattr__(self, "parents", parents)
        positions = np.asarray(self.positions, dtype=np.float64)
        if positions.ndim != 3 or positions.shape[1:] != (n_joints, 3):
            raise InputFileError(f"{where}: positions must be (T, {n_joints}, 3), got {positions.shape}")
        if positions.shape[0] < 1:
            raise InputFileError(f"{where}: motion has no frames")
        if not np.isfinite(positions).all():
            frame = int(np.argwhere(~np.isfinite(positions))[0, 0])
            raise InputFileError(f"{where}: non-finite joint position at frame {frame}")
        object.__setattr__(self, "positions", positions)
        fps = float(self.fps)
        if not math.isfinite(fps) or fps <= 0:
            raise InputFileError(f"{where}: fps must be positive and finite, got {self.fps!r}")
        object.__setattr__(self, "fps", fps)
        if not isinstance(self.skeleton, str) or not isinstance(self.source, str):
            raise TypeError(f"{where}: skeleton and source must be strings")

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.positions.shape[0])

    @property
    def n_joints(self) -> int:
        """Number of joints J."""
        return len(self.joint_names)

    @property
    def duration(self) -> float:
        """Time of the last frame, ``(T - 1) / fps`` seconds."""
        return (self.n_frames - 1) / self.fps

    @property
    def times(self) -> np.ndarray:
        """``(T,)`` frame times in seconds, ``i / fps``."""
        return np.arange(self.n_frames, dtype=np.float64) / self.fps

    def joint_index(self, name: str) -> int:
        """Index of joint ``name``; :class:`OptionError` naming the file if absent."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise OptionError(f"{self.source}: no joint {name!r}; joints: {', '.join(self.joint_names)}") from None

    def joint(self, name: str) -> np.ndarray:
        """``(T, 3)`` metres world z-up positions of joint ``name``."""
        return self.positions[:, self.joint_index(name)]


def snap_fps(fps: float, rel_tol: float = 1e-4) -> float:
    """Round a frame rate read from a file to the nearest integer when within ``rel_tol``.

    Files store frame times with a few digits (0.0083333 s -> 120.0005 fps, 0.016666 s ->
    60.0024 fps); the recording rate is the integer. Other rates are kept as they are.
    """
    nearest = round(fps)
    if nearest > 0 and abs(fps - nearest) <= rel_tol * fps:
        return float(nearest)
    return float(fps)


def resample(motion: SkeletonMotion, fps: float) -> SkeletonMotion:
    """Linearly interpolate ``motion`` to frame rate ``fps`` (frames per second).

    Output frame ``i`` is at exactly ``t = i / fps`` seconds for every ``t`` within the
    clip, ``0 <= t <= motion.duration`` (so the first frame is kept; the last is kept
    when the duration is a multiple of ``1 / fps``). Vectorised over frames and joints.
    """
    fps = float(fps)
    if not math.isfinite(fps) or fps <= 0:
        raise OptionError(f"{motion.source}: resample fps must be positive and finite, got {fps!r}")
    n_in = motion.n_frames
    # Number of output frames with i / fps <= duration (tolerate rounding of the product).
    n_out = int(math.floor((n_in - 1) * fps / motion.fps + 1e-9)) + 1
    # Position of each output time on the input frame axis: u = t * fps_in = i * fps_in / fps.
    u = np.arange(n_out, dtype=np.float64) * (motion.fps / fps)
    u = np.clip(u, 0.0, n_in - 1)
    i0 = np.minimum(np.floor(u).astype(np.int64), max(n_in - 2, 0))
    i1 = np.minimum(i0 + 1, n_in - 1)
    w = (u - i0)[:, None, None]
    p0 = motion.positions[i0]
    p1 = motion.positions[i1]
    p_joint_in_world = p0 + w * (p1 - p0)
    # Keep input frames bit-exact where an output time lands on one.
    on_p0, on_p1 = w[:, 0, 0] == 0.0, w[:, 0, 0] == 1.0
    p_joint_in_world[on_p0] = p0[on_p0]
    p_joint_in_world[on_p1] = p1[on_p1]
    return SkeletonMotion(
        name=motion.name,
        joint_names=motion.joint_names,
        parents=motion.parents,
        positions=p_joint_in_world,
        fps=fps,
        skeleton=motion.skeleton,
        source=motion.source,
    )


__all__ = [
    "R_ZUP_FROM_YUP",
    "SkeletonMotion",
    "resample",
    "snap_fps",
]
