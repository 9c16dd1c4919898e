"""What the fit sees of a PROX-layout recording.

Everything here comes from the recording itself (never from ``gt.npz``): BODY_25 keypoints,
the person's depth point cloud per frame, the person masks and depth images (downsampled,
for visibility tests), and the cameras.

Memory: the per-frame arrays that are small (keypoints, point clouds, validity, names: a few
KiB a frame) are loaded whole; the masks and depth images (~0.95 MiB a frame at Kinect
resolution) are by default streamed: :func:`load_observations` reads every frame once (point
clouds, digests) and keeps none of its images, and :class:`FrameImages` reads the frames a
window asks for back from disk, holding one window's block (``cache_blocks``), so a long
recording fits in a footprint set by the window length, not the recording's.

Frames: ``T_world_camera`` maps colour-camera points (OpenCV axes: x right, y down,
z forward, metres) to the scene's world frame (z up, metres).
"""

from __future__ import annotations

from collections.abc import Sequence

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lemo_phys.errors import ConfigError, InputFileError, OptionError
from lemo_phys.io.camera import KinectCalibration, invert_rigid, transform_points
from lemo_phys.io.body25 import read_keypoints_source
from lemo_phys.io.keypoints import BODY25_NAMES
from lemo_phys.io.prox import ProxRecording, decode_depth, decode_mask, person_point_cloud

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ObservationConfig:
    """How much of each frame to keep.

    Attributes:
        max_points: person point-cloud points kept per frame (random, seeded subsample).
        mask_downsample: person masks are kept at 1/this resolution (visibility tests).
        seed: subsampling seed.
        use_depth: False = RGB only (no point clouds; E_D off).
        blazepose_bias_keypoints: for BlazePose keypoints (``prepare``'s), the BODY_25 keypoints
            that E_J fits with a constant 2D offset per fitted window (pixels; see
            :class:`lemo_phys.fit.terms.joints.Joints`); empty = none. BlazePose's error is
            correlated over frames and keeps a per-sequence part (docs/prepare.md, round 6).
            Never applied to OpenPose keypoints.
        blazepose_bias_prior_frames: the offsets are shrunk towards zero as if this many frames
            at confidence 1 had shown none (> 0).
        blazepose_bias_order: DCT terms of each offset over a window (1 = a constant; more =
            an offset that varies slowly over the window).
        blazepose_off_mask_px: for BlazePose keypoints, a reported keypoint inside the image
            with no pixel of its frame's person mask within this distance (colour pixels) has
            its confidence multiplied by ``blazepose_off_mask_weight`` in every stage
            (:func:`off_mask_keypoints`); None = off. Off the mask, the pixel shows something
            else than the person -- mostly the furniture in front of a hidden joint, whose place
            BlazePose guesses with a high visibility score. Never applied to OpenPose keypoints.
        blazepose_off_mask_weight: that factor (in [0, 1]; 0 = such keypoints are dropped).
    """

    max_points: int = 250
    mask_downsample: int = 4
    seed: int = 0
    use_depth: bool = True
    blazepose_bias_keypoints: tuple[str, ...] = ()
    blazepose_bias_prior_frames: float = 20.0
    blazepose_bias_order: int = 1
    blazepose_off_mask_px: float | None = None
    blazepose_off_mask_weight: float = 0.25

    def __post_init__(self) -> None:
        if self.blazepose_off_mask_px is not None and not self.blazepose_off_mask_px >= 0.0:
            raise ConfigError(f"blazepose_off_mask_px must be >= 0 px or None, got {self.blazepose_off_mask_px}")
        if not 0.0 <= self.blazepose_off_mask_weight <= 1.0:
            raise ConfigError(f"blazepose_off_mask_weight must be in [0, 1], got {self.blazepose_off_mask_weight}")
        unknown = [n for n in self.blazepose_bias_keypoints if n not in BODY25_NAMES]
        if unknown:
            raise ConfigError(f"blazepose_bias_keypoints: not BODY_25 keypoints: {unknown}")
        if not self.blazepose_bias_prior_frames > 0.0:
            raise ConfigError(f"blazepose_bias_prior_frames must be > 0, got {self.blazepose_bias_prior_frames}")
        if not (isinstance(self.blazepose_bias_order, int) and self.blazepose_bias_order >= 1):
            raise ConfigError(f"blazepose_bias_order must be an integer >= 1, got {self.blazepose_bias_order!r}")


#: frame blocks a streaming :class:`FrameImages` source keeps (the last window's; one more is
#: held only while the next window's block is assembled from it and the disk)
CACHE_BLOCKS = 1
#: frames a streamed load keeps from its own pass (the first window of a default fit: Stage 1's
#: windows are 100 frames), so the fit's first visibility refresh does not decode them again
KEEP_FIRST_FRAMES = 100


def _frame_digest(mask: np.ndarray, depth: np.ndarray) -> bytes:
    """Digest of one frame's images as the fit sees them (downsampled mask, depth)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(mask).tobytes())
    h.update(np.ascontiguousarray(depth).tobytes())
    return h.digest()


def images_digest(frame_digests: list[bytes], mask_shape: tuple[int, ...], depth_shape: tuple[int, ...]) -> str:
    """Digest (32 hex digits) of a recording's masks and depth images from per-frame digests
    (:func:`_frame_digest`); the same for streamed and eagerly loaded images."""
    h = hashlib.sha256(repr(("masks", tuple(mask_shape), "depth", tuple(depth_shape), len(frame_digests))).encode())
    for d in frame_digests:
        h.update(d)
    return h.hexdigest()[:32]


class _ImageSource:
    """Reads frames' (downsampled mask, depth) from disk in blocks; keeps the last
    ``cache_blocks`` blocks, and fills a new block's frames from them where they overlap
    (consecutive windows), so no frame is decoded twice in a row.

    Each re-read frame is checked against the digest taken when the recording was loaded:
    the fit's resume digest covers exactly what it read."""

    def __init__(self, files: list[tuple[Path, Path] | None], calibration: KinectCalibration, mask_downsample: int,
                 digests: list[bytes], cache_blocks: int = CACHE_BLOCKS):  # fmt: skip
        self.files = files
        self.calibration = calibration
        self.ds = mask_downsample
        self.mask_shape = (calibration.color.height // mask_downsample, calibration.color.width // mask_downsample)
        self.depth_shape = (calibration.depth.height, calibration.depth.width)
        self.digests = digests
        self.cache_blocks = max(1, int(cache_blocks))
        self._blocks: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        #: frames decoded from disk so far; the most frames of images held at once
        self.frames_read = 0
        self.peak_frames_held = 0

    def __len__(self) -> int:
        return len(self.files)

    def hold(self, start: int, masks: np.ndarray, depth: np.ndarray) -> None:
        """Keep frames ``start : start + len(masks)`` already decoded (by the load pass, whose
        digests they are) as a block, as if :meth:`block` had read them."""
        masks.flags.writeable = False
        depth.flags.writeable = False
        self._blocks.append((start, start + len(masks), masks, depth))
        del self._blocks[: -self.cache_blocks]
        self.peak_frames_held = max(self.peak_frames_held, self.frames_held)

    @property
    def frames_held(self) -> int:
        return sum(b[1] - b[0] for b in self._blocks)

    def read_frame(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``i``'s downsampled mask and depth from disk (zeros for a flagged frame)."""
        h, w = self.mask_shape
        if self.files[i] is None:
            return np.zeros(self.mask_shape, bool), np.zeros(self.depth_shape, np.float32)
        mask_path, depth_path = self.files[i]
        mask = decode_mask(mask_path, self.calibration.color.size)
        depth = decode_depth(depth_path, self.calibration.depth.size)
        return downsample_mask(mask, self.ds, (h, w)), depth

    def _checked_read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        m, d = self.read_frame(i)
        self.frames_read += 1
        if _frame_digest(m, d) != self.digests[i]:
            raise InputFileError(
                f"{self.files[i][1].parent.parent}: frame {i}'s depth image or person mask changed on disk while "
                f"the fit ran ({self.files[i][1].name}, {self.files[i][0].name}); fit it again"
            )
        return m, d

    def frame(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``i``'s mask and depth: from a held block, else from disk (not kept)."""
        for b in self._blocks:
            if b[0] <= i < b[1]:
                return b[2][i - b[0]], b[3][i - b[0]]
        if self.files[i] is None:
            m, d = np.zeros(self.mask_shape, bool), np.zeros(self.depth_shape, np.float32)
        else:
            m, d = self._checked_read(i)
        m.flags.writeable = False
        d.flags.writeable = False
        return m, d

    def block(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """``(masks (n, H', W'), depth (n, H_d, W_d))`` of frames ``start:stop`` (read-only)."""
        for k, b in enumerate(self._blocks):
            if b[0] == start and b[1] == stop:
                self._blocks.append(self._blocks.pop(k))
                return b[2], b[3]
        n = stop - start
        masks = np.zeros((n, *self.mask_shape), bool)
        depth = np.zeros((n, *self.depth_shape), np.float32)
        self.peak_frames_held = max(self.peak_frames_held, self.frames_held + n)
        for i in range(start, stop):
            cached = next((b for b in self._blocks if b[0] <= i < b[1]), None)
            if cached is not None:
                masks[i - start], depth[i - start] = cached[2][i - cached[0]], cached[3][i - cached[0]]
                continue
            if self.files[i] is None:
                continue
            masks[i - start], depth[i - start] = self._checked_read(i)
        masks.flags.writeable = False
        depth.flags.writeable = False
        self._blocks.append((start, stop, masks, depth))
        del self._blocks[: -self.cache_blocks]
        return masks, depth


def off_mask_keypoints(keypoints: np.ndarray, mask: np.ndarray, radius_px: float) -> np.ndarray:
    """``(K,)`` bool: the keypoints of ``keypoints (K, 3)`` (u, v pixels, confidence) that are
    reported (confidence > 0), lie inside the image of ``mask (H, W)`` (bool person mask at
    colour resolution) and have no mask pixel within ``radius_px`` (Euclidean, pixel centres)."""
    kp = np.asarray(keypoints, dtype=np.float64)
    h, w = mask.shape
    out = np.zeros(len(kp), bool)
    r = int(np.floor(radius_px))
    for k, (u, v, c) in enumerate(kp):
        if not (c > 0 and np.isfinite(u) and np.isfinite(v)):
            continue
        iu, iv = int(np.round(u)), int(np.round(v))
        if not (0 <= iu < w and 0 <= iv < h):
            continue
        u0, u1, v0, v1 = max(0, iu - r), min(w, iu + r + 1), max(0, iv - r), min(h, iv + r + 1)
        vv, uu = np.nonzero(mask[v0:v1, u0:u1])
        out[k] = not ((uu + u0 - iu) ** 2 + (vv + v0 - iv) ** 2 <= radius_px**2).any()
    return out


def downsample_mask(mask: np.ndarray, ds: int, shape: tuple[int, int]) -> np.ndarray:
    """``(H', W')`` bool: a colour-resolution person mask at 1/``ds`` resolution (any pixel of
    a ``ds`` x ``ds`` cell)."""
    h, w = shape
    return mask[: h * ds, : w * ds].reshape(h, ds, w, ds).any(axis=(1, 3))


class FrameImages:
    """The masks or the depth images of frames ``start:stop`` of a recording, read from disk
    when indexed: ``images[a:b]`` (a block, read-only), ``images[t]`` (one frame),
    ``np.asarray(images)`` (all of them: only for short recordings and tests).

    Attributes:
        kind: ``"masks"`` (bool, 1/``mask_downsample`` colour resolution) or ``"depth"``
            (float32 metres, depth camera).
    """

    def __init__(self, source: _ImageSource, kind: str, start: int = 0, stop: int | None = None):
        self.source = source
        self.kind = kind
        self.start = start
        self.stop = len(source) if stop is None else stop

    @property
    def shape(self) -> tuple[int, ...]:
        frame = self.source.mask_shape if self.kind == "masks" else self.source.depth_shape
        return (self.stop - self.start, *frame)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(bool) if self.kind == "masks" else np.dtype(np.float32)

    def __len__(self) -> int:
        return self.stop - self.start

    def view(self, start: int, stop: int) -> "FrameImages":
        """Frames ``start:stop`` of this view (nothing is read)."""
        start, stop, _ = slice(start, stop).indices(len(self))
        return FrameImages(self.source, self.kind, self.start + start, self.start + max(start, stop))

    def __getitem__(self, key) -> np.ndarray:
        part = 0 if self.kind == "masks" else 1
        if isinstance(key, slice):
            start, stop, step = key.indices(len(self))
            if step == 1:
                if stop <= start:
                    return np.zeros((0, *self.shape[1:]), self.dtype)
                return self.source.block(self.start + start, self.start + stop)[part]
            return np.stack([self[i] for i in range(start, stop, step)]) if len(range(start, stop, step)) else np.zeros((0, *self.shape[1:]), self.dtype)
        if isinstance(key, (int, np.integer)):
            i = int(key) + (len(self) if key < 0 else 0)
            if not 0 <= i < len(self):
                raise IndexError(f"frame {key} out of range for {len(self)} frames")
            return self.source.frame(self.start + i)[part]
        raise TypeError(f"FrameImages index must be an int or a slice, got {type(key).__name__}")

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = np.array(self[:]) if len(self) else np.zeros(self.shape, self.dtype)
        return out if dtype is None else out.astype(dtype)

    def __repr__(self) -> str:
        return f"FrameImages({self.kind}, frames {self.start}:{self.stop} of {len(self.source)}, read from disk)"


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
        masks: ``(T, H', W')`` bool person masks at 1/``mask_downsample`` resolution, or None:
            an array, or a :class:`FrameImages` that reads the frames it is indexed with from
            disk (``masks[a:b]`` is an array either way).
        depth: ``(T, H_d, W_d)`` float32 depth images (depth camera, metres, 0 = none), or
            None; an array or a :class:`FrameImages`.
        calibration: the Kinect calibration.
        T_world_camera: ``(4, 4)`` colour camera -> world.
        valid: ``(T,)`` bool, frames without known problems.
        frame_names: ``(T,)`` PROX frame names.
        mask_downsample: the mask scale factor.
        keypoints_source: where the keypoints come from (``"openpose"`` or ``"blazepose"``,
            :func:`lemo_phys.io.body25.read_keypoints_source`): which body points they are fitted to.
        keypoint_bias: the BODY_25 indices of the keypoints E_J fits with a per-window offset
            (:attr:`ObservationConfig.blazepose_bias_keypoints` for BlazePose keypoints, none for
            OpenPose ones).
        keypoint_bias_prior_frames: the offsets' prior, in frames
            (:attr:`ObservationConfig.blazepose_bias_prior_frames`).
        keypoint_bias_order: DCT terms per offset (:attr:`ObservationConfig.blazepose_bias_order`).
    """

    name: str
    rec_dir: Path
    fps: float
    keypoints: np.ndarray
    points: np.ndarray
    points_valid: np.ndarray
    masks: np.ndarray | FrameImages | None
    depth: np.ndarray | FrameImages | None
    calibration: KinectCalibration
    T_world_camera: np.ndarray
    valid: np.ndarray
    frame_names: tuple[str, ...]
    mask_downsample: int = 4
    keypoints_source: str = "openpose"
    keypoint_bias: tuple[int, ...] = ()
    keypoint_bias_prior_frames: float = 20.0
    keypoint_bias_order: int = 1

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

    @property
    def streamed(self) -> bool:
        """Whether the masks and depth images are read from disk per window."""
        return isinstance(self.depth, FrameImages) or isinstance(self.masks, FrameImages)

    def images_digest(self) -> str | None:
        """Digest of the masks and depth images (None without them): the load pass's per-frame
        digests when streamed, else computed from the arrays; equal for the two."""
        if self.masks is None and self.depth is None:
            return None
        m, d = self.masks, self.depth
        if isinstance(m, FrameImages) and isinstance(d, FrameImages) and m.source is d.source and (m.start, m.stop) == (d.start, d.stop):
            digests = d.source.digests[d.start : d.stop]
        else:
            none = np.zeros(0, np.uint8)
            digests = [_frame_digest(none if m is None else np.asarray(m[k]), none if d is None else np.asarray(d[k])) for k in range(self.num_frames)]
        shape = lambda a: () if a is None else tuple(a.shape[1:])  # noqa: E731
        return images_digest(digests, shape(m), shape(d))

    def take(self, frames: Sequence[int]) -> "Observations":
        """The frames ``frames`` (0-based, any order) as a new recording of ``len(frames)``
        frames; streamed images of those frames are read into arrays."""
        idx = np.asarray(frames, dtype=np.int64)
        if idx.ndim != 1 or (len(idx) and (idx.min() < 0 or idx.max() >= self.num_frames)):
            raise ValueError(f"take: frames must be 0..{self.num_frames - 1}, got {idx.tolist()[:5]}...")

        def part(images):
            if images is None:
                return None
            if isinstance(images, FrameImages):
                return np.stack([images[int(i)] for i in idx]) if len(idx) else np.zeros((0, *images.shape[1:]), images.dtype)
            return images[idx]

        return Observations(
            self.name, self.rec_dir, self.fps, self.keypoints[idx], self.points[idx], self.points_valid[idx],
            part(self.masks), part(self.depth),
            self.calibration, self.T_world_camera, self.valid[idx], tuple(self.frame_names[i] for i in idx), self.mask_downsample,
            self.keypoints_source, self.keypoint_bias, self.keypoint_bias_prior_frames, self.keypoint_bias_order,
        )  # fmt: skip

    def slice(self, start: int, stop: int) -> "Observations":
        """Frames ``start:stop`` (streamed images stay streamed: nothing is read)."""
        sl = slice(start, stop)

        def part(images):
            if images is None:
                return None
            return images.view(start, stop) if isinstance(images, FrameImages) else images[sl]

        return Observations(
            self.name, self.rec_dir, self.fps, self.keypoints[sl], self.points[sl], self.points_valid[sl],
            part(self.masks), part(self.depth),
            self.calibration, self.T_world_camera, self.valid[sl], self.frame_names[sl], self.mask_downsample,
            self.keypoints_source, self.keypoint_bias, self.keypoint_bias_prior_frames, self.keypoint_bias_order,
        )  # fmt: skip


def split_recording_path(rec: str | Path) -> tuple[Path, str]:
    """``<root>/recordings/<name>`` -> ``(root, name)``; InputError when the path is not one."""
    rec = Path(rec)
    if not rec.is_dir():
        raise InputFileError(f"{rec}: recording folder not found (expected <root>/recordings/<name>)")
    rec = rec.resolve()
    if rec.parent.name != "recordings":
        raise InputFileError(f"{rec}: a recording must sit in a 'recordings' folder of a PROX-layout root")
    return rec.parent.parent, rec.name


def load_observations(
    rec: str | Path, config: ObservationConfig = ObservationConfig(), frames: slice | None = None, *,
    stream: bool = True, cache_blocks: int = CACHE_BLOCKS, keep_first_frames: int = KEEP_FIRST_FRAMES,
) -> Observations:  # fmt: skip
    """Read a recording's keypoints, point clouds, masks and depth.

    Every frame's mask and depth image is read once here (point clouds, digests). With
    ``stream`` (default) none is kept: ``masks`` and ``depth`` are :class:`FrameImages` that
    read the frames a window indexes back from disk (checked against the digests taken here;
    the fit's results are the same as with ``stream=False``, which keeps all of them in memory).

    Args:
        rec: the recording folder ``<root>/recordings/<name>``.
        config: see :class:`ObservationConfig`.
        frames: optional contiguous frame range.
        stream: read the images per window instead of keeping them all.
        cache_blocks: streamed frame blocks kept (see :data:`CACHE_BLOCKS`).
        keep_first_frames: streamed: the first this many frames stay held from the load pass
            (:data:`KEEP_FIRST_FRAMES`), so the first window is not decoded twice.
    """
    root, name = split_recording_path(rec)
    recording = ProxRecording.open(root, name)
    keypoints_source = read_keypoints_source(recording.rec_dir)
    T_all = recording.num_frames
    start, stop, step = (frames or slice(None)).indices(T_all)
    if step != 1 or stop <= start:
        raise OptionError(f"frames must be a non-empty contiguous range of 0..{T_all}, got {frames}")
    idx = np.arange(start, stop)
    keypoints = recording.load_all_keypoints()[idx].astype(np.float64)
    off_mask_px = config.blazepose_off_mask_px if keypoints_source == "blazepose" and recording.has_masks else None
    off_mask = np.zeros(keypoints.shape[:2], bool)
    valid = recording.valid[idx]
    if not valid.any():
        raise InputFileError(f"{recording.rec_dir}: no usable frame ({'; '.join(list(recording.problems.values())[:3])})")
    if (~valid).any():
        log.warning("%s: %d of %d frames are flagged and fitted from keypoints only where possible", name, int((~valid).sum()), len(idx))
    use_depth = config.use_depth and recording.has_masks
    if config.use_depth and not recording.has_masks:
        log.warning("%s: no person masks; fitting without depth (E_D off); `lemo-phys prepare` makes them from depth and the scan", name)
    rng = np.random.default_rng(config.seed)
    T, N = len(idx), config.max_points
    points = np.zeros((T, N, 3), np.float32)
    points_valid = np.zeros((T, N), bool)
    masks = depth = None
    if recording.has_masks:
        cal = recording.calibration
        ds = config.mask_downsample
        mask_shape, depth_shape = (cal.color.height // ds, cal.color.width // ds), (cal.depth.height, cal.depth.width)
        held = T if not stream else min(T, max(0, int(keep_first_frames)))
        if held:
            masks = np.zeros((held, *mask_shape), bool)
            depth = np.zeros((held, *depth_shape), np.float32)
        zero = _frame_digest(np.zeros(mask_shape, bool), np.zeros(depth_shape, np.float32))
        digests, files = [zero] * T, [None] * T
        for k, i in enumerate(tqdm(idx, desc=f"read {name}", unit="frame", leave=False, disable=None)):
            if not valid[k]:
                continue
            mask = recording.read_mask(i)
            d = recording.read_depth(i)
            mask_ds = downsample_mask(mask, ds, mask_shape)
            if off_mask_px is not None:
                off_mask[k] = off_mask_keypoints(keypoints[k], mask, off_mask_px)
            digests[k] = _frame_digest(mask_ds, d)
            files[k] = (recording.files[i].mask, recording.files[i].depth)
            if k < held:
                masks[k] = mask_ds
                depth[k] = d
            if use_depth:
                cloud = person_point_cloud(d, mask, cal)
                if len(cloud) > N:
                    cloud = cloud[rng.choice(len(cloud), N, replace=False)]
                points[k, : len(cloud)] = cloud
                points_valid[k, : len(cloud)] = True
        if off_mask.any():
            log.info("%s: %d of %d reported keypoints lie more than %.0f px off the person mask (confidence x %.2f)", name,
                     int(off_mask.sum()), int((keypoints[..., 2] > 0).sum()), off_mask_px, config.blazepose_off_mask_weight)  # fmt: skip
            keypoints[..., 2] = np.where(off_mask, keypoints[..., 2] * config.blazepose_off_mask_weight, keypoints[..., 2])
        if stream:
            source = _ImageSource(files, cal, ds, digests, cache_blocks)
            if held:
                source.hold(0, masks, depth)
            masks, depth = FrameImages(source, "masks"), FrameImages(source, "depth")
    return Observations(
        name=name, rec_dir=recording.rec_dir, fps=recording.fps, keypoints=keypoints,
        points=points, points_valid=points_valid, masks=masks, depth=depth, calibration=recording.calibration,
        T_world_camera=np.asarray(recording.T_world_camera, dtype=np.float64), valid=valid,
        frame_names=tuple(recording.frames[i] for i in idx), mask_downsample=config.mask_downsample,
        keypoints_source=keypoints_source,
        keypoint_bias=tuple(BODY25_NAMES.index(n) for n in config.blazepose_bias_keypoints) if keypoints_source == "blazepose" else (),
        keypoint_bias_prior_frames=config.blazepose_bias_prior_frames, keypoint_bias_order=config.blazepose_bias_order,
    )  # fmt: skip
