"""Trajectory smoothing of a retargeted motion: one least-squares problem over all frames.

The per-frame IK tracks each frame's targets on its own, so its output carries frame-to-frame
jerk the targets do not have (plant/lift transitions, scene pushes, one QP step per frame). This
pass re-solves the whole trajectory at once, Gauss-Newton on joint-space updates ``dq (T, nv)``
(tangent space of ``qpos``: root linear m, root angular rad, hinges rad) around the current
trajectory ``q_bar``, minimising

* **jerk of the retarget points**: ``w_jerk |D3 s(q)|^2`` per point, ``D3`` the third finite
  difference over frames (metres per frame^3; times ``fps^3`` it is m/s^3), ``s`` the site
  positions, linearised ``s(q_bar + dq) = s(q_bar) + J dq``;
* **joint jerk** ``w_joint_jerk |D3 q|^2`` on the hinge joints (rad per frame^3; holds the joints
  no retarget point sees, e.g. wrist roll);
* **target tracking**: the IK's own point task, ``w_k(t) |s_k(q) - p*_k(t)|^2`` with the same
  per-frame weights (planted, contact-locked foot points carry the contact weight scale, so
  they stay where the contact handling put them) and the orientation rows ``log(R R*^T)``;
* **staying near the IK solution**: ``w_stay |q - q_ik|^2`` (tangent space);
* **collision rows**: for every robot-scene contact deeper than ``scene_tolerance_m`` and every
  robot-robot contact (pairs already touching in the rest pose excluded, as in the checks) closer
  than ``self_margin_m``, a row asks the signed distance, linearised through the two bodies'
  point Jacobians along the contact normal, to reach its margin (one-sided: the set of rows is
  rebuilt at every iteration, see :mod:`lemo_phys.retarget.collision_rows`).

Joint ranges are enforced by clipping after each iteration. Metres, seconds, radians; root
quaternion WXYZ in ``qpos[:, 3:7]``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco
import numpy as np

from lemo_phys.body.rotations import log_so3
from lemo_phys.retarget.collision_rows import CollisionRowConfig, collision_rows, rest_contact_pairs

log = logging.getLogger(__name__)

#: third finite-difference stencil
_D3 = np.array([-1.0, 3.0, -3.0, 1.0])


@dataclass(frozen=True)
class TrajectorySmoothingConfig:
    """Trajectory smoothing settings (defaults chosen on the tuning clips, docs/retarget.md).

    iterations: Gauss-Newton iterations (default 3).
    collision_iterations: extra iterations run while the previous one still had collision rows
        (a step can create new contacts that only the next linearisation sees) (default 2).
    jerk_weight: weight of the retarget points' third difference (m per frame^3), relative to the
        IK's point weights (default 10.0).
    joint_jerk_weight: weight of the hinge joints' third difference (rad per frame^3) (default 0.1).
    track_weight: scale of the IK point/orientation weights (default 1.0).
    locked_weight: extra scale of the weights of contact-locked points (``locked``), so the
        jerk term does not drag planted feet (default 100.0).
    stay_weight: weight of the distance to the IK solution, tangent space (default 0.05).
    damping: Levenberg-Marquardt damping on ``dq`` (default 1e-4).
    collisions: robot-scene / self-collision row settings (default: :class:`CollisionRowConfig`
        with robot-robot pairs asked to keep 5 mm apart, ``self_margin_m=0.005``; chosen on the
        tuning suite's G1 retargets: 1 and 1.5 cm left fewer self-collision frames but none reached
        0 on every motion, and both raised a Stage-3 walk's jerk by more than 5 %).
    """

    iterations: int = 3
    collision_iterations: int = 2
    jerk_weight: float = 10.0
    joint_jerk_weight: float = 0.1
    track_weight: float = 1.0
    locked_weight: float = 100.0
    stay_weight: float = 0.05
    damping: float = 1e-4
    collisions: CollisionRowConfig = CollisionRowConfig(self_margin_m=0.005)


def default_config() -> TrajectorySmoothingConfig:
    """The default :class:`TrajectorySmoothingConfig`."""
    return TrajectorySmoothingConfig()


def _clip_to_ranges(model: mujoco.MjModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``q`` clipped into the joint ranges, and the mask ``(T, nv)`` of dofs that were clipped."""
    at = np.zeros((len(q), model.nv), bool)
    for j in range(model.njnt):
        if model.jnt_limited[j] and int(model.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            a = model.jnt_qposadr[j]
            lo, hi = model.jnt_range[j]
            at[:, model.jnt_dofadr[j]] = (q[:, a] < lo) | (q[:, a] > hi)
            q[:, a] = np.clip(q[:, a], lo, hi)
    return q, at


class _BlockBanded:
    """Normal equations ``H dq = -g`` of a least-squares problem whose residual blocks touch at
    most 4 consecutive frames: ``H`` stored as blocks ``H[t, d] = H_(t, t+d)`` (``d = 0..3``, each
    ``nv x nv``), solved as one symmetric banded system (bandwidth ``4 nv - 1``)."""

    def __init__(self, T: int, nv: int) -> None:
        self.T, self.nv = T, nv
        self.H = np.zeros((T, 4, nv, nv))
        self.g = np.zeros((T, nv))

    def add_frame(self, t: int, B: np.ndarray, b: np.ndarray) -> None:
        """Residual rows ``B (m, nv) dq_t + b (m,)`` on frame ``t``."""
        if B.shape[0]:
            self.H[t, 0] += B.T @ B
            self.g[t] += B.T @ b

    def add_stencil(self, J: np.ndarray, r: np.ndarray, weight: float) -> None:
        """Residuals ``weight * sum_i c_i (J_(t+i) dq_(t+i)) + r_t`` for ``t = 0..T-4`` with the
        third-difference stencil ``c``; ``J (T, m, nv)``, ``r (T-3, m)`` (already times weight)."""
        T = self.T
        Jt = np.ascontiguousarray(np.swapaxes(J, 1, 2))
        P = [Jt[: T - d] @ J[d:] for d in range(4)]
        s = np.arange(T)
        for d in range(4):
            coef = np.zeros(T - d)
            for i in range(4 - d):
                valid = (s[: T - d] - i >= 0) & (s[: T - d] - i <= T - 4)
                coef += _D3[i] * _D3[i + d] * valid
            self.H[: T - d, d] += weight**2 * coef[:, None, None] * P[d]
        for i in range(4):
            # frame s = t + i receives c_i J_s^T r_t
            self.g[i : i + T - 3] += weight * _D3[i] * (Jt[i : i + T - 3] @ r[..., None])[..., 0]

    def solve(self, damping: float) -> np.ndarray:
        """``dq (T, nv)`` minimising the accumulated squares plus ``damping |dq|^2``."""
        from scipy.linalg import solveh_banded

        T, nv = self.T, self.nv
        n = T * nv
        u = min(4 * nv - 1, n - 1)
        ab = np.zeros((u + 1, n))
        a = np.arange(nv)
        for d in range(4):
            if d >= T:
                break
            blk = self.H[: T - d, d]  # (T-d, nv, nv): rows of frame t, columns of frame t+d
            rows = (np.arange(T - d)[:, None, None] * nv + a[None, :, None]).repeat(nv, 2)
            cols = ((np.arange(T - d)[:, None, None] + d) * nv + a[None, None, :]).repeat(nv, 1)
            keep = rows <= cols
            ab[u + rows[keep] - cols[keep], cols[keep]] = blk[keep]
        ab[u] += damping
        return solveh_banded(ab, -self.g.reshape(-1), lower=False, check_finite=False).reshape(T, nv)


def smooth_trajectory(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    site_ids: np.ndarray,
    points: np.ndarray,
    weights: np.ndarray,
    rotations: np.ndarray,
    rot_weights: np.ndarray,
    robot_geoms: np.ndarray,
    scene_geoms: np.ndarray,
    cfg: TrajectorySmoothingConfig = TrajectorySmoothingConfig(),
    locked: np.ndarray | None = None,
) -> tuple[np.ndarray, dict]:
    """Smooth ``qpos (T, nq)`` (the IK solution) on ``model`` (robot, or robot in its scene).

    ``site_ids (K,)`` the retarget sites; ``points (T, K, 3)`` m, ``weights (T, K)``,
    ``rotations (T, K, 3, 3)``, ``rot_weights (T, K)`` the IK targets; ``robot_geoms`` /
    ``scene_geoms`` collision geom ids (empty scene: self-collision rows only); ``locked (T, K)``
    bool marks contact-locked points (weights times ``cfg.locked_weight``). Returns the
    smoothed ``qpos (T, nq)`` and stats (``collision_rows`` per iteration).
    """
    T, nq = qpos.shape
    nv = model.nv
    if T < 4 or cfg.iterations <= 0:
        return qpos.copy(), {"collision_rows": []}
    data = mujoco.MjData(model)
    point_w = cfg.track_weight * np.asarray(weights, float)
    if locked is not None:
        point_w = np.where(locked, cfg.locked_weight * point_w, point_w)
    q_ik = qpos.copy()
    q_bar = qpos.copy()
    rest = rest_contact_pairs(model, robot_geoms)
    robot_set, scene_set = set(np.asarray(robot_geoms).tolist()), set(np.asarray(scene_geoms).tolist())
    hinge = np.arange(6, nv)
    jacp = np.zeros((3, nv))
    jacr = np.zeros((3, nv))
    stats: dict = {"collision_rows": []}
    sw = np.sqrt(max(cfg.stay_weight, 0.0))
    active: list[set[tuple[int, int]]] = [set() for _ in range(T)]
    robot_idx = np.asarray(robot_geoms, int)
    margin0 = model.geom_margin[robot_idx].copy()
    try:
        q_bar = _iterate(model, data, q_ik, q_bar, site_ids, points, point_w, rotations, rot_weights, robot_set, scene_set,
                         rest, active, cfg, stats, sw, hinge, jacp, jacr)  # fmt: skip
    finally:
        model.geom_margin[robot_idx] = margin0
    return q_bar, stats


def collide_with_margins(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """``mj_collision`` with the mid-phase off: its bounding volumes are built at compile time
    without the ``geom_margin`` raised at run time (pushed self pairs, ``self_detect_m``), so with it
    on a pair within the raised margin but not overlapping at compile-time size is dropped (G1 on a
    tuning walk, margins 3 cm: 927 of 2241 robot-robot contacts)."""
    flags = model.opt.disableflags
    model.opt.disableflags = flags | int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
    try:
        mujoco.mj_collision(model, data)
    finally:
        model.opt.disableflags = flags


def _iterate(model, data, q_ik, q_bar, site_ids, points, point_w, rotations, rot_weights, robot_set, scene_set, rest, active, cfg, stats, sw,
             hinge, jacp, jacr) -> np.ndarray:  # fmt: skip
    """The Gauss-Newton iterations of :func:`smooth_trajectory`."""
    T = len(q_bar)
    nv = model.nv
    K = len(site_ids)
    it = 0
    at_limit = np.zeros((T, nv), bool)
    while it < cfg.iterations or (it < cfg.iterations + cfg.collision_iterations and stats["collision_rows"][-1] > 0):
        it += 1
        S = np.empty((T, K, 3))
        J = np.empty((T, K, 3, nv))
        nrm = _BlockBanded(T, nv)
        ncoll = 0
        for t in range(T):
            data.qpos[:] = q_bar[t]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            S[t] = data.site_xpos[site_ids]
            rot_k = np.flatnonzero(rot_weights[t] > 0)
            Jr = {}
            for i, sid in enumerate(site_ids):
                mujoco.mj_jacSite(model, data, jacp, jacr, int(sid))
                J[t, i] = jacp
                if i in rot_k:
                    Jr[i] = jacr.copy()
            # tracking of the IK targets (positions, orientations)
            w = np.sqrt(np.repeat(point_w[t], 3))
            nrm.add_frame(t, w[:, None] * J[t].reshape(3 * K, nv), w * (S[t] - points[t]).reshape(-1))
            if len(rot_k):
                R_cur = data.site_xmat[site_ids[rot_k]].reshape(-1, 3, 3)
                e_rot = log_so3(R_cur @ np.transpose(rotations[t, rot_k], (0, 2, 1)))
                wr = np.sqrt(cfg.track_weight * np.repeat(rot_weights[t, rot_k], 3))
                nrm.add_frame(t, wr[:, None] * np.concatenate([Jr[i] for i in rot_k]), wr * e_rot.reshape(-1))
            # staying near the IK solution
            if sw > 0:
                d = np.zeros(nv)
                mujoco.mj_differentiatePos(model, d, 1.0, q_ik[t], q_bar[t])
                nrm.add_frame(t, sw * np.eye(nv), sw * d)
            # joints the previous step drove past their range stay where the clip put them
            lim = np.flatnonzero(at_limit[t])
            if len(lim):
                wl = np.sqrt(cfg.collisions.weight)
                nrm.add_frame(t, wl * np.eye(nv)[lim], np.zeros(len(lim)))
            # scene and self-collision rows
            collide_with_margins(model, data)
            A_c, b_c = collision_rows(model, data, robot_set, scene_set, rest, cfg.collisions, active=active[t])
            ncoll += len(b_c)
            nrm.add_frame(t, A_c, b_c)
        stats["collision_rows"].append(ncoll)
        # the geoms of pushed self-collision pairs report contacts within self_detect_m from now
        # on, so a pushed pair is still seen as it separates (only those: margins cost detection)
        pushed = [g for pairs in active for pair in pairs for g in pair]
        if pushed:
            model.geom_margin[pushed] = np.maximum(model.geom_margin[pushed], cfg.collisions.self_detect_m)
        # jerk of the retarget points (per frame^3)
        wj = np.sqrt(cfg.jerk_weight)
        if wj > 0:
            Jf = J.reshape(T, 3 * K, nv)
            r = np.tensordot(_D3, np.stack([S[i : i + T - 3] for i in range(4)]), axes=1).reshape(T - 3, 3 * K)
            nrm.add_stencil(Jf, wj * r, wj)
        # joint jerk of the hinges (per frame^3)
        wq = np.sqrt(cfg.joint_jerk_weight)
        if wq > 0 and len(hinge):
            a = q_bar[:, 7:]
            jj = a[3:] - 3 * a[2:-1] + 3 * a[1:-2] - a[:-3]
            E = np.broadcast_to(np.eye(nv)[hinge], (T, len(hinge), nv))
            nrm.add_stencil(E, wq * jj, wq)
        dq = nrm.solve(cfg.damping)
        log.debug("smoothing iteration %d: max |dq| %.3f", it, float(np.abs(dq).max()))
        q_new = np.empty_like(q_bar)
        for t in range(T):
            q_new[t] = q_bar[t]
            mujoco.mj_integratePos(model, q_new[t], dq[t], 1.0)
        q_bar, at_limit = _clip_to_ranges(model, q_new)
    return q_bar


__all__ = ["TrajectorySmoothingConfig", "collide_with_margins", "default_config", "smooth_trajectory"]
