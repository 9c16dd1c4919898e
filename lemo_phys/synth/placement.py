"""Place a motion clip in a scene with one rigid floor-plane transform.

A placement is a rotation by ``yaw`` about the world z axis (through the origin) followed
by a translation ``t = (tx, ty, tz)``: every point of the body goes ``x -> Rz(yaw) x + t``.
In body-model parameters (``trans + j_root_rest`` is the root joint's position, see
:mod:`lemo_phys.body.model`)::

    root_orient' = Rz(yaw) * root_orient               (rotation composition)
    trans'       = Rz(yaw) (trans + j_root_rest) + t - j_root_rest

Modes (``auto`` picks one from :func:`~lemo_phys.synth.motion.motion_statistics`):

* ``walk`` (also turns): the body's footprint - pelvis and foot joints of every sampled
  frame, widened by ``body_radius_m`` - must stay on the floor and clear of every object's
  bounding box. All yaws (``yaw_steps``) and floor translations (a ``grid_cell_m`` grid) are
  scored at once with a clearance map; a seeded random pick among the roomiest.
* ``sit``: at the sitting frame (lowest pelvis) the seat contact points (Anny's gluteus
  vertices) are put on the top of a seat whose height matches best, ``seat_back_offset_m``
  from its back edge, the body facing the seat's front (found from where the object's
  geometry rises above the seat: back rest, arm rests).
* ``stand``: near a piece of furniture (``target`` or a seeded choice), facing it,
  ``stand_gap_m`` from its bounding box, clear of everything else.

``tz`` puts the clip's floor (the median lowest sole point of its stance frames,
:func:`lemo_phys.synth.motion.clip_floor_height`) on the scene floor,
except for ``sit``, where it puts the seat contact on the seat. A clip whose floor is more
than ``max_floor_offset_m`` from z = 0 is refused (ingested clips stand on z = 0).
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from lemo_phys.body.model import CANONICAL_JOINTS, BodyModel
from lemo_phys.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from lemo_phys.errors import ConfigError, InputError, InputFileError, OptionError
from lemo_phys.io.amass import AmassMotion
from lemo_phys.scene.scene import Scene, SceneObject
from lemo_phys.synth.camera_rig import floor_region
from lemo_phys.body.model import pose_motion
from lemo_phys.io.motion import motion_params
from lemo_phys.synth.motion import (
    FOOT_JOINTS,
    classify_motion,
    clip_floor_height,
    facing_directions,
    motion_statistics,
    root_rest_position,
    seat_points,
)

log = logging.getLogger(__name__)

PlacementMode = Literal["auto", "walk", "sit", "stand"]


class PlacementError(InputError):
    """No placement of the clip fits the scene (a retry with another seed or target may)."""

PLACEMENT_MODES: tuple[str, ...] = ("auto", "walk", "sit", "stand")
_FLAT = ("floor", "carpet")
_FOOTPRINT_JOINTS: tuple[int, ...] = tuple(CANONICAL_JOINTS.index(n) for n in ("pelvis",) + FOOT_JOINTS)


@dataclass(frozen=True)
class PlacementConfig:
    """How to place a clip (see the module docstring).

    Attributes:
        mode: ``auto``, ``walk``, ``sit`` or ``stand``.
        target: object label: the seat (``sit``) or the furniture to stand by (``stand``).
        body_radius_m: horizontal clearance kept around the footprint joints, metres.
        grid_cell_m: translation grid of the walk search, metres.
        yaw_steps: yaws tried by the walk search (evenly spaced, seeded offset).
        frame_samples: frames whose footprint is checked.
        stand_gap_m: (min, max) gap between the body and the furniture box in ``stand``.
        seat_back_offset_m: seat contact centroid distance from the seat's back edge.
        max_seat_mismatch_m: a larger gap between the clip's sitting height and the seat is
            logged as a warning (the feet then float or sink by that much), or refused with
            ``strict_seat``.
        strict_seat: raise :class:`InputError` instead of warning when no seat matches the
            clip's sitting height (the benchmark suite then tries its next clip window: a
            ground truth whose feet float or whose legs pass through the furniture is no
            reference for a scene-aware fit).
        max_floor_offset_m: refuse clips whose floor is farther than this from z = 0.
        yaw, translation: a fixed placement (radians, (3,) metres); skips the search.
    """

    mode: PlacementMode = "auto"
    target: str | None = None
    body_radius_m: float = 0.2
    grid_cell_m: float = 0.05
    yaw_steps: int = 36
    frame_samples: int = 40
    stand_gap_m: tuple[float, float] = (0.05, 0.3)
    seat_back_offset_m: float = 0.2
    max_seat_mismatch_m: float = 0.15
    strict_seat: bool = False
    max_floor_offset_m: float = 0.15
    yaw: float | None = None
    translation: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.mode not in PLACEMENT_MODES:
            raise ConfigError(f"placement mode must be one of {', '.join(PLACEMENT_MODES)}, got {self.mode!r}")
        if (self.yaw is None) != (self.translation is None):
            raise ConfigError("a fixed placement needs both yaw and translation")
        if self.body_radius_m < 0 or self.grid_cell_m <= 0 or self.yaw_steps < 1:
            raise ConfigError("body_radius_m must be >= 0, grid_cell_m > 0 and yaw_steps >= 1")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Placement:
    """A rigid placement ``x -> Rz(yaw) x + translation`` and what it was chosen for."""

    yaw: float
    translation: np.ndarray
    mode: str = "fixed"
    target: str | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.translation = np.asarray(self.translation, dtype=np.float64).reshape(3)
        self.yaw = float(self.yaw)

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` Rz(yaw)."""
        return rotz(self.yaw)

    def matrix(self) -> np.ndarray:
        """``(4, 4)`` homogeneous transform."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.translation
        return T

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points ``(..., 3)``."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def to_json(self) -> dict[str, Any]:
        return {"yaw": self.yaw, "translation": self.translation.tolist(), "mode": self.mode, "target": self.target, "info": self.info}


def rotz(yaw: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``yaw`` radians about +z."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def apply_placement(motion: AmassMotion, placement: Placement, model: BodyModel) -> AmassMotion:
    """``motion`` moved by ``placement`` (root_orient, trans, and any joints/markers); extras dropped."""
    R = placement.rotation
    t = placement.translation
    j_rest = root_rest_position(model, motion.betas)
    trans = (motion.trans + j_rest) @ R.T + t - j_rest
    root = matrix_to_axis_angle(R @ axis_angle_to_matrix(motion.root_orient))
    return AmassMotion(
        trans=trans, root_orient=root, poses=motion.poses, betas=motion.betas, fps=motion.fps, gender=motion.gender,
        body_model=motion.body_model, joint_names=motion.joint_names,
        markers=None if motion.markers is None else placement.apply(motion.markers), marker_names=motion.marker_names,
        joints=None if motion.joints is None else placement.apply(motion.joints), joint_positions_names=motion.joint_positions_names,
        contacts=motion.contacts, contact_names=motion.contact_names, source=motion.source,
    )  # fmt: skip


# --------------------------------------------------------------------------- scene geometry
def obstacle_boxes(scene: Scene, top_z: float, exclude: tuple[str, ...] = ()) -> tuple[np.ndarray, list[str]]:
    """``(M, 2, 3)`` bounding boxes of objects a body up to ``top_z`` high can hit, and labels.

    Floors and carpets are skipped, so are objects entirely above ``top_z`` or within 2 cm
    of the floor.
    """
    boxes, labels = [], []
    for o in scene.objects:
        if o.category in _FLAT or o.label in exclude:
            continue
        if o.bbox_min[2] >= top_z or o.bbox_max[2] <= scene.floor_z + 0.02:
            continue
        boxes.append(np.stack([o.bbox_min, o.bbox_max]))
        labels.append(o.label)
    return np.array(boxes).reshape(-1, 2, 3), labels


def box_distance_xy(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``(N,)`` horizontal distance of points ``(N, 2+)`` to the nearest box (0 inside; inf without boxes)."""
    if boxes.shape[0] == 0:
        return np.full(points.shape[0], np.inf)
    p = points[:, None, :2]
    d = np.maximum(np.maximum(boxes[None, :, 0, :2] - p, p - boxes[None, :, 1, :2]), 0.0)
    return np.sqrt((d**2).sum(axis=-1)).min(axis=1)


def _inside_floor(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float) -> np.ndarray:
    return ((points[:, :2] >= lo + margin) & (points[:, :2] <= hi - margin)).all(axis=1)


def footprint_clearance(points: np.ndarray, scene: Scene, boxes: np.ndarray) -> float:
    """Smallest horizontal clearance (m) of footprint points ``(N, 2+)`` to boxes and the floor edge
    (negative when a point is off the floor)."""
    lo, hi = floor_region(scene)
    edge = np.minimum(points[:, :2] - lo, hi - points[:, :2]).min(axis=1)
    return float(min(edge.min(), box_distance_xy(points, boxes).min()))


# --------------------------------------------------------------------------- placements
def _yaw_of(v: np.ndarray) -> float:
    return math.atan2(float(v[1]), float(v[0]))


def _walk_search(
    foot_xy: np.ndarray, scene: Scene, boxes: np.ndarray, config: PlacementConfig, rng: np.random.Generator
) -> tuple[float, np.ndarray, float]:
    """Best (yaw, xy translation, clearance) of footprint points ``(N, 2)`` on a clearance grid."""
    from scipy.ndimage import distance_transform_edt

    cell = config.grid_cell_m
    lo, hi = floor_region(scene)
    nx = int(math.ceil((hi[0] - lo[0]) / cell)) + 2
    ny = int(math.ceil((hi[1] - lo[1]) / cell)) + 2
    g0 = lo - cell / 2.0  # centre of cell (0, 0); cells 0 and n-1 are off the floor (border)
    cx = g0[0] + cell * np.arange(nx)
    cy = g0[1] + cell * np.arange(ny)
    free = np.ones((nx, ny), dtype=bool)
    free[[0, -1], :] = False
    free[:, [0, -1]] = False
    for b in boxes:
        ix = (cx >= b[0, 0]) & (cx <= b[1, 0])
        iy = (cy >= b[0, 1]) & (cy <= b[1, 1])
        free[np.ix_(ix, iy)] = False
    dist = distance_transform_edt(free) * cell
    need = config.body_radius_m + cell
    best: tuple[float, float, np.ndarray, float] | None = None
    yaws = (rng.uniform(0, 2 * math.pi) + 2 * math.pi * np.arange(config.yaw_steps) / config.yaw_steps) % (2 * math.pi)
    for yaw in yaws:
        q = foot_xy @ rotz(yaw)[:2, :2].T
        qmin = q.min(axis=0)
        Q = np.unique(np.round((q - qmin) / cell).astype(int), axis=0)
        ex, ey = Q.max(axis=0)
        if ex >= nx or ey >= ny:
            continue
        score = np.full((nx - ex, ny - ey), np.inf)
        for qx, qy in Q:
            np.minimum(score, dist[qx : qx + nx - ex, qy : qy + ny - ey], out=score)
        ok = score >= need
        if not ok.any():
            continue
        util = np.where(ok, np.minimum(score, need + 0.5) + rng.uniform(0.0, 0.25, score.shape), -np.inf)
        k = np.unravel_index(int(np.argmax(util)), util.shape)
        if best is None or util[k] > best[0]:
            t = g0 + cell * np.array(k, dtype=np.float64) - qmin
            best = (float(util[k]), float(yaw), t, float(score[k]))
    if best is None:
        extent = float(np.ptp(foot_xy, axis=0).max())
        raise PlacementError(
            f"the clip's path ({extent:.1f} m across) does not fit on the free floor of scene {scene.name!r} "
            f"with {config.body_radius_m:.2f} m clearance at any of {config.yaw_steps} headings; use a shorter clip "
            "or a bigger room"
        )
    return best[1], best[2], best[3]


@dataclass
class SeatFrame:
    """Where and how to sit on a seat (world frame, metres).

    Attributes:
        front: ``(2,)`` unit direction a seated person faces.
        lateral: ``(2,)`` unit direction along the seat's width.
        back_xy: ``(2,)`` point on the seat's centre line where the free seat surface starts
            (in front of any back rest).
        depth_m: free seat depth from ``back_xy`` to the front edge.
        width_m: seat width along ``lateral``.
    """

    front: np.ndarray
    lateral: np.ndarray
    back_xy: np.ndarray
    depth_m: float
    width_m: float


def _surface_heights(rc, xy: np.ndarray, top: float) -> np.ndarray:
    """Heights (m) of the first surface below ``top`` at points ``xy (N, 2)`` (-inf where none)."""
    orig = np.column_stack([xy, np.full(xy.shape[0], top)])
    t, _, _ = rc.first_hit(orig, np.tile([0.0, 0.0, -1.0], (xy.shape[0], 1)))
    return np.where(np.isfinite(t), top - t, -np.inf)


def seat_frame(scene: Scene, obj: SceneObject) -> SeatFrame:
    """How to sit on ``obj``'s seat: facing, back-rest position, free depth.

    The facing is one of the seat rectangle's axes (the short one for seats 1.3 times
    longer than deep, like sofas and beds): the one with the most object geometry rising
    more than 0.1 m above the seat in a band across its back edge and the least across its
    front edge; towards the floor's centre when nothing rises (a stool). The back rest's
    front is where the surface along the centre line last rises 0.1 m above the seat.
    """
    from lemo_phys.synth.render import MeshRaycaster

    seat = obj.seat
    if seat is None:
        raise OptionError(f"object {obj.label!r} has no seat")
    part = scene.mesh.select([obj.label])
    rc = MeshRaycaster(part.vertices, part.faces)
    top = float(obj.bbox_max[2]) + 0.5
    c, s = math.cos(seat.yaw), math.sin(seat.yaw)
    ax = [np.array([c, s]), np.array([-s, c])]
    size = seat.size
    axes = [(ax[0], 0), (ax[1], 1), (-ax[0], 0), (-ax[1], 1)]
    if max(size) >= 1.3 * min(size):
        short = int(np.argmin(size))
        axes = [a for a in axes if a[1] == short]
    thresh = seat.height + 0.1

    def band_excess(direction: np.ndarray, k: int, sign: float) -> float:
        depth, width = size[k], size[1 - k]
        lat = ax[1 - k]
        half = min(0.3, depth / 2.0)
        off = np.arange(-half, half + 1e-9, 0.01)
        lats = np.linspace(-0.3, 0.3, 7) * width
        edge = seat.center + sign * direction * depth / 2.0
        pts = (edge[None, None] + sign * direction * off[:, None, None] + lat * lats[None, :, None]).reshape(-1, 2)
        h = _surface_heights(rc, pts, top)
        return float(np.clip(h - thresh, 0.0, None).mean())

    scores = [band_excess(d, k, -1.0) - band_excess(d, k, 1.0) for d, k in axes]
    if max(abs(x) for x in scores) < 1e-3:
        lo, hi = floor_region(scene)
        v = (lo + hi) / 2.0 - seat.center
        i = int(np.argmax([float(np.dot(d, v)) for d, _ in axes]))
    else:
        i = int(np.argmax(scores))
    front, k = axes[i]
    lateral = ax[1 - k]
    depth, width = float(size[k]), float(size[1 - k])
    back_edge = seat.center - front * depth / 2.0
    # free surface along the centre line: from the back edge (and a bit behind it) forward
    steps = np.arange(-0.1, depth + 1e-9, 0.02)
    lines = [back_edge[None] + front * steps[:, None] + lateral * w * width for w in (-0.25, 0.0, 0.25)]
    h = np.stack([_surface_heights(rc, ln, top) for ln in lines]).max(axis=0)
    high = np.flatnonzero(h > thresh)
    start = float(steps[high[-1]] + 0.02) if high.size and steps[high[-1]] < depth - 0.1 else 0.0
    start = max(start, 0.0)
    return SeatFrame(front, lateral, back_edge + front * start, depth - start, width)


def seat_facing(scene: Scene, obj: SceneObject) -> np.ndarray:
    """``(2,)`` unit direction a person sitting on ``obj``'s seat faces (see :func:`seat_frame`)."""
    return seat_frame(scene, obj).front


def _place_sit(
    joints: np.ndarray, glut: np.ndarray, floor: float, stats: dict, scene: Scene, config: PlacementConfig,
    foot_idx: np.ndarray, rng: np.random.Generator,
) -> Placement:  # fmt: skip
    t_s = int(stats["sit_frame"])
    seats = [scene.object(config.target)] if config.target else scene.sittable_objects()
    seats = [o for o in seats if o.seat is not None]
    if not seats:
        what = f"object {config.target!r} has no seat" if config.target else f"scene {scene.name!r} has no seat"
        raise PlacementError(f"cannot place a sitting clip: {what}")
    face = facing_directions(joints[t_s : t_s + 1])[0]
    g = glut[t_s]
    g_zmin = float(g[:, 2].min())
    top = float(joints[..., 2].max()) + 0.1
    sampled = joints[foot_idx][:, list(_FOOTPRINT_JOINTS)]
    best: tuple[float, Placement] | None = None
    for obj in seats:
        seat = obj.seat
        frame = seat_frame(scene, obj)
        front, lateral = frame.front, frame.lateral
        yaw = _yaw_of(front) - _yaw_of(face)
        R = rotz(yaw)
        g_xy = (g @ R.T)[:, :2].mean(axis=0)
        width = frame.width_m
        forward = min(config.seat_back_offset_m, max(frame.depth_m - 0.1, 0.0))
        offsets = [0.0] if width < 1.0 else list(np.linspace(-0.35, 0.35, 5) * width)
        boxes, _ = obstacle_boxes(scene, top, exclude=(obj.label,))
        for off in offsets:
            target_xy = frame.back_xy + front * forward + lateral * off
            t = np.array([*(target_xy - g_xy), seat.height - g_zmin])
            pts = sampled.reshape(-1, 3) @ R.T + t
            clear = footprint_clearance(pts, scene, boxes)
            lo_f, hi_f = floor_region(scene)
            blocked = (box_distance_xy(pts, boxes) < 0.5 * config.body_radius_m) | ~_inside_floor(pts, lo_f, hi_f, 0.0)
            collide = float(blocked.mean())
            mismatch = float(t[2] - (scene.floor_z - floor))
            penalty = abs(mismatch) + 2.0 * collide + 0.5 * max(0.0, config.body_radius_m - clear) + 1e-3 * rng.random()
            info = {
                "seat_height_m": seat.height, "seat_mismatch_m": mismatch, "sit_frame": t_s,
                "clearance_m": clear, "colliding_fraction": collide, "seat_front": front.tolist(),
            }  # fmt: skip
            if best is None or penalty < best[0]:
                best = (penalty, Placement(yaw, t, "sit", obj.label, info))
    assert best is not None
    pl = best[1]
    if abs(pl.info["seat_mismatch_m"]) > config.max_seat_mismatch_m:
        if config.strict_seat:
            raise PlacementError(
                f"no seat matches the clip's sitting height: {pl.target}'s seat is {abs(pl.info['seat_mismatch_m']):.2f} m "
                f"off (more than max_seat_mismatch_m = {config.max_seat_mismatch_m:.2f} m); use another clip or seat"
            )
        log.warning(
            "no seat matches the clip's sitting height: %s's seat is %.2f m off (the feet %s the floor by that much)",
            pl.target, abs(pl.info["seat_mismatch_m"]), "float above" if pl.info["seat_mismatch_m"] > 0 else "sink into",
        )
    return pl


def _place_stand(
    joints: np.ndarray, floor: float, scene: Scene, config: PlacementConfig, foot_idx: np.ndarray, rng: np.random.Generator
) -> Placement:
    top = float(joints[..., 2].max()) + 0.1
    if config.target is not None:
        targets = [scene.object(config.target)]
    else:
        targets = [
            o for o in scene.objects
            if o.category not in _FLAT + ("wall",) and o.bbox_max[2] - scene.floor_z >= 0.35 and o.bbox_min[2] < top
        ]  # fmt: skip
        if not targets:
            raise PlacementError(f"scene {scene.name!r} has no furniture to stand by (objects 0.35 m or taller)")
        targets = [targets[int(rng.integers(len(targets)))]]
    obj = targets[0]
    boxes, labels = obstacle_boxes(scene, top)
    face = facing_directions(joints).mean(axis=0)
    if np.linalg.norm(face) < 1e-6:
        face = np.array([1.0, 0.0])
    pts0 = joints[foot_idx][:, list(_FOOTPRINT_JOINTS)].reshape(-1, 3)
    c0 = pts0[:, :2].mean(axis=0)
    lo_b, hi_b = obj.bbox_min[:2], obj.bbox_max[:2]
    lo_f, hi_f = floor_region(scene)
    r = config.body_radius_m
    sides = [(np.array([-1.0, 0.0]), 0), (np.array([1.0, 0.0]), 0), (np.array([0.0, -1.0]), 1), (np.array([0.0, 1.0]), 1)]
    best: tuple[float, Placement] | None = None
    for _ in range(200):
        normal, axis = sides[int(rng.integers(4))]
        gap = rng.uniform(*config.stand_gap_m)
        yaw = _yaw_of(-normal) - _yaw_of(face)
        R = rotz(yaw)
        p = pts0 @ R.T
        c = R[:2, :2] @ c0
        # the footprint's point nearest the object sits gap + r outside the object's side
        side_coord = (hi_b if normal[axis] > 0 else lo_b)[axis]
        reach = float(((p[:, :2] - c) @ (-normal)).max())  # how far the footprint extends towards the object
        along = 1 - axis
        span = (lo_b[along], hi_b[along])
        pos = np.zeros(2)
        pos[axis] = side_coord + normal[axis] * (gap + r + reach)
        pos[along] = rng.uniform(span[0], span[1])
        t_xy = pos - c
        t = np.array([t_xy[0], t_xy[1], scene.floor_z - floor])
        moved = p + t
        if not _inside_floor(moved, lo_f, hi_f, r).all():
            continue
        others = np.array([b for b, lab in zip(boxes, labels) if lab != obj.label]).reshape(-1, 2, 3)
        clear_other = float(box_distance_xy(moved, others).min())
        clear_obj = float(box_distance_xy(moved, np.stack([np.stack([obj.bbox_min, obj.bbox_max])])).min())
        if clear_other < r or clear_obj < r:
            continue
        score = gap + 0.1 * rng.random()
        info = {"gap_m": gap, "clearance_m": min(clear_other, clear_obj), "side": normal.tolist()}
        if best is None or score < best[0]:
            best = (score, Placement(yaw, t, "stand", obj.label, info))
    if best is None:
        raise PlacementError(
            f"no free spot beside {obj.label!r} in scene {scene.name!r} fits the clip's footprint "
            f"({config.body_radius_m:.2f} m clearance); choose another target or a walk placement"
        )
    return best[1]


def place_motion(
    motion: AmassMotion,
    scene: Scene,
    model: BodyModel,
    config: PlacementConfig = PlacementConfig(),
    seed: int = 0,
) -> Placement:
    """Choose a :class:`Placement` of ``motion`` in ``scene`` (see the module docstring).

    Raises:
        InputError: the clip's floor is far from z = 0, the scene has no floor or no room
            for the clip, or the requested seat/target does not exist.
    """
    if scene.mesh.n_faces == 0:
        raise InputFileError(f"scene {scene.name!r} is empty (no triangles)")
    if not any(o.category == "floor" for o in scene.objects):
        raise InputFileError(f"scene {scene.name!r} has no floor object; a person needs a floor to stand on")
    params = motion_params(motion, model)
    joints = pose_motion(model, params)[0]
    floor = clip_floor_height(model, params, motion.fps)
    where = motion.source or "motion"
    if abs(floor) > config.max_floor_offset_m:
        raise InputFileError(
            f"{where}: the motion's feet are {floor:+.2f} m from its floor z = 0 (median lowest sole point of its stance "
            f"frames, limit {config.max_floor_offset_m:.2f} m): it is not standing on a floor. Ingested clips stand on "
            "z = 0; re-run `lemo-phys ingest` or shift the clip"
        )
    if config.yaw is not None and config.translation is not None:
        return Placement(config.yaw, np.asarray(config.translation, dtype=np.float64), "fixed", config.target, {"clip_floor_m": floor})
    stats = motion_statistics(joints, motion.fps)
    mode = config.mode
    if mode == "auto":
        cat = classify_motion(stats)
        mode = {"sit": "sit", "idle": "stand"}.get(cat, "walk")
        if mode == "stand" and stats["extent_m"] > 0.6:
            mode = "walk"
        log.info("placing %s as %s (%s)", where, mode, cat)
    rng = np.random.default_rng([seed, 0x91ACE])
    frames = np.unique(np.linspace(0, joints.shape[0] - 1, min(config.frame_samples, joints.shape[0])).round().astype(int))
    if mode == "sit":
        glut = seat_points(model, params)
        pl = _place_sit(joints, glut, floor, stats, scene, config, frames, rng)
    elif mode == "stand":
        pl = _place_stand(joints, floor, scene, config, frames, rng)
    else:
        top = float(joints[..., 2].max()) + 0.1
        boxes, _ = obstacle_boxes(scene, top)
        foot = joints[frames][:, list(_FOOTPRINT_JOINTS), :2].reshape(-1, 2)
        yaw, t_xy, clear = _walk_search(foot, scene, boxes, config, rng)
        pl = Placement(yaw, np.array([t_xy[0], t_xy[1], scene.floor_z - floor]), "walk", None, {"clearance_m": clear})
    pl.info.update(clip_floor_m=floor, statistics=stats)
    return pl


__all__ = [
    "PLACEMENT_MODES",
    "Placement",
    "PlacementError",
    "SeatFrame",
    "PlacementConfig",
    "apply_placement",
    "box_distance_xy",
    "footprint_clearance",
    "obstacle_boxes",
    "place_motion",
    "rotz",
    "seat_facing",
    "seat_frame",
]
