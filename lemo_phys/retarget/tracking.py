"""Does the robot perform the retargeted motion? Tracking in MuJoCo with the robot's own motors.

Two controllers answer it: the sampling MPC of :mod:`lemo_phys.retarget.tracking_mpc` (the
default of :func:`track_retarget` and of ``lemo-phys retarget``) and the PD tracker below
(:func:`track_robot`, ``track_retarget(result, RobotTrackingConfig())``). Both return a
:class:`~lemo_phys.retarget.tracking_result.RobotTrackingResult`.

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
root force, the reference's own demand (:mod:`lemo_phys.retarget.tracking_demand`: the torque
each joint needs against its limit, the root wrench no contact supplies) and the simulated qpos
(:func:`write_tracked_npz`: root xyz, root quaternion **WXYZ**, joint angles in ``joint_names``
order). :meth:`RobotTrackingResult.verdict` states "the robot performs the motion" (no fall, mean
site error within ``max_site_error_m``, the reference over a motor's limit in at most
``max_reference_over_limit_frames_ratio`` of frames and needing at most
``max_reference_root_force_m_g`` of unsupplied root force); the controller's torque saturation is
reported, not judged. With ``RobotTrackingConfig(judge=False)`` it is "not judged" (the
measurement only).

World z up, metres, seconds, radians, newtons.
"""


from __future__ import annotations

import logging
import time

import mujoco
import numpy as np

from lemo_phys.physics.tracking_balance import StanceLegs
from lemo_phys.physics.tracking import body_tilt_deg, contact_force_on_body, fall_reason, full_mass_matrix
from lemo_phys.retarget.tracking_result import (
    SCALAR_JOINTS, RobotTrackingConfig, RobotTrackingResult, check_robot_inputs, default_config, motor_limits, named_ids, torso_body_id,
    tracking_setup, write_tracked_npz,
)
from lemo_phys.retarget.tracking_mpc import RobotMpcConfig, track_robot_mpc

log = logging.getLogger(__name__)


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
    qpos = check_robot_inputs(model, qpos, fps)
    t_start = time.perf_counter()
    tcfg = cfg.control_config()
    T = qpos.shape[0]

    setup = tracking_setup(model, qpos, fps, cfg)
    m, substeps, info, v_ref, tau_ff = setup.model, setup.substeps, setup.info, setup.v_ref, setup.tau_ff
    weight = info.mass_kg * info.gravity_m_per_s2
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
    torso = torso_body_id(m, cfg.torso_body, root)
    sites = named_ids(m, site_names, "site")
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
    qadr = np.array([int(m.jnt_qposadr[j]) for j in range(m.njnt) if int(m.jnt_type[j]) in SCALAR_JOINTS], dtype=int)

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
    names = tuple(m.joint(j).name for j in range(m.njnt) if int(m.jnt_type[j]) in SCALAR_JOINTS)
    res = RobotTrackingResult(
        qpos=q_out, reference_qpos=qpos.copy(), joint_names=names, motor_joints=motor, joint_error_rad=joint_err,
        site_names=tuple(site_names), site_error_m=site_err, torques_n_m=tq_out, torque_limit_n_m=limit, saturation=sat_out,
        contact_force_n=fc_out, unsupplied_root_force_m_g=np.linalg.norm(tau_ff[:, :3], axis=1) / weight, root_height_m=height,
        torso_tilt_deg=tilt, fall_frame=fall_frame, time_to_fall_s=None if fall_frame is None else fall_frame / float(fps),
        fall_reason=why, mass_kg=info.mass_kg, fps=float(fps), seconds=seconds, n_substeps=substeps, config=cfg, demand=setup.demand,
    )  # fmt: skip
    s = res.summary()
    log.info("robot tracking of %d frames (%d steps/frame) in %.2f s: %s, mean site error %.1f cm, saturated frames %.0f %%", T, substeps, seconds,
             f"fell at {res.time_to_fall_s:.2f} s ({why})" if res.fell else "no fall", 100 * float(s["mean_site_error_m"] or 0),
             100 * float(s["saturated_frames_ratio"]))  # fmt: skip
    return res


def track_retarget(result, config: RobotTrackingConfig | RobotMpcConfig | None = None) -> RobotTrackingResult:
    """Track a :class:`lemo_phys.retarget.pipeline.RetargetResult` (its world, qpos, fps, retarget
    sites, feet and floor) in simulation: with :func:`lemo_phys.retarget.tracking_mpc.track_robot_mpc`
    for a :class:`~lemo_phys.retarget.tracking_mpc.RobotMpcConfig` or None (its defaults: the
    default controller), with the PD tracker :func:`track_robot` for a :class:`RobotTrackingConfig`."""
    sites = tuple(f.site for f in result.robot.config.frames)
    feet = tuple(ft.body for ft in result.robot.config.feet)
    if isinstance(config, RobotTrackingConfig):
        return track_robot(result.world.model, result.qpos, result.fps, sites, result.world.floor_z, config, feet)
    return track_robot_mpc(result.world.model, result.qpos, result.fps, sites, result.world.floor_z, config, feet)


__all__ = ["RobotTrackingConfig", "RobotTrackingResult", "default_config", "motor_limits", "track_retarget", "track_robot", "write_tracked_npz"]
