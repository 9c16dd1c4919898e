"""Person masks from depth against the scene scan (PROX BodyIndexColor masks).

The camera is static, so the scan is ray cast once into the depth camera
(``T_world_depth = T_world_camera @ T_color_depth``): its z-depth per depth pixel. Per frame:

1. **foreground**: depth pixels with a measurement clearly in front of the scan,
   ``scene_z - z > tolerance_m + tolerance_per_m * z`` (the tolerance grows with depth, as
   the sensor's noise does); pixels whose ray misses the scan count as foreground when
   :attr:`MaskConfig.miss_is_foreground`;
2. **clean** in the depth image: a morphological opening (speckle) and closing (holes);
3. **to the colour image**: each foreground depth pixel is lifted to 3D, moved into the
   colour camera (``T_color_depth``) and projected; the points are splatted into a mask at
   1/``work_scale`` colour resolution, closed to fill the gaps between splats;
4. **one person**: the connected component holding the most confident keypoints (dilated
   keypoints count as "near"); with no keypoints, the largest; components smaller than
   :attr:`MaskConfig.min_component_px` are dropped;
5. upsampled to full colour resolution (nearest) and written as BodyIndexColor.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from lemo_phys.errors import ConfigError
from lemo_phys.io.camera import KinectCalibration, transform_points
from lemo_phys.io.keypoints import Keypoints2D
from lemo_phys.scene.raycast import MeshRaycaster

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MaskConfig:
    """Person-mask settings.

    Attributes:
        tolerance_m: constant part of the in-front-of-the-scan margin, metres (0.05).
        tolerance_per_m: margin added per metre of depth (0.02: 6 cm more at 3 m).
        miss_is_foreground: a measured pixel whose ray misses the scan is foreground (True).
        open_px: opening kernel in depth pixels (3).
        close_px: closing kernel in depth pixels (5).
        work_scale: colour-image downsampling for splatting and components (2).
        min_component_px: smallest component kept, in full-resolution colour pixels (1500).
        keypoint_radius_px: a keypoint within this distance (colour px) of a component
            counts as inside it (15).
        min_keypoint_confidence: keypoints above this confidence vote (0.3).
    """

    tolerance_m: float = 0.05
    tolerance_per_m: float = 0.02
    miss_is_foreground: bool = True
    open_px: int = 3
    close_px: int = 5
    work_scale: int = 2
    min_component_px: int = 1500
    keypoint_radius_px: float = 15.0
    min_keypoint_confidence: float = 0.3

    def __post_init__(self) -> None:
        if not (self.tolerance_m >= 0 and self.tolerance_per_m >= 0):
            raise ConfigError(f"tolerances must be >= 0, got {self.tolerance_m!r}, {self.tolerance_per_m!r}")
        for name in ("open_px", "close_px", "work_scale", "min_component_px"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (1 if name == "work_scale" else 0):
                raise ConfigError(f"{name} must be a non-negative integer (work_scale >= 1), got {value!r}")


def scene_depth_image(raycaster: MeshRaycaster, calibration: KinectCalibration, T_world_camera: np.ndarray) -> np.ndarray:
    """``(H_d, W_d)`` float64 z-depth (metres) of the scan in the depth camera; ``inf`` on a miss."""
    cam = calibration.depth
    T_world_depth = np.asarray(T_world_camera, dtype=np.float64) @ calibration.T_color_depth
    xy = cam.pixel_grid_rays().reshape(-1, 2)
    d_cam = np.column_stack([xy, np.ones(len(xy))])  # camera z = 1: the hit parameter is the z-depth
    directions = d_cam @ T_world_depth[:3, :3].T
    t, _, _ = raycaster.first_hit(T_world_depth[:3, 3], directions)
    return t.reshape(cam.height, cam.width)


def _kernel(size: int) -> np.ndarray | None:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)) if size > 1 else None


class PersonMasker:
    """Masks of one static camera: the scan's depth is ray cast once at construction."""

    def __init__(
        self,
        calibration: KinectCalibration,
        T_world_camera: np.ndarray,
        raycaster: MeshRaycaster | None = None,
        vertices: np.ndarray | None = None,
        faces: np.ndarray | None = None,
        config: MaskConfig = MaskConfig(),
    ) -> None:
        if raycaster is None:
            if vertices is None or faces is None:
                raise ValueError("PersonMasker needs a raycaster or the scene's vertices and faces")
            raycaster = MeshRaycaster(vertices, faces)
        self.calibration = calibration
        self.config = config
        self.scene_z = scene_depth_image(raycaster, calibration, T_world_camera)
        self._rays = calibration.depth.pixel_grid_rays()
        s = config.work_scale
        cw, ch = calibration.color.size
        self.work_size = (-(-cw // s), -(-ch // s))  # (w, h), ceil
        self.splat_px = max(1, int(np.ceil(calibration.color.fx / calibration.depth.fx / s)))

    def foreground(self, depth_m: np.ndarray) -> np.ndarray:
        """``(H_d, W_d)`` bool: depth pixels clearly in front of the scan, cleaned."""
        c = self.config
        depth_m = np.asarray(depth_m, dtype=np.float64)
        measured = depth_m > 0
        tol = c.tolerance_m + c.tolerance_per_m * depth_m
        miss = ~np.isfinite(self.scene_z)
        with np.errstate(invalid="ignore"):
            front = measured & np.where(miss, c.miss_is_foreground, self.scene_z - depth_m > tol)
        fg = front.astype(np.uint8)
        if (k := _kernel(c.open_px)) is not None:
            fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, k)
        if (k := _kernel(c.close_px)) is not None:
            fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, k)
        return fg.astype(bool)

    def mask(self, depth_m: np.ndarray, keypoints: Keypoints2D | None = None) -> np.ndarray:
        """``(H_c, W_c)`` bool colour-image person mask (all False when no person is found)."""
        c, cal = self.config, self.calibration
        fg = self.foreground(depth_m)
        v, u = np.nonzero(fg)
        cw, ch = cal.color.size
        out = np.zeros((ch, cw), bool)
        if len(v) == 0:
            return out
        z = np.asarray(depth_m, dtype=np.float64)[v, u]
        p_depth = np.column_stack([self._rays[v, u] * z[:, None], z])
        p_color = transform_points(cal.T_color_depth, p_depth)
        uv = cal.color.project(p_color)
        s = c.work_scale
        wu, wh = self.work_size
        ij = np.round((uv + 0.5) / s - 0.5)
        ok = np.isfinite(ij).all(axis=1) & (p_color[:, 2] > 0.01)
        ij = ij[ok].astype(np.int64)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < wu) & (ij[:, 1] >= 0) & (ij[:, 1] < wh)
        ij = ij[ok]
        work = np.zeros((wh, wu), np.uint8)
        work[ij[:, 1], ij[:, 0]] = 1
        k = _kernel(2 * self.splat_px + 1)
        if k is not None:
            work = cv2.morphologyEx(work, cv2.MORPH_CLOSE, k)
        chosen = self._component(work, keypoints)
        if chosen is None:
            return out
        full = cv2.resize(chosen.astype(np.uint8), (wu * s, wh * s), interpolation=cv2.INTER_NEAREST)
        return full[:ch, :cw].astype(bool)

    def _component(self, work: np.ndarray, keypoints: Keypoints2D | None) -> np.ndarray | None:
        c = self.config
        s = c.work_scale
        n, labels, stats, _ = cv2.connectedComponentsWithStats(work, connectivity=8)
        if n <= 1:
            return None
        areas = stats[1:, cv2.CC_STAT_AREA] * s * s
        big = np.flatnonzero(areas >= c.min_component_px) + 1
        if len(big) == 0:
            return None
        votes = np.zeros(n)
        if keypoints is not None:
            body = keypoints.body
            kp = body[body[:, 2] > c.min_keypoint_confidence, :2]
            if len(kp):
                r = max(1, int(round(c.keypoint_radius_px / s)))
                grown = cv2.dilate(labels.astype(np.float32), _kernel(2 * r + 1) if r > 0 else None)
                ij = np.round((kp + 0.5) / s - 0.5).astype(np.int64)
                h, w = labels.shape
                ij = ij[(ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)]
                for lab in labels[ij[:, 1], ij[:, 0]]:
                    votes[lab] += 1
                # a keypoint just outside every component: the dilated labels catch it
                for lab in grown[ij[:, 1], ij[:, 0]].astype(np.int64):
                    votes[lab] += 0.5
                votes[0] = 0
        score = [(votes[lab], areas[lab - 1]) for lab in big]
        best = big[max(range(len(big)), key=lambda j: score[j])]
        if keypoints is not None and keypoints.has_person(c.min_keypoint_confidence) and votes[best] == 0:
            log.debug("no foreground component near the keypoints; taking the largest")
        return labels == best


__all__ = ["MaskConfig", "PersonMasker", "scene_depth_image"]
