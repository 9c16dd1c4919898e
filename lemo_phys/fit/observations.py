"""What the fit sees of a PROX-layout recording, loaded once into arrays.

Everything here comes from the recording itself (never from ``gt.npz``): BODY_25 keypoints,
the person's depth point cloud per frame, the person masks and depth images (downsampled,
for visibility tests), and the cameras.

Frames: ``T_world_camera`` maps colour-camera points (OpenCV axes: x right, y down,
z forward, metres) to the scene's world frame (z up, metres).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lemo_phys.errors import InputError
from lemo_phys.io.camera import KinectCalibration, invert_rigid, transform_points
from lemo_phys.io.prox import ProxRecording

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ObservationConfig:
    """How much of each frame to keep.

    Attributes:
        max_points: person point-cloud points kept per frame (random, seeded subsample).
        mask_downsample: person masks are kept at 1/this resolution (visibility tests).
        seed: subsampling seed.
        use_depth: False = RGB only (no point clouds; E_D off).
    """

    max_points: int = 250
    mask_downsample: int = 4
    seed: int = 0
    use_depth: bool = True


@dataclass
class Observations:
    """A recording's evidence as arrays, frames ``0..T-1`` (all frames, bad ones flagged).

    Attributes:
        name: recording name.
        rec_dir: the recording folder.
        fps: frames per second.
        keypoints: ``(T, 25, 3)`` BODY_25 pixels (u, v) of the colour image + confidence.
        points: ``(T, N, 3)`` person point cloud, colour-camera frame, metres (padded).
        points_valid: ``(T, N)`` bool, False for padding.
        masks: ``(T, H', W')`` bool person masks at 1/``mask_downsample`` resolution, or None.
        depth: ``(T, H_d, W_d)`` float32 depth images (depth camera, metres, 0 = none), or None.
        calibration: the Kinect calibration.
        T_world_camera: ``(4, 4)`` colour camera -> world.
        valid: ``(T,)`` bool, frames without known problems.
        frame_names: ``(T,)`` PROX frame names.
        mask_downsample: the mask scale factor.
    """

    name: str
    rec_dir: Path
    fps: float
    keypoints: np.ndarray
    points: np.ndarray
    points_valid: np.ndarray
    masks: np.ndarray | None
    depth: np.ndarray | None
    calibration: KinectCalibration
    T_world_camera: np.ndarray
    valid: np.ndarray
    frame_names: tuple[str, ...]
    mask_downsample: int = 4

    @property
    def num_frames(self) -> int:
        return int(self.keypoints.shape[0])

    @property
    def T_camera_world(self) -> np.ndarray:
        return invert_rigid(self.T_world_camera)

    @property
    def has_depth(self) -> bool:
        return bool(self.points_valid.any())

    def points_in_world(self) -> np.ndarray:
        """``(T, N, 3)`` point clouds in the world frame (padding entries meaningless)."""
        return transform_points(self.T_world_camera, self.points.reshape(-1, 3)).reshape(self.points.shape)

    def slice(self, start: int, stop: int) -> "Observations":
        """Frames ``start:stop``."""
        sl = slice(start, stop)
        return Observations(
            self.name, self.rec_dir, self.fps, self.keypoints[sl], self.points[sl], self.points_valid[sl],
            None if self.masks is None else self.masks[sl], None if self.depth is None else self.depth[sl],
            self.calibration, self.T_world_camera, self.valid[sl], self.frame_names[sl], self.mask_downsample,
        )  # fmt: skip


def split_recording_path(rec: str | Path) -> tuple[Path, str]:
    """``<root>/recordings/<name>`` -> ``(root, name)``; InputError when the path is not one."""
    rec = Path(rec)
    if not rec.is_dir():
        raise InputError(f"{rec}: recording folder not found (expected <root>/recordings/<name>)")
    rec = rec.resolve()
    if rec.parent.name != "recordings":
        raise InputError(f"{rec}: a recording must sit in a 'recordings' folder of a PROX-layout root")
    return rec.parent.parent, rec.name


def load_observations(rec: str | Path, config: ObservationConfig = ObservationConfig(), frames: slice | None = None) -> Observations:
    """Read a recording's keypoints, point clouds, masks and depth.

    Args:
        rec: the recording folder ``<root>/recordings/<name>``.
        config: see :class:`ObservationConfig`.
        frames: optional contiguous frame range.
    """
    root, name = split_recording_path(rec)
    recording = ProxRecording.open(root, name)
    T_all = recording.num_frames
    start, stop, step = (frames or slice(None)).indices(T_all)
    if step != 1 or stop <= start:
        raise InputError(f"frames must be a non-empty contiguous range of 0..{T_all}, got {frames}")
    idx = np.arange(start, stop)
    keypoints = recording.load_all_keypoints()[idx]
    valid = recording.valid[idx]
    if not valid.any():
        raise InputError(f"{recording.rec_dir}: no usable frame ({'; '.join(list(recording.problems.values())[:3])})")
    if (~valid).any():
        log.warning("%s: %d of %d frames are flagged and fitted from keypoints only where possible", name, int((~valid).sum()), len(idx))
    use_depth = config.use_depth and recording.has_masks
    if config.use_depth and not recording.has_masks:
        log.warning("%s: no person masks; fitting without depth (E_D off)", name)
    rng = np.random.default_rng(config.seed)
    T, N = len(idx), config.max_points
    points = np.zeros((T, N, 3), np.float32)
    points_valid = np.zeros((T, N), bool)
    masks = depth = None
    if recording.has_masks:
        cal = recording.calibration
        ds = config.mask_downsample
        masks = np.zeros((T, cal.color.height // ds, cal.color.width // ds), bool)
        depth = np.zeros((T, cal.depth.height, cal.depth.width), np.float32)
        for k, i in enumerate(tqdm(idx, desc=f"read {name}", unit="frame", leave=False, disable=None)):
            if not valid[k]:
                continue
            mask = recording.read_mask(i)
            d = recording.read_depth(i)
            h, w = masks.shape[1:]
            masks[k] = mask[: h * ds, : w * ds].reshape(h, ds, w, ds).any(axis=(1, 3))
            depth[k] = d
            if use_depth:
                from lemo_phys.io.prox import person_point_cloud

                cloud = person_point_cloud(d, mask, cal)
                if len(cloud) > N:
                    cloud = cloud[rng.choice(len(cloud), N, replace=False)]
                points[k, : len(cloud)] = cloud
                points_valid[k, : len(cloud)] = True
    return Observations(
        name=name, rec_dir=recording.rec_dir, fps=recording.fps, keypoints=keypoints.astype(np.float64),
        points=points, points_valid=points_valid, masks=masks, depth=depth, calibration=recording.calibration,
        T_world_camera=np.asarray(recording.T_world_camera, dtype=np.float64), valid=valid,
        frame_names=tuple(recording.frames[i] for i in idx), mask_downsample=config.mask_downsample,
    )  # fmt: skip
