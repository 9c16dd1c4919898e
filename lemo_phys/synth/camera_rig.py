"""Choose a Kinect pose that sees a placed motion, optionally behind a piece of furniture.

The camera stands where a PROX tripod would: 1.2-1.8 m above the floor, 2-4 m from the
person's path, inside the room, clear of furniture, and looks at the path's centre. Among
seeded random candidates it keeps those that see the person (the canonical joints inside
both the colour and the depth image, within the Kinect's depth range) and picks the one
whose measured **lower-body occlusion** (the fraction of pelvis/hip/knee/ankle/foot joint
samples the scene hides, LEMO's 0.1 m rule) best matches the requested level:

=========  ===================================  =====================================
level      lower-body joints occluded           upper body (neck, head, shoulders)
=========  ===================================  =====================================
none       at most 5 %                          at most 5 % occluded
partial    15 % - 60 %                          at most 25 % occluded
heavy      at least 60 %                        at most 25 % occluded
=========  ===================================  =====================================

With ``occluder`` (an object label) the candidates lie beyond that object as seen from the
person, so it stands between the camera and the person's lower body.

``T_world_camera`` is the colour camera's pose (OpenCV axes: x right, y down, z forward)
in the world (z up), i.e. PROX's ``cam2world``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.errors import ConfigError, InputError, OptionError
from lemo_phys.io.camera import KinectCalibration, check_rigid_transform
from lemo_phys.scene.scene import Scene
from lemo_phys.synth.render import CameraView, MeshRaycaster

log = logging.getLogger(__name__)

OcclusionLevel = Literal["none", "partial", "heavy"]
OCCLUSION_LEVELS: tuple[str, ...] = ("none", "partial", "heavy")
#: target range of the occluded fraction of lower-body joint samples, per level
LOWER_BODY_TARGET: dict[str, tuple[float, float]] = {"none": (0.0, 0.05), "partial": (0.15, 0.6), "heavy": (0.6, 1.0)}
#: largest occluded fraction of the upper-body joint samples, per level
UPPER_BODY_MAX: dict[str, float] = {"none": 0.05, "partial": 0.25, "heavy": 0.25}
LOWER_BODY_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot",
)  # fmt: skip
UPPER_BODY_JOINTS: tuple[str, ...] = ("neck", "head", "left_shoulder", "right_shoulder")
#: categories the camera may stand on or above (flat)
_FLAT_CATEGORIES = ("floor", "carpet")
#: Kinect v2 depth range (m) the person must stay inside
KINECT_RANGE_M: tuple[float, float] = (0.5, 4.5)


class CameraError(InputError):
    """No camera pose sees the person (a retry with another placement may)."""


@dataclass(frozen=True)
class CameraConfig:
    """How to choose the camera.

    Attributes:
        height_range_m: camera height above the floor, metres.
        distance_range_m: horizontal distance from the camera to the path centre, metres
            (the upper end grows when an ``occluder`` is far from the person).
        occlusion: ``none``, ``partial`` or ``heavy`` lower-body occlusion (see module doc).
        occluder: label of a scene object to put between the camera and the person.
        candidates: number of random candidate poses tried.
        min_in_view: fraction of (frame, joint) samples that must be inside both images.
        image_margin_px: joints must project at least this far inside the colour image.
        clearance_m: minimum horizontal distance from the camera to furniture/walls boxes;
            candidates whose view is cluttered by geometry nearer than 1 m are penalised.
        frame_samples: frames used to score a candidate (evenly spread).
        T_world_camera: a fixed camera pose (4x4 nested list) instead of the search; it is
            checked for visibility only.
    """

    height_range_m: tuple[float, float] = (1.2, 1.8)
    distance_range_m: tuple[float, float] = (2.0, 4.0)
    occlusion: OcclusionLevel = "none"
    occluder: str | None = None
    candidates: int = 400
    min_in_view: float = 0.97
    image_margin_px: float = 8.0
    clearance_m: float = 0.4
    frame_samples: int = 24
    T_world_camera: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if self.occlusion not in OCCLUSION_LEVELS:
            raise ConfigError(f"occlusion must be one of {', '.join(OCCLUSION_LEVELS)}, got {self.occlusion!r}")
        for name in ("height_range_m", "distance_range_m"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ConfigError(f"{name} must be (low, high) with 0 < low <= high, got {(lo, hi)}")
        if self.candidates < 1:
            raise ConfigError(f"candidates must be >= 1, got {self.candidates}")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class CameraChoice:
    """The chosen camera and how well it meets the request.

    Attributes:
        T_world_camera: ``(4, 4)`` colour camera -> world (PROX cam2world).
        position: ``(3,)`` camera centre, metres.
        target: ``(3,)`` the point it looks at, metres.
        stats: ``in_view`` fraction, ``lower_occluded`` / ``upper_occluded`` fractions,
            ``distance_m``, ``height_m``, ``occlusion_met`` and the request.
    """

    T_world_camera: np.ndarray
    position: np.ndarray
    target: np.ndarray
    stats: dict[str, Any] = field(default_factory=dict)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """``(4, 4)`` T_world_camera of an OpenCV camera at ``eye`` looking at ``target``
    (x right, y down, z forward; image 'up' along world ``up``)."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = target - eye
    norm = np.linalg.norm(z)
    if norm < 1e-9:
        raise ValueError("camera position and target coincide")
    z /= norm
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        raise ValueError("camera looks straight along the up axis; cannot define its roll")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def _obstacle_boxes(scene: Scene) -> np.ndarray:
    """``(M, 2, 3)`` boxes of everything but floors/carpets."""
    boxes = [np.stack([o.bbox_min, o.bbox_max]) for o in scene.objects if o.category not in _FLAT_CATEGORIES]
    return np.array(boxes).reshape(-1, 2, 3)


def floor_region(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """``(xy_min, xy_max)`` of the floor objects' boxes (the whole mesh when none is labelled)."""
    floors = [o for o in scene.objects if o.category == "floor"]
    if not floors:
        b = scene.mesh.bounds
        return b[0, :2].copy(), b[1, :2].copy()
    lo = np.min([o.bbox_min[:2] for o in floors], axis=0)
    hi = np.max([o.bbox_max[:2] for o in floors], axis=0)
    return lo, hi


def _box_distance_xy(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``(N, M)`` horizontal distance from points ``(N, 2+)`` to boxes ``(M, 2, 3)`` (0 inside)."""
    p = points[:, None, :2]
    d = np.maximum(np.maximum(boxes[None, :, 0, :2] - p, p - boxes[None, :, 1, :2]), 0.0)
    return np.sqrt((d**2).sum(axis=-1))


def _sample_frames(n_frames: int, k: int) -> np.ndarray:
    return np.unique(np.linspace(0, n_frames - 1, min(k, n_frames)).round().astype(int))


def evaluate_camera(
    T_world_camera: np.ndarray,
    joints: np.ndarray,
    calibration: KinectCalibration,
    raycaster: MeshRaycaster,
    margin_m: float = 0.1,
    image_margin_px: float = 8.0,
) -> dict[str, float]:
    """Visibility statistics of joints ``(T, 22, 3)`` world for one camera pose.

    Returns ``in_view`` (fraction of joint samples inside both images and the Kinect range),
    ``lower_occluded``, ``upper_occluded`` (fractions occluded by the scene, LEMO's rule)
    and ``frames_in_view`` (fraction of frames whose joints are all in view).
    """
    T_wc = np.asarray(T_world_camera, dtype=np.float64)
    color = CameraView(calibration.color, T_wc)
    depth = CameraView(calibration.depth, T_wc @ calibration.T_color_depth)
    pts = joints.reshape(-1, 3)
    ok = np.ones(pts.shape[0], dtype=bool)
    for view, m in ((color, image_margin_px), (depth, image_margin_px * calibration.depth.width / calibration.color.width)):
        uv, z = view.project(pts)
        ok &= (
            (z > KINECT_RANGE_M[0]) & (z < KINECT_RANGE_M[1]) & np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= m) & (uv[:, 0] <= view.width - 1 - m) & (uv[:, 1] >= m) & (uv[:, 1] <= view.height - 1 - m)
        )  # fmt: skip
    p_cam = color.to_camera(pts)
    z = p_cam[:, 2]
    occluded = np.zeros(pts.shape[0], dtype=bool)
    front = z > 0.05
    if front.any():
        t, _, _ = raycaster.first_hit(color.center, (p_cam[front] / z[front, None]) @ color.R.T)
        occluded[front] = t < z[front] - margin_m
    occluded = occluded.reshape(joints.shape[:2])
    ok2 = ok.reshape(joints.shape[:2])
    lower = [CANONICAL_JOINTS.index(n) for n in LOWER_BODY_JOINTS]
    upper = [CANONICAL_JOINTS.index(n) for n in UPPER_BODY_JOINTS]
    return {
        "in_view": float(ok.mean()),
        "frames_in_view": float(ok2.all(axis=1).mean()),
        "lower_occluded": float(occluded[:, lower].mean()),
        "upper_occluded": float(occluded[:, upper].mean()),
    }


def view_clutter(T_world_camera: np.ndarray, calibration: KinectCalibration, raycaster: MeshRaycaster, near_m: float = 1.0) -> float:
    """Fraction of the colour image (a coarse 16 x 9 ray grid) covered by scene geometry
    nearer than ``near_m``: furniture right in front of the lens."""
    view = CameraView(calibration.color, np.asarray(T_world_camera, dtype=np.float64))
    u = (np.arange(16) + 0.5) * view.width / 16
    v = (np.arange(9) + 0.5) * view.height / 9
    uu, vv = np.meshgrid(u, v)
    xy = view.intrinsics.pixels_to_normalized(np.column_stack([uu.ravel(), vv.ravel()]))
    d = np.column_stack([xy, np.ones(xy.shape[0])]) @ view.R.T
    t, _, _ = raycaster.first_hit(view.center, d)
    return float((t < near_m).mean())


def occlusion_penalty(level: str, lower: float, upper: float) -> float:
    """How far occlusion fractions are from the level's targets (0 = met)."""
    lo, hi = LOWER_BODY_TARGET[level]
    return max(0.0, lo - lower) + max(0.0, lower - hi) + 2.0 * max(0.0, upper - UPPER_BODY_MAX[level])


def choose_camera(
    scene: Scene,
    joints: np.ndarray,
    calibration: KinectCalibration,
    config: CameraConfig = CameraConfig(),
    seed: int = 0,
    raycaster: MeshRaycaster | None = None,
    facing: np.ndarray | None = None,
    margin_m: float = 0.1,
    warn: bool = True,
) -> CameraChoice:
    """Choose the camera for a placed motion (see the module docstring).

    Args:
        scene: the scene (world z up).
        joints: ``(T, 22, 3)`` canonical joints of the placed motion, world, metres.
        calibration: the Kinect calibration (image sizes matter).
        config: :class:`CameraConfig`.
        seed: seed of the candidate sampler (same seed, same camera).
        raycaster: a ray caster of the scene mesh (built when None).
        facing: optional ``(2,)`` mean facing direction of the person; cameras in front of
            the person are slightly preferred.
        margin_m: occlusion margin (LEMO: 0.1 m).
        warn: log a warning when the occlusion level is not met.

    Raises:
        CameraError: no candidate sees the person (or a fixed camera does not).
        OptionError: a fixed ``T_world_camera`` that is not a rigid transform.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (len(CANONICAL_JOINTS), 3):
        raise ValueError(f"joints must be (T, {len(CANONICAL_JOINTS)}, 3), got {joints.shape}")
    rc = raycaster if raycaster is not None else MeshRaycaster(scene.mesh.vertices, scene.mesh.faces)
    sample = joints[_sample_frames(joints.shape[0], config.frame_samples)]
    pelvis = joints[:, 0]
    center_xy = (pelvis[:, :2].min(axis=0) + pelvis[:, :2].max(axis=0)) / 2.0
    target = np.array([center_xy[0], center_xy[1], float(np.mean(joints[..., 2]))])

    if config.T_world_camera is not None:
        T = check_rigid_transform(np.asarray(config.T_world_camera, dtype=np.float64), "T_world_camera", OptionError)
        stats = evaluate_camera(T, sample, calibration, rc, margin_m, config.image_margin_px)
        if stats["in_view"] < 0.5:
            raise CameraError(
                f"the given camera cannot see the person: only {100 * stats['in_view']:.0f}% of the joint samples "
                "fall inside the colour and depth images within the Kinect's 0.5-4.5 m range"
            )
        stats.update(occlusion_requested=config.occlusion, fixed=True)
        return CameraChoice(T, T[:3, 3].copy(), target, stats)

    rng = np.random.default_rng([seed, 0xCA11])
    boxes = _obstacle_boxes(scene)
    lo_xy, hi_xy = floor_region(scene)
    floor_z = scene.floor_z
    n = config.candidates
    d_lo, d_hi = config.distance_range_m
    if config.occluder is not None:
        obj = scene.object(config.occluder)
        oc = (obj.bbox_min[:2] + obj.bbox_max[:2]) / 2.0
        rel = oc - center_xy
        base = math.atan2(rel[1], rel[0])
        half = float(np.linalg.norm(obj.bbox_max[:2] - obj.bbox_min[:2])) / 2.0
        d_min = max(d_lo, float(np.linalg.norm(rel)) + half + config.clearance_m)
        d_hi = max(d_hi, d_min + 1.0)
        d_lo = d_min
        phi = base + rng.normal(0.0, math.radians(12.0), n)
    else:
        phi = rng.uniform(0.0, 2.0 * math.pi, n)
    dist = rng.uniform(d_lo, d_hi, n)
    height = floor_z + rng.uniform(*config.height_range_m, n)
    eyes = np.stack([center_xy[0] + dist * np.cos(phi), center_xy[1] + dist * np.sin(phi), height], axis=1)
    inside = (
        (eyes[:, 0] > lo_xy[0] + config.clearance_m) & (eyes[:, 0] < hi_xy[0] - config.clearance_m)
        & (eyes[:, 1] > lo_xy[1] + config.clearance_m) & (eyes[:, 1] < hi_xy[1] - config.clearance_m)
    )  # fmt: skip
    if len(boxes):
        # clear of every box whose vertical extent reaches the camera's height band
        tall = boxes[:, 0, 2] < floor_z + config.height_range_m[1] + 0.3
        if tall.any():
            inside &= _box_distance_xy(eyes, boxes[tall]).min(axis=1) >= config.clearance_m
    cand = np.flatnonzero(inside)
    if cand.size == 0:
        raise CameraError(
            f"no camera position {d_lo:.1f}-{d_hi:.1f} m from the person fits inside the floor area of scene "
            f"{scene.name!r} clear of furniture; place the motion elsewhere or widen distance_range_m"
        )
    best: tuple[float, int, dict[str, float], np.ndarray] | None = None
    level = config.occlusion
    for k in cand:
        T = look_at(eyes[k], target)
        stats = evaluate_camera(T, sample, calibration, rc, margin_m, config.image_margin_px)
        if stats["in_view"] < config.min_in_view:
            continue
        pen = occlusion_penalty(level, stats["lower_occluded"], stats["upper_occluded"])
        # mild preferences: distance near the middle of the range, the person's front, in view
        pref = 0.02 * abs(dist[k] - 0.5 * (config.distance_range_m[0] + config.distance_range_m[1]))
        if facing is not None and np.linalg.norm(facing) > 0:
            to_cam = eyes[k, :2] - center_xy
            pref += 0.03 * (1.0 - float(np.dot(to_cam, facing) / (np.linalg.norm(to_cam) * np.linalg.norm(facing))))
        pref += 0.5 * (1.0 - stats["in_view"])
        clutter = view_clutter(T, calibration, rc)
        pref += 1.0 * clutter
        stats["clutter"] = clutter
        score = pen + pref
        if best is None or score < best[0]:
            best = (score, int(k), stats, T)
    if best is None:
        raise CameraError(
            f"no camera among {cand.size} candidate poses sees the person in scene {scene.name!r} "
            f"(need {100 * config.min_in_view:.0f}% of the joint samples inside the colour and depth images "
            "within 0.5-4.5 m); the path may be too long for the field of view or blocked by walls"
        )
    _, k, stats, T = best
    met = occlusion_penalty(level, stats["lower_occluded"], stats["upper_occluded"]) == 0.0
    if not met:
        (log.warning if warn else log.debug)(
            "requested %s occlusion; best camera has %.0f%% of the lower body and %.0f%% of the upper body occluded",
            level, 100 * stats["lower_occluded"], 100 * stats["upper_occluded"],
        )
    stats.update(
        occlusion_requested=level, occlusion_met=met, distance_m=float(dist[k]), height_m=float(height[k] - floor_z),
        occluder=config.occluder, fixed=False,
    )  # fmt: skip
    return CameraChoice(T, eyes[k].copy(), target, stats)


__all__ = [
    "CameraChoice",
    "CameraConfig",
    "CameraError",
    "LOWER_BODY_JOINTS",
    "LOWER_BODY_TARGET",
    "OCCLUSION_LEVELS",
    "UPPER_BODY_JOINTS",
    "UPPER_BODY_MAX",
    "choose_camera",
    "evaluate_camera",
    "floor_region",
    "look_at",
    "occlusion_penalty",
    "view_clutter",
]
