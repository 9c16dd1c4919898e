"""Differential IK with mink: frame-by-frame tracking of scaled, contact-corrected targets.

Per frame (warm-started from the previous solution, as GMR does) the solver runs
``root_iterations`` steps on the root/feet tasks only, then ``body_iterations`` steps on all
tasks plus a posture task, under mink's configuration limit (joint ranges) and, when
enabled, velocity limit (``|dq| <= v_max / fps`` per frame). When a scene is present, each
frame's result is checked for robot-scene penetration with MuJoCo's collision detector and,
where there is any, re-solved with :class:`PenetrationTask`, a mink task that pushes the
penetrating robot points out along the contact normals.

The per-frame solutions are then smoothed over the whole trajectory by
:func:`lemo_phys.retarget.smoothing.smooth_trajectory` (the default,
``RetargetConfig.smoother="trajectory"``: jerk, targets, contact locks and collision rows in
one least-squares problem). With ``smoother="gaussian"``, :func:`smooth_qpos` low-passes the
trajectory instead and a short refinement pass pulls the feet back onto their planted
targets (``smooth_sigma``, ``refine_iterations`` below apply to that pass only).

``qpos`` layout: ``[root xyz (m), root quaternion WXYZ, hinge angles (rad)...]``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mink
import mujoco
import numpy as np
from tqdm import tqdm

from lemo_phys.body.rotations import log_so3

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IKConfig:
    """IK settings.

    root_iterations: QP steps per frame on root + feet tasks (default 1).
    body_iterations: QP steps per frame on all tasks (default 1).
    solver: qpsolvers backend (default "daqp").
    damping: Levenberg-Marquardt damping on all dofs (default 1e-3).
    velocity_limit: enforce the robot's per-joint velocity limit (default True).
    scene_avoidance: re-solve frames whose robot geoms penetrate the scene (default True).
    penetration_tolerance: metres of scene penetration tolerated before re-solving (default 0.003).
    avoidance_iterations: QP steps of a re-solve (default 2).
    refine_iterations: QP steps per frame of the foot refinement after the Gaussian smoothing (``smoother="gaussian"`` only; default 1; 0 = off).
    smooth_sigma: Gaussian smoothing width in frames (``smoother="gaussian"`` only; default 1.0; 0 = off).
    first_frame_iterations: extra QP steps converging the first frame from the rest pose
        before tracking starts (default 20).
    push_step: metres a penetrating point is pushed out per re-solve step at most (default 0.01).
    push_max_depth: penetrations deeper than this (m) are not pushed (the motion itself goes
        through the object there; pushing makes the robot jump) (default 0.05).
    """

    root_iterations: int = 1
    body_iterations: int = 1
    solver: str = "daqp"
    damping: float = 1e-3
    velocity_limit: bool = True
    scene_avoidance: bool = True
    penetration_tolerance: float = 0.003
    avoidance_iterations: int = 2
    refine_iterations: int = 1
    smooth_sigma: float = 1.0
    first_frame_iterations: int = 20
    push_step: float = 0.01
    push_max_depth: float = 0.05


@dataclass
class Targets:
    """Per-frame IK targets for retarget points ``keys``.

    points ``(T, K, 3)`` metres (site positions), weights ``(T, K)`` position costs,
    rotations ``(T, K, 3, 3)`` site orientation targets with ``rot_weights (T, K)``
    (0 = position only).
    """

    keys: tuple[str, ...]
    points: np.ndarray
    weights: np.ndarray
    rotations: np.ndarray
    rot_weights: np.ndarray

    @property
    def num_frames(self) -> int:
        """T."""
        return int(self.points.shape[0])


class PointsTask(mink.Task):
    """All retarget points in one mink task: position rows for every site and orientation
    rows for the sites with an orientation weight (world-frame axis-angle error).

    Fusing the per-site frame tasks into one task (one Jacobian block, one weighted
    residual) is what makes frame-by-frame IK reach hundreds of frames per second.
    Error ``e = [p(q) - p*, log(R(q) R*^T)]`` (metres, radians); Jacobian from
    ``mj_jacSite``.
    """

    def __init__(self, model: mujoco.MjModel, site_ids: np.ndarray, lm_damping: float = 1.0) -> None:
        self.site_ids = np.asarray(site_ids, int)
        K = len(self.site_ids)
        super().__init__(cost=np.ones(6 * K), gain=1.0, lm_damping=lm_damping)
        self.nv = model.nv
        self.points = np.zeros((K, 3))
        self.rotations = np.tile(np.eye(3), (K, 1, 1))
        self.pos_w = np.ones(K)
        self.rot_w = np.zeros(K)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._rot_idx = np.zeros(0, int)

    def set_targets(self, points: np.ndarray, pos_w: np.ndarray, rotations: np.ndarray, rot_w: np.ndarray) -> None:
        """Targets ``points (K, 3)`` m, ``rotations (K, 3, 3)``, weights ``(K,)`` each."""
        self.points, self.pos_w, self.rotations, self.rot_w = points, pos_w, rotations, rot_w
        self._rot_idx = np.flatnonzero(rot_w > 0)
        self.cost = np.concatenate([np.repeat(pos_w, 3), np.repeat(rot_w[self._rot_idx], 3)])

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        data = configuration.data
        e_pos = (data.site_xpos[self.site_ids] - self.points).reshape(-1)
        if len(self._rot_idx) == 0:
            return e_pos
        R_cur = data.site_xmat[self.site_ids[self._rot_idx]].reshape(-1, 3, 3)
        R_err = R_cur @ np.transpose(self.rotations[self._rot_idx], (0, 2, 1))
        return np.concatenate([e_pos, log_so3(R_err).reshape(-1)])

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        model, data = configuration.model, configuration.data
        K, nr = len(self.site_ids), len(self._rot_idx)
        J = np.empty((3 * K + 3 * nr, self.nv))
        rot_row = {int(i): 3 * K + 3 * n for n, i in enumerate(self._rot_idx)}
        for i, sid in enumerate(self.site_ids):
            mujoco.mj_jacSite(model, data, self._jacp, self._jacr, int(sid))
            J[3 * i : 3 * i + 3] = self._jacp
            if i in rot_row:
                J[rot_row[i] : rot_row[i] + 3] = self._jacr
        return J


class PenetrationTask(mink.Task):
    """Push robot geoms out of the scene (a soft task, always feasible): for every robot-scene
    contact deeper than ``margin`` (``mj_collision`` at the current configuration) one row asks
    the robot contact point to move along the contact normal by ``depth - margin`` (capped
    at ``max_push`` m per step). Contacts deeper than ``max_depth`` m (normal unreliable) are
    ignored and left to the checks. (mink's :class:`~mink.CollisionAvoidanceLimit` only stops
    further approach, it does not push out.)"""

    def __init__(
        self, model: mujoco.MjModel, robot_geoms: set[int], scene_geoms: set[int], weight: float = 100.0,
        margin: float = 0.001, max_push: float = 0.03, max_depth: float = 0.15,
    ) -> None:
        super().__init__(cost=np.ones(1), gain=1.0, lm_damping=0.0)
        self.model, self.robot_geoms, self.scene_geoms = model, robot_geoms, scene_geoms
        self.weight, self.margin, self.max_push, self.max_depth = weight, margin, max_push, max_depth
        self._jacp = np.zeros((3, model.nv))
        self._rows = np.zeros((0, model.nv))

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        m, d = self.model, configuration.data
        mujoco.mj_collision(m, d)
        rows, err = [], []
        for i in range(d.ncon):
            c = d.contact[i]
            depth = -c.dist
            if depth <= self.margin or depth > self.max_depth:
                continue
            g1, g2 = int(c.geom1), int(c.geom2)
            if g2 in self.robot_geoms and g1 in self.scene_geoms:
                g_robot, sign = g2, 1.0
            elif g1 in self.robot_geoms and g2 in self.scene_geoms:
                g_robot, sign = g1, -1.0
            else:
                continue
            n = sign * np.asarray(c.frame[:3])
            mujoco.mj_jac(m, d, self._jacp, None, np.asarray(c.pos), int(m.geom_bodyid[g_robot]))
            rows.append(n @ self._jacp)
            err.append(-min(depth - self.margin, self.max_push))
        self._rows = np.array(rows).reshape(-1, m.nv)
        self.cost = np.full(len(err), self.weight)
        return np.array(err)

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return self._rows


class Retargeter:
    """Holds a mink configuration and tasks for one model; solves frames in sequence.

    ``model`` is the robot (or robot + scene) model whose sites ``site_names`` carry the
    retarget points; ``root_keys`` are the points solved in the first (root/feet) stage;
    ``scene_geoms`` / ``robot_geoms`` collision geom ids of the scene and the robot (empty
    scene = no scene handling). The solver works on its own copy of ``model`` in which
    robot geoms collide only with the scene (self-collision is reported, not solved).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        keys: tuple[str, ...],
        site_names: tuple[str, ...],
        root_keys: tuple[str, ...],
        fps: float,
        cfg: IKConfig = IKConfig(),
        posture_weight: float = 0.05,
        velocity_limit: float = 20.0,
        scene_geoms: np.ndarray | None = None,
        robot_geoms: np.ndarray | None = None,
    ) -> None:
        if fps <= 0:
            raise ValueError(f"frame rate must be > 0, got {fps}")
        import copy

        model = copy.deepcopy(model)
        self.scene_geoms = np.asarray(scene_geoms if scene_geoms is not None else [], int)
        self.robot_geoms = np.asarray(robot_geoms if robot_geoms is not None else [], int)
        model.geom_contype[self.robot_geoms] = 2
        model.geom_conaffinity[self.robot_geoms] = 1
        model.geom_contype[self.scene_geoms] = 1
        model.geom_conaffinity[self.scene_geoms] = 2
        self.model = model
        self.cfg = cfg
        self.keys = keys
        self.dt = 1.0 / fps
        self.configuration = mink.Configuration(model)
        site_ids = np.array([model.site(n).id for n in site_names])
        self.points_task = PointsTask(model, site_ids)
        self.root_idx = np.array([i for i, k in enumerate(keys) if k in root_keys])
        self.root_task = PointsTask(model, site_ids[self.root_idx])
        self.posture = mink.PostureTask(model, cost=posture_weight)
        self.posture_weight = posture_weight
        self.limits: list = [mink.ConfigurationLimit(model)]
        if cfg.velocity_limit:
            hinge = {model.joint(j).name: velocity_limit for j in range(model.njnt) if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_HINGE)}
            self.limits.append(mink.VelocityLimit(model, hinge))
        self._scene_set = set(self.scene_geoms.tolist())
        self._robot_set = set(self.robot_geoms.tolist())
        self.resolved_frames = 0
        self.fallback_steps = 0

    def reset(self, qpos: np.ndarray) -> None:
        """Start from ``qpos (nq,)`` (clipped into the joint ranges)."""
        q = qpos.copy()
        m = self.model
        for j in range(m.njnt):
            if m.jnt_limited[j] and int(m.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                a = m.jnt_qposadr[j]
                q[a] = np.clip(q[a], m.jnt_range[j, 0], m.jnt_range[j, 1])
        self.configuration.update(q)
        self.posture.set_target(q)

    def _set_targets(self, targets: Targets, t: int) -> None:
        self.points_task.set_targets(targets.points[t], targets.weights[t], targets.rotations[t], targets.rot_weights[t])
        r = self.root_idx
        self.root_task.set_targets(targets.points[t, r], targets.weights[t, r], targets.rotations[t, r], targets.rot_weights[t, r])

    def _step(self, tasks: list, iterations: int, limits: list, fallback: bool = True) -> None:
        for _ in range(iterations):
            try:
                v = mink.solve_ik(self.configuration, tasks, self.dt, self.cfg.solver, damping=self.cfg.damping, limits=limits)
            except mink.NoSolutionFound:
                if len(limits) <= 1 or not fallback:
                    raise
                # Limits can conflict (e.g. the velocity limit cannot undo a joint-range excess
                # in one step): fall back to the joint-range limit alone for this step.
                self.fallback_steps += 1
                v = mink.solve_ik(self.configuration, tasks, self.dt, self.cfg.solver, damping=self.cfg.damping, limits=limits[:1])
            self.configuration.integrate_inplace(v, self.dt)

    def _penetrating_pairs(self) -> list[tuple[int, int]]:
        """Robot-scene geom pairs whose contact distance is below -tolerance at the current q."""
        if not self._scene_set:
            return []
        m, d = self.model, self.configuration.data
        mujoco.mj_collision(m, d)
        pairs = set()
        for i in range(d.ncon):
            c = d.contact[i]
            if c.dist < -self.cfg.penetration_tolerance:
                g1, g2 = int(c.geom1), int(c.geom2)
                if g1 in self._scene_set and g2 in self._robot_set:
                    pairs.add((g2, g1))
                elif g2 in self._scene_set and g1 in self._robot_set:
                    pairs.add((g1, g2))
        return sorted(pairs)

    def solve_frame(self, targets: Targets, t: int, posture_target: np.ndarray | None = None) -> np.ndarray:
        """Solve frame ``t`` starting from the current configuration; returns ``qpos (nq,)``."""
        cfg = self.cfg
        self._set_targets(targets, t)
        limits = self.limits
        if posture_target is None:
            if cfg.root_iterations:
                self._step([self.root_task], cfg.root_iterations, limits)
            self.posture.set_target(self.configuration.q)
            self.posture.set_cost(self.posture_weight)
            iterations = cfg.body_iterations
        else:
            self.posture.set_target(posture_target)
            self.posture.set_cost(1.0)
            iterations = cfg.refine_iterations
        tasks = [self.points_task, self.posture]
        self._step(tasks, iterations, limits)
        if cfg.scene_avoidance:
            pairs = self._penetrating_pairs()
            if pairs:
                self.resolved_frames += 1
                push = PenetrationTask(self.model, self._robot_set, self._scene_set, max_push=cfg.push_step, max_depth=cfg.push_max_depth)
                self._step(tasks + [push], cfg.avoidance_iterations, limits)
        return self.configuration.q.copy()

    def run(self, targets: Targets, q_init: np.ndarray, desc: str = "retarget") -> np.ndarray:
        """Solve every frame in order, warm-started; returns ``qpos (T, nq)``."""
        self.reset(q_init)
        if self.cfg.first_frame_iterations and targets.num_frames:
            self._set_targets(targets, 0)
            self._step([self.points_task, self.posture], self.cfg.first_frame_iterations, self.limits[:1])
            self.posture.set_target(self.configuration.q)
        out = np.empty((targets.num_frames, self.model.nq))
        for t in tqdm(range(targets.num_frames), desc=desc, leave=False, disable=targets.num_frames < 300):
            out[t] = self.solve_frame(targets, t)
        return out

    def refine(self, targets: Targets, qpos: np.ndarray, desc: str = "refine") -> np.ndarray:
        """Re-solve each frame from ``qpos[t]`` with a strong posture task to ``qpos[t]``:
        keeps the smoothed trajectory but pulls high-weight (planted) points back to target."""
        out = np.empty_like(qpos)
        for t in tqdm(range(targets.num_frames), desc=desc, leave=False, disable=targets.num_frames < 300):
            self.configuration.update(qpos[t])
            out[t] = self.solve_frame(targets, t, posture_target=qpos[t])
        return out


def initial_qpos(model: mujoco.MjModel, root_pos: np.ndarray, R_root: np.ndarray) -> np.ndarray:
    """``qpos0`` with the free root moved to ``root_pos (3,)`` m and rotation ``R_root (3, 3)``."""
    q = model.qpos0.copy()
    q[:3] = root_pos
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R_root).reshape(-1))
    q[3:7] = quat
    return q


def _gaussian_kernel(sigma: float) -> np.ndarray:
    r = max(1, int(np.ceil(3 * sigma)))
    x = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def smooth_series(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian low-pass of ``x (T, D)`` along time (``sigma`` in frames); the edges are padded by
    repeating the first and last frame (``np.pad`` mode ``"edge"``), so the ends are not pulled toward zero."""
    if sigma <= 0 or len(x) < 3:
        return x.copy()
    k = _gaussian_kernel(sigma)
    r = len(k) // 2
    pad = np.pad(x, ((r, r), (0, 0)), mode="edge")
    out = np.zeros_like(x, dtype=np.float64)
    for i, w in enumerate(k):
        out += w * pad[i : i + len(x)]
    return out


def smooth_qpos(qpos: np.ndarray, sigma: float) -> np.ndarray:
    """Smooth a free-root trajectory ``(T, nq)``: positions and hinge angles filtered
    directly, the WXYZ root quaternion filtered with sign continuity and renormalised."""
    q = qpos.copy()
    quat = q[:, 3:7].copy()
    for t in range(1, len(quat)):
        if np.dot(quat[t], quat[t - 1]) < 0:
            quat[t] = -quat[t]
    out = smooth_series(q, sigma)
    qs = smooth_series(quat, sigma)
    out[:, 3:7] = qs / np.linalg.norm(qs, axis=1, keepdims=True)
    return out


def qvel_from_qpos(model: mujoco.MjModel, qpos: np.ndarray, fps: float) -> np.ndarray:
    """Finite-difference velocities ``(T, nv)`` (root linear m/s in world, angular rad/s in the
    root frame, as MuJoCo's free joint; hinges rad/s); the last frame repeats the previous."""
    T = len(qpos)
    qvel = np.zeros((T, model.nv))
    for t in range(T - 1):
        mujoco.mj_differentiatePos(model, qvel[t], 1.0 / fps, qpos[t], qpos[t + 1])
    if T > 1:
        qvel[-1] = qvel[-2]
    return qvel
