"""Does the robot perform the retargeted motion? Tracking in MuJoCo with the robot's own motors.

The retargeted qpos is tracked in the robot-in-scene model (:func:`lemo_phys.retarget.world.build_world`)
with joint torques only -- **no force or torque on the floating root**:

1. **Feed-forward** (once per frame, on the reference): inverse dynamics ``tau = mj_inverse(q_ref,
   v_ref, a_ref)`` (constraints off; ``v_ref``/``a_ref`` Savitzky-Golay derivatives) with the
   reference's robot-environment contacts within ``contact_margin_m`` supplying the root rows
   through forces in linearised friction cones (non-negative least squares): the human
   tracker's :func:`lemo_phys.physics.tracking.reference_feedforward`, reused as it is. Its joint
   rows are the motor torques the motion needs; its root rows (the wrench no contact supplies,
   the "ghost force") are **not applied**, only reported.
2. **Every physics step**: per motor-driven joint ``tau = tau_ff + kp (q_ref - q) + kd (v_ref - v)``
   (``q_ref``, ``v_ref``, ``tau_ff`` interpolated between frames), clipped to the joint's torque
   limit (:func:`lemo_phys.retarget.checks.joint_torque_limits`: the joint's
   ``actuatorfrcrange``, else the motor's ``forcerange`` x gear, else ``ctrlrange`` x gain x gear).
   ``kp = kp_per_limit_per_rad x limit`` (a joint saturates at ``1 / kp_per_limit_per_rad`` rad of
   error), ``kd = kd_s x kp``. The ``-kd v`` part acts through MuJoCo joint damping (integrated
   implicitly, stable at the model's step) and the applied torque is corrected so the *total*
   ``tau`` stays inside the limit at the step's velocity. Joints without a motor are passive.
   MuJoCo steps with its own contacts (floor and scene hulls, self-collision), so the simulated
   trajectory is physically valid by construction.

A fall ends the run (later frames NaN): non-finite state, pelvis height below
``fall_height_fraction`` of the reference's, torso tilt ``fall_tilt_deg`` beyond the reference's,
or a mean retarget-site error above ``lost_error_m`` (the rules of
:func:`lemo_phys.physics.tracking.fall_reason`).

Outputs (:class:`RobotTrackingResult`): time-to-fall (or None), joint angle error (rad), the
retarget sites' position error (m), applied torques and the share of physics steps each joint
spends at its limit (torque saturation), MuJoCo's contact force, the feed-forward's unsupplied
root force, and the simulated qpos (:func:`write_tracked_npz`: root xyz, root quaternion
**WXYZ**, joint angles in ``joint_names`` order). :meth:`RobotTrackingResult.verdict` states
"the robot performs the motion" (no fall, mean site error within ``max_site_error_m``, joints
at their limit in at most ``max_saturated_frames_ratio`` of frames); it is "not judged" unless
``RobotTrackingConfig.judge``, because clean walks fall too.

World z up, metres, seconds, radians, newtons.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from lemo_phys.errors import ConfigError, InputError
from lemo_phys.physics.checks import Criterion, Verdict, finite_difference_qvel_qacc
from lemo_phys.physics.checks.replay import analyse_model
from lemo_phys.physics.tracking_balance import StanceLegs
from lemo_phys.physics.tracking import (
    TrackingControlConfig, body_tilt_deg, contact_force_on_body, fall_reason, full_mass_matrix, reference_feedforward,
)
from lemo_phys.retarget.checks import joint_torque_limits
from lemo_phys.utils.atomic import write_npz

log = logging.getLogger(__name__)

_SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


@dataclass(frozen=True)
class RobotTrackingConfig:
    """Options of :func:`track_robot` (units in the names; defaults chosen on the tuning set of
    ``scripts/bench_robot_tracking.py``, see ``docs/retarget.md``).

    Attributes:
        kp_per_limit_per_rad: joint stiffness per N m of the joint's torque limit, 1/rad
            (``kp = kp_per_limit_per_rad x limit`` N m/rad; default 5: a joint saturates at
            0.2 rad of error).
        default_kp_n_m_per_rad: stiffness of a motor-driven joint without a torque limit, N m/rad.
        kd_s: joint damping ``kd = kd_s x kp`` (N m s/rad), s (default 0.05).
        feedforward: add the reference's inverse-dynamics joint torques (default True).
        balance: stance-leg balance feedback (default True): the root wrench
            ``W = M_root (kp_root e + kd_root de)`` (``M_root`` the 6x6 root block of the mass
            matrix, ``e`` the root's pose error) is produced through the legs of the feet in
            contact, ``tau_leg = -B^T A^-T W_foot`` (``A``, ``B``: the foot's 6-D Jacobian
            columns of the root and of the leg joints; the foot held by the ground), ``W`` shared
            by the feet in proportion to their contact force. No force acts on the root itself.
        kp_root_per_s2: balance stiffness, 1/s^2 (default 100).
        kd_root_per_s: balance damping, 1/s (default 20).
        mu: friction coefficient of the feed-forward's contact cones (default 0.8).
        cone_facets: friction-pyramid edges (default 4).
        qp_reg: Tikhonov weight on the pyramid coefficients, body-weight units (default 1e-4).
        contact_margin_m: reference robot-environment pairs closer than this supply the
            feed-forward's contact forces, m (default 0.02).
        max_contacts_per_pair, max_contacts: contact pruning of the feed-forward (4, 24).
        smooth_window_s: Savitzky-Golay window of the reference velocity/acceleration, s (0.2).
        timestep_s: physics step, s (rounded to whole steps per frame; 0: the robot MJCF's
            ``opt.timestep``, 2 ms for G1 and T1). Default 0.
        fall_height_fraction: fallen when the pelvis height above the floor drops below this
            fraction of the reference's (default 0.5).
        fall_tilt_deg: ... or the torso's up axis tilts this much more than the reference's (60).
        lost_error_m: ... or the mean retarget-site error exceeds this, m (default 0.3).
        stop_on_fall: stop at a fall (later frames NaN; default True).
        torso_body: body whose tilt is watched ("" = the robot's root body; default "torso_link",
            the root when the robot has no such body).
        max_site_error_m: verdict: the mean retarget-site position error a performed motion
            stays within, m (default 0.10).
        max_saturated_frames_ratio: verdict: at most this share of frames with a joint at its
            torque limit (default 0.05, as the actuator-torque check).
        judge: turn the measurement into a pass/fail verdict (default False: "not judged"). The
            controller has no centre-of-mass planning, and on the tuning set every clean walk
            falls after about 0.4 s (docs/retarget.md), so a verdict would fail clean mocap.
    """

    kp_per_limit_per_rad: float = 5.0
    default_kp_n_m_per_rad: float = 100.0
    kd_s: float = 0.05
    feedforward: bool = True
    balance: bool = True
    kp_root_per_s2: float = 100.0
    kd_root_per_s: float = 20.0
    mu: float = 0.8
    cone_facets: int = 4
    qp_reg: float = 1e-4
    contact_margin_m: float = 0.02
    max_contacts_per_pair: int = 4
    max_contacts: int = 24
    smooth_window_s: float = 0.2
    timestep_s: float = 0.0
    fall_height_fraction: float = 0.5
    fall_tilt_deg: float = 60.0
    lost_error_m: float = 0.3
    stop_on_fall: bool = True
    torso_body: str = "torso_link"
    max_site_error_m: float = 0.10
    max_saturated_frames_ratio: float = 0.05
    judge: bool = False

    def __post_init__(self) -> None:
        for name in ("kp_per_limit_per_rad", "default_kp_n_m_per_rad", "kd_s", "kp_root_per_s2", "kd_root_per_s", "mu", "qp_reg", "contact_margin_m", "smooth_window_s",
                     "timestep_s", "fall_height_fraction", "fall_tilt_deg", "lost_error_m", "max_site_error_m",
                     "max_saturated_frames_ratio"):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"RobotTrackingConfig.{name} must be a finite number >= 0, got {v!r}")
        if self.cone_facets < 3:
            raise ConfigError(f"RobotTrackingConfig.cone_facets must be >= 3, got {self.cone_facets}")

    def control_config(self) -> TrackingControlConfig:
        """The human tracker's config carrying this one's contact-QP and fall options (for the
        shared :func:`~lemo_phys.physics.tracking.reference_feedforward` and :func:`~lemo_phys.physics.tracking.fall_reason`)."""
        return TrackingControlConfig(mu=self.mu, cone_facets=self.cone_facets, qp_reg=self.qp_reg, contact_margin_m=self.contact_margin_m,
                                     max_contacts_per_pair=self.max_contacts_per_pair, max_contacts=self.max_contacts,
                                     smooth_window_s=self.smooth_window_s, fall_height_fraction=self.fall_height_fraction,
                                     fall_tilt_deg=self.fall_tilt_deg, lost_error_m=self.lost_error_m)  # fmt: skip

    def to_json(self) -> dict[str, object]:
        return asdict(self)


def default_config() -> RobotTrackingConfig:
    """The defaults (see :class:`RobotTrackingConfig`)."""
    return RobotTrackingConfig()


@dataclass
class RobotTrackingResult:
    """Outcome of :func:`track_robot` (``T`` frames at ``fps``; NaN after a stop at a fall).

    Attributes:
        qpos: ``(T, nq)`` simulated qpos at the frame times (root xyz m, root quaternion WXYZ,
            joint angles rad in ``joint_names`` order).
        reference_qpos: ``(T, nq)`` the tracked (retargeted) qpos.
        joint_names: the robot's 1-DoF joints in qpos order.
        motor_joints: ``(J,)`` bool, joints driven by a motor (the others are passive).
        joint_error_rad: ``(T,)`` mean ``|q - q_ref|`` over the motor-driven joints, rad.
        site_names: the retarget sites; ``site_error_m`` ``(T,)`` their mean position error, m.
        torques_n_m: ``(T, J)`` motor torque per joint, mean over the frame's physics steps, N m.
        torque_limit_n_m: ``(J,)`` N m (``inf``: unlimited; 0 for passive joints).
        saturation: ``(T, J)`` share of each frame's physics steps the joint's torque was at its limit.
        contact_force_n: ``(T, 3)`` MuJoCo's robot-environment contact force on the robot (world sum), N.
        unsupplied_root_force_m_g: ``(T,)`` the reference's root force that no friction-cone
            contact supplies (feed-forward root rows; not applied), in body weights.
        root_height_m, torso_tilt_deg: ``(T,)`` of the simulated robot.
        fall_frame, time_to_fall_s, fall_reason: first fallen frame, its time (s), why
            ("unstable", "height", "tilt", "lost"), or None.
        mass_kg, fps, seconds, n_substeps: robot mass, frame rate, wall time, physics steps per frame.
        config: the configuration used.
    """

    qpos: np.ndarray
    reference_qpos: np.ndarray
    joint_names: tuple[str, ...]
    motor_joints: np.ndarray
    joint_error_rad: np.ndarray
    site_names: tuple[str, ...]
    site_error_m: np.ndarray
    torques_n_m: np.ndarray
    torque_limit_n_m: np.ndarray
    saturation: np.ndarray
    contact_force_n: np.ndarray
    unsupplied_root_force_m_g: np.ndarray
    root_height_m: np.ndarray
    torso_tilt_deg: np.ndarray
    fall_frame: int | None
    time_to_fall_s: float | None
    fall_reason: str | None
    mass_kg: float
    fps: float
    seconds: float
    n_substeps: int
    config: RobotTrackingConfig = field(default_factory=RobotTrackingConfig, repr=False)

    @property
    def fell(self) -> bool:
        return self.fall_frame is not None

    @property
    def n_frames(self) -> int:
        return int(self.qpos.shape[0])

    def valid_frames(self) -> int:
        """Frames simulated (all, or those before the stop at a fall)."""
        return int(np.isfinite(self.qpos).all(axis=1).sum())

    def saturated_frames_ratio(self) -> float:
        """Share of simulated frames in which some motor was at its limit (in any physics step)."""
        ok = np.isfinite(self.saturation).all(axis=1)
        return float((self.saturation[ok] > 0).any(axis=1).mean()) if ok.any() else 0.0

    def per_joint(self) -> dict[str, dict[str, float | None]]:
        """Per motor-driven joint: limit (N m, None = unlimited), peak |torque| (N m), share of
        simulated frames with the joint at its limit, mean |angle error| (rad)."""
        ok = np.isfinite(self.qpos).all(axis=1)
        out: dict[str, dict[str, float | None]] = {}
        err = np.abs(self.qpos[ok, 7:] - self.reference_qpos[ok, 7:])
        for j, name in enumerate(self.joint_names):
            if not self.motor_joints[j]:
                continue
            lim = float(self.torque_limit_n_m[j])
            tq = self.torques_n_m[ok, j]
            out[name] = {
                "limit_n_m": lim if math.isfinite(lim) else None,
                "peak_n_m": float(np.nanmax(np.abs(tq))) if np.isfinite(tq).any() else 0.0,
                "saturated_frames_ratio": float((self.saturation[ok, j] > 0).mean()) if ok.any() else 0.0,
                "mean_error_rad": float(err[:, j].mean()) if len(err) else 0.0,
            }
        return out

    def summary(self) -> dict[str, float | int | bool | str | None]:
        """JSON-ready scalars (units in the keys)."""

        def stat(x: np.ndarray, f) -> float | None:
            x = x[np.isfinite(x)]
            return float(f(x)) if len(x) else None

        pj = self.per_joint()
        worst = max(pj.items(), key=lambda kv: kv[1]["saturated_frames_ratio"] or 0.0) if pj else ("", {"saturated_frames_ratio": 0.0})
        if not worst[1]["saturated_frames_ratio"]:
            worst = ("", {"saturated_frames_ratio": 0.0})
        return {
            "frames": self.n_frames,
            "frames_simulated": self.valid_frames(),
            "fps": self.fps,
            "fell": self.fell,
            "fall_frame": self.fall_frame,
            "time_to_fall_s": self.time_to_fall_s,
            "fall_reason": self.fall_reason,
            "mean_joint_error_rad": stat(self.joint_error_rad, np.mean),
            "max_joint_error_rad": stat(self.joint_error_rad, np.max),
            "mean_site_error_m": stat(self.site_error_m, np.mean),
            "max_site_error_m": stat(self.site_error_m, np.max),
            "saturated_frames_ratio": self.saturated_frames_ratio(),
            "max_joint_saturation_ratio": float(worst[1]["saturated_frames_ratio"] or 0.0),
            "most_saturated_joint": worst[0] or None,
            "median_unsupplied_root_force_m_g": stat(self.unsupplied_root_force_m_g, np.median),
            "mass_kg": self.mass_kg,
            "n_substeps": self.n_substeps,
            "seconds": self.seconds,
            "seconds_per_100_frames": 100.0 * self.seconds / max(1, self.n_frames),
        }

    def verdict(self) -> Verdict:
        """"robot_tracking": pass when the robot performs the motion in simulation with its own
        motors (no fall, mean site error and torque saturation within the config's limits)."""
        s, cfg = self.summary(), self.config
        T = self.n_frames
        crit = (
            Criterion("frames simulated before a fall", 100.0 * (T - (self.fall_frame if self.fell else T)) / max(T, 1), 0.0, "% of frames lost"),
            Criterion("mean retarget-site error in simulation", 100.0 * float(s["mean_site_error_m"] or 0.0), 100.0 * cfg.max_site_error_m, "cm"),
            Criterion("frames with a motor at its torque limit", 100.0 * float(s["saturated_frames_ratio"]), 100.0 * cfg.max_saturated_frames_ratio, "%"),
        )
        worst = sorted(((v["saturated_frames_ratio"] or 0.0, k) for k, v in self.per_joint().items()), reverse=True)[:3]
        worst_txt = ", ".join(f"{k} {100 * r:.0f} %" for r, k in worst if r > 0)
        how = (f"mean site error {100 * float(s['mean_site_error_m'] or 0):.1f} cm, joint error {float(s['mean_joint_error_rad'] or 0):.3f} rad, "
               f"a motor at its limit in {100 * float(s['saturated_frames_ratio']):.0f} % of frames"
               + (f" (most: {worst_txt})" if worst_txt else ""))  # fmt: skip
        if self.fell:
            fail = f"the robot falls after {self.time_to_fall_s:.2f} s ({self.fall_reason}) with its own motors; {how}"
        else:
            fail = f"the robot stays up but does not perform the motion: {how}"
        verdict = Verdict.judge("robot_tracking", crit, fail, f"the robot performs the motion in simulation with its own motors ({how})")
        if cfg.judge:
            return verdict
        return Verdict("robot_tracking", "not judged", crit,
                       f"not judged (joint-PD tracking falls on clean walks too, docs/retarget.md); measured: {verdict.reason}")

    def to_json(self) -> dict[str, object]:
        """Summary, per-joint numbers and the config (``robot_checks.json`` ``tracking``)."""
        return {"summary": self.summary(), "per_joint": self.per_joint(), "config": self.config.to_json(), "verdict": self.verdict().to_json()}


def _torso(model: mujoco.MjModel, name: str, root: int) -> int:
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) if name else -1
    return int(bid) if bid >= 0 else root


def motor_limits(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The robot's 1-DoF joints after the free root: their dof indices ``(J,)``, whether a motor
    drives each (an actuator on the joint, or an ``actuatorfrcrange``), and each motor's torque
    limit ``(J,)`` N m (:func:`lemo_phys.retarget.checks.joint_torque_limits`; ``inf`` when the
    MJCF gives none, 0 for a passive joint)."""
    joints = [j for j in range(model.njnt) if int(model.jnt_type[j]) in _SCALAR_JOINTS]
    dofs = np.array([int(model.jnt_dofadr[j]) for j in joints], dtype=int)
    driven = {int(model.actuator_trnid[a, 0]) for a in range(model.nu) if int(model.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)}
    motor = np.array([j in driven or bool(model.jnt_actfrclimited[j]) for j in joints], dtype=bool)
    lim_by_dof = joint_torque_limits(model)
    limit = np.array([lim_by_dof.get(int(d), math.inf) if m else 0.0 for d, m in zip(dofs, motor)])
    return dofs, motor, limit


def track_robot(model: mujoco.MjModel, qpos: np.ndarray, fps: float, site_names: tuple[str, ...] = (), floor_z_m: float = 0.0,
                config: RobotTrackingConfig | None = None, foot_bodies: tuple[str, ...] = ()) -> RobotTrackingResult:  # fmt: skip
    """Track the retargeted ``qpos`` with the robot's own motors (module doc).

    Args:
        model: the robot-in-scene model (``World.model``; robot first, free root joint first,
            scene geoms named ``scene/...`` and ``floor``); not modified (a copy is stepped).
        qpos: ``(T >= 3, model.nq)`` reference (root xyz, root quaternion WXYZ, joint angles).
        fps: frames per second of ``qpos``.
        site_names: sites whose position error is measured (the retarget sites); none: the
            robot's body origins.
        floor_z_m: floor height, m (for the pelvis height of the fall rule).
        config: gains, contact-QP options, fall rules, verdict limits; None = :func:`default_config`.
        foot_bodies: the feet (robot YAML ``feet``) through whose legs the balance feedback acts;
            none: no balance feedback.

    Raises:
        InputError: bad shapes, non-finite values, bad fps, a site or foot not in the model.
    """
    cfg = config if config is not None else default_config()
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[0] < 3 or qpos.shape[1] != model.nq:
        raise InputError(f"robot qpos must be (T >= 3, {model.nq}), got {qpos.shape}")
    if not np.all(np.isfinite(qpos)):
        raise InputError("robot qpos has non-finite values")
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be positive and finite, got {fps}")
    if model.njnt == 0 or int(model.jnt_type[0]) != int(mujoco.mjtJoint.mjJNT_FREE):
        raise InputError("the robot model's first joint must be its free root joint")
    t_start = time.perf_counter()
    tcfg = cfg.control_config()
    T = qpos.shape[0]

    m = copy.deepcopy(model)
    if cfg.timestep_s > 0:
        m.opt.timestep = cfg.timestep_s
    substeps = max(1, int(round(1.0 / (fps * m.opt.timestep))))
    m.opt.timestep = 1.0 / (fps * substeps)
    info = analyse_model(m)
    weight = info.mass_kg * info.gravity_m_per_s2
    v_ref, a_ref = finite_difference_qvel_qacc(m, qpos, fps, cfg.smooth_window_s)
    if cfg.feedforward:
        tau_ff, _, _, _ = reference_feedforward(m, qpos, v_ref, a_ref, fps, tcfg)
    else:
        tau_ff = np.zeros((T, m.nv))
    v_mid = np.zeros((T - 1, m.nv))
    for t in range(T - 1):
        mujoco.mj_differentiatePos(m, v_mid[t], 1.0 / fps, qpos[t], qpos[t + 1])

    dofs, motor, limit = motor_limits(m)
    md = dofs[motor]
    lim = limit[motor]
    kp = np.where(np.isfinite(lim), cfg.kp_per_limit_per_rad * lim, cfg.default_kp_n_m_per_rad)
    kd = cfg.kd_s * kp
    m.dof_damping[md] += kd  # the -kd v half of the PD, implicit in MuJoCo's integrator
    J = len(dofs)

    root = int(m.jnt_bodyid[0])
    torso = _torso(m, cfg.torso_body, root)
    sites = np.array([m.site(s).id for s in site_names], dtype=int) if site_names else np.zeros(0, int)
    for s, sid in zip(site_names, sites):
        if sid < 0:
            raise InputError(f"site {s!r} is not in the robot model")
    bodies = np.arange(1, m.nbody)[m.body_rootid[1:] == root]

    def points(d: mujoco.MjData) -> np.ndarray:
        return d.site_xpos[sites] if len(sites) else d.xpos[bodies]

    d_ref = mujoco.MjData(m)
    ref_pts, ref_h, ref_tilt = [], np.empty(T), np.empty(T)
    for t in range(T):
        d_ref.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d_ref)
        ref_pts.append(points(d_ref).copy())
        ref_h[t] = d_ref.xpos[root, 2] - floor_z_m
        ref_tilt[t] = body_tilt_deg(d_ref, torso)

    q_out = np.full((T, m.nq), np.nan)
    site_err, joint_err = np.full(T, np.nan), np.full(T, np.nan)
    height, tilt = np.full(T, np.nan), np.full(T, np.nan)
    tq_out, sat_out, fc_out = np.full((T, J), np.nan), np.full((T, J), np.nan), np.full((T, 3), np.nan)
    fall_frame: int | None = None
    why: str | None = None
    qadr = np.array([int(m.jnt_qposadr[j]) for j in range(m.njnt) if int(m.jnt_type[j]) in _SCALAR_JOINTS], dtype=int)

    def record(k: int, d: mujoco.MjData) -> str | None:
        q_out[k] = d.qpos
        site_err[k] = float(np.linalg.norm(points(d) - ref_pts[k], axis=1).mean())
        joint_err[k] = float(np.abs(d.qpos[qadr[motor]] - qpos[k, qadr[motor]]).mean()) if motor.any() else 0.0
        height[k] = d.xpos[root, 2] - floor_z_m
        tilt[k] = body_tilt_deg(d, torso)
        return fall_reason(bool(np.all(np.isfinite(d.qpos))), height[k], ref_h[k], tilt[k], ref_tilt[k], site_err[k], tcfg)

    data = mujoco.MjData(m)
    data.qpos[:] = qpos[0]
    data.qvel[:] = v_ref[0]
    mujoco.mj_forward(m, data)
    record(0, data)
    q_tgt = np.empty(m.nq)
    e = np.empty(m.nv)
    ff_lo = np.isfinite(lim)
    legs = StanceLegs(m, info.env_geom, foot_bodies, actuated_dofs=md) if (cfg.balance and foot_bodies) else None
    M = np.zeros((m.nv, m.nv))
    for t in range(T - 1):
        acc_tq, acc_sat, acc_fc = np.zeros(len(md)), np.zeros(len(md)), np.zeros(3)
        if legs is not None:
            full_mass_matrix(m, data, M)
            M_root = M[:6, :6].copy()
            stance = legs.gains(m, data, columns=True)  # legs as positions in the motor dofs
        for s in range(substeps):
            alpha = (s + 1) / substeps  # control towards the reference at the end of this step
            q_tgt[:] = qpos[t]
            mujoco.mj_integratePos(m, q_tgt, v_mid[t], alpha / fps)
            mujoco.mj_differentiatePos(m, e, 1.0, data.qpos, q_tgt)
            vr = (1.0 - alpha) * v_ref[t, md] + alpha * v_ref[t + 1, md]
            ff = (1.0 - alpha) * tau_ff[t, md] + alpha * tau_ff[t + 1, md]
            v = data.qvel[md]
            total = ff + kp * e[md] + kd * (vr - v)  # the motor torque asked for
            if legs is not None and stance:
                vr_root = (1.0 - alpha) * v_ref[t, :6] + alpha * v_ref[t + 1, :6]
                W = M_root @ (cfg.kp_root_per_s2 * e[:6] + cfg.kd_root_per_s * (vr_root - data.qvel[:6]))
                for cols, G in stance:
                    total[cols] += G @ W
            clipped = np.where(ff_lo, np.clip(total, -lim, lim), total)
            acc_sat += ff_lo & (np.abs(total) > lim)
            # the joint damping supplies -kd v: apply the rest, so the total is the clipped torque
            data.qfrc_applied[:] = 0.0
            data.qfrc_applied[md] = clipped + kd * v
            mujoco.mj_step(m, data)
            contact_force_on_body(m, data, info, acc_fc)
            acc_tq += clipped
        tq_out[t, motor], sat_out[t, motor], fc_out[t] = acc_tq / substeps, acc_sat / substeps, acc_fc / substeps
        tq_out[t, ~motor], sat_out[t, ~motor] = 0.0, 0.0
        mujoco.mj_kinematics(m, data)
        reason = record(t + 1, data)
        if reason is not None and fall_frame is None:
            fall_frame, why = t + 1, reason
            if cfg.stop_on_fall:
                break
    if fall_frame is None or not cfg.stop_on_fall:  # the last frame holds the last control
        tq_out[T - 1], sat_out[T - 1], fc_out[T - 1] = tq_out[T - 2], sat_out[T - 2], fc_out[T - 2]
    if fall_frame is not None and cfg.stop_on_fall:  # frames after the fall were not simulated
        for arr in (q_out, site_err, joint_err, height, tilt):
            arr[fall_frame + 1 :] = np.nan
    seconds = time.perf_counter() - t_start
    names = tuple(m.joint(j).name for j in range(m.njnt) if int(m.jnt_type[j]) in _SCALAR_JOINTS)
    res = RobotTrackingResult(
        qpos=q_out, reference_qpos=qpos.copy(), joint_names=names, motor_joints=motor, joint_error_rad=joint_err,
        site_names=tuple(site_names), site_error_m=site_err, torques_n_m=tq_out, torque_limit_n_m=limit, saturation=sat_out,
        contact_force_n=fc_out, unsupplied_root_force_m_g=np.linalg.norm(tau_ff[:, :3], axis=1) / weight, root_height_m=height,
        torso_tilt_deg=tilt, fall_frame=fall_frame, time_to_fall_s=None if fall_frame is None else fall_frame / float(fps),
        fall_reason=why, mass_kg=info.mass_kg, fps=float(fps), seconds=seconds, n_substeps=substeps, config=cfg,
    )  # fmt: skip
    s = res.summary()
    log.info("robot tracking of %d frames (%d steps/frame) in %.2f s: %s, mean site error %.1f cm, saturated frames %.0f %%", T, substeps, seconds,
             f"fell at {res.time_to_fall_s:.2f} s ({why})" if res.fell else "no fall", 100 * float(s["mean_site_error_m"] or 0),
             100 * float(s["saturated_frames_ratio"]))  # fmt: skip
    return res


def track_retarget(result, config: RobotTrackingConfig | None = None) -> RobotTrackingResult:
    """:func:`track_robot` on a :class:`lemo_phys.retarget.pipeline.RetargetResult` (its world,
    qpos, fps, retarget sites and floor)."""
    sites = tuple(f.site for f in result.robot.config.frames)
    feet = tuple(ft.body for ft in result.robot.config.feet)
    return track_robot(result.world.model, result.qpos, result.fps, sites, result.world.floor_z, config, feet)


def write_tracked_npz(path: str | Path, result: RobotTrackingResult, robot_name: str = "") -> Path:
    """Write the simulated robot trajectory (``robot_tracked.npz``), atomically.

    Keys: ``fps``; ``qpos (T', nq)`` the frames simulated (up to and including a fall), root
    xyz (m), root quaternion **WXYZ**, joint angles (rad) in ``joint_names`` order (the layout of
    ``robot_motion.npz``); ``reference_qpos (T, nq)``; ``joint_names``; ``joint_error_rad (T',)``;
    ``site_names``, ``site_error_m (T',)``; ``torques_n_m (T', J)``, ``torque_limit_n_m (J,)``
    (``inf`` unlimited, 0 passive), ``saturation (T', J)``; ``contact_force_n (T', 3)``;
    ``time_to_fall_s`` (NaN: no fall); ``fall_reason`` ("" none); ``robot``; ``conventions`` (JSON).
    """
    n = result.valid_frames()
    if n < 1:
        raise ValueError("the tracking result has no simulated frame to write")
    conv = {"units": "metres, seconds, radians, newtons", "up": "z", "quaternion_order": "wxyz", "fps": result.fps,
            "qpos": "root xyz, root quaternion wxyz, joint angles in joint_names order"}  # fmt: skip
    return write_npz(path, {
        "fps": np.float64(result.fps),
        "qpos": result.qpos[:n],
        "reference_qpos": result.reference_qpos,
        "joint_names": np.array(result.joint_names),
        "joint_error_rad": result.joint_error_rad[:n],
        "site_names": np.array(result.site_names),
        "site_error_m": result.site_error_m[:n],
        "torques_n_m": result.torques_n_m[:n],
        "torque_limit_n_m": result.torque_limit_n_m,
        "saturation": result.saturation[:n],
        "contact_force_n": result.contact_force_n[:n],
        "time_to_fall_s": np.float64(np.nan if result.time_to_fall_s is None else result.time_to_fall_s),
        "fall_reason": np.array(result.fall_reason or ""),
        "robot": np.array(robot_name),
        "conventions": np.array(json.dumps(conv)),
    })  # fmt: skip


__all__ = ["RobotTrackingConfig", "RobotTrackingResult", "default_config", "motor_limits", "track_retarget", "track_robot", "write_tracked_npz"]
