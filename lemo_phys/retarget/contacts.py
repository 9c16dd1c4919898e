"""Contact-aware foot targets: planted feet do not slide and sit on the scene surface.

The motion's contact labels (``LHEE``, ``RHEE``, ``LTOE``, ``RTOE``: heel/toe of each foot,
``(T, 4)`` bool) drive the robot's foot points: during a heel contact run the foot's *ankle*
point is locked (its horizontal position held at the run's mean, its height set to the
surface height under it plus the robot's ankle height above its sole); during a toe run the
*toe* point is locked the same way; while both are in contact the foot is also held flat,
with the run's heading. Around each run the correction fades in and out over
``blend_frames`` frames, and swing-phase points are kept above the surface (no sinking).
Heights are metres, world z up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from lemo_phys.errors import ConfigError, InputFileError
from lemo_phys.retarget.robots import Robot

SurfaceFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``surface(xy (N, 2), z_from (N,)) -> (N,)`` height (m) of the highest surface below each point."""


@dataclass(frozen=True)
class ContactConfig:
    """Contact handling settings.

    blend_frames: frames over which a plant correction fades in/out (default 8).
    min_run: contact runs shorter than this many frames are ignored (default 2).
    flat_weight: orientation weight that holds a foot flat while heel and toe touch (default 5).
    plant_weight: position-weight multiplier for a locked foot point (default 20).
    clearance: metres kept between the sole and the surface outside contact (default 0.0).
    max_gap: gaps of at most this many frames inside a contact are closed (label flicker) (default 4).
    sole_offset: metres a planted sole is held above the surface, so a foot tilted by the
        ankle's range does not dig its sole corners in (default 0.004).
    """

    blend_frames: int = 8
    min_run: int = 2
    flat_weight: float = 5.0
    plant_weight: float = 20.0
    clearance: float = 0.0
    max_gap: int = 4
    sole_offset: float = 0.004


@dataclass(frozen=True)
class FootGeometry:
    """Rest-pose foot geometry of one robot foot: heights (m) of its ankle and toe points
    above the lowest point of its collision geoms, and the rest rotation of the ankle site
    relative to the foot's heading (``R_heading_site`` 3x3)."""

    side: str
    ankle_key: str
    toe_key: str
    ankle_height: float
    toe_height: float
    toe_offset_heading: np.ndarray
    R_heading_site: np.ndarray


def contact_runs(flags: np.ndarray, min_run: int = 2) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` half-open frame ranges where ``flags (T,)`` is True, runs
    shorter than ``min_run`` dropped."""
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    d = np.diff(f.astype(np.int8))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops) if b - a >= min_run]


def close_gaps(flags: np.ndarray, max_gap: int) -> np.ndarray:
    """``flags (T,)`` with False gaps of at most ``max_gap`` frames between two True runs filled."""
    out = np.asarray(flags, bool).copy()
    if max_gap <= 0:
        return out
    runs = contact_runs(out, 1)
    for (a0, b0), (a1, b1) in zip(runs[:-1], runs[1:]):
        if a1 - b0 <= max_gap:
            out[b0:a1] = True
    return out


def foot_geometry(robot: Robot) -> tuple[FootGeometry, ...]:
    """Measure each foot of ``robot`` at ``qpos0`` (the rest pose must stand with flat feet)."""
    model = robot.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    out = []
    for ft in robot.config.feet:
        body_id = model.body(ft.body).id
        subtree = [b for b in range(model.nbody) if _is_descendant(model, b, body_id)]
        zs = []
        for g in range(model.ngeom):
            if model.geom_bodyid[g] not in subtree or (model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0):
                continue
            center, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half + center
            zs.append((data.geom_xpos[g] + corners @ data.geom_xmat[g].reshape(3, 3).T)[:, 2].min())
        if not zs:
            raise ConfigError(f"{robot.config.source}: foot body {ft.body!r} has no collision geoms to find its sole")
        sole_z = float(min(zs))
        ankle = data.site(robot.config.frame(ft.ankle).site)
        toe = data.site(robot.config.frame(ft.toe).site)
        d = toe.xpos - ankle.xpos
        yaw = float(np.arctan2(d[1], d[0]))
        c, s = np.cos(yaw), np.sin(yaw)
        R_world_heading = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out.append(
            FootGeometry(
                side=ft.side,
                ankle_key=ft.ankle,
                toe_key=ft.toe,
                ankle_height=float(ankle.xpos[2] - sole_z),
                toe_height=float(toe.xpos[2] - sole_z),
                toe_offset_heading=R_world_heading.T @ d,
                R_heading_site=R_world_heading.T @ ankle.xmat.reshape(3, 3),
            )
        )
    return tuple(out)


def _is_descendant(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = int(model.body_parentid[body])
    return ancestor == 0


def _fade(T: int, runs: list[tuple[int, int]], blend: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame run index (-1 none) and weight in [0, 1] (1 inside a run, fading outside
    with a quintic smoothstep over ``blend`` frames)."""
    idx = np.full(T, -1)
    w = np.zeros(T)
    for r, (a, b) in enumerate(runs):
        for t in range(max(0, a - blend), min(T, b + blend)):
            wt = 1.0 if a <= t < b else 1.0 - (a - t if t < a else t - b + 1) / (blend + 1)
            wt = wt * wt * wt * (wt * (6.0 * wt - 15.0) + 10.0)  # quintic smoothstep: no jerk spikes
            if wt > w[t]:
                w[t], idx[t] = wt, r
    return idx, w


@dataclass
class FootTargets:
    """Contact-corrected targets: ``points (T, K, 3)`` metres, ``weight_scale (T, K)``,
    ``flat (T, 2)`` bool per foot (left, right), ``R_ankle (T, 2, 3, 3)`` flat-foot
    rotation targets of the ankle sites, and ``contact_points`` mapping each contact label
    to the retarget key it locks."""

    points: np.ndarray
    weight_scale: np.ndarray
    flat: np.ndarray
    R_ankle: np.ndarray
    contact_points: dict[str, str]


def plant_feet(
    points: np.ndarray,
    keys: tuple[str, ...],
    contacts: np.ndarray,
    contact_names: tuple[str, ...],
    robot: Robot,
    surface: SurfaceFn,
    cfg: ContactConfig = ContactConfig(),
) -> FootTargets:
    """Apply the contact rules (module doc) to scaled targets ``points (T, K, 3)``.

    ``contacts (T, C)`` bool with names ``contact_names`` (must include the labels the
    robot's feet use). Returns new arrays; ``points`` is not modified.
    """
    T = points.shape[0]
    if contacts.shape[0] != T:
        raise ValueError(f"contact labels have {contacts.shape[0]} frames but the motion has {T}")
    pts = points.copy()
    wscale = np.ones(points.shape[:2])
    flat = np.zeros((T, 2), bool)
    R_ankle = np.tile(np.eye(3), (T, 2, 1, 1))
    geo = {g.side: g for g in foot_geometry(robot)}
    label_point: dict[str, str] = {}
    for fi, ft in enumerate(robot.config.feet):
        g = geo[ft.side]
        heel = [c for c in ft.contacts if "HEE" in c]
        toe = [c for c in ft.contacts if "TOE" in c]
        ka, kt = keys.index(g.ankle_key), keys.index(g.toe_key)
        for c in heel:
            label_point[c] = g.ankle_key
        for c in toe:
            label_point[c] = g.toe_key
        missing = [c for c in heel + toe if c not in contact_names]
        if missing:
            raise InputFileError(f"motion has no contact label(s) {missing} (it has {list(contact_names)}); cannot plant the {ft.side} foot")
        on_heel = np.any(contacts[:, [contact_names.index(c) for c in heel]], axis=1) if heel else np.zeros(T, bool)
        on_toe = np.any(contacts[:, [contact_names.index(c) for c in toe]], axis=1) if toe else np.zeros(T, bool)
        on_heel, on_toe = close_gaps(on_heel, cfg.max_gap), close_gaps(on_toe, cfg.max_gap)
        both = on_heel & on_toe
        # Heading of each flat run, and the toe position it implies (world offset from the ankle).
        toe_from_ankle = np.full((T, 3), np.nan)
        for a, b in contact_runs(both, cfg.min_run):
            d = points[a:b, kt, :2] - points[a:b, ka, :2]
            yaw = float(np.arctan2(d[:, 1].mean(), d[:, 0].mean()))
            c, s = np.cos(yaw), np.sin(yaw)
            R_world_heading = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            R_ankle[a:b, fi] = R_world_heading @ g.R_heading_site
            toe_from_ankle[a:b] = R_world_heading @ g.toe_offset_heading
        flat[:, fi] = np.isfinite(toe_from_ankle[:, 0])
        ankle_locked = np.full((T, 3), np.nan)
        for on, k, height in ((on_heel, ka, g.ankle_height), (on_toe, kt, g.toe_height)):
            runs = contact_runs(on, cfg.min_run)
            idx, w = _fade(T, runs, cfg.blend_frames)
            free = points[:, k].copy()
            floor_free = surface(free[:, :2], free[:, 2]) + height + cfg.clearance
            target = free.copy()
            target[:, 2] = np.maximum(free[:, 2], floor_free)  # swing: never below the surface
            for r, (a, b) in enumerate(runs):
                if k == kt and np.isfinite(toe_from_ankle[a:b, 0]).any() and np.isfinite(ankle_locked[a:b, 0]).any():
                    # Toe run overlapping a flat stance: the toe stays where the flat foot put it.
                    t_last = a + int(np.flatnonzero(np.isfinite(toe_from_ankle[a:b, 0]) & np.isfinite(ankle_locked[a:b, 0]))[-1])
                    xyz = ankle_locked[t_last] + toe_from_ankle[t_last]
                    xy = xyz[:2]
                    z = float(surface(xy[None], np.array([xyz[2] + 0.05]))[0]) + height + cfg.sole_offset
                else:
                    xy = free[a:b, :2].mean(axis=0)
                    z = float(surface(xy[None], np.array([free[a:b, 2].max()]))[0]) + height + cfg.sole_offset
                sel = idx == r
                target[sel, :2] = (1 - w[sel, None]) * target[sel, :2] + w[sel, None] * xy
                target[sel, 2] = (1 - w[sel]) * target[sel, 2] + w[sel] * z
                wscale[a:b, k] = cfg.plant_weight
                if k == ka:
                    ankle_locked[a:b] = np.array([xy[0], xy[1], z])
            pts[:, k] = target
        sel = both & np.isfinite(ankle_locked[:, 0]) & np.isfinite(toe_from_ankle[:, 0])
        pts[sel, kt] = ankle_locked[sel] + toe_from_ankle[sel]
    return FootTargets(pts, wscale, flat, R_ankle, label_point)


def flat_surface(floor_z: float = 0.0) -> SurfaceFn:
    """A surface function for an empty world with the floor at ``floor_z`` metres."""

    def surface(xy: np.ndarray, z_from: np.ndarray) -> np.ndarray:
        return np.full(len(xy), float(floor_z))

    return surface
