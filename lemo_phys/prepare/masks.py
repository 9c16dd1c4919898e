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
5. **segmentation** (when the detector gives BlazePose's person segmentation): the
   segmentation's components (probability > :attr:`MaskConfig.segmentation_threshold`, at the
   work resolution) that overlap the depth person are kept, and the mask is their pixels at
   full colour resolution (the probability upsampled bilinearly) together with the depth
   person's. The depth image's 512x424 pixels lose the silhouette's edge (the sensor drops
   mixed pixels there) and the feet (within the floor's tolerance); the segmentation has the
   colour image's edges, and the depth decides which person and that it stands in front of
   the scan. Without a segmentation the depth person alone is the mask;
6. upsampled to full colour resolution (nearest) and written as BodyIndexColor.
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
        use_segmentation: refine the mask with the detector's person segmentation when it
            is given (True).
        segmentation_threshold: segmentation probability above which a pixel is the
            person's (0.5).
        person_box_to_floor: :meth:`PersonMasker.person_box` with ``to_floor`` reaches down
            to the scan's floor below the depth person (True): where furniture hides the
            legs, the crop of BlazePose's second look still holds the whole body, so the hidden
            hips and knees are not placed inside the visible part.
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
    use_segmentation: bool = True
    segmentation_threshold: float = 0.5
    person_box_to_floor: bool = True

    def __post_init__(self) -> None:
        if not (self.tolerance_m >= 0 and self.tolerance_per_m >= 0):
            raise ConfigError(f"tolerances must be >= 0, got {self.tolerance_m!r}, {self.tolerance_per_m!r}")
        for name in ("open_px", "close_px", "work_scale", "min_component_px"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (1 if name == "work_scale" else 0):
                raise ConfigError(f"{name} must be a non-negative integer (work_scale >= 1), got {value!r}")
        if not 0.0 < self.segmentation_threshold < 1.0:
            raise ConfigError(f"segmentation_threshold must be in (0, 1), got {self.segmentation_threshold!r}")


def default_config() -> MaskConfig:
    """The default :class:`MaskConfig`."""
    return MaskConfig()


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
        self.T_world_camera = np.asarray(T_world_camera, dtype=np.float64)
        self._raycaster = raycaster
        self._floor_z: float | None = None
        self.scene_z = scene_depth_image(raycaster, calibration, T_world_camera)
        self._rays = calibration.depth.pixel_grid_rays()
        s = config.work_scale
        cw, ch = calibration.color.size
        self.work_size = (-(-cw // s), -(-ch // s))  # (w, h), ceil
        self.splat_px = max(1, int(np.ceil(calibration.color.fx / calibration.depth.fx / s)))
        self._labelled: tuple | None = None  # (work image, n, labels, areas) of the last frame labelled
        self._splat: tuple | None = None  # (work image, work ij (n, 2), colour-camera z (n,) m) of the last candidates()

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

    def candidates(self, depth_m: np.ndarray) -> np.ndarray:
        """``(h, w)`` uint8 foreground at the work resolution (1 = in front of the scan):
        the cleaned depth foreground moved into the colour camera and splatted."""
        c, cal = self.config, self.calibration
        fg = self.foreground(depth_m)
        v, u = np.nonzero(fg)
        wu, wh = self.work_size
        work = np.zeros((wh, wu), np.uint8)
        if len(v) == 0:
            return work
        z = np.asarray(depth_m, dtype=np.float64)[v, u]
        p_depth = np.column_stack([self._rays[v, u] * z[:, None], z])
        p_color = transform_points(cal.T_color_depth, p_depth)
        uv = cal.color.project(p_color)
        s = c.work_scale
        ij = np.round((uv + 0.5) / s - 0.5)
        ok = np.isfinite(ij).all(axis=1) & (p_color[:, 2] > 0.01)
        ij, z_color = ij[ok].astype(np.int64), p_color[ok, 2]
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < wu) & (ij[:, 1] >= 0) & (ij[:, 1] < wh)
        ij, z_color = ij[ok], z_color[ok]
        work[ij[:, 1], ij[:, 0]] = 1
        k = _kernel(2 * self.splat_px + 1)
        if k is not None:
            work = cv2.morphologyEx(work, cv2.MORPH_CLOSE, k)
        self._splat = (work, ij, z_color)
        return work

    @property
    def floor_z(self) -> float:
        """Height (m, world z) of the scan's floor (:func:`~lemo_phys.prepare.registration.scan_floor_z`)."""
        if self._floor_z is None:
            from lemo_phys.prepare.registration import scan_floor_z

            self._floor_z = scan_floor_z(self._raycaster.vertices, self._raycaster.faces)
        return self._floor_z

    def depth_in_color(self, depth_m: np.ndarray, window_px: int = 5, min_height_m: float = 0.1) -> np.ndarray:
        """``(h, w)`` float32 at the work resolution: the nearest measured depth (metres, z in
        the colour camera) seen at each pixel, the minimum over a ``window_px`` square (the
        splats' gaps); ``inf`` where nothing is measured. Every measured pixel more than
        ``min_height_m`` above the scan's floor is splatted, not only the foreground: it shows
        what stands in front of what (furniture before the person); the floor hides nothing."""
        cal = self.calibration
        depth_m = np.asarray(depth_m, dtype=np.float64)
        wu, wh = self.work_size
        z_img = np.full(wh * wu, np.inf, np.float32)
        v, u = np.nonzero(depth_m > 0)
        if len(v):
            z = depth_m[v, u]
            p_color = transform_points(cal.T_color_depth, np.column_stack([self._rays[v, u] * z[:, None], z]))
            above = transform_points(self.T_world_camera, p_color)[:, 2] > self.floor_z + min_height_m
            uv = cal.color.project(p_color)
            s = self.config.work_scale
            ij = np.round((uv + 0.5) / s - 0.5)
            ok = np.isfinite(ij).all(axis=1) & (p_color[:, 2] > 0.01) & above
            ij, zc = ij[ok].astype(np.int64), p_color[ok, 2].astype(np.float32)
            ok = (ij[:, 0] >= 0) & (ij[:, 0] < wu) & (ij[:, 1] >= 0) & (ij[:, 1] < wh)
            np.minimum.at(z_img, ij[ok, 1] * wu + ij[ok, 0], zc[ok])
        z_img = z_img.reshape(wh, wu)
        if window_px > 1:
            z_img = cv2.erode(z_img, np.ones((window_px, window_px), np.uint8))  # a minimum filter (inf stays where all are inf)
        return z_img

    def depth_view(self, z_m: float) -> np.ndarray:
        """``(h, w)`` bool at the work resolution: the colour pixels whose ray, at ``z_m`` metres
        (z in the colour camera), the depth camera sees (inside its image). A body part beside it
        has no depth at all, so the depth person cannot show it."""
        cal = self.calibration
        rays = self._rays
        h, w = rays.shape[:2]
        n = 64
        rows, cols = np.linspace(0, h - 1, n).round().astype(int), np.linspace(0, w - 1, n).round().astype(int)
        border = np.concatenate([rays[0, cols], rays[rows, -1], rays[-1, cols[::-1]], rays[rows[::-1], 0]])  # clockwise
        # the depth pixel's ray meets the plane z_color = z_m: solve along the ray (depth camera frame)
        d = np.column_stack([border, np.ones(len(border))])
        R, t = cal.T_color_depth[:3, :3], cal.T_color_depth[:3, 3]
        scale = (z_m - t[2]) / (d @ R[2])
        uv = cal.color.project(transform_points(cal.T_color_depth, d * scale[:, None]))
        s = self.config.work_scale
        wu, wh = self.work_size
        out = np.zeros((wh, wu), np.uint8)
        ok = np.isfinite(uv).all(axis=1) & (scale > 0)
        if ok.sum() >= 3:
            cv2.fillPoly(out, [np.round((uv[ok] + 0.5) / s - 0.5).astype(np.int32)], 1)
        return out.astype(bool)

    def person_box(self, work: np.ndarray, keypoints: Keypoints2D | None = None,
                   to_floor: bool = False) -> tuple[float, float, float, float] | None:
        """``(x0, y0, x1, y1)`` colour pixels of the depth person in :meth:`candidates`'
        output (chosen as in :meth:`mask`, e.g. with the previous frame's keypoints), or None.
        With ``to_floor`` (and :attr:`MaskConfig.person_box_to_floor`) the box reaches down at
        least to the colour row of the scan's floor below the person (:meth:`floor_row_px`)."""
        chosen = self._component(work, keypoints)
        if chosen is None:
            return None
        j, i, bw, bh = cv2.boundingRect(chosen.astype(np.uint8))
        s = self.config.work_scale
        x0, y0, x1, y1 = float(j * s), float(i * s), float((j + bw) * s), float((i + bh) * s)
        if to_floor and self.config.person_box_to_floor:
            y_floor_px = self.floor_row_px(work, chosen, (x0 + x1) / 2, y1)
            if y_floor_px is not None:
                y1 = max(y1, min(y_floor_px, float(self.calibration.color.size[1])))
        return (x0, y0, x1, y1)

    def floor_row_px(self, work: np.ndarray, chosen: np.ndarray, u_px: float, v_px: float) -> float | None:
        """Colour row (px) of the scan's floor below the person: the point seen at colour pixel
        ``(u_px, v_px)`` at the depth person's median depth (colour-camera z of ``chosen``'s
        splatted points, from the :meth:`candidates` call that made ``work``), dropped to the
        floor's height in the world and projected back; None where it cannot be found (no
        depth for ``work``, the floor point behind the camera)."""
        if self._splat is None or self._splat[0] is not work:
            return None
        _, ij, z_color = self._splat
        inside = chosen[ij[:, 1], ij[:, 0]]
        if not inside.any():
            return None
        z_m = float(np.median(z_color[inside]))
        K = self.calibration.color
        p_camera = K.unproject(np.array([[u_px, v_px]]), np.array([z_m]))
        p_world = transform_points(self.T_world_camera, p_camera)
        p_world[:, 2] = self.floor_z
        p_floor_camera = transform_points(np.linalg.inv(self.T_world_camera), p_world)
        if p_floor_camera[0, 2] <= 0.01:
            return None
        v_floor_px = float(K.project(p_floor_camera)[0, 1])
        return v_floor_px if np.isfinite(v_floor_px) else None

    def depth_person(self, work: np.ndarray, keypoints: Keypoints2D | None = None) -> np.ndarray | None:
        """``(h, w)`` bool at the work resolution: the depth person of :meth:`candidates`' output
        (the component chosen as in :meth:`mask`, without the segmentation), or None."""
        return self._component(work, keypoints) if work.any() else None

    def mask(
        self,
        depth_m: np.ndarray,
        keypoints: Keypoints2D | None = None,
        segmentation: np.ndarray | None = None,
        work: np.ndarray | None = None,
    ) -> np.ndarray:
        """``(H_c, W_c)`` bool colour-image person mask (all False when no person is found).

        Args:
            depth_m: ``(H_d, W_d)`` depth, metres (0 = no measurement).
            keypoints: the frame's keypoints (choose the component), or None.
            segmentation: ``(h, w)`` person probability covering the colour image at any
                resolution of its aspect (:class:`~lemo_phys.prepare.keypoints.Detection`), or None.
            work: :meth:`candidates` of ``depth_m`` when already computed.
        """
        c, cal = self.config, self.calibration
        cw, ch = cal.color.size
        if work is None:
            work = self.candidates(depth_m)
        chosen = self._component(work, keypoints) if work.any() else None
        if chosen is None:
            return np.zeros((ch, cw), bool)
        wu, wh = self.work_size
        s = c.work_scale
        if segmentation is not None and c.use_segmentation:
            seg_work = cv2.resize(np.asarray(segmentation, np.float32), (wu, wh), interpolation=cv2.INTER_LINEAR)
            n, labels = cv2.connectedComponents((seg_work > c.segmentation_threshold).astype(np.uint8), connectivity=8)
            keep = np.unique(labels[chosen])
            keep = keep[keep > 0]
            if len(keep):
                region = np.isin(labels, keep).astype(np.uint8)
                region = cv2.dilate(region, np.ones((3, 3), np.uint8))  # the full-resolution edge may lie a work pixel out
                return self._refine(chosen, region, np.asarray(segmentation, np.float32))
        full = cv2.resize(chosen.astype(np.uint8), (wu * s, wh * s), interpolation=cv2.INTER_NEAREST)
        return full[:ch, :cw].astype(bool)

    def _refine(self, chosen: np.ndarray, region: np.ndarray, segmentation: np.ndarray) -> np.ndarray:
        """Full-resolution mask: segmentation > threshold inside ``region`` (work px), or ``chosen``.

        The probability is resampled bilinearly to colour pixels inside the region's box only."""
        c, cal = self.config, self.calibration
        cw, ch = cal.color.size
        s = c.work_scale
        wu, wh = self.work_size
        out = np.zeros((ch, cw), bool)
        j, i, bw, bh = cv2.boundingRect((region | chosen).astype(np.uint8))
        x0, y0 = j * s, i * s
        x1, y1 = min(cw, (j + bw) * s), min(ch, (i + bh) * s)
        sh, sw = segmentation.shape
        sx, sy = sw / cw, sh / ch  # colour px -> segmentation px (pixel centres)
        M = np.array([[sx, 0.0, (x0 + 0.5) * sx - 0.5], [0.0, sy, (y0 + 0.5) * sy - 0.5]])
        seg = cv2.warpAffine(segmentation, M, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        j0, i0, j1, i1 = x0 // s, y0 // s, -(-x1 // s), -(-y1 // s)  # the box in work px (x0, y0 are multiples of s)

        def up(a: np.ndarray) -> np.ndarray:
            return np.repeat(np.repeat(a[i0:i1, j0:j1], s, axis=0), s, axis=1)[: y1 - y0, : x1 - x0] > 0

        r_box, c_box = up(region), up(chosen)
        out[y0:y1, x0:x1] = ((seg > c.segmentation_threshold) & r_box) | c_box
        return out

    def depth_person_pieces(self, work: np.ndarray, keypoints: Keypoints2D | None, z_color: np.ndarray | None = None,
                            max_depth_gap_m: float = float("inf")) -> np.ndarray | None:
        """``(h, w)`` bool at the work resolution: the depth person (:meth:`depth_person`) together
        with every other component of at least :attr:`MaskConfig.min_component_px` that holds the
        keypoints' votes (a keypoint inside it, or two within :attr:`MaskConfig.keypoint_radius_px`)
        and whose median depth lies within ``max_depth_gap_m`` of the depth person's (``z_color``,
        :meth:`depth_in_color`; without it no depth test): a person cut in two by furniture in front
        (the upper body and the legs either side of a table) is one person in several pieces. None
        when the depth shows nobody."""
        if not work.any():
            return None
        chosen = self._component(work, keypoints)
        if chosen is None or keypoints is None:
            return chosen
        _, n, labels, areas = self._labelled
        votes = self._votes(labels, n, keypoints)
        best = int(labels[chosen][0])
        pieces = [lab for lab in np.flatnonzero((areas >= self.config.min_component_px) & (votes[1:] >= 1.0)) + 1 if lab != best]
        if not pieces:
            return chosen
        if z_color is not None and np.isfinite(max_depth_gap_m):
            z_best = z_color[chosen]
            z_best = z_best[np.isfinite(z_best)]
            if len(z_best) == 0:
                return chosen
            z_p = float(np.median(z_best))
            near = []
            for lab in pieces:
                z = z_color[labels == lab]
                z = z[np.isfinite(z)]
                if len(z) and abs(float(np.median(z)) - z_p) <= max_depth_gap_m:
                    near.append(lab)
            pieces = near
        return np.isin(labels, [best, *pieces]) if pieces else chosen

    def _votes(self, labels: np.ndarray, n: int, keypoints: Keypoints2D | None) -> np.ndarray:
        """``(n,)`` keypoint votes per component label (0: background, no votes): one per
        confident keypoint inside, half a vote per keypoint within ``keypoint_radius_px``."""
        c = self.config
        s = c.work_scale
        votes = np.zeros(n)
        if keypoints is None:
            return votes
        body = keypoints.body
        kp = body[body[:, 2] > c.min_keypoint_confidence, :2]
        if len(kp) == 0:
            return votes
        h, w = labels.shape
        ij = np.round((kp + 0.5) / s - 0.5).astype(np.int64)
        ij = ij[(ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)]
        np.add.at(votes, labels[ij[:, 1], ij[:, 0]], 1.0)
        # a keypoint just outside a component (within keypoint_radius_px) gives it half a vote
        r = max(1, int(round(c.keypoint_radius_px / s)))
        dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
        disc = dx**2 + dy**2 <= r * r
        for x, y in ij:
            y0, x0 = max(0, y - r), max(0, x - r)
            window = labels[y0 : y + r + 1, x0 : x + r + 1]
            d = disc[y0 - (y - r) : y0 - (y - r) + window.shape[0], x0 - (x - r) : x0 - (x - r) + window.shape[1]]
            votes[np.unique(window[d])] += 0.5
        votes[0] = 0
        return votes

    def _component(self, work: np.ndarray, keypoints: Keypoints2D | None) -> np.ndarray | None:
        c = self.config
        s = c.work_scale
        if self._labelled is not None and self._labelled[0] is work:  # person_box then mask on one frame
            _, n, labels, areas = self._labelled
        else:
            n, labels = cv2.connectedComponents(work, connectivity=8)  # (WithStats is ~10x slower here)
            areas = np.bincount(labels.ravel(), minlength=n)[1:] * s * s
            self._labelled = (work, n, labels, areas)
        if n <= 1:
            return None
        big = np.flatnonzero(areas >= c.min_component_px) + 1
        if len(big) == 0:
            return None
        votes = self._votes(labels, n, keypoints)
        score = [(votes[lab], areas[lab - 1]) for lab in big]
        best = big[max(range(len(big)), key=lambda j: score[j])]
        if keypoints is not None and keypoints.has_person(c.min_keypoint_confidence) and votes[best] == 0:
            log.debug("no foreground component near the keypoints; taking the largest")
        return labels == best


__all__ = ["MaskConfig", "PersonMasker", "default_config", "scene_depth_image"]
