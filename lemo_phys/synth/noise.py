"""Kinect v2 sensor effects for synthetic recordings: depth noise and dropouts, keypoint noise.

Every effect is set in :class:`NoiseConfig` and drawn from a generator seeded by
``(seed, stream, frame)``, so a frame's noise does not depend on which other frames are
generated or in what order.

Depth (applied to the clean z-depth of the depth camera, metres):

1. **edge dropout** ("flying pixels"): a pixel is dropped when the depth range of its 3x3
   neighbourhood exceeds ``edge_relative`` times its depth (Kinect v2 drops mixed pixels at
   depth discontinuities); the dropped region can be widened by ``edge_dilate_px``;
2. **random dropouts**: each remaining pixel is lost with probability ``dropout_prob``;
3. **axial noise**: Gaussian with ``sigma(z) = sigma_1m + sigma_quadratic * (z - 1 m)^2``
   (1.5 mm at 1 m growing quadratically, about 5.5 mm at 3 m with the defaults);
4. **range**: depths outside ``[min_range_m, max_range_m]`` read 0 (no return);
5. **quantisation** to the PROX file's 1/8000 m steps (the writer rounds the same way).

Registration ghosts: the depth camera sits 5.2 cm beside the colour camera, so next to the
person's silhouette it sees background that the colour camera sees behind the body; mapped
into the colour image those depth pixels land on the person mask, and PROX's point cloud
takes them for the person (genuine Kinect recordings have such ghost points). They are
removed unless ``registration_ghosts`` is True.

Keypoints (BODY_25 pixels of the colour image): Gaussian pixel noise of ``kp_sigma_px``
(``kp_sigma_occluded_px`` for joints the scene hides), plus, for hidden joints, a slowly
drifting offset of ``kp_drift_occluded_px`` (standard deviation per axis) -- OpenPose still
places a hidden joint, at a plausible but wrong spot, and neighbouring frames look alike, so
the error is correlated in time rather than white (the offset is a sum of
:data:`DRIFT_COMPONENTS` sinusoids per keypoint and axis with periods drawn from
``kp_drift_period_s`` and random phases, fixed per recording seed, so a frame's value still
depends only on its index), confidences drawn uniformly from
``kp_conf_visible`` or ``kp_conf_occluded``, dropouts (confidence 0, x = y = 0, OpenPose's
"not detected") with ``kp_dropout_visible`` / ``kp_dropout_occluded``, keypoints outside the
image are never detected, and with probability ``lr_swap_prob`` per frame all left/right
keypoint pairs are exchanged (OpenPose's typical left/right confusion).

``NoiseConfig.none()`` turns everything off: the written depth is then exactly the clean
depth quantised to 1/8000 m and the keypoints are the exact projections (confidence 1).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from lemo_phys.errors import ConfigError
from lemo_phys.io.prox import DEPTH_UNITS_PER_METRE, MAX_DEPTH_M

STREAM_DEPTH = 1
STREAM_KEYPOINTS = 2
STREAM_DRIFT = 3
#: sinusoids summed per keypoint and axis for the hidden-joint drift
DRIFT_COMPONENTS = 3


@dataclass(frozen=True)
class NoiseConfig:
    """Sensor-effect settings (see the module docstring); lengths in metres, pixels in px."""

    depth_sigma_1m_m: float = 0.0015
    depth_sigma_quadratic_m: float = 0.001
    edge_relative: float = 0.03
    edge_dilate_px: int = 0
    dropout_prob: float = 0.002
    min_range_m: float = 0.5
    max_range_m: float = 8.0
    kp_sigma_px: float = 4.0
    kp_sigma_occluded_px: float = 8.0
    kp_drift_occluded_px: float = 30.0
    kp_drift_period_s: tuple[float, float] = (1.0, 4.0)
    kp_conf_visible: tuple[float, float] = (0.6, 0.95)
    kp_conf_occluded: tuple[float, float] = (0.05, 0.4)
    kp_dropout_visible: float = 0.01
    kp_dropout_occluded: float = 0.3
    lr_swap_prob: float = 0.02
    registration_ghosts: bool = False

    def __post_init__(self) -> None:
        for name in ("depth_sigma_1m_m", "depth_sigma_quadratic_m", "edge_relative", "kp_sigma_px", "kp_sigma_occluded_px",
                     "kp_drift_occluded_px"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"noise setting {name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("dropout_prob", "kp_dropout_visible", "kp_dropout_occluded", "lr_swap_prob"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"noise setting {name} must be a probability in [0, 1], got {getattr(self, name)!r}")
        for name in ("kp_conf_visible", "kp_conf_occluded"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi <= 1:
                raise ConfigError(f"noise setting {name} must be (low, high) within [0, 1], got {(lo, hi)}")
        lo, hi = self.kp_drift_period_s
        if not 0 < lo <= hi:
            raise ConfigError(f"noise setting kp_drift_period_s must be (low, high) with 0 < low <= high seconds, got {(lo, hi)}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(f"need 0 <= min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}")
        if self.edge_dilate_px < 0:
            raise ConfigError(f"edge_dilate_px must be >= 0, got {self.edge_dilate_px}")

    @classmethod
    def none(cls) -> NoiseConfig:
        """No sensor effects at all: exact, quantised depth (registration ghosts kept, since
        removing them would change the depth); exact keypoints with confidence 1."""
        return cls(
            depth_sigma_1m_m=0.0, depth_sigma_quadratic_m=0.0, edge_relative=0.0, dropout_prob=0.0, min_range_m=0.0,
            max_range_m=MAX_DEPTH_M, kp_sigma_px=0.0, kp_sigma_occluded_px=0.0, kp_drift_occluded_px=0.0,
            kp_conf_visible=(1.0, 1.0),
            kp_conf_occluded=(1.0, 1.0), kp_dropout_visible=0.0, kp_dropout_occluded=0.0, lr_swap_prob=0.0,
            registration_ghosts=True,
        )  # fmt: skip

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def depth_sigma(self, z: np.ndarray) -> np.ndarray:
        """Axial noise standard deviation (m) at depth ``z`` (m)."""
        return self.depth_sigma_1m_m + self.depth_sigma_quadratic_m * (np.asarray(z) - 1.0) ** 2


def frame_rng(seed: int, stream: int, frame: int) -> np.random.Generator:
    """The generator of one noise stream of one frame."""
    return np.random.default_rng([int(seed), int(stream), int(frame)])


def quantize_depth(depth_m: np.ndarray) -> np.ndarray:
    """Depth rounded to the PROX file's steps (1/8000 m), float64 metres."""
    return np.round(np.asarray(depth_m, dtype=np.float64) * DEPTH_UNITS_PER_METRE) / DEPTH_UNITS_PER_METRE


def edge_mask(depth_m: np.ndarray, relative: float) -> np.ndarray:
    """``(H, W)`` bool: valid pixels whose 3x3 depth range exceeds ``relative`` x depth
    (neighbours without a return are ignored)."""
    d = np.asarray(depth_m, dtype=np.float32)
    valid = d > 0
    big = np.where(valid, d, np.float32(1e4))
    kernel = np.ones((3, 3), np.uint8)
    hi = cv2.dilate(d, kernel, borderType=cv2.BORDER_REPLICATE)
    lo = cv2.erode(big, kernel, borderType=cv2.BORDER_REPLICATE)
    return valid & (hi - lo > relative * d)


def apply_depth_noise(depth_m: np.ndarray, config: NoiseConfig, seed: int, frame: int) -> np.ndarray:
    """Noisy, quantised depth (float64 metres, 0 = no return) from clean ``depth_m (H, W)``."""
    rng = frame_rng(seed, STREAM_DEPTH, frame)
    d = np.asarray(depth_m, dtype=np.float64)
    drop = ~(d > 0)
    if config.edge_relative > 0:
        edges = edge_mask(d, config.edge_relative)
        if config.edge_dilate_px:
            k = 2 * config.edge_dilate_px + 1
            edges = cv2.dilate(edges.view(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
        drop |= edges
    if config.dropout_prob > 0:
        drop |= rng.random(d.shape, dtype=np.float32) < config.dropout_prob
    out = d.copy()
    if config.depth_sigma_1m_m > 0 or config.depth_sigma_quadratic_m > 0:
        out += rng.standard_normal(d.shape, dtype=np.float32) * config.depth_sigma(d)
    drop |= (out < config.min_range_m) | (out > min(config.max_range_m, MAX_DEPTH_M))
    out[drop] = 0.0
    return quantize_depth(out)


def keypoint_drift(config: NoiseConfig, seed: int, num_keypoints: int, frames: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """``(len(frames), K, 2)`` pixels: the slowly drifting offset of hidden keypoints at the
    given frame indices (zero-mean, standard deviation ``kp_drift_occluded_px`` per axis).

    Each keypoint and axis sums :data:`DRIFT_COMPONENTS` cosines with periods uniform in
    ``kp_drift_period_s`` and uniform phases, scaled by ``sqrt(2 / DRIFT_COMPONENTS)`` (so
    the magnitude per axis never exceeds ``sqrt(2 DRIFT_COMPONENTS)`` standard deviations).
    The frequencies and phases come from the recording seed alone, so the value at a frame
    does not depend on which other frames are generated."""
    t = np.asarray(frames, dtype=np.float64).reshape(-1) / fps
    if config.kp_drift_occluded_px == 0:
        return np.zeros((t.size, num_keypoints, 2))
    rng = np.random.default_rng([int(seed), STREAM_DRIFT])
    lo, hi = config.kp_drift_period_s
    period = rng.uniform(lo, hi, (num_keypoints, 2, DRIFT_COMPONENTS))
    phase = rng.uniform(0.0, 2 * np.pi, (num_keypoints, 2, DRIFT_COMPONENTS))
    waves = np.cos(2 * np.pi * t[:, None, None, None] / period + phase)
    return config.kp_drift_occluded_px * np.sqrt(2.0 / DRIFT_COMPONENTS) * waves.sum(-1)


def apply_keypoint_noise(
    uv: np.ndarray,
    in_view: np.ndarray,
    occluded: np.ndarray,
    config: NoiseConfig,
    seed: int,
    frame: int,
    lr_pairs: tuple[tuple[int, int], ...] = (),
    fps: float = 30.0,
) -> tuple[np.ndarray, bool]:
    """Noisy OpenPose keypoints ``(K, 3)`` (x px, y px, confidence) and whether L/R were swapped.

    Args:
        uv: ``(K, 2)`` exact pixel coordinates (NaN behind the camera).
        in_view: ``(K,)`` inside the image and in front of the camera.
        occluded: ``(K,)`` hidden by the scene (LEMO's rule).
        lr_pairs: index pairs exchanged by a left/right swap.
        fps: frame rate (the drift of hidden keypoints is defined in seconds).
    """
    rng = frame_rng(seed, STREAM_KEYPOINTS, frame)
    K = uv.shape[0]
    sigma = np.where(occluded, config.kp_sigma_occluded_px, config.kp_sigma_px)
    noise = rng.standard_normal((K, 2)) * sigma[:, None]
    noise[occluded] += keypoint_drift(config, seed, K, np.array([frame]), fps)[0][occluded]
    lo = np.where(occluded, config.kp_conf_occluded[0], config.kp_conf_visible[0])
    hi = np.where(occluded, config.kp_conf_occluded[1], config.kp_conf_visible[1])
    conf = lo + (hi - lo) * rng.random(K)
    p_drop = np.where(occluded, config.kp_dropout_occluded, config.kp_dropout_visible)
    dropped = (rng.random(K) < p_drop) | ~in_view
    swap = bool(rng.random() < config.lr_swap_prob)
    xy = np.where(np.isfinite(uv), uv, 0.0) + noise
    out = np.column_stack([xy, conf])
    out[dropped] = 0.0
    if swap and lr_pairs:
        a = np.array([p[0] for p in lr_pairs])
        b = np.array([p[1] for p in lr_pairs])
        out[a], out[b] = out[b].copy(), out[a].copy()
    return out, swap


__all__ = [
    "NoiseConfig",
    "apply_depth_noise",
    "apply_keypoint_noise",
    "edge_mask",
    "frame_rng",
    "keypoint_drift",
    "quantize_depth",
]
