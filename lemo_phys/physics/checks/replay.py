"""Kinematic replay of a motion in MuJoCo: what every check reads.

:func:`replay_motion` steps through ``qpos (T, nq)`` (free root xyz metres + quaternion
**wxyz**, then joints) with ``mj_fwdPosition`` per frame and records contacts between the
body and the environment, contact-site heights (a downward ``mj_ray``), the centre of mass,
and the root wrench that inverse dynamics (``mj_inverse`` with constraints disabled, on
velocities/accelerations from smoothed finite differences) says the environment must
supply. Nothing is simulated.

Geoms are split into **robot** geoms (colliding geoms of moving bodies: the body or robot)
and **environment** geoms (colliding static geoms, plus geoms named with the scene prefix
or the floor name). World frame z-up, metres, seconds, newtons.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.signal import savgol_filter

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.physics.checks.config import CheckConfig
from lemo_phys.physics.contact_qp import ContactFrame

import logging

log = logging.getLogger(__name__)


@dataclass
class ModelInfo:
    """Root, masses and geom roles of a model (see :func:`analyse_model`)."""

    root_body: int
    mass_kg: float
    gravity_m_per_s2: float
    robot_geom: np.ndarray  # (ngeom,) bool
    env_geom: np.ndarray  # (ngeom,) bool
    site_ids: np.ndarray  # (K,)
    site_names: tuple[str, ...]


def object_name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int) -> str:
    """The name of MuJoCo object ``i`` (or ``<type><i>`` when unnamed)."""
    return mujoco.mj_id2name(model, obj, int(i)) or f"{obj.name.removeprefix('mjOBJ_').lower()}{int(i)}"


def analyse_model(
    model: mujoco.MjModel, contact_sites: Sequence[str] = (), scene_geom_prefix: str = "scene/", floor_geom: str = "floor"
) -> ModelInfo:
    """Root joint, robot/environment geoms and contact sites of ``model`` (see module doc)."""
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if not free:
        raise ValueError("the MuJoCo model has no free joint; physics checks need a floating root (free joint)")
    j = free[0]
    root_body = int(model.jnt_bodyid[j])
    if int(model.jnt_qposadr[j]) != 0 or int(model.jnt_dofadr[j]) != 0:
        raise ValueError("the model's free root joint must be its first joint (qpos[0:7], qvel[0:6])")
    moving = model.body_weldid[model.geom_bodyid] != 0
    collides = (model.geom_contype | model.geom_conaffinity) != 0
    names = [object_name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(model.ngeom)]
    named_env = np.array([n.startswith(scene_geom_prefix) or n == floor_geom for n in names], dtype=bool)
    env = collides & (~moving | named_env)
    robot = collides & moving & ~named_env
    site_ids = []
    for s in contact_sites:
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s)
        if sid < 0:
            present = [object_name(model, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(model.nsite)][:20]
            raise OptionError(f"contact site {s!r} not in the model; sites present: {present}")
        site_ids.append(sid)
    if not env.any():
        log.warning("the model has no static colliding geoms (no scene or floor): contact checks see nothing")
    mass = float(model.body_subtreemass[root_body])
    g = float(np.linalg.norm(model.opt.gravity)) or 9.81
    return ModelInfo(root_body, mass, g, robot, env, np.array(site_ids, dtype=int), tuple(contact_sites))


def foot_of_site(name: str) -> str:
    """``left``/``right`` for a contact-site name that says so (``contact/l_heel``,
    ``left_toe``, ``robot/r_ankle``), else the name itself (a foot of its own)."""
    low = name.lower().rsplit("/", 1)[-1]
    if low.startswith("l_") or "left" in low:
        return "left"
    if low.startswith("r_") or "right" in low:
        return "right"
    return name


def odd_window(seconds: float, fps: float, n: int) -> int:
    """An odd Savitzky-Golay window of about ``seconds`` (>= 5 frames, at most ``n``)."""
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
        qvel (T, nv) and qacc (T, nv) (m/s, rad/s; m/s^2, rad/s^2).
    """
    T = qpos.shape[0]
    dt = 1.0 / fps
    _, vel = _frame_velocities(model, qpos, fps)
    w = odd_window(window_s, fps, T)
    if w >= 3:
        order = min(2, w - 1)
        qvel = savgol_filter(vel, w, order, axis=0, mode="interp")
        qacc = savgol_filter(vel, w, order, deriv=1, delta=dt, axis=0, mode="interp")
    else:
        qvel, qacc = vel, np.gradient(vel, dt, axis=0)
    return qvel, qacc


def raw_qvel_qacc(model: mujoco.MjModel, qpos: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Unsmoothed generalized velocity (central) and acceleration (second difference) of a
    qpos trajectory, ``(T, nv)`` each (one-sided/zero at the ends): what a jump in the motion
    really demands, which smoothing hides."""
    mid, vel = _frame_velocities(model, qpos, fps)
    acc = np.zeros((qpos.shape[0], model.nv))
    acc[1:-1] = (mid[1:] - mid[:-1]) * fps
    return vel, acc


def _frame_velocities(model: mujoco.MjModel, qpos: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """``(T-1, nv)`` velocities between consecutive frames (``mj_differentiatePos``,
    quaternion-aware) and ``(T, nv)`` their averages at the frames (one-sided at the ends)."""
    T = qpos.shape[0]
    mid = np.zeros((T - 1, model.nv))
    for t in range(T - 1):
        mujoco.mj_differentiatePos(model, mid[t], 1.0 / fps, qpos[t], qpos[t + 1])
    vel = np.empty((T, model.nv))
    vel[0], vel[-1] = mid[0], mid[-1]
    vel[1:-1] = 0.5 * (mid[:-1] + mid[1:])
    return mid, vel


def smooth_derivative(x: np.ndarray, fps: float, window_s: float, deriv: int) -> np.ndarray:
    """Savitzky-Golay derivative (order <= 3) of ``x (T, ...)`` along time."""
    T = x.shape[0]
    w = odd_window(window_s, fps, T)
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


@dataclass
class Replay:
    """Per-frame kinematic quantities of a motion (T frames, K contact sites, F feet).

    Attributes:
        info: the model's roles (:func:`analyse_model`).
        fps: frames per second.
        qpos, qvel, qacc: (T, nq), (T, nv), (T, nv) trajectory and smoothed derivatives.
        frames: active contacts per frame (within ``contact_margin``, pruned).
        pen_max_m, pen_mean_m: (T,) deepest and mean penetration depth, m.
        n_penetrating, n_active: (T,) counts.
        self_pen_max_m: (T,) deepest robot-robot penetration, m.
        part_pen, obj_pen: name -> (frames penetrating, max depth m).
        root_wrench: (T, 6) generalized root force the environment must supply (N, N m),
            from smoothed accelerations.
        root_wrench_raw: (T, 6) the same from unsmoothed accelerations (:func:`raw_qvel_qacc`).
        com_m, com_acc_m_per_s2: (T, 3).
        site_pos_m: (T, K, 3); site_height_m: (T, K) (inf: nothing below).
        site_speed_m_per_s: (T, K) horizontal, central differences (not smoothed).
        feet: foot name -> site indices.
        claimed: (T, K) bool claimed contacts, or None.
        seconds: replay wall time.
    """

    info: ModelInfo
    fps: float
    qpos: np.ndarray
    qvel: np.ndarray
    qacc: np.ndarray
    frames: list[ContactFrame]
    pen_max_m: np.ndarray
    pen_mean_m: np.ndarray
    n_penetrating: np.ndarray
    n_active: np.ndarray
    self_pen_max_m: np.ndarray
    part_pen: dict[str, list[float]]
    obj_pen: dict[str, list[float]]
    root_wrench: np.ndarray
    root_wrench_raw: np.ndarray
    com_m: np.ndarray
    com_acc_m_per_s2: np.ndarray
    site_pos_m: np.ndarray
    site_height_m: np.ndarray
    site_speed_m_per_s: np.ndarray
    feet: dict[str, np.ndarray] = field(default_factory=dict)
    claimed: np.ndarray | None = None
    seconds: float = 0.0

    @property
    def n_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def weight_n(self) -> float:
        return self.info.mass_kg * self.info.gravity_m_per_s2

    def foot_min(self, values: np.ndarray) -> np.ndarray:
        """``(T, F)``: the minimum of per-site ``values (T, K)`` over each foot's sites."""
        return np.stack([values[:, idx].min(axis=1) for idx in self.feet.values()], axis=1) if self.feet else np.zeros((self.n_frames, 0))


def replay_motion(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    fps: float,
    cfg: CheckConfig,
    *,
    contact_sites: Sequence[str] = (),
    claimed_contacts: np.ndarray | None = None,
    scene_geom_prefix: str = "scene/",
    floor_geom: str = "floor",
    progress: bool = False,
    name: str = "motion",
) -> Replay:
    """Replay ``qpos`` kinematically (see the module docstring).

    Raises:
        InputFileError: the motion has fewer than 3 frames or a non-finite value.
        OptionError: a bad fps, a contact site the model lacks.
        ValueError: ``qpos`` or ``claimed_contacts`` of the wrong shape, a model without a
            free root joint first (programming errors).
    """
    t0 = time.perf_counter()
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must have shape (T, {model.nq}) for this model, got {qpos.shape}")
    T = qpos.shape[0]
    if T < 3:
        raise InputFileError(f"physics checks need at least 3 frames, got {T}")
    bad = np.argwhere(~np.isfinite(qpos))
    if len(bad):
        raise InputFileError(f"qpos has a non-finite value at frame {int(bad[0, 0])} (column {int(bad[0, 1])}); fix or drop that frame")
    if not (math.isfinite(fps) and fps > 0):
        raise OptionError(f"fps must be positive and finite, got {fps}")
    info = analyse_model(model, contact_sites, scene_geom_prefix, floor_geom)
    K = len(info.site_ids)
    if claimed_contacts is not None:
        claimed_contacts = np.asarray(claimed_contacts, dtype=bool)
        if claimed_contacts.shape != (T, K):
            raise ValueError(f"claimed_contacts must have shape ({T}, {K}) (frames x contact_sites), got {claimed_contacts.shape}")

    m_col = copy.deepcopy(model)
    m_col.geom_margin[info.robot_geom | info.env_geom] = cfg.contact_margin
    m_col.geom_gap[:] = 0.0
    # The mid-phase's bounding volumes were built at compile time without this margin: with it on,
    # a foot within the margin of one of several scene hulls (a world body's BVH) finds no pair.
    m_col.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
    m_col.geom_group[:] = np.where(info.env_geom, 0, 5)
    # mj_ray with a group filter skips geoms of alpha 0, and worlds keep their collision floor and
    # hulls invisible (a visual mesh is drawn instead): the height rays must see them all
    m_col.geom_rgba[info.env_geom, 3] = 1.0
    m_inv = copy.deepcopy(model)
    m_inv.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    d_col, d_inv = mujoco.MjData(m_col), mujoco.MjData(m_inv)
    ray_groups = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
    down = np.array([0.0, 0.0, -1.0])
    lift = np.array([0.0, 0.0, cfg.ray_lift])
    geomid = np.zeros(1, dtype=np.int32)

    qvel, qacc = finite_difference_qvel_qacc(model, qpos, fps, cfg.smooth_window_s)
    qvel_raw, qacc_raw = raw_qvel_qacc(model, qpos, fps)
    wrench_raw = np.zeros((T, 6))
    pen_max, pen_mean = np.zeros(T), np.zeros(T)
    n_pen, n_active = np.zeros(T, dtype=int), np.zeros(T, dtype=int)
    self_pen = np.zeros(T)
    wrench = np.zeros((T, 6))
    com = np.zeros((T, 3))
    site_pos = np.zeros((T, K, 3))
    site_height = np.full((T, K), np.inf)
    frames: list[ContactFrame] = []
    part_pen: dict[str, list[float]] = {}
    obj_pen: dict[str, list[float]] = {}
    jacp = np.zeros((3, model.nv))
    iterator: range | object = range(T)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(range(T), desc=f"checks {name}", unit="frame")
    for t in iterator:  # type: ignore[union-attr]
        d_col.qpos[:] = qpos[t]
        mujoco.mj_fwdPosition(m_col, d_col)
        com[t] = d_col.subtree_com[info.root_body]
        if K:
            site_pos[t] = d_col.site_xpos[info.site_ids]
        for k in range(K):
            dist = mujoco.mj_ray(m_col, d_col, site_pos[t, k] + lift, down, ray_groups, 1, -1, geomid)
            site_height[t, k] = dist - cfg.ray_lift if dist >= 0 else np.inf
        pts, nrm, jac, part, envg, dists = [], [], [], [], [], []
        depths: list[float] = []
        seen: set[tuple[int, str]] = set()
        for i in range(d_col.ncon):
            c = d_col.contact[i]
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            if info.robot_geom[g1] and info.robot_geom[g2]:
                if c.dist < 0 and cfg.self_penetration:
                    self_pen[t] = max(self_pen[t], -c.dist)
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
                for which, table, key in ((0, part_pen, object_name(model, mujoco.mjtObj.mjOBJ_BODY, body)),
                                          (1, obj_pen, object_name(model, mujoco.mjtObj.mjOBJ_GEOM, eg))):
                    row = table.setdefault(key, [0, 0.0])
                    if (which, key) not in seen:
                        row[0] += 1
                        seen.add((which, key))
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
            frames.append(ContactFrame(np.array(pts)[keep], np.array(nrm)[keep], np.array(jac)[keep], np.array(part, int)[keep],
                                       np.array(envg, int)[keep], np.array(dists)[keep]))
        else:
            frames.append(ContactFrame.empty())
        d_inv.qpos[:], d_inv.qvel[:], d_inv.qacc[:] = qpos[t], qvel[t], qacc[t]
        mujoco.mj_inverse(m_inv, d_inv)
        wrench[t] = d_inv.qfrc_inverse[:6]
        d_inv.qvel[:], d_inv.qacc[:] = qvel_raw[t], qacc_raw[t]
        mujoco.mj_inverse(m_inv, d_inv)
        wrench_raw[t] = d_inv.qfrc_inverse[:6]

    site_vel = np.gradient(site_pos, 1.0 / fps, axis=0) if K else np.zeros((T, 0, 3))
    feet: dict[str, list[int]] = {}
    for k, s in enumerate(info.site_names):
        feet.setdefault(foot_of_site(s), []).append(k)
    return Replay(
        info=info, fps=float(fps), qpos=qpos, qvel=qvel, qacc=qacc, frames=frames,
        pen_max_m=pen_max, pen_mean_m=pen_mean, n_penetrating=n_pen, n_active=n_active, self_pen_max_m=self_pen,
        part_pen=part_pen, obj_pen=obj_pen, root_wrench=wrench, root_wrench_raw=wrench_raw, com_m=com,
        com_acc_m_per_s2=smooth_derivative(com, fps, cfg.smooth_window_s, 2),
        site_pos_m=site_pos, site_height_m=site_height, site_speed_m_per_s=np.linalg.norm(site_vel[..., :2], axis=-1),
        feet={k: np.array(v, dtype=int) for k, v in feet.items()}, claimed=claimed_contacts,
        seconds=time.perf_counter() - t0,
    )  # fmt: skip


def contact_runs(mask: np.ndarray, min_frames: int, trim: int = 1) -> np.ndarray:
    """``mask (T, F)`` with True runs shorter than ``min_frames`` cleared and ``trim`` frames
    cut from both ends of the others (touch-down and lift-off frames)."""
    out = np.zeros_like(mask, dtype=bool)
    for k in range(mask.shape[1]):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], mask[:, k].astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= min_frames:
                lo, hi = a + (trim if a > 0 else 0), b - (trim if b < mask.shape[0] else 0)
                out[lo:hi, k] = True
    return out


def support_phases(replay: Replay, cfg: CheckConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(supported, ballistic)``, each (T,) bool.

    A frame is supported when a body-environment contact is within ``contact_margin`` or a
    contact site is on the surface. Each run of unsupported frames is ballistic (a flight
    phase, fine) when the centre of mass follows a free-fall parabola through it: a least
    squares fit of ``p0 + v0 t + g t^2 / 2`` (g fixed, pointing down) to the raw COM positions
    leaves an RMS residual of at most ``ballistic_tolerance_m`` and the run lasts at most
    ``max_flight_s`` (in flight nothing can change the COM's horizontal velocity either).
    """
    T = replay.n_frames
    on_site = (replay.site_height_m < cfg.contact_height).any(axis=1) if replay.site_height_m.shape[1] else np.zeros(T, bool)
    supported = (replay.n_active > 0) | on_site
    ballistic = np.zeros(T, bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], (~supported).astype(np.int8), [0]])))
    g = replay.info.gravity_m_per_s2
    for a, b in zip(edges[::2], edges[1::2]):
        n = b - a
        if n > cfg.max_flight_s * replay.fps:
            continue
        t = np.arange(n) / replay.fps
        p = replay.com_m[a:b].copy()
        p[:, 2] += 0.5 * g * t**2  # a free-falling COM is then linear in time in all three axes
        if n >= 3:
            A = np.column_stack([np.ones(n), t])
            coef = np.linalg.lstsq(A, p, rcond=None)[0]
            rms = float(np.sqrt(np.mean(np.sum((p - A @ coef) ** 2, axis=1))))
        else:
            rms = 0.0
        ballistic[a:b] = rms <= cfg.ballistic_tolerance_m
    return supported, ballistic


def pooled_contacts(frames: list[ContactFrame], window: int, per_pair: int, max_total: int = 24) -> list[ContactFrame]:
    """Each frame's contacts together with those of the frames within ``window // 2`` of it,
    pruned to ``per_pair`` per (part, env geom) pair and to the ``max_total`` closest overall
    (a body leaning on furniture touches many hulls; the QP stays small).

    The accelerations inverse dynamics uses are smoothed over that window, so the contact
    forces that can explain frame ``t`` are those acting anywhere in it (a running foot's
    3-frame stance explains the smoothed deceleration of the frames next to it).
    """
    k = max(0, window // 2)
    out: list[ContactFrame] = []
    T = len(frames)
    for t in range(T):
        near = [frames[s] for s in range(max(0, t - k), min(T, t + k + 1)) if frames[s].n]
        if not near:
            out.append(ContactFrame.empty())
            continue
        cat = ContactFrame(*(np.concatenate([getattr(f, a) for f in near]) for a in ("points", "normals", "jac_root", "part", "env_geom", "dist")))
        keep = np.array(prune_contacts(cat.points, cat.part, cat.env_geom, cat.dist, per_pair), dtype=int)
        if len(keep) > max_total:
            keep = np.sort(keep[np.argsort(cat.dist[keep], kind="stable")[:max_total]])
        out.append(ContactFrame(cat.points[keep], cat.normals[keep], cat.jac_root[keep], cat.part[keep], cat.env_geom[keep], cat.dist[keep]))
    return out
