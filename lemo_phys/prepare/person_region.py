"""Where the person is, from a 2D detection, in the colour and in the depth image.

The registration's background must not hold the person: a person who stands still stays in
a per-pixel median over time. :class:`PersonExcluder` runs BlazePose (still-image mode, one
frame at a time) on the frames the background is sampled from; the person's region in each is
the segmentation (probability above :attr:`PersonRegionConfig.segmentation_threshold`) together
with the convex hull of the confident keypoints, dilated by
:attr:`PersonRegionConfig.dilate_px` (the depth sensor's mixed pixels at the silhouette and the
depth-colour parallax). :func:`depth_pixels_in` moves each measured depth pixel into the colour
camera (``T_color_depth``, its own depth) and marks the ones landing in that region: those
samples are left out of the background median
(:func:`lemo_phys.prepare.registration.background_depth`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from lemo_phys.errors import ConfigError
from lemo_phys.io.camera import KinectCalibration, transform_points
from lemo_phys.io.keypoints import Keypoints2D

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PersonRegionConfig:
    """Settings of the person's region that the registration leaves out.

    Attributes:
        segmentation_threshold: segmentation probability above which a pixel is the person's (0.5).
        min_keypoint_confidence: keypoints above this confidence span the hull (0.3).
        dilate_px: the region grows by this many full-resolution colour pixels (24: about
            4 depth pixels at the Kinect's colour/depth focal ratio, the silhouette's mixed
            pixels and the 5 cm depth-colour baseline at 1-2 m).
        scale: the region is computed at 1/``scale`` of the colour resolution (4).
    """

    segmentation_threshold: float = 0.5
    min_keypoint_confidence: float = 0.3
    dilate_px: int = 24
    scale: int = 4

    def __post_init__(self) -> None:
        if not 0.0 < self.segmentation_threshold < 1.0:
            raise ConfigError(f"segmentation_threshold must be in (0, 1), got {self.segmentation_threshold!r}")
        if not (isinstance(self.dilate_px, int) and self.dilate_px >= 0):
            raise ConfigError(f"dilate_px must be a non-negative integer, got {self.dilate_px!r}")
        if not (isinstance(self.scale, int) and self.scale >= 1):
            raise ConfigError(f"scale must be a positive integer, got {self.scale!r}")


def default_config() -> PersonRegionConfig:
    """The default :class:`PersonRegionConfig`."""
    return PersonRegionConfig()


def detection_region(
    keypoints: Keypoints2D | None,
    segmentation: np.ndarray | None,
    full_size: tuple[int, int],
    config: PersonRegionConfig = PersonRegionConfig(),
) -> np.ndarray:
    """``(ceil(H / scale), ceil(W / scale))`` bool: the person's pixels in the colour image.

    Args:
        keypoints: BODY_25 keypoints in full-resolution pixels, or None.
        segmentation: person probability covering the colour image at any resolution of its
            aspect, or None.
        full_size: ``(width, height)`` of the colour image.
    """
    s = config.scale
    w, h = -(-full_size[0] // s), -(-full_size[1] // s)
    region = np.zeros((h, w), np.uint8)
    if segmentation is not None:
        seg = cv2.resize(np.asarray(segmentation, np.float32), (w, h), interpolation=cv2.INTER_AREA)
        region |= (seg > config.segmentation_threshold).astype(np.uint8)
    if keypoints is not None:
        body = keypoints.body
        kp = body[body[:, 2] > config.min_keypoint_confidence, :2]
        if len(kp) >= 3:
            hull = cv2.convexHull(np.round((kp + 0.5) / s - 0.5).astype(np.int32))
            cv2.fillConvexPoly(region, hull, 1)
        elif len(kp):
            for x, y in np.round((kp + 0.5) / s - 0.5).astype(int):
                cv2.circle(region, (int(x), int(y)), 1, 1, -1)
    r = int(round(config.dilate_px / s))
    if r > 0 and region.any():
        region = cv2.dilate(region, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    return region.astype(bool)


def depth_pixels_in(region: np.ndarray, depth_m: np.ndarray, calibration: KinectCalibration) -> np.ndarray:
    """``(H_d, W_d)`` bool: measured depth pixels whose point projects into ``region``.

    Args:
        region: ``(h, w)`` bool mask covering the colour image at any resolution of its aspect.
        depth_m: ``(H_d, W_d)`` depth, metres (0 = no measurement).
        calibration: intrinsics and ``T_color_depth``.
    """
    depth_m = np.asarray(depth_m, dtype=np.float64)
    out = np.zeros(depth_m.shape, bool)
    if not region.any():
        return out
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u]
    rays = calibration.depth.pixel_grid_rays()
    p_color = transform_points(calibration.T_color_depth, np.column_stack([rays[v, u] * z[:, None], z]))
    uv = calibration.color.project(p_color)
    h, w = region.shape
    cw, ch = calibration.color.size
    ij = np.floor(uv * [w / cw, h / ch])
    ok = np.isfinite(ij).all(axis=1) & (p_color[:, 2] > 0.01)
    ij = np.where(ok[:, None], ij, -1).astype(np.int64)
    ok &= (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    hit = np.zeros(len(z), bool)
    hit[ok] = region[ij[ok, 1], ij[ok, 0]]
    out[v[hit], u[hit]] = True
    return out


class PersonExcluder:
    """``(frame index, depth) -> (H_d, W_d)`` bool person pixels for the registration's
    background, from BlazePose on that frame's colour image (still-image mode: the sampled
    frames are far apart). Call :meth:`close` (or use as a context manager) when done.

    Args:
        read_color: ``(frame index, reduce) -> RGB uint8`` (``RawCapture.read_color``).
        calibration: the capture's calibration.
        detector_config: BlazePose settings (:class:`~lemo_phys.prepare.keypoints.DetectorConfig`).
        config: region settings.
    """

    def __init__(self, read_color, calibration: KinectCalibration, detector_config=None,
                 config: PersonRegionConfig = PersonRegionConfig()) -> None:
        from lemo_phys.prepare.keypoints import BlazePoseDetector, DetectorConfig, input_reduction

        detector_config = DetectorConfig() if detector_config is None else detector_config
        self._read_color = read_color
        self._calibration = calibration
        self._config = config
        self._reduce = input_reduction(calibration.color.size, detector_config.max_side_px)
        self._detector = BlazePoseDetector(detector_config, video=False)
        self.n_frames = 0
        self.n_detected = 0
        self.excluded_fraction: list[float] = []

    def __call__(self, i: int, depth_m: np.ndarray) -> np.ndarray:
        full_size = self._calibration.color.size
        detection = self._detector.detect_frame(self._read_color(i, reduce=self._reduce), full_size)
        self.n_frames += 1
        if detection.keypoints is None:
            self.excluded_fraction.append(0.0)
            return np.zeros(np.shape(depth_m), bool)
        self.n_detected += 1
        region = detection_region(detection.keypoints, detection.segmentation, full_size, self._config)
        pixels = depth_pixels_in(region, depth_m, self._calibration)
        self.excluded_fraction.append(float(pixels.sum()) / max(1, int((np.asarray(depth_m) > 0).sum())))
        return pixels

    def close(self) -> None:
        self._detector.close()

    def __enter__(self) -> PersonExcluder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["PersonExcluder", "PersonRegionConfig", "default_config", "depth_pixels_in", "detection_region"]
