"""Physical-plausibility checks of a motion, generic over ANY MuJoCo model with a free root.

:func:`check_motion` takes a compiled ``mujoco.MjModel`` (a humanoid from
:mod:`lemo_phys.physics.humanoid`, a Unitree G1, ... plus a static scene) and a joint
trajectory ``qpos (T, nq)`` (MuJoCo layout: free root xyz metres + root quaternion
**wxyz**, then the joints) and replays it kinematically; nothing is simulated except in
the optional tracking check. World frame z-up, metres, seconds, newtons.

Geoms are split into

* **robot** geoms: colliding geoms (``contype | conaffinity != 0``) of bodies that move
  (``body_weldid != 0``) — the body/robot;
* **environment** geoms: colliding static geoms (welded to the world) — the scene hulls
  (``scene/...``) and the floor — plus colliding geoms named with ``scene_geom_prefix`` or
  ``floor_geom`` even on moving bodies.

Checks (every threshold is a :class:`CheckConfig` field):

* **penetration** — ``mj_fwdPosition`` per frame (kinematics + collision detection); every
  robot-environment contact with negative distance is a penetration of depth ``-dist``.
  Per frame: max and mean depth, which parts and which scene geoms. Self-penetration
  (robot-robot contacts the model's contype/conaffinity and exclusions allow) is
  reported when ``cfg.self_penetration``.
* **ghost force** — qvel and qacc from qpos by finite differences in the tangent space
  (``mj_differentiatePos`` between consecutive frames, averaged to frames, then a
  Savitzky-Golay filter of window ``smooth_window_s`` and order 2 gives the smoothed
  velocity and its derivative, the acceleration); ``mj_inverse`` (constraints disabled)
  gives the generalized force; its 6 root rows are what the environment must supply.
  Contacts within ``contact_margin`` (robot-environment) get forces inside linearised
  friction cones (:mod:`lemo_phys.physics.contact_qp`, a small CasADi QP per frame; at
  most ``max_contacts_per_pair`` contacts per body-part/scene-geom pair);
  the residual force norm / (m g) is the ghost force, the residual torque is reported in
  N m. The unconstrained least-squares forces' cone and negative-normal violations too.
* **skating** — contact sites (e.g. ``contact/l_heel``): height above the environment by
  a downward ``mj_ray``; in contact when height < ``contact_height`` (and claimed, when
  claimed contacts are given); skating when the horizontal site speed (central
  differences, not smoothed) exceeds ``skate_speed``.
* **floating** — claimed contacts whose site is higher than ``float_height`` above the
  environment; frames with no support at all (no active contact, no site in contact)
  while the centre of mass is not falling (vertical COM acceleration > -(1 -
  ``freefall_tolerance``) g).
* **balance** — in quasi-static frames (|COM acceleration| < ``quasi_static_acc``) the
  COM projected on the ground (xy) must lie within ``balance_margin`` of the convex hull
  of the support points (active contacts + sites in contact).
* **tracking** (optional) — PD tracking simulation by
  :func:`lemo_phys.physics.simulate.simulate_tracking`: tracking error and time to fall.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import mujoco
import numpy as np
from scipy.signal import savgol_filter

from lemo_phys.errors import InputError
from lemo_phys.physics.contact_qp import ContactFrame, solve_contact_forces

log = logging.getLogger(__name__)

CHECK_NAMES: tuple[str, ...] = ("penetration", "ghost_force", "skating", "floating", "balance", "tracking")
CONVENTIONS: dict[str, str] = {
    "up": "z",
    "units": "metres, seconds, newtons",
    "quaternion_order": "wxyz",
    "qpos_layout": "MuJoCo: free root xyz (m) + root quaternion wxyz, then joints",
    "ghost_force": "root force residual / (m g), dimensionless",
}

#: per-frame series of :class:`CheckResult` (T = frames, K = contact sites) and their units
SERIES_DOC: dict[str, str] = {
    "time_s": "(T,) s",
    "penetration_max_m": "(T,) deepest robot-environment penetration, m (0 = none)",
    "penetration_mean_m": "(T,) mean depth over penetrating contacts, m",
    "n_penetrating": "(T,) penetrating contacts",
    "n_active_contacts": "(T,) robot-environment contacts closer than contact_margin",
    "required_root_force": "(T,) |root force the environment must supply| / (m g)",
    "ghost_force": "(T,) |root force no admissible contact force explains| / (m g)",
    "ghost_torque_nm": "(T,) |root torque residual|, N m (root frame, about the root origin)",
    "contact_normal_force": "(T,) sum of QP normal forces / (m g)",
    "contact_force_xyz": "(T, 3) sum of QP contact forces / (m g), world",
    "ls_negative_normal": "(T,) least-squares contact forces: sum of negative normal parts / (m g)",
    "ls_cone_violation": "(T,) least-squares contact forces: tangential excess over mu * normal / (m g)",
    "site_height_m": "(T, K) contact-site height above the environment, m (inf: nothing below)",
    "site_speed_ms": "(T, K) horizontal contact-site speed, m/s",
    "site_in_contact": "(T, K) bool: height < contact_height (and claimed)",
    "skating": "(T, K) bool: in contact and faster than skate_speed",
    "floating_claimed": "(T, K) bool: claimed but higher than float_height",
    "unsupported": "(T,) bool: no support and not falling",
    "com_m": "(T, 3) centre of mass, world, m",
    "com_acc_ms2": "(T, 3) COM acceleration (Savitzky-Golay), m/s^2",
    "support_distance_m": "(T,) COM (xy) distance outside the support polygon, m (negative inside; NaN: no support)",
    "quasi_static": "(T,) bool: |COM acceleration| < quasi_static_acc",
    "unbalanced": "(T,) bool: quasi-static and COM outside the support by > balance_margin",
    "self_penetration_max_m": "(T,) deepest robot-robot penetration, m (cfg.self_penetration)",
    "tracking_error_m": "(T,) PD-tracking mean joint position error, m (NaN after a fall)",
}


@dataclass(frozen=True)
class CheckConfig:
    """Thresholds and options of :func:`check_motion` (units in each comment)."""

    #: friction coefficient of the cones (dimensionless)
    mu: float = 0.8
    #: friction-pyramid edges
    cone_facets: int = 4
    #: robot-environment pairs closer than this are active contacts for the QP, m
    contact_margin: float = 0.02
    #: Savitzky-Golay window for velocity/acceleration, s (odd frame count, >= 5)
    smooth_window_s: float = 0.2
    #: CasADi conic plugin for the per-frame contact QP ("daqp", "osqp", "proxqp", "qrqp")
    qp_solver: str = "daqp"
    #: at most this many contacts per (body part, scene geom) pair enter the QP (the deepest
    #: plus the most spread out: they span the same support polygon with fewer variables)
    max_contacts_per_pair: int = 4
    #: Tikhonov weight on contact forces (body-weight units)
    qp_reg: float = 1e-4
    #: pass: mean over frames of the per-frame maximum penetration depth <=, m
    max_mean_penetration: float = 0.005
    #: pass: maximum penetration depth over all frames <=, m
    max_penetration: float = 0.05
    #: report robot-robot contacts the model allows as self-penetration
    self_penetration: bool = False
    #: pass: median ghost force (root force residual / m g) <=
    max_median_ghost_force: float = 0.15
    #: pass: median ghost torque / (m g) <=, m (the lever arm of body weight that no contact explains)
    max_median_ghost_torque: float = 0.05
    #: a contact site is in contact when its height above the environment is <, m
    contact_height: float = 0.03
    #: ray start above each site for the height query (penetration deeper than this is missed), m
    ray_lift: float = 0.1
    #: horizontal site speed above which an in-contact site skates, m/s
    skate_speed: float = 0.1
    #: pass: skating frames / frames with a site in contact <=
    max_skating_ratio: float = 0.1
    #: a claimed contact floats when its site is higher than this above the environment, m
    float_height: float = 0.05
    #: pass: floating claimed site-frames / claimed site-frames <=
    max_floating_ratio: float = 0.1
    #: a frame without support is "falling" (fine) when COM z-acceleration < -(1 - tol) g
    freefall_tolerance: float = 0.5
    #: pass: unsupported frames / frames <=
    max_unsupported_ratio: float = 0.1
    #: quasi-static frames: |COM acceleration| <, m/s^2
    quasi_static_acc: float = 1.0
    #: COM further than this outside the support polygon is unbalanced, m
    balance_margin: float = 0.03
    #: pass: unbalanced quasi-static frames / quasi-static frames <=
    max_unbalanced_ratio: float = 0.1
    #: pass (tracking): mean tracking error <=, m
    max_tracking_error: float = 0.1

    def thresholds(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class CheckResult:
    """Outcome of :func:`check_motion` for one motion.

    Attributes:
        name: label (e.g. "stage3", "refined").
        fps: frames per second of the motion.
        series: per-frame arrays (first axis T), described in :data:`SERIES_DOC`.
        summary: scalar metrics (units in the key names: ``_m`` metres, ``_ms`` m/s, ...).
        passed: pass/fail per check name (only checks that ran).
        thresholds: the :class:`CheckConfig` used.
        details: per-part/per-object tables, contact lists, solver info.
    """

    name: str
    fps: float
    series: dict[str, np.ndarray]
    summary: dict[str, Any]
    passed: dict[str, bool]
    thresholds: dict[str, Any]
    details: dict[str, Any] = field(default_factory=dict)
    #: per-frame active contacts (points, QP forces, normals, dist, body ids), not in JSON
    contacts: list[dict[str, np.ndarray]] = field(default_factory=list, repr=False)
    #: the checked model and trajectory (for rendering), not in JSON
    model: Any = field(default=None, repr=False)
    qpos: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_frames(self) -> int:
        return int(next(iter(self.series.values())).shape[0]) if self.series else 0

    @property
    def ok(self) -> bool:
        return all(self.passed.values())

    def to_json(self, include_series: bool = True) -> dict[str, Any]:
        """JSON-ready dict (NaN/inf -> None); series as nested lists."""
        out: dict[str, Any] = {
            "name": self.name,
            "fps": self.fps,
            "n_frames": self.n_frames,
            "conventions": CONVENTIONS,
            "thresholds": self.thresholds,
            "passed": {k: bool(v) for k, v in self.passed.items()},
            "ok": self.ok,
            "summary": _jsonable(self.summary),
            "details": _jsonable(self.details),
        }
        if include_series:
            out["series"] = {k: _jsonable(np.asarray(v)) for k, v in self.series.items()}
            out["series_doc"] = {k: SERIES_DOC.get(k, "") for k in self.series}
        return out


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        if obj.dtype == np.bool_:
            return obj.tolist()
        if obj.dtype.kind in "iu":
            return obj.tolist()
        arr = obj.astype(np.float64)
        return _jsonable(arr.tolist()) if arr.ndim else _jsonable(float(arr))
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


# ----------------------------------------------------------------------------- model analysis
@dataclass
class _ModelInfo:
    root_body: int
    root_dof: int
    mass: float
    gravity: float
    robot_geom: np.ndarray  # (ngeom,) bool
    env_geom: np.ndarray  # (ngeom,) bool
    site_ids: np.ndarray  # (K,)
    site_names: tuple[str, ...]


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int) -> str:
    return mujoco.mj_id2name(model, obj, int(i)) or f"{obj.name.removeprefix('mjOBJ_').lower()}{int(i)}"


def analyse_model(
    model: mujoco.MjModel, contact_sites: Sequence[str] = (), scene_geom_prefix: str = "scene/", floor_geom: str = "floor"
) -> _ModelInfo:
    """Root joint, robot/environment geoms and contact sites of ``model`` (see module doc)."""
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if not free:
        raise InputError("the MuJoCo model has no free joint; physics checks need a floating root (free joint)")
    j = free[0]
    root_body = int(model.jnt_bodyid[j])
    if int(model.jnt_qposadr[j]) != 0 or int(model.jnt_dofadr[j]) != 0:
        raise InputError("the model's free root joint must be its first joint (qpos[0:7], qvel[0:6])")
    body_of = model.geom_bodyid
    moving = model.body_weldid[body_of] != 0
    collides = (model.geom_contype | model.geom_conaffinity) != 0
    names = [_name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(model.ngeom)]
    named_env = np.array([n.startswith(scene_geom_prefix) or n == floor_geom for n in names], dtype=bool)
    env = collides & (~moving | named_env)  # static geoms, or scene geoms on (mocap/moving) bodies
    robot = collides & moving & ~named_env
    site_ids = []
    for s in contact_sites:
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s)
        if sid < 0:
            raise InputError(f"contact site {s!r} not in the model; sites present: {[_name(model, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(model.nsite)][:20]}")
        site_ids.append(sid)
    if not env.any():
        log.warning("the model has no static colliding geoms (no scene or floor): contact checks see nothing")
    mass = float(model.body_subtreemass[root_body])
    g = float(np.linalg.norm(model.opt.gravity)) or 9.81
    return _ModelInfo(root_body, 0, mass, g, robot, env, np.array(site_ids, dtype=int), tuple(contact_sites))


def _odd_window(seconds: float, fps: float, n: int) -> int:
    w = max(5, int(round(seconds * fps)) | 1)
    if w > n:
        w = n if n % 2 else n - 1
    return w


def finite_difference_qvel_qacc(model: mujoco.MjModel, qpos: np.ndarray, fps: float, window_s: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed generalized velocity and acceleration of a qpos trajectory.

    Velocities between consecutive frames by ``mj_differentiatePos`` (quaternion-aware),
    averaged to the frames (one-sided at the ends), then a Savitzky-Golay filter (order 2,
    window ``window_s`` seconds, odd, >= 5 frames, at most T) for the velocity and its
    first derivative for the acceleration.

    Args:
        model: the model (defines the qpos/qvel layout).
        qpos: (T, nq), T >= 3.
        fps: frames per second.

    Returns:
        qvel (T, nv) and qacc (T, nv) (MuJoCo units: m/s, rad/s; m/s^2, rad/s^2).
    """
    T = qpos.shape[0]
    dt = 1.0 / fps
    mid = np.zeros((T - 1, model.nv))
    for t in range(T - 1):
        mujoco.mj_differentiatePos(model, mid[t], dt, qpos[t], qpos[t + 1])
    vel = np.empty((T, model.nv))
    vel[0], vel[-1] = mid[0], mid[-1]
    vel[1:-1] = 0.5 * (mid[:-1] + mid[1:])
    w = _odd_window(window_s, fps, T)
    if w >= 3:
        order = min(2, w - 1)
        qvel = savgol_filter(vel, w, order, axis=0, mode="interp")
        qacc = savgol_filter(vel, w, order, deriv=1, delta=dt, axis=0, mode="interp")
    else:
        qvel, qacc = vel, np.gradient(vel, dt, axis=0)
    return qvel, qacc


def _smooth_derivative(x: np.ndarray, fps: float, window_s: float, deriv: int) -> np.ndarray:
    T = x.shape[0]
    w = _odd_window(window_s, fps, T)
    order = min(3, w - 1)
    if deriv > order:
        return np.zeros_like(x)
    return savgol_filter(x, w, order, deriv=deriv, delta=1.0 / fps, axis=0, mode="interp")


def prune_contacts(points: np.ndarray, part: np.ndarray, env: np.ndarray, dist: np.ndarray, per_pair: int) -> list[int]:
    """Indices of at most ``per_pair`` contacts per (part, env geom) pair: the closest one,
    then greedily the point farthest from those already kept (farthest-point sampling).

    Args:
        points: (C, 3) m; part, env: (C,) ids; dist: (C,) signed distance, m.
    """
    keep: list[int] = []
    pairs = part.astype(np.int64) * 1_000_003 + env.astype(np.int64)
    for key in np.unique(pairs):
        idx = np.flatnonzero(pairs == key)
        if len(idx) <= per_pair:
            keep.extend(idx.tolist())
            continue
        chosen = [int(idx[np.argmin(dist[idx])])]
        d = np.linalg.norm(points[idx] - points[chosen[0]], axis=1)
        while len(chosen) < per_pair:
            j = int(idx[np.argmax(d)])
            chosen.append(j)
            d = np.minimum(d, np.linalg.norm(points[idx] - points[j], axis=1))
        keep.extend(chosen)
    return sorted(keep)


def support_distance(point_xy: np.ndarray, support_xy: np.ndarray) -> float:
    """Signed distance (m) from a point to the convex hull of support points (negative inside).

    Args:
        point_xy: (2,) point.
        support_xy: (N, 2) support points, N >= 1 (1 point: distance to it; collinear
            points: distance to the segment between the extremes).
    """
    pts = np.asarray(support_xy, dtype=np.float64).reshape(-1, 2)
    p = np.asarray(point_xy, dtype=np.float64).reshape(2)
    if len(pts) == 0:
        return math.inf
    hull = _hull_2d(pts)
    if len(hull) == 1:
        return float(np.linalg.norm(p - hull[0]))
    a, b = hull, np.roll(hull, -1, axis=0)
    ab = b - a
    tt = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0)
    d = float(np.min(np.linalg.norm(a + tt[:, None] * ab - p, axis=1)))
    if len(hull) >= 3:
        cross = ab[:, 0] * (p - a)[:, 1] - ab[:, 1] * (p - a)[:, 0]
        if np.all(cross >= 0):  # counter-clockwise hull: inside when left of every edge
            return -d
    return d


def _hull_2d(pts: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (Andrew's monotone chain); collinear -> 2 extremes."""
    u = np.unique(np.round(pts, 9), axis=0)
    if len(u) <= 2:
        return u
    u = u[np.lexsort((u[:, 1], u[:, 0]))]

    def half(points: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for q in points:
            while len(out) >= 2 and (out[-1][0] - out[-2][0]) * (q[1] - out[-2][1]) - (out[-1][1] - out[-2][1]) * (q[0] - out[-2][0]) <= 1e-15:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(u), half(u[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if len(hull) >= 2 else u[[0, -1]]


# ----------------------------------------------------------------------------- main entry
def check_motion(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    fps: float,
    cfg: CheckConfig = CheckConfig(),
    *,
    contact_sites: Sequence[str] = (),
    claimed_contacts: np.ndarray | None = None,
    scene_geom_prefix: str = "scene/",
    floor_geom: str = "floor",
    name: str = "motion",
    simulate: bool = False,
    tracking_config: Any = None,
    progress: bool = False,
) -> CheckResult:
    """Run the plausibility checks on a kinematic trajectory (see the module docstring).

    Args:
        model: compiled model with a free root as first joint and static scene geoms.
        qpos: (T, nq) trajectory, root quaternion wxyz; T >= 3.
        fps: frames per second.
        cfg: thresholds and options.
        contact_sites: names of the foot contact sites (K), e.g. ``contact/l_heel``.
        claimed_contacts: (T, K) bool contact labels of the fit for those sites, or None.
        scene_geom_prefix, floor_geom: names marking environment geoms (static colliding
            geoms count as environment anyway).
        name: label stored in the result.
        simulate: also run the PD-tracking simulation check.
        tracking_config: :class:`lemo_phys.physics.simulate.TrackingConfig` (None: defaults,
            no progress bar; its ``root_body``/``torso_body`` name the humanoid's pelvis/torso).
        progress: show a tqdm bar over frames.

    Returns:
        :class:`CheckResult`.
    """
    t_start = time.perf_counter()
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise InputError(f"qpos must have shape (T, {model.nq}) for this model, got {qpos.shape}")
    T = qpos.shape[0]
    if T < 3:
        raise InputError(f"physics checks need at least 3 frames, got {T}")
    bad = np.argwhere(~np.isfinite(qpos))
    if len(bad):
        raise InputError(f"qpos has a non-finite value at frame {int(bad[0, 0])} (column {int(bad[0, 1])}); fix or drop that frame")
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be positive and finite, got {fps}")
    info = analyse_model(model, contact_sites, scene_geom_prefix, floor_geom)
    K = len(info.site_ids)
    if claimed_contacts is not None:
        claimed_contacts = np.asarray(claimed_contacts, dtype=bool)
        if claimed_contacts.shape != (T, K):
            raise InputError(f"claimed_contacts must have shape ({T}, {K}) (frames x contact_sites), got {claimed_contacts.shape}")

    # analysis copies: collision model with detection margin and ray groups; inverse model without constraints
    m_col = copy.deepcopy(model)
    m_col.geom_margin[info.robot_geom | info.env_geom] = cfg.contact_margin  # pair margin = max of the two
    m_col.geom_gap[:] = 0.0
    m_col.geom_group[:] = np.where(info.env_geom, 0, 5)
    m_col.geom_rgba[info.env_geom, 3] = 1.0
    m_inv = copy.deepcopy(model)
    m_inv.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    d_col, d_inv = mujoco.MjData(m_col), mujoco.MjData(m_inv)
    ray_groups = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
    down = np.array([0.0, 0.0, -1.0])
    geomid = np.zeros(1, dtype=np.int32)

    qvel, qacc = finite_difference_qvel_qacc(model, qpos, fps, cfg.smooth_window_s)

    pen_max, pen_mean, n_pen = np.zeros(T), np.zeros(T), np.zeros(T, dtype=int)
    self_pen_max = np.zeros(T)
    n_active = np.zeros(T, dtype=int)
    b_root = np.zeros((T, 6))
    com = np.zeros((T, 3))
    site_pos = np.zeros((T, K, 3))
    site_height = np.full((T, K), np.inf)
    frames: list[ContactFrame] = []
    part_pen: dict[str, list[float]] = {}  # part -> [frames penetrating, max depth]
    obj_pen: dict[str, list[float]] = {}
    jacp = np.zeros((3, model.nv))
    iterator = range(T)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=f"checks {name}", unit="frame")
    for t in iterator:
        d_col.qpos[:] = qpos[t]
        mujoco.mj_fwdPosition(m_col, d_col)
        com[t] = d_col.subtree_com[info.root_body]
        site_pos[t] = d_col.site_xpos[info.site_ids] if K else 0.0
        for k in range(K):
            dist = mujoco.mj_ray(m_col, d_col, site_pos[t, k] + np.array([0, 0, cfg.ray_lift]), down, ray_groups, 1, -1, geomid)
            site_height[t, k] = dist - cfg.ray_lift if dist >= 0 else np.inf
        pts, nrm, jac, part, envg, dists = [], [], [], [], [], []
        depths: list[float] = []
        seen_parts: set[str] = set()
        seen_objs: set[str] = set()
        for i in range(d_col.ncon):
            c = d_col.contact[i]
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            if info.robot_geom[g1] and info.robot_geom[g2]:
                if c.dist < 0 and cfg.self_penetration:
                    self_pen_max[t] = max(self_pen_max[t], -c.dist)
                continue
            if info.env_geom[g1] and info.robot_geom[g2]:
                rg, eg, sign = g2, g1, 1.0  # frame normal points from geom1 (env) to geom2 (robot)
            elif info.robot_geom[g1] and info.env_geom[g2]:
                rg, eg, sign = g1, g2, -1.0
            else:
                continue
            dist = float(c.dist)
            body = int(model.geom_bodyid[rg])
            if dist < 0:
                depths.append(-dist)
                pname = _name(model, mujoco.mjtObj.mjOBJ_BODY, body)
                oname = _name(model, mujoco.mjtObj.mjOBJ_GEOM, eg)
                for table, key, seen in ((part_pen, pname, seen_parts), (obj_pen, oname, seen_objs)):
                    row = table.setdefault(key, [0, 0.0])
                    if key not in seen:
                        row[0] += 1
                        seen.add(key)
                    row[1] = max(row[1], -dist)
            if dist < cfg.contact_margin:
                mujoco.mj_jac(m_col, d_col, jacp, None, c.pos, body)
                pts.append(np.array(c.pos))
                nrm.append(sign * np.array(c.frame[:3]))
                jac.append(jacp[:, :6].copy())
                part.append(body)
                envg.append(eg)
                dists.append(dist)
        if depths:
            pen_max[t], pen_mean[t], n_pen[t] = max(depths), float(np.mean(depths)), len(depths)
        n_active[t] = len(pts)
        if pts:
            keep = prune_contacts(np.array(pts), np.array(part), np.array(envg), np.array(dists), cfg.max_contacts_per_pair)
            pts, nrm, jac = [pts[i] for i in keep], [nrm[i] for i in keep], [jac[i] for i in keep]
            part, envg, dists = [part[i] for i in keep], [envg[i] for i in keep], [dists[i] for i in keep]
        frames.append(
            ContactFrame(np.array(pts), np.array(nrm), np.array(jac), np.array(part, int), np.array(envg, int), np.array(dists))
            if pts
            else ContactFrame.empty()
        )
        d_inv.qpos[:], d_inv.qvel[:], d_inv.qacc[:] = qpos[t], qvel[t], qacc[t]
        mujoco.mj_inverse(m_inv, d_inv)
        b_root[t] = d_inv.qfrc_inverse[:6]
    t_kin = time.perf_counter() - t_start

    weight = info.mass * info.gravity
    sol = solve_contact_forces(frames, b_root, mu=cfg.mu, facets=cfg.cone_facets, weight=weight, reg=cfg.qp_reg, solver=cfg.qp_solver)
    t_qp = time.perf_counter() - t_start - t_kin
    ghost_force = np.linalg.norm(sol.residual[:, :3], axis=1) / weight
    ghost_torque = np.linalg.norm(sol.residual[:, 3:], axis=1)
    required_force = np.linalg.norm(b_root[:, :3], axis=1) / weight
    normal_total = np.zeros(T)
    force_total = np.zeros((T, 3))
    force_by_part: dict[str, np.ndarray] = {}
    contact_records: list[dict[str, np.ndarray]] = []
    for t, (fr, f) in enumerate(zip(frames, sol.forces)):
        if fr.n:
            fn = np.einsum("ci,ci->c", f, fr.normals)
            normal_total[t] = fn.sum() / weight
            force_total[t] = f.sum(axis=0) / weight
            for body in np.unique(fr.part):
                key = _name(model, mujoco.mjtObj.mjOBJ_BODY, body)
                force_by_part.setdefault(key, np.zeros(T))[t] = fn[fr.part == body].sum() / weight
        contact_records.append({"points": fr.points, "forces": f, "normals": fr.normals, "dist": fr.dist, "body": fr.part})

    # skating / floating
    dt = 1.0 / fps
    # central differences (one-sided at the ends), unsmoothed: a smoothing window would smear the
    # touch-down/lift-off speeds into the stance frames
    site_vel = np.gradient(site_pos, dt, axis=0) if K else np.zeros((T, 0, 3))
    site_speed = np.linalg.norm(site_vel[..., :2], axis=-1)
    geo_contact = site_height < cfg.contact_height
    in_contact = geo_contact & claimed_contacts if claimed_contacts is not None else geo_contact
    skating = in_contact & (site_speed > cfg.skate_speed)
    frames_contact = in_contact.any(axis=1)
    skate_frames = skating.any(axis=1)
    floating_claimed = (claimed_contacts & (site_height > cfg.float_height)) if claimed_contacts is not None else np.zeros((T, K), bool)
    com_acc = _smooth_derivative(com, fps, cfg.smooth_window_s, 2)
    supported = (n_active > 0) | geo_contact.any(axis=1)
    unsupported = ~supported & (com_acc[:, 2] > -(1.0 - cfg.freefall_tolerance) * info.gravity)

    # balance
    quasi_static = np.linalg.norm(com_acc, axis=1) < cfg.quasi_static_acc
    sup_dist = np.full(T, np.nan)
    for t in range(T):
        pts = [frames[t].points[:, :2]] if frames[t].n else []
        if K and geo_contact[t].any():
            pts.append(site_pos[t, geo_contact[t], :2])
        if pts:
            sup_dist[t] = support_distance(com[t, :2], np.concatenate(pts))
    balance_frames = quasi_static & np.isfinite(sup_dist)
    unbalanced = balance_frames & (np.nan_to_num(sup_dist, nan=-1.0) > cfg.balance_margin)

    def ratio(num: np.ndarray, den: np.ndarray | int) -> float:
        dn = float(np.sum(den)) if not isinstance(den, int) else float(den)
        return float(np.sum(num)) / dn if dn > 0 else 0.0

    series: dict[str, np.ndarray] = {
        "time_s": np.arange(T) * dt,
        "penetration_max_m": pen_max,
        "penetration_mean_m": pen_mean,
        "n_penetrating": n_pen,
        "n_active_contacts": n_active,
        "required_root_force": required_force,
        "ghost_force": ghost_force,
        "ghost_torque_nm": ghost_torque,
        "contact_normal_force": normal_total,
        "contact_force_xyz": force_total,
        "ls_negative_normal": sol.ls_negative_normal / weight,
        "ls_cone_violation": sol.ls_cone_violation / weight,
        "site_height_m": site_height,
        "site_speed_ms": site_speed,
        "site_in_contact": in_contact,
        "skating": skating,
        "floating_claimed": floating_claimed,
        "unsupported": unsupported,
        "com_m": com,
        "com_acc_ms2": com_acc,
        "support_distance_m": sup_dist,
        "quasi_static": quasi_static,
        "unbalanced": unbalanced,
    }
    if cfg.self_penetration:
        series["self_penetration_max_m"] = self_pen_max
    slide = site_speed[in_contact]
    summary: dict[str, Any] = {
        "n_frames": T,
        "duration_s": T * dt,
        "mass_kg": info.mass,
        "mean_penetration_m": float(pen_max.mean()),
        "max_penetration_m": float(pen_max.max()),
        "penetrating_frames_ratio": ratio(n_pen > 0, T),
        "median_ghost_force": float(np.median(ghost_force)),
        "mean_ghost_force": float(np.mean(ghost_force)),
        "p95_ghost_force": float(np.percentile(ghost_force, 95)),
        "median_ghost_torque_nm": float(np.median(ghost_torque)),
        "median_ghost_torque_m": float(np.median(ghost_torque)) / weight,
        "median_required_root_force": float(np.median(required_force)),
        "mean_ls_negative_normal": float(np.mean(sol.ls_negative_normal) / weight),
        "mean_ls_cone_violation": float(np.mean(sol.ls_cone_violation) / weight),
        "skating_ratio": ratio(skate_frames, frames_contact),
        "mean_slide_speed_ms": float(slide.mean()) if slide.size else 0.0,
        "floating_ratio": ratio(floating_claimed, claimed_contacts) if claimed_contacts is not None else 0.0,
        "unsupported_ratio": ratio(unsupported, T),
        "quasi_static_frames": int(balance_frames.sum()),
        "unbalanced_ratio": ratio(unbalanced, balance_frames),
        "max_support_distance_m": float(np.nanmax(np.where(balance_frames, sup_dist, np.nan))) if balance_frames.any() else 0.0,
        "seconds_kinematics": t_kin,
        "seconds_qp": t_qp,
    }
    if cfg.self_penetration:
        summary["max_self_penetration_m"] = float(self_pen_max.max())
    passed = {
        "penetration": summary["mean_penetration_m"] <= cfg.max_mean_penetration and summary["max_penetration_m"] <= cfg.max_penetration,
        "ghost_force": summary["median_ghost_force"] <= cfg.max_median_ghost_force
        and summary["median_ghost_torque_m"] <= cfg.max_median_ghost_torque,
        "skating": summary["skating_ratio"] <= cfg.max_skating_ratio,
        "floating": summary["floating_ratio"] <= cfg.max_floating_ratio and summary["unsupported_ratio"] <= cfg.max_unsupported_ratio,
        "balance": summary["unbalanced_ratio"] <= cfg.max_unbalanced_ratio,
    }
    details: dict[str, Any] = {
        "contact_sites": list(info.site_names),
        "penetration_by_part": {k: {"frames": int(v[0]), "max_depth_m": v[1]} for k, v in sorted(part_pen.items())},
        "penetration_by_scene_geom": {k: {"frames": int(v[0]), "max_depth_m": v[1]} for k, v in sorted(obj_pen.items())},
        "normal_force_by_part": force_by_part,
        "qp": {"solver": sol.solver, "status": sol.qp_status, "mu": cfg.mu, "facets": cfg.cone_facets},
        "smoothing": {"method": "savitzky-golay", "order": 2, "window_frames": _odd_window(cfg.smooth_window_s, fps, T)},
    }
    if simulate:
        _add_tracking(model, qpos, fps, cfg, series, summary, passed, details, tracking_config)
    summary["seconds_total"] = time.perf_counter() - t_start
    log.info(
        "%s: %d frames, penetration mean %.1f mm, median ghost force %.3f mg, skating %.0f%% (%.2f s)",
        name, T, 1000 * summary["mean_penetration_m"], summary["median_ghost_force"], 100 * summary["skating_ratio"], summary["seconds_total"],
    )
    return CheckResult(name, float(fps), series, summary, passed, cfg.thresholds(), details, contact_records, model, qpos)


def _add_tracking(model, qpos, fps, cfg, series, summary, passed, details, tracking_config=None) -> None:
    """PD-tracking simulation (:func:`lemo_phys.physics.simulate.simulate_tracking`) merged into the result."""
    from lemo_phys.physics.simulate import TrackingConfig, simulate_tracking

    tc = tracking_config if tracking_config is not None else TrackingConfig(progress=False)
    res = simulate_tracking(model, qpos, fps, config=tc)
    err = np.asarray(res.joint_error, dtype=np.float64)
    T = qpos.shape[0]
    full = np.full(T, np.nan)  # frames after a fall (simulation stopped) stay NaN
    full[: min(T, err.shape[0])] = err[:T]
    series["tracking_error_m"] = full
    summary["mean_tracking_error_m"] = float(np.nanmean(full)) if np.isfinite(full).any() else None
    summary["time_to_fall_s"] = None if not res.fell or res.time_to_fall is None else float(res.time_to_fall)
    summary["tracking_fell"] = bool(res.fell)
    summary["seconds_tracking"] = float(res.seconds)
    ok_err = summary["mean_tracking_error_m"] is not None and summary["mean_tracking_error_m"] <= cfg.max_tracking_error
    passed["tracking"] = (not res.fell) and ok_err
    details["tracking"] = {"fell": bool(res.fell), "fall_frame": res.fall_frame, "time_to_fall_s": summary["time_to_fall_s"]}
