"""End-to-end retargeting of a body-model motion to a robot, optionally in its scene.

Steps: human joints ``(T, 22, 3)`` (from the file, else the body model) -> scaled to the
robot (:mod:`lemo_phys.retarget.scaling`) -> contact-corrected foot targets
(:mod:`lemo_phys.retarget.contacts`) -> frame-by-frame mink IK, root/feet then whole body,
with scene avoidance (:mod:`lemo_phys.retarget.ik`) -> trajectory smoothing -> the
ZMP-feasible centre-of-mass pass (:mod:`lemo_phys.retarget.zmp_path`: pelvis and upper-body
targets shifted, IK and smoothing solved again). ``contact_aware=False, scene_aware=False,
smooth=False`` gives the plain per-frame (GMR-like) baseline on the same scaling and solver.
Metres, seconds, world z up; root quaternion WXYZ in ``qpos[:, 3:7]``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import mujoco
import numpy as np

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.errors import ConfigError, InputFileError
from lemo_phys.io.amass import AmassMotion
from lemo_phys.retarget.contacts import ContactConfig, FootTargets, contact_runs, flat_surface, plant_feet
from lemo_phys.retarget.ik import IKConfig, Retargeter, Targets, initial_qpos, qvel_from_qpos, smooth_qpos, smooth_series
from lemo_phys.retarget.robots import CONTACT_NAMES, Robot
from lemo_phys.retarget.smoothing import TrajectorySmoothingConfig, smooth_trajectory
from lemo_phys.retarget.scaling import Scaling, fit_scaling, frame_from_axes, robot_rest_points, scale_joints
from lemo_phys.retarget.world import World, build_world
from lemo_phys.retarget.zmp_path import ZmpPathConfig, zmp_path_of_qpos

log = logging.getLogger(__name__)

#: Human segment frames used for orientation targets: joint -> ((left, right), (from, to) for "up").
ORIENTATION_RULES: dict[str, tuple[tuple[str, str], tuple[str, str]]] = {
    "pelvis": (("left_hip", "right_hip"), ("pelvis", "spine1")),
    "spine1": (("left_hip", "right_hip"), ("pelvis", "spine2")),
    "spine2": (("left_shoulder", "right_shoulder"), ("spine1", "neck")),
    "spine3": (("left_shoulder", "right_shoulder"), ("spine1", "neck")),
    "neck": (("left_shoulder", "right_shoulder"), ("neck", "head")),
    "head": (("left_shoulder", "right_shoulder"), ("neck", "head")),
}


@dataclass(frozen=True)
class RetargetConfig:
    """Retargeting settings (defaults = the full contact- and scene-aware method).

    contact_aware: plant feet from the contact labels (default True).
    scene_aware: resolve robot-scene penetration in the IK (default True).
    smooth: smoothing pass after the IK (default True).
    smoother: ``"trajectory"`` (default): :func:`lemo_phys.retarget.smoothing.smooth_trajectory`,
        one least-squares problem over all frames (point jerk, the IK targets with their contact
        locks, scene and self-collision rows); ``"gaussian"``: Gaussian smoothing of ``qpos``
        (``ik.smooth_sigma``) then one foot-refinement IK step per frame.
    target_sigma: Gaussian width (frames) of the temporal smoothing of the IK targets; planted
        (locked) points keep their exact value (default 2.0; 0 = off).
    root_follow_sigma: the body follows its planted feet: every point that is not locked is
        shifted by the mean correction of the locked foot points (interpolated between
        contacts, Gaussian-smoothed with this width in frames), so the pelvis stays reachable
        from the planted feet (default 3.0; 0 = off).
    ik: solver settings; contacts: contact settings; trajectory: trajectory smoother settings.
    zmp: the ZMP-feasible centre-of-mass pass (:mod:`lemo_phys.retarget.zmp_path`; with
        ``contact_aware`` only): the pelvis and upper-body targets are shifted so the cart-table
        ZMP stays on the planted soles, and the IK is re-solved.
    """

    contact_aware: bool = True
    scene_aware: bool = True
    smooth: bool = True
    target_sigma: float = 2.0
    root_follow_sigma: float = 3.0
    ik: IKConfig = field(default_factory=IKConfig)
    contacts: ContactConfig = field(default_factory=ContactConfig)
    smoother: str = "trajectory"
    trajectory: TrajectorySmoothingConfig = field(default_factory=TrajectorySmoothingConfig)
    zmp: ZmpPathConfig = field(default_factory=ZmpPathConfig)

    def __post_init__(self) -> None:
        if self.smoother not in ("trajectory", "gaussian"):
            raise ConfigError(f"RetargetConfig.smoother must be 'trajectory' or 'gaussian', got {self.smoother!r}")

    @staticmethod
    def baseline() -> "RetargetConfig":
        """Plain per-frame IK: no contact handling, no scene handling, no smoothing."""
        ik = IKConfig(scene_avoidance=False, refine_iterations=0, smooth_sigma=0.0)
        return RetargetConfig(contact_aware=False, scene_aware=False, smooth=False, target_sigma=0.0, ik=ik, zmp=ZmpPathConfig(enabled=False))


@dataclass
class RetargetResult:
    """Output of :func:`retarget_motion`.

    qpos ``(T, nq)`` (root xyz m, root quat WXYZ, joint angles rad), qvel ``(T, nv)``,
    targets (the IK targets), free_points ``(T, K, 3)`` scaled human points before contact
    correction, contacts ``(T, C)`` with ``contact_names``, ``timings`` seconds and
    ``ik_fps`` IK frames per second (solve + refine, all passes), ``zmp`` the ZMP pass's summary
    (:meth:`lemo_phys.retarget.zmp_path.ZmpPath.summary` of the first pass, ``*_before_*``, and of
    the final trajectory, ``*_after_*``; None when the pass is off).
    """

    robot: Robot
    world: World
    fps: float
    qpos: np.ndarray
    qvel: np.ndarray
    targets: Targets
    free_points: np.ndarray
    contacts: np.ndarray
    contact_names: tuple[str, ...]
    contact_points: dict[str, str]
    scaling: Scaling
    timings: dict[str, float]
    resolved_frames: int = 0
    zmp: dict[str, float] | None = None

    @property
    def ik_fps(self) -> float:
        """IK throughput, frames per second."""
        ik = self.timings.get("ik", 0.0) + self.timings.get("refine", 0.0)
        return float(len(self.qpos) / ik) if ik > 0 else float("inf")


def human_joints(motion: AmassMotion, body=None) -> np.ndarray:
    """Canonical joints ``(T, 22, 3)`` metres of ``motion``: from the file when present,
    else computed with ``body`` (default: the motion's body model, loaded)."""
    if motion.joints is not None:
        names = tuple(motion.joint_positions_names or ())
        if names[: len(CANONICAL_JOINTS)] == CANONICAL_JOINTS:
            return np.asarray(motion.joints[:, : len(CANONICAL_JOINTS)], np.float64)
        if set(CANONICAL_JOINTS) <= set(names):
            return np.asarray(motion.joints[:, [names.index(n) for n in CANONICAL_JOINTS]], np.float64)
    from lemo_phys.body import load_body_model
    from lemo_phys.body.model import pose_motion
    from lemo_phys.io.motion import motion_params

    log.info("motion has no joint positions; computing them with the %s body model", motion.body_model)
    if body is None:
        body = load_body_model(motion.body_model or "anny")
    return pose_motion(body, motion_params(motion, body))[0][:, : len(CANONICAL_JOINTS)]


def motion_contacts(motion: AmassMotion, T: int) -> tuple[np.ndarray, tuple[str, ...]]:
    """The motion's foot-contact labels ``(T, C)`` bool and names; all False when absent."""
    if motion.contacts is not None and motion.contact_names is not None:
        return np.asarray(motion.contacts, bool), tuple(motion.contact_names)
    log.warning("motion has no contact labels: feet are not planted")
    return np.zeros((T, len(CONTACT_NAMES)), bool), CONTACT_NAMES


def _orientation_targets(robot: Robot, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation targets ``(T, K, 3, 3)`` and weights ``(K,)`` for frames with orientation > 0."""
    frames = robot.config.frames
    T, K = len(joints), len(frames)
    R = np.tile(np.eye(3), (T, K, 1, 1))
    w = np.zeros(K)
    rest = robot_rest_points(robot)
    data = mujoco.MjData(robot.model)
    mujoco.mj_kinematics(robot.model, data)
    by_human = {f.human: f.key for f in frames}
    J = {n: i for i, n in enumerate(CANONICAL_JOINTS)}
    for i, f in enumerate(frames):
        if f.orientation <= 0:
            continue
        if f.human not in ORIENTATION_RULES:
            raise ConfigError(f"{robot.config.source}: frames.{f.key}: orientation targets are supported for {sorted(ORIENTATION_RULES)}, not {f.human!r}")
        (lft, rgt), (a, b) = ORIENTATION_RULES[f.human]
        if lft not in by_human or rgt not in by_human:
            raise ConfigError(f"{robot.config.source}: frames.{f.key}: orientation needs frames mapping {lft!r} and {rgt!r}")
        R_human = frame_from_axes(joints[:, J[lft]] - joints[:, J[rgt]], joints[:, J[b]] - joints[:, J[a]])
        R_rest = frame_from_axes(rest[by_human[lft]] - rest[by_human[rgt]], np.array([0.0, 0.0, 1.0]))
        R_site = data.site(f.site).xmat.reshape(3, 3)
        R[:, i] = R_human @ (R_rest.T @ R_site)
        w[i] = f.orientation
    return R, w


def _follow_feet(free: np.ndarray, planted: np.ndarray, locked: np.ndarray, sigma: float, foot_mask: np.ndarray) -> np.ndarray:
    """Shift unlocked points ``(T, K, 3)`` by the (smoothed) mean correction of the locked ones
    (horizontal for the foot points ``foot_mask (K,)``, whose height rules stay as planted)."""
    T = len(free)
    delta = planted - free
    n = locked.sum(axis=1)
    corr = np.full((T, 3), np.nan)
    has = n > 0
    corr[has] = (delta * locked[..., None]).sum(axis=1)[has] / n[has, None]
    if not has.any():
        return planted
    t = np.arange(T)
    for d in range(3):
        corr[:, d] = np.interp(t, t[has], corr[has, d])
    corr = smooth_series(corr, sigma)
    shift = np.broadcast_to(corr[:, None, :], planted.shape).copy()
    shift[:, foot_mask, 2] = 0.0
    return np.where(locked[..., None], planted, planted + shift)


def build_targets(
    robot: Robot, joints: np.ndarray, contacts: np.ndarray, contact_names: tuple[str, ...], world: World, cfg: RetargetConfig
) -> tuple[Targets, np.ndarray, Scaling, dict[str, str]]:
    """IK targets for ``joints (T, 22, 3)``; returns (targets, free scaled points, scaling, label -> point)."""
    scaling = fit_scaling(robot, joints, floor_z=world.floor_z)
    free = scale_joints(scaling, joints)
    keys = scaling.keys
    T, K = free.shape[:2]
    weights = np.tile(np.array([f.weight for f in robot.config.frames]), (T, 1))
    R, w_rot = _orientation_targets(robot, joints)
    rot_w = np.tile(w_rot, (T, 1))
    points = free
    label_point: dict[str, str] = {}
    if cfg.contact_aware:
        surface = world.surface if cfg.scene_aware else flat_surface(world.floor_z)
        feet: FootTargets = plant_feet(free, keys, contacts, contact_names, robot, surface, cfg.contacts)
        foot_mask = np.array([k in {x for ft in robot.config.feet for x in (ft.ankle, ft.toe)} for k in keys])
        points = feet.points
        if cfg.root_follow_sigma > 0:
            points = _follow_feet(free, feet.points, feet.weight_scale > 1.0, cfg.root_follow_sigma, foot_mask)
        if cfg.target_sigma > 0:
            T_, K_ = points.shape[:2]
            smoothed = smooth_series(points.reshape(T_, -1), cfg.target_sigma).reshape(points.shape)
            locked = feet.weight_scale > 1.0
            points = np.where(locked[..., None], points, smoothed)
        weights = weights * feet.weight_scale
        label_point = feet.contact_points
        for fi, ft in enumerate(robot.config.feet):
            k = keys.index(ft.ankle)
            R[feet.flat[:, fi], k] = feet.R_ankle[feet.flat[:, fi], fi]
            rot_w[feet.flat[:, fi], k] = cfg.contacts.flat_weight
    else:
        for ft in robot.config.feet:
            for c in ft.contacts:
                label_point[c] = ft.ankle if "HEE" in c else ft.toe
    return Targets(keys, points, weights, R, rot_w), free, scaling, label_point


def _zmp_passes(robot: Robot, world: World, qpos: np.ndarray, targets: Targets, fps: float, cfg: ZmpPathConfig, solve: Callable[[Targets], np.ndarray]) -> tuple[np.ndarray, dict[str, float]]:
    """Shift the pelvis and upper-body targets (every point but the feet's ankle/toe points)
    horizontally by the ZMP pass's CoM shift and re-solve (``solve(targets) -> qpos``), ``cfg.passes``
    times (each pass asks for the shift still missing); a pass that does not lower the share of
    frames with the ZMP outside the soles is undone and ends the loop (on a short clip the
    end-of-clip accelerations can make the re-solved ZMP worse). Returns the qpos and the summary."""
    model = world.model
    root_id = model.body(robot.config.root_body).id
    foot_ids = np.array([model.body(ft.body).id for ft in robot.config.feet])
    foot_keys = {k for ft in robot.config.feet for k in (ft.ankle, ft.toe)}
    move = np.array([k not in foot_keys for k in targets.keys])
    first = zmp_path_of_qpos(model, qpos, fps, root_id, foot_ids, world.floor_z, cfg)
    shift = np.zeros((len(qpos), 2))
    path = first
    for _ in range(cfg.passes):
        if not path.outside_before.any():
            break
        trial = shift + cfg.target_gain * path.shift_m
        points = targets.points.copy()
        points[:, move, :2] += trial[:, None, :]
        q_new = solve(Targets(targets.keys, points, targets.weights, targets.rotations, targets.rot_weights))
        p_new = zmp_path_of_qpos(model, q_new, fps, root_id, foot_ids, world.floor_z, cfg)
        if p_new.outside_before.mean() >= path.outside_before.mean():
            break
        qpos, path, shift = q_new, p_new, trial
    s0, s1 = first.summary(), path.summary()
    out = {"supported_frames": s0["supported_frames"], "zmp_outside_before_ratio": s0["zmp_outside_before_ratio"],
           "zmp_outside_after_ratio": s1["zmp_outside_before_ratio"], "max_target_shift_m": float(np.linalg.norm(shift, axis=1).max())}  # fmt: skip
    log.info("ZMP pass: cart-table ZMP outside the soles in %.0f %% -> %.0f %% of supported frames (target shift up to %.1f cm)",
             100 * out["zmp_outside_before_ratio"], 100 * out["zmp_outside_after_ratio"], 100 * out["max_target_shift_m"])  # fmt: skip
    return qpos, out


def retarget_motion(
    motion: AmassMotion,
    robot: Robot,
    scene: str | Path | None = None,
    cfg: RetargetConfig = RetargetConfig(),
    world: World | None = None,
    frames: slice | None = None,
) -> RetargetResult:
    """Retarget ``motion`` to ``robot`` (in ``scene`` when given); see module doc."""
    t0 = time.perf_counter()
    joints = human_joints(motion)
    contacts, contact_names = motion_contacts(motion, len(joints))
    if frames is not None:
        joints, contacts = joints[frames], contacts[frames]
    if len(joints) < 2:
        raise InputFileError(f"motion has {len(joints)} frame(s); retargeting needs at least 2")
    if world is None:
        world = build_world(robot, scene)
    t1 = time.perf_counter()
    targets, free, scaling, label_point = build_targets(robot, joints, contacts, contact_names, world, cfg)
    t2 = time.perf_counter()
    model = world.model
    root_keys = tuple({f.key for f in robot.config.frames if f.body == robot.config.root_body} | {k for ft in robot.config.feet for k in (ft.ankle, ft.toe)})
    solver = Retargeter(
        model, targets.keys, tuple(f.site for f in robot.config.frames), root_keys, motion.fps, cfg.ik,
        posture_weight=robot.config.posture_weight, velocity_limit=robot.config.velocity_limit,
        scene_geoms=world.scene_geoms if (cfg.scene_aware and cfg.ik.scene_avoidance) else None,
        robot_geoms=world.robot_geoms,
    )
    scene_geoms = world.scene_geoms if cfg.scene_aware else np.zeros(0, int)
    site_ids = np.array([model.site(f.site).id for f in robot.config.frames])
    base_w = np.array([f.weight for f in robot.config.frames])
    ik_s, refine_s = 0.0, 0.0

    def solve(tg: Targets) -> np.ndarray:
        """IK from the first frame's root pose, then the smoothing pass."""
        nonlocal ik_s, refine_s
        ta = time.perf_counter()
        # Initial pose: the root placed so the root-body frame matches its first-frame target.
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        root_frame = next(f for f in robot.config.frames if f.body == robot.config.root_body)
        i_root = tg.keys.index(root_frame.key)
        site = data.site(root_frame.site)
        R_site0 = site.xmat.reshape(3, 3)
        R_t = tg.rotations[0, i_root] if tg.rot_weights[0, i_root] > 0 else R_site0
        R_root = R_t @ R_site0.T @ data.xmat[1].reshape(3, 3)
        p_root = tg.points[0, i_root] + R_t @ R_site0.T @ (data.xpos[1] - site.xpos)
        q = solver.run(tg, initial_qpos(model, p_root, R_root))
        tb = time.perf_counter()
        if cfg.smooth and cfg.smoother == "trajectory":
            q, _ = smooth_trajectory(model, q, site_ids, tg.points, tg.weights, tg.rotations, tg.rot_weights,
                                     world.robot_geoms, scene_geoms, cfg.trajectory, locked=tg.weights > base_w[None, :] * (1 + 1e-9))  # fmt: skip
        else:
            if cfg.smooth and cfg.ik.smooth_sigma > 0:
                q = smooth_qpos(q, cfg.ik.smooth_sigma)
            if cfg.smooth and cfg.ik.refine_iterations > 0:
                q = solver.refine(tg, q)
        ik_s += tb - ta
        refine_s += time.perf_counter() - tb
        return q

    qpos = solve(targets)
    t3, solve_s = time.perf_counter(), ik_s + refine_s
    zmp_summary = None
    if cfg.contact_aware and cfg.zmp.enabled:
        qpos, zmp_summary = _zmp_passes(robot, world, qpos, targets, float(motion.fps), cfg.zmp, solve)
    t4 = time.perf_counter()
    qvel = qvel_from_qpos(model, qpos, motion.fps)
    # "zmp": the pass's own work; its IK and smoothing re-solves are in "ik" and "refine"
    timings = {"prepare": t1 - t0, "targets": t2 - t1, "ik": ik_s, "refine": refine_s, "zmp": (t4 - t3) - (ik_s + refine_s - solve_s),
               "total": t4 - t0}  # fmt: skip
    log.info("retargeted %d frames to %s in %.2f s (IK %.0f frames/s)", len(qpos), robot.config.name, t4 - t0, len(qpos) / max(ik_s + refine_s, 1e-9))
    return RetargetResult(
        robot=robot, world=world, fps=float(motion.fps), qpos=qpos, qvel=qvel, targets=targets, free_points=free,
        contacts=contacts, contact_names=contact_names, contact_points=label_point, scaling=scaling, timings=timings,
        resolved_frames=solver.resolved_frames, zmp=zmp_summary,
    )


__all__ = ["RetargetConfig", "RetargetResult", "build_targets", "contact_runs", "human_joints", "retarget_motion"]
