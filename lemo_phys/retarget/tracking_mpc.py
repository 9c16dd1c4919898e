"""Can the robot perform the retargeted motion? Sampling MPC over its joint PD targets (MPPI, ``mujoco.rollout``).

The question of :mod:`lemo_phys.retarget.tracking` -- does the robot follow the motion in MuJoCo with
its own motors, within their torque limits, **with no force or torque on the floating root** -- but
the controller plans with MuJoCo's own contact model instead of feeding back on the root alone.

**Motors as PD servos inside MuJoCo.** In a copy of the model every motor-driven joint's actuator
becomes a position servo: joint torque ``tau = kp (u - q) - kd v`` clipped by MuJoCo to the joint's
torque limit (``actuatorfrcrange``, else the motor's; :func:`lemo_phys.retarget.tracking.motor_limits`),
gains ``kp = kp_per_limit_per_rad x limit``, ``kd = kd_s x kp`` (the nominal config). The PD target
of the nominal controller is ``u = q_ref + (tau_ff + kd v_ref) / kp`` (so the servo gives
``tau_ff + kp (q_ref - q) + kd (v_ref - v)``, the feed-forward ``tau_ff`` the reference's inverse
dynamics with friction-cone contact forces, :func:`lemo_phys.physics.tracking.reference_feedforward`,
whose root rows are **not** applied). Because the servo is part of the model, the rollouts are
closed-loop PD with the real saturation (``mujoco.rollout`` takes open-loop controls only), and the
executed torques never exceed the limits. The integrator is ``implicitfast`` (the servo's damping
integrated implicitly: G1's MJCF has no joint armature or damping).

**MPC** (every ``replan_every_frames`` frames): the decision variables are offsets ``delta`` (rad) on
the PD targets of the ``offset_joints`` at ``knots`` knots over ``horizon_s`` (linear interpolation per
physics step). ``samples`` perturbations (Gaussian, ``sigma_offset_rad``; sample 0 is the plan itself,
sample 1 no offset at all)
are rolled out from the simulated state (``mujoco.rollout``, ``threads`` threads), costed, and the
plan moves to their exponentially weighted mean (MPPI, temperature ``temperature`` x the costs'
spread), ``iterations`` rounds per replan; the plan is warm-started from the previous one shifted by
the elapsed time. Cost per rollout, mean over the horizon's frame boundaries (near the clip's end
only those within the clip, unless ``cost_past_end``; :func:`horizon_frames`):

* ``w_joint`` mean squared joint-angle error of the motor-driven joints (rad^2);
* ``w_root`` squared root position error (m^2) + ``w_com`` squared horizontal centre-of-mass error (m^2);
* ``w_upright`` squared torso tilt beyond the reference's (rad^2) + ``w_root_rot`` squared root
  orientation error (rad^2) + ``w_root_vel`` squared root linear velocity error ((m/s)^2);
* ``w_foot`` foot-contact consistency: squared position error (m^2) of each foot that is in contact
  in the reference (a collision geom of it within ``foot_contact_m`` of the floor or a scene geom),
  so planted feet neither slide nor lift, + ``w_foot_rot`` their squared orientation error (rad^2);
* ``w_torque`` torque-limit proximity: mean over motors of ``max(0, |tau| / limit - torque_margin)^2``
  with ``tau`` the servo's requested torque at the frame boundary;
* ``w_offset`` mean squared offset / sigma;
* ``w_capture`` balance: squared distance (m^2) by which the capture point ``c_xy + v_xy / omega``
  lies outside the support polygon shrunk by ``capture_margin_m`` (the convex hull of the foot
  geoms within ``support_tol_m`` of the floor; :mod:`lemo_phys.retarget.tracking_support`), so a
  rollout that keeps the robot able to stop beats one that follows a reference whose zero-moment
  point leaves the feet.

The sampling noise follows the reference: ``sigma_offset_rad`` while the reference moves, scaled
down to ``static_sigma_fraction`` of it when the reference's retarget sites move slower than
``static_speed_m_per_s`` over the horizon (linear in between), so a standing clip is not pushed around.

**Root drift feedback** (``kp_root_xy_per_s2``, ``kd_root_xy_per_s``; 0 = off): at each replan the
root's horizontal position and velocity error against the reference give a horizontal force on the
root, ``F_xy = mass (kp e_xy + kd de_xy)``, produced through the legs of the feet in contact now
(the PD tracker's stance-leg map, :class:`lemo_phys.physics.tracking_balance.StanceLegs`: joint
torques ``-B^T A^-T F`` shared by the feet in proportion to their contact force; no force acts on
the root itself). The torques enter the PD targets as ``tau / kp`` over the replan interval, in the
executed step and in the first interval of every rollout (after it the rollouts see the nominal
targets, as the feedback is recomputed at the next replan). Off by default: on the tuning walks it
made the robot run ahead of the reference and be lost more often than without it (``docs/retarget.md``,
round 7).

A rollout whose robot falls (pelvis below ``fall_height_fraction`` of the reference's) costs
``fall_cost`` more. The executed step applies the plan's first replan interval. Saturation is
counted per physics step from the requested (unclipped) servo torque, as in the PD tracker, so the
two controllers' numbers compare. The result is a :class:`~lemo_phys.retarget.tracking.RobotTrackingResult`
(same fields, verdict and ``robot_tracked.npz``).

World z up, metres, seconds, radians, newtons.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import asdict, dataclass, field, replace

import mujoco
import mujoco.rollout
import numpy as np

from lemo_phys.errors import ConfigError
from lemo_phys.physics.tracking import body_tilt_deg, contact_force_on_body, fall_reason
from lemo_phys.physics.tracking_balance import StanceLegs
from lemo_phys.retarget.tracking_support import FootSupport, capture_point_m, support_margin_m
from lemo_phys.retarget.tracking_result import (
    SCALAR_JOINTS, RobotTrackingConfig, RobotTrackingResult, check_robot_inputs, motor_limits, named_ids, torso_body_id, tracking_setup,
)

log = logging.getLogger(__name__)

#: joints (name substrings) whose PD targets the MPC offsets by default: legs and waist move the
#: centre of mass through the contacts; arms and head are left to the nominal servo
DEFAULT_OFFSET_JOINTS: tuple[str, ...] = ("hip", "knee", "ankle", "waist")


@dataclass(frozen=True)
class RobotMpcConfig:
    """Options of :func:`track_robot_mpc` (units in the names; defaults chosen on the tuning
    motions of ``scripts/bench_robot_tracking.py``, ``docs/retarget.md``).

    Attributes:
        nominal: the servo gains (``kp_per_limit_per_rad``, ``default_kp_n_m_per_rad``, ``kd_s``),
            feed-forward and contact-QP options, physics step, fall rules and verdict limits
            (``judge`` included) of :class:`~lemo_phys.retarget.tracking.RobotTrackingConfig`;
            its ``balance`` options are not used.
        horizon_s: planning horizon, s (default 0.6: 0.3 kept no tuning walk up, 0.6 two of four).
        knots: knots of the offset spline over the horizon (>= 2; default 3).
        samples: rollouts per MPPI iteration, sample 0 the current plan (default 16).
        iterations: MPPI iterations per replan (default 1).
        replan_every_frames: replan every this many frames (default 1).
        temperature: MPPI temperature, times the standard deviation of the samples' costs (0.3).
        offset_joints: name substrings (case-insensitive) of the joints whose PD targets get
            offsets (default legs and waist); () = every motor-driven joint.
        sigma_offset_rad: sampling std of the offsets, rad (default 0.1).
        w_joint: weight of the mean squared joint error, 1/rad^2 (default 10).
        w_root: weight of the squared root position error, 1/m^2 (default 1000).
        w_com: weight of the squared horizontal centre-of-mass error, 1/m^2 (default 1000).
        w_upright: weight of the squared torso tilt beyond the reference's, 1/rad^2 (default 100).
        w_root_rot: weight of the squared root orientation error, 1/rad^2 (default 10).
        w_root_vel: weight of the squared root linear velocity error, (s/m)^2 (default 100).
        w_foot: weight of the squared position error of the reference's contact feet, 1/m^2
            (default 300; a much larger weight keeps each planted foot at the reference's even
            when the body lags, so a lagging walk cannot step back under itself; the choice is
            measured in ``docs/retarget.md``, round 6).
        w_foot_rot: weight of the squared orientation error of the reference's contact feet,
            1/rad^2 (default 100).
        foot_contact_m: a reference foot is in contact when one of its collision geoms is within
            this of the floor or a scene geom, m (default 0.03).
        w_torque: weight of the torque-limit proximity term (default 10).
        torque_margin: share of the limit above which the proximity term counts (default 0.8).
        w_offset: weight of the mean squared offset / sigma (default 1: an offset must buy tracking;
            smaller weights let the plan drift on standing clips).
        fall_cost: added to a rollout whose pelvis drops below the fall height (default 1000).
        w_capture: weight of the squared capture-point distance outside the support polygon, 1/m^2
            (default 0: off).
        capture_margin_m: the capture point should stay this far inside the support polygon, m (0).
        support_tol_m: a foot geom supports when its lowest point is within this of the floor, m (0.01).
        static_sigma_fraction: share of ``sigma_offset_rad`` used while the reference stands still
            (default 0.25; 1: no schedule).
        static_speed_m_per_s: the reference counts as moving (full sigma) from this mean retarget-site
            speed over the horizon on, m/s (default 0.3).
        kp_root_xy_per_s2: root drift feedback stiffness on the root's horizontal position error,
            1/s^2 (the force per kg of robot per m of error; default 0: off, see the module doc).
        kd_root_xy_per_s: root drift feedback damping on the root's horizontal velocity error,
            1/s (default 0: off).
        cost_past_end: near the clip's end, where the horizon reaches past the last frame, cost
            those frames against the last frame held (its pose, its root velocity, its contacts;
            True, the default), or cost only the horizon's frames within the clip (False;
            compared in ``docs/retarget.md``, round 6).
        threads: rollout threads (default 2).
        seed: sampling seed (default 0).
    """

    nominal: RobotTrackingConfig = field(default_factory=RobotTrackingConfig)
    horizon_s: float = 0.6
    knots: int = 3
    samples: int = 16
    iterations: int = 1
    replan_every_frames: int = 1
    temperature: float = 0.3
    offset_joints: tuple[str, ...] = DEFAULT_OFFSET_JOINTS
    sigma_offset_rad: float = 0.1
    w_joint: float = 10.0
    w_root: float = 1000.0
    w_com: float = 1000.0
    w_upright: float = 100.0
    w_root_rot: float = 10.0
    w_root_vel: float = 100.0
    w_foot: float = 300.0
    w_foot_rot: float = 100.0
    foot_contact_m: float = 0.03
    w_torque: float = 10.0
    torque_margin: float = 0.8
    w_offset: float = 1.0
    fall_cost: float = 1000.0
    w_capture: float = 0.0
    capture_margin_m: float = 0.0
    support_tol_m: float = 0.01
    static_sigma_fraction: float = 0.25
    static_speed_m_per_s: float = 0.3
    kp_root_xy_per_s2: float = 0.0
    kd_root_xy_per_s: float = 0.0
    cost_past_end: bool = True
    threads: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("horizon_s", "temperature", "sigma_offset_rad", "w_joint", "w_root", "w_com", "w_upright", "w_root_rot", "w_root_vel", "w_foot", "w_foot_rot",
                     "foot_contact_m", "w_torque", "torque_margin", "w_offset", "fall_cost", "w_capture", "capture_margin_m", "support_tol_m",
                     "static_sigma_fraction", "static_speed_m_per_s", "kp_root_xy_per_s2", "kd_root_xy_per_s"):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"RobotMpcConfig.{name} must be a finite number >= 0, got {v!r}")
        if not isinstance(self.cost_past_end, bool):
            raise ConfigError(f"RobotMpcConfig.cost_past_end must be a bool, got {self.cost_past_end!r}")
        if self.horizon_s <= 0:
            raise ConfigError(f"RobotMpcConfig.horizon_s must be > 0, got {self.horizon_s}")
        for name, lo in (("knots", 2), ("samples", 1), ("iterations", 0), ("replan_every_frames", 1), ("threads", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(f"RobotMpcConfig.{name} must be an integer >= {lo}, got {v!r}")

    def to_json(self) -> dict[str, object]:
        d = asdict(self)
        d["offset_joints"] = list(self.offset_joints)
        d["nominal"] = self.nominal.to_json()
        d["controller"] = "mpc"
        return d


def default_config() -> RobotMpcConfig:
    """The defaults (see :class:`RobotMpcConfig`)."""
    return RobotMpcConfig()


@dataclass
class RobotMpcResult(RobotTrackingResult):
    """:class:`~lemo_phys.retarget.tracking.RobotTrackingResult` of :func:`track_robot_mpc` plus the
    MPC's bookkeeping (``config`` is the nominal config, ``mpc_config`` the MPC's).

    Attributes:
        mpc_config: the MPC configuration.
        rollouts: rollouts run in all.
        plan_seconds: wall time spent planning (rollouts and costs), s.
    """

    mpc_config: RobotMpcConfig = field(default_factory=RobotMpcConfig, repr=False)
    rollouts: int = 0
    plan_seconds: float = 0.0

    @property
    def controller(self) -> str:
        return "mpc"

    def summary(self) -> dict[str, float | int | bool | str | None]:
        s = super().summary()
        s.update({"rollouts": self.rollouts, "plan_seconds": self.plan_seconds})
        return s

    def config_json(self) -> dict[str, object]:
        return self.mpc_config.to_json()


def servo_model(model: mujoco.MjModel, kp_n_m_per_rad: np.ndarray, kd_n_m_s_per_rad: np.ndarray, limit_n_m: np.ndarray,
                dofs: np.ndarray) -> tuple[mujoco.MjModel, np.ndarray]:  # fmt: skip
    """A copy of ``model`` whose actuators on the joints of ``dofs`` are PD position servos.

    Each such actuator (joint transmission, gear ``g``) gets ``force = (kp / g) u - (kp / g^2)(g q)
    - (kd / g^2)(g v)`` clipped to ``+-limit / g`` (joint torque ``kp (u - q) - kd v`` within
    ``+-limit``), no control range, no activation dynamics. Returns the model and ``(len(dofs),)``
    the actuator index of each dof (-1: no actuator; such a joint is left passive).
    """
    m = copy.deepcopy(model)
    act_of = np.full(len(dofs), -1, dtype=int)
    dof_index = {int(d): i for i, d in enumerate(dofs)}
    for a in range(m.nu):
        if int(m.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        i = dof_index.get(int(m.jnt_dofadr[int(m.actuator_trnid[a, 0])]))
        if i is None or act_of[i] >= 0:
            m.actuator_gainprm[a, :] = 0.0  # a second motor on the joint, or one on an undriven joint: off
            m.actuator_biasprm[a, :] = 0.0
            continue
        g = float(m.actuator_gear[a, 0]) or 1.0
        act_of[i] = a
        m.actuator_dyntype[a] = int(mujoco.mjtDyn.mjDYN_NONE)
        m.actuator_gaintype[a] = int(mujoco.mjtGain.mjGAIN_FIXED)
        m.actuator_biastype[a] = int(mujoco.mjtBias.mjBIAS_AFFINE)
        m.actuator_gainprm[a, :] = 0.0
        m.actuator_biasprm[a, :] = 0.0
        m.actuator_gainprm[a, 0] = kp_n_m_per_rad[i] / g
        m.actuator_biasprm[a, 1] = -kp_n_m_per_rad[i] / g**2
        m.actuator_biasprm[a, 2] = -kd_n_m_s_per_rad[i] / g**2
        m.actuator_ctrllimited[a] = 0
        lim = float(limit_n_m[i])
        m.actuator_forcelimited[a] = 1 if math.isfinite(lim) else 0
        if math.isfinite(lim):
            m.actuator_forcerange[a] = (-lim / abs(g), lim / abs(g))
    m.opt.integrator = int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
    return m, act_of


def servo_saturation(q_rad: np.ndarray, v_rad_per_s: np.ndarray, u_rad: np.ndarray, kp_n_m_per_rad: np.ndarray,
                     kd_n_m_s_per_rad: np.ndarray, limit_n_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The servo's requested joint torque ``kp (u - q) - kd v`` (N m) and whether it exceeds the
    limit (the torque MuJoCo applies is then the limit), elementwise over joints (any leading shape)."""
    tau = kp_n_m_per_rad * (u_rad - q_rad) - kd_n_m_s_per_rad * v_rad_per_s
    return tau, np.abs(tau) > limit_n_m


def horizon_frames(frames_h: np.ndarray, k0: int, substeps: int, n_frames: int, past_end: bool) -> tuple[np.ndarray, np.ndarray]:
    """The rollout steps the MPC costs and the reference frame each is compared with.

    ``frames_h`` are the rollout steps (0-based, within the horizon) that end on a frame boundary,
    ``k0`` the physics step the rollouts start at, ``substeps`` physics steps per frame. Step ``h``
    lands on frame ``(k0 + h + 1) // substeps``. With ``past_end`` the steps landing past the last
    frame stay, compared with the last frame; without it they are dropped (never all of them while
    ``k0 <= (n_frames - 2) substeps``: the first boundary lands on a frame of the clip).
    Returns ``(steps, frames)``, both ``(F,)`` int.
    """
    t_land = (k0 + np.asarray(frames_h) + 1) // substeps
    keep = np.ones(len(t_land), bool) if past_end else t_land <= n_frames - 1
    return np.asarray(frames_h)[keep], np.minimum(t_land[keep], n_frames - 1)


def root_drift_torques(legs: StanceLegs, m: mujoco.MjModel, d: mujoco.MjData, e_xy_m: np.ndarray, de_xy_m_per_s: np.ndarray, mass_kg: float,
                       kp_per_s2: float, kd_per_s: float, n_motor: int) -> np.ndarray:  # fmt: skip
    """``(n_motor,)`` motor torques (N m, in the order of ``legs``' actuated dofs) by which the feet in
    contact now push the root with the horizontal force ``mass (kp e_xy + kd de_xy)`` (N; ``e_xy``
    the reference's root position minus the robot's, m, ``de_xy`` the same for the velocity, m/s);
    zeros when no foot touches. ``d`` must hold the contacts and the kinematics (with ``mj_comPos``)
    of the current state."""
    tau = np.zeros(n_motor)
    stance = legs.gains(m, d, columns=True)
    if not stance:
        return tau
    wrench = np.zeros(6)
    wrench[:2] = mass_kg * (kp_per_s2 * np.asarray(e_xy_m, float) + kd_per_s * np.asarray(de_xy_m_per_s, float))
    for cols, G in stance:
        tau[cols] += G @ wrench
    return tau


def _quat_angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternions (..., 4) wxyz, rad."""
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(qa * qb, axis=-1)), 0.0, 1.0))


def _foot_contacts(m: mujoco.MjModel, qpos: np.ndarray, feet: np.ndarray, env_geom: np.ndarray, tol_m: float) -> np.ndarray:
    """``(T, F)`` bool: the reference foot is in contact, i.e. one of its collision geoms (or its
    child bodies', the toes) is within ``tol_m`` of an environment geom (``mj_geomDistance``;
    the reference's feet hover a few millimetres above the floor, so exact contacts miss them)."""
    d = mujoco.MjData(m)
    T = qpos.shape[0]
    out = np.zeros((T, len(feet)), dtype=bool)
    env = np.flatnonzero(np.asarray(env_geom, dtype=bool) & ((m.geom_contype != 0) | (m.geom_conaffinity != 0)))
    plane = env[m.geom_type[env] == int(mujoco.mjtGeom.mjGEOM_PLANE)]
    other = env[m.geom_type[env] != int(mujoco.mjtGeom.mjGEOM_PLANE)]
    foot_geoms = []
    for fb in feet:
        bodies = {int(fb)} | {int(b) for b in np.flatnonzero(m.body_parentid == fb)}
        foot_geoms.append([g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in bodies and (m.geom_contype[g] or m.geom_conaffinity[g])])
    fromto = np.zeros(6)
    d.qpos[:] = m.qpos0
    mujoco.mj_kinematics(m, d)
    env_pos, env_r = d.geom_xpos[other].copy(), m.geom_rbound[other]
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        for f, gs in enumerate(foot_geoms):
            for g in gs:
                near = other[np.linalg.norm(env_pos - d.geom_xpos[g], axis=1) <= env_r + m.geom_rbound[g] + tol_m]
                for e in np.concatenate([plane, near]):
                    if mujoco.mj_geomDistance(m, d, int(g), int(e), tol_m, fromto) < tol_m:
                        out[t, f] = True
                        break
                if out[t, f]:
                    break
    return out


def track_robot_mpc(model: mujoco.MjModel, qpos: np.ndarray, fps: float, site_names: tuple[str, ...] = (), floor_z_m: float = 0.0,
                    config: RobotMpcConfig | None = None, foot_bodies: tuple[str, ...] = ()) -> RobotMpcResult:  # fmt: skip
    """Track the retargeted ``qpos`` with the robot's own motors, planned by sampling MPC (module doc).

    Args:
        model: the robot-in-scene model (``World.model``; robot first, free root joint first,
            scene geoms named ``scene/...`` and ``floor``); not modified (a copy is stepped).
        qpos: ``(T >= 3, model.nq)`` reference (root xyz, root quaternion WXYZ, joint angles).
        fps: frames per second of ``qpos``.
        site_names: sites whose position error is measured (the retarget sites); none: the
            robot's body origins.
        floor_z_m: floor height, m.
        config: :class:`RobotMpcConfig`; None = :func:`default_config`.
        foot_bodies: the feet (robot YAML ``feet``) of the foot-contact term; none: no such term.

    Raises:
        InputError: bad shapes, non-finite values, bad fps, a site or foot not in the model.
    """
    mc = config if config is not None else default_config()
    cfg = mc.nominal
    qpos = check_robot_inputs(model, qpos, fps)
    t_start = time.perf_counter()
    tcfg = cfg.control_config()
    T = qpos.shape[0]

    setup = tracking_setup(model, qpos, fps, cfg)
    m0, S, info, v_ref, tau_ff = setup.model, setup.substeps, setup.info, setup.v_ref, setup.tau_ff

    dofs, motor, limit = motor_limits(m0)
    md = dofs[motor]
    lim = limit[motor]
    kp = np.where(np.isfinite(lim), cfg.kp_per_limit_per_rad * lim, cfg.default_kp_n_m_per_rad)
    kd = cfg.kd_s * kp
    m, act_of = servo_model(m0, kp, kd, lim, md)
    if (act_of < 0).any():
        names = [m.joint(int(m.dof_jntid[d])).name for d in md[act_of < 0]]
        log.warning("MPC robot tracking: motor-driven joints without an actuator are left passive: %s", names)
    acts = act_of[act_of >= 0]
    ctl = act_of >= 0  # motor joints with a servo
    jq = np.array([int(m.jnt_qposadr[int(m.dof_jntid[d])]) for d in md], dtype=int)  # qpos index of each motor joint
    jdof = md
    J_all = len(dofs)

    # nominal PD targets per physics step (linear between frames), (n_steps + H, J)
    H = max(1, int(round(mc.horizon_s * fps * S)))
    n_steps = (T - 1) * S
    kk = np.arange(n_steps + H)
    tf = np.minimum(kk // S, T - 2)
    alpha = np.where(kk < n_steps, ((kk % S) + 1) / S, 1.0)[:, None]
    q_j = qpos[:, jq]
    u_frame = q_j + (tau_ff[:, jdof] + kd * v_ref[:, jdof]) / kp
    u_step = (1.0 - alpha) * u_frame[tf] + alpha * u_frame[tf + 1]

    # offsets: which motor joints, knot interpolation over the horizon
    names_md = [m.joint(int(m.dof_jntid[d])).name for d in md]
    pats = [p.lower() for p in mc.offset_joints]
    off = np.array([ctl[i] and (not pats or any(p in n.lower() for p in pats)) for i, n in enumerate(names_md)], dtype=bool)
    off_idx = np.flatnonzero(off)
    nz, K = len(off_idx), mc.knots
    knot_t = np.linspace(0.0, H - 1, K)
    Wk = np.zeros((H, K))
    for h in range(H):
        j = min(int(np.searchsorted(knot_t, h, side="right")) - 1, K - 2)
        a = (h - knot_t[j]) / (knot_t[j + 1] - knot_t[j])
        Wk[h, j], Wk[h, j + 1] = 1.0 - a, a

    # the reference at frame boundaries: root, CoM, torso tilt, feet, sites
    root = int(m.jnt_bodyid[0])
    torso = torso_body_id(m, cfg.torso_body, root)
    sites = named_ids(m, site_names, "site")
    feet = named_ids(m, foot_bodies, "body")
    bodies = np.arange(1, m.nbody)[m.body_rootid[1:] == root]

    def points(d: mujoco.MjData) -> np.ndarray:
        return d.site_xpos[sites] if len(sites) else d.xpos[bodies]

    d_k = mujoco.MjData(m)
    ref_pts, ref_h, ref_tilt = [], np.empty(T), np.empty(T)
    ref_com, ref_feet, ref_feet_quat = np.empty((T, 3)), np.empty((T, len(feet), 3)), np.empty((T, len(feet), 4))
    for t in range(T):
        d_k.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d_k)
        mujoco.mj_comPos(m, d_k)
        ref_pts.append(points(d_k).copy())
        ref_h[t] = d_k.xpos[root, 2] - floor_z_m
        ref_tilt[t] = body_tilt_deg(d_k, torso)
        ref_com[t] = d_k.subtree_com[root]
        ref_feet[t] = d_k.xpos[feet]
        ref_feet_quat[t] = d_k.xquat[feet]
    ref_pts_arr = np.array(ref_pts)
    site_speed = np.zeros(T)
    site_speed[1:] = np.linalg.norm(np.diff(ref_pts_arr, axis=0), axis=2).mean(axis=1) * fps
    site_speed[0] = site_speed[1] if T > 1 else 0.0
    support = FootSupport(m, feet, mc.support_tol_m) if (len(feet) and mc.w_capture > 0) else None
    gravity = float(np.linalg.norm(m.opt.gravity)) or 9.81
    in_contact = _foot_contacts(m, qpos, feet, info.env_geom, mc.foot_contact_m) if len(feet) else np.zeros((T, 0), bool)

    frames_h = np.arange(S - 1, H, S)  # rollout steps that end on a frame boundary
    if not len(frames_h):
        frames_h = np.array([H - 1])
    sspec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    cspec = int(mujoco.mjtState.mjSTATE_CTRL)
    nstate = mujoco.mj_stateSize(m, sspec)
    iq, iv = 1, 1 + m.nq
    N = mc.samples
    rng = np.random.default_rng(mc.seed)
    datas = [mujoco.MjData(m) for _ in range(mc.threads)]
    sigma = mc.sigma_offset_rad
    kp_c, kd_c, lim_c = kp[ctl], kd[ctl], lim[ctl]
    drift = mc.kp_root_xy_per_s2 > 0 or mc.kd_root_xy_per_s > 0
    legs = StanceLegs(m, info.env_geom, foot_bodies, actuated_dofs=md) if (drift and len(feet)) else None

    def costs(states: np.ndarray, ctrl: np.ndarray, z_knots: np.ndarray, k0: int, com0: np.ndarray) -> np.ndarray:
        """Cost per rollout (module doc); ``com0`` the CoM at the rollouts' start."""
        n = states.shape[0]
        fh, tfr = horizon_frames(frames_h, k0, S, T, mc.cost_past_end)
        F = len(fh)
        q = states[:, fh, iq : iq + m.nq]  # (n, F, nq)
        v = states[:, fh, iv : iv + m.nv]
        c = mc.w_joint * np.mean((q[:, :, jq] - qpos[tfr][None][:, :, jq]) ** 2, axis=2).mean(axis=1)
        c += mc.w_root * np.sum((q[:, :, :3] - qpos[tfr, :3][None]) ** 2, axis=2).mean(axis=1)
        c += mc.w_root_rot * (_quat_angle(q[:, :, 3:7], qpos[tfr, 3:7][None]) ** 2).mean(axis=1)
        c += mc.w_root_vel * np.sum((v[:, :, :3] - v_ref[tfr, :3][None]) ** 2, axis=2).mean(axis=1)
        tau, _ = servo_saturation(q[:, :, jq[ctl]], v[:, :, jdof[ctl]], ctrl[:, fh], kp_c, kd_c, lim_c)
        prox = np.maximum(0.0, np.abs(tau) / np.where(np.isfinite(lim_c), lim_c, np.inf) - mc.torque_margin)
        c += mc.w_torque * np.mean(prox**2, axis=2).mean(axis=1)
        extra = np.zeros(n)
        for i in range(n):
            acc = 0.0
            com_prev = com0
            for f in range(F):
                qi = q[i, f]
                if not np.all(np.isfinite(qi)):
                    acc = np.inf
                    break
                t_ = tfr[f]
                d_k.qpos[:] = qi
                mujoco.mj_kinematics(m, d_k)
                mujoco.mj_comPos(m, d_k)
                acc += mc.w_com * float(np.sum((d_k.subtree_com[root, :2] - ref_com[t_, :2]) ** 2))
                if support is not None:
                    com = d_k.subtree_com[root].copy()
                    dt = (fh[f] + 1 - (fh[f - 1] + 1 if f else 0)) * m.opt.timestep
                    xi = capture_point_m(com, (com - com_prev) / dt, floor_z_m, gravity)
                    com_prev = com
                    pts = support.points(d_k, floor_z_m)
                    if len(pts):
                        out_m = max(0.0, mc.capture_margin_m - support_margin_m(xi, pts))
                        acc += mc.w_capture * out_m**2
                dtilt = max(0.0, math.radians(body_tilt_deg(d_k, torso) - ref_tilt[t_]))
                acc += mc.w_upright * dtilt**2
                if len(feet) and in_contact[t_].any():
                    fe = np.sum((d_k.xpos[feet] - ref_feet[t_]) ** 2, axis=1)
                    acc += mc.w_foot * float(fe[in_contact[t_]].sum())
                    if mc.w_foot_rot > 0:
                        fa = _quat_angle(d_k.xquat[feet], ref_feet_quat[t_]) ** 2
                        acc += mc.w_foot_rot * float(fa[in_contact[t_]].sum())
                if d_k.xpos[root, 2] - floor_z_m < cfg.fall_height_fraction * ref_h[t_]:
                    acc += mc.fall_cost
            extra[i] = acc / F
        c = c + extra
        if nz:
            c += mc.w_offset * np.mean((z_knots / max(sigma, 1e-12)) ** 2, axis=(1, 2))
        return np.where(np.isfinite(c), c, np.inf)

    # recording (as the PD tracker)
    q_out = np.full((T, m.nq), np.nan)
    site_err, joint_err = np.full(T, np.nan), np.full(T, np.nan)
    height, tilt = np.full(T, np.nan), np.full(T, np.nan)
    tq_out, sat_out, fc_out = np.full((T, J_all), np.nan), np.full((T, J_all), np.nan), np.full((T, 3), np.nan)
    fall_frame: int | None = None
    why: str | None = None

    def record(k: int, d: mujoco.MjData) -> str | None:
        q_out[k] = d.qpos
        site_err[k] = float(np.linalg.norm(points(d) - ref_pts[k], axis=1).mean())
        joint_err[k] = float(np.abs(d.qpos[jq] - qpos[k, jq]).mean()) if len(jq) else 0.0
        height[k] = d.xpos[root, 2] - floor_z_m
        tilt[k] = body_tilt_deg(d, torso)
        return fall_reason(bool(np.all(np.isfinite(d.qpos))), height[k], ref_h[k], tilt[k], ref_tilt[k], site_err[k], tcfg)

    data = mujoco.MjData(m)
    data.qpos[:] = qpos[0]
    data.qvel[:] = v_ref[0]
    mujoco.mj_forward(m, data)
    record(0, data)
    plan = np.zeros((K, nz))
    state0 = np.empty(nstate)
    ctrl0 = np.zeros(m.nu)
    n_roll, plan_s = 0, 0.0
    exec_u = u_step[:H].copy()
    exec_k0 = 0
    R = mc.replan_every_frames
    with mujoco.rollout.Rollout(nthread=mc.threads) as roller:
        for t in range(T - 1):
            k0 = t * S
            if t % R == 0:
                tp = time.perf_counter()
                u_nom = u_step[k0 : k0 + H].copy()  # (H, J) over motor joints
                if legs is not None:  # root drift feedback over the replan interval (module doc)
                    mujoco.mj_comPos(m, data)
                    tau_d = root_drift_torques(legs, m, data, qpos[t, :2] - data.qpos[:2], v_ref[t, :2] - data.qvel[:2], info.mass_kg,
                                               mc.kp_root_xy_per_s2, mc.kd_root_xy_per_s, len(md))  # fmt: skip
                    u_nom[: R * S] += tau_d / kp
                if support is not None:
                    mujoco.mj_comPos(m, data)
                    com0 = data.subtree_com[root].copy()
                else:
                    com0 = np.zeros(3)
                moving = float(site_speed[t : min(T, t + 1 + int(round(mc.horizon_s * fps)))].max())
                sig_t = sigma * min(1.0, mc.static_sigma_fraction + (1.0 - mc.static_sigma_fraction) * moving / max(mc.static_speed_m_per_s, 1e-9))
                for _ in range(mc.iterations if nz else 0):
                    eps = rng.standard_normal((N, K, nz)) * sig_t
                    eps[0] = 0.0
                    if N > 1:
                        eps[1] = -plan  # the nominal servo targets (no offset)
                    z_knots = plan[None] + eps
                    u = np.repeat(u_nom[None], N, axis=0)
                    u[:, :, off_idx] += np.einsum("hk,nkz->nhz", Wk, z_knots)
                    ctrl = np.repeat(ctrl0[None, None], N, axis=0).repeat(H, axis=1)
                    ctrl[:, :, acts] = u[:, :, ctl]
                    mujoco.mj_getState(m, data, state0, sspec)
                    st, _ = roller.rollout(m, datas, np.tile(state0, (N, 1)), ctrl, control_spec=cspec, nstep=H,
                                           initial_warmstart=np.tile(data.qacc_warmstart, (N, 1)))  # fmt: skip
                    n_roll += N
                    c = costs(st, u[:, :, ctl], z_knots, k0, com0)
                    fin = np.isfinite(c)
                    if not fin.any():
                        break
                    cf = c[fin]
                    lam = max(mc.temperature * float(np.std(cf)), 1e-12)
                    w = np.exp(-(cf - cf.min()) / lam)
                    w /= w.sum()
                    plan = np.einsum("n,nkz->kz", w, z_knots[fin])
                exec_u = u_nom.copy()
                if nz:
                    exec_u[:, off_idx] += Wk @ plan
                exec_k0 = k0
                # shift the plan to the next replan time (the last knot held)
                new_t = knot_t + R * S
                if nz:
                    plan = np.stack([np.interp(new_t, knot_t, plan[:, j]) for j in range(nz)], axis=1)
                plan_s += time.perf_counter() - tp
            acc_tq, acc_sat, acc_fc = np.zeros(len(md)), np.zeros(len(md)), np.zeros(3)
            for s in range(S):
                h = k0 + s - exec_k0
                u = exec_u[h] if h < H else u_step[k0 + s]
                data.ctrl[acts] = u[ctl]
                _, sat = servo_saturation(data.qpos[jq], data.qvel[jdof], u, kp, kd, lim)
                mujoco.mj_step(m, data)
                contact_force_on_body(m, data, info, acc_fc)
                acc_tq += data.qfrc_actuator[jdof]
                acc_sat += sat & ctl
            tq_out[t, motor], sat_out[t, motor], fc_out[t] = acc_tq / S, acc_sat / S, acc_fc / S
            tq_out[t, ~motor], sat_out[t, ~motor] = 0.0, 0.0
            mujoco.mj_kinematics(m, data)
            reason = record(t + 1, data)
            if reason is not None and fall_frame is None:
                fall_frame, why = t + 1, reason
                if cfg.stop_on_fall:
                    break
    if fall_frame is None or not cfg.stop_on_fall:
        tq_out[T - 1], sat_out[T - 1], fc_out[T - 1] = tq_out[T - 2], sat_out[T - 2], fc_out[T - 2]
    if fall_frame is not None and cfg.stop_on_fall:
        for arr in (q_out, site_err, joint_err, height, tilt):
            arr[fall_frame + 1 :] = np.nan
    seconds = time.perf_counter() - t_start
    names = tuple(m.joint(j).name for j in range(m.njnt) if int(m.jnt_type[j]) in SCALAR_JOINTS)
    weight = info.mass_kg * info.gravity_m_per_s2
    res = RobotMpcResult(
        qpos=q_out, reference_qpos=qpos.copy(), joint_names=names, motor_joints=motor, joint_error_rad=joint_err,
        site_names=tuple(site_names), site_error_m=site_err, torques_n_m=tq_out, torque_limit_n_m=limit, saturation=sat_out,
        contact_force_n=fc_out, unsupplied_root_force_m_g=np.linalg.norm(tau_ff[:, :3], axis=1) / weight, root_height_m=height,
        torso_tilt_deg=tilt, fall_frame=fall_frame, time_to_fall_s=None if fall_frame is None else fall_frame / float(fps),
        fall_reason=why, mass_kg=info.mass_kg, fps=float(fps), seconds=seconds, n_substeps=S, config=cfg, demand=setup.demand,
        mpc_config=mc, rollouts=n_roll, plan_seconds=plan_s,
    )  # fmt: skip
    s = res.summary()
    log.info("MPC robot tracking of %d frames (%d steps/frame, %d rollouts) in %.2f s: %s, mean site error %.1f cm, saturated frames %.0f %%",
             T, S, n_roll, seconds, f"fell at {res.time_to_fall_s:.2f} s ({why})" if res.fell else "no fall",
             100 * float(s["mean_site_error_m"] or 0), 100 * float(s["saturated_frames_ratio"]))  # fmt: skip
    return res


def with_nominal(config: RobotMpcConfig, **nominal_overrides) -> RobotMpcConfig:
    """``config`` with its nominal (servo, fall, verdict) options replaced."""
    return replace(config, nominal=replace(config.nominal, **nominal_overrides))


__all__ = ["DEFAULT_OFFSET_JOINTS", "RobotMpcConfig", "RobotMpcResult", "default_config", "horizon_frames", "root_drift_torques", "servo_model",
           "servo_saturation", "track_robot_mpc", "with_nominal"]  # fmt: skip
