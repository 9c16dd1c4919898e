"""Robot-specific plausibility checks of a retargeted trajectory.

All on the robot-in-scene model, per frame with ``mj_kinematics`` + ``mj_collision``:

* joint-limit violations: frames x joints outside the MJCF range (tolerance 1e-6 rad);
* velocity-limit violations: ``|qvel| > velocity_limit`` (rad/s, from the robot YAML);
* self-collision: robot-robot contacts deeper than ``self_depth`` (pairs already touching
  in the rest pose ignored);
* foot sliding during labelled contact: horizontal speed (m/s) of the point each contact
  label locks (heel -> ankle point, toe -> toe point) over consecutive labelled frames;
* robot-scene penetration: deepest robot-scene contact per frame (m);
* contact gap / sinking: sole gap (m) above the surface under a labelled-contact point
  (``labelled_contact_float_ratio``: share of labelled frames with a gap > ``float_height``);

Judged (``passed``): joint limits, velocity limits and self-collision; the foot, scene and
gap numbers are metrics of the retargeting. Contact physics (penetration, ghost force,
skating, floating, balance) and actuator torques are judged by the shared physics checks
and :func:`robot_verdicts`, in the robot's report.
* jitter: mean |jerk| of the retarget points (m/s^3);
* end-effector error: mean distance (m) of every retarget point to its scaled human
  target (before contact correction).
Metres, seconds; root quaternion WXYZ in ``qpos``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from lemo_phys.retarget.contacts import foot_geometry


@dataclass(frozen=True)
class RobotCheckConfig:
    """Thresholds. self_depth: m of robot-robot penetration counted (0.01); float_height: m
    of sole gap that counts as floating during a labelled contact (0.02)."""

    self_depth: float = 0.01
    float_height: float = 0.02


def _jerk(x: np.ndarray, fps: float) -> np.ndarray:
    if len(x) < 4:
        return np.zeros((0,) + x.shape[1:])
    return np.diff(x, n=3, axis=0) * fps**3


def robot_checks(result, cfg: RobotCheckConfig = RobotCheckConfig()) -> dict:
    """Checks of a :class:`lemo_phys.retarget.pipeline.RetargetResult` -> JSON-ready dict with
    ``summary`` (scalars), ``passed`` (per check) and ``per_point_error_m``."""
    robot, world = result.robot, result.world
    model = world.model
    data = mujoco.MjData(model)
    qpos, fps = result.qpos, result.fps
    T = len(qpos)
    keys = result.targets.keys
    site_ids = np.array([model.site(f.site).id for f in robot.config.frames])
    robot_set, scene_set = set(world.robot_geoms.tolist()), set(world.scene_geoms.tolist())

    # Pairs touching at rest are ignored in the self-collision check.
    data.qpos[:] = model.qpos0
    mujoco.mj_forward(model, data)
    rest_pairs = {tuple(sorted((int(c.geom1), int(c.geom2)))) for c in data.contact[: data.ncon]}

    sites = np.empty((T, len(keys), 3))
    pen = np.zeros(T)
    self_pen = np.zeros(T)
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        sites[t] = data.site_xpos[site_ids]
        for i in range(data.ncon):
            c = data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in robot_set) != (g2 in robot_set) and (g1 in scene_set or g2 in scene_set):
                pen[t] = max(pen[t], -c.dist)
            elif g1 in robot_set and g2 in robot_set and tuple(sorted((g1, g2))) not in rest_pairs:
                self_pen[t] = max(self_pen[t], -c.dist)

    # Joint and velocity limits (hinge/slide joints after the free root).
    lim_viol = 0
    lim_max = 0.0
    for j in range(1, model.njnt):
        if not model.jnt_limited[j]:
            continue
        a = model.jnt_qposadr[j]
        lo, hi = model.jnt_range[j]
        excess = np.maximum(lo - qpos[:, a], qpos[:, a] - hi)
        lim_viol += int((excess > 1e-6).sum())
        lim_max = max(lim_max, float(excess.max()))
    dof = result.qvel[:, 6:]
    vel_excess = np.abs(dof) - robot.config.velocity_limit
    vel_viol = int((vel_excess > 1e-6).sum())

    # Foot sliding and floating during labelled contact.
    geo = {g.ankle_key: g.ankle_height for g in foot_geometry(robot)}
    geo.update({g.toe_key: g.toe_height for g in foot_geometry(robot)})
    slides, gaps = [], []
    for c, key in result.contact_points.items():
        if c not in result.contact_names:
            continue
        on = result.contacts[:, result.contact_names.index(c)]
        k = keys.index(key)
        both = on[1:] & on[:-1]
        v = np.linalg.norm(np.diff(sites[:, k, :2], axis=0), axis=1) * fps
        slides.append(v[both])
        idx = np.flatnonzero(on)
        if len(idx):
            surf = world.surface(sites[idx, k, :2], sites[idx, k, 2])
            gaps.append(sites[idx, k, 2] - surf - geo.get(key, 0.0))
    slide = np.concatenate(slides) if slides else np.zeros(0)
    gap = np.concatenate(gaps) if gaps else np.zeros(0)

    jerk = np.linalg.norm(_jerk(sites, fps), axis=-1)
    err = np.linalg.norm(sites - result.free_points, axis=-1).mean(axis=0)
    summary = {
        "frames": T,
        "fps": fps,
        "joint_limit_violations": lim_viol,
        "joint_limit_max_excess_rad": lim_max,
        "velocity_limit_violations": vel_viol,
        "velocity_max_rad_s": float(np.abs(dof).max()) if dof.size else 0.0,
        "self_collision_frames": int((self_pen > cfg.self_depth).sum()),
        "self_collision_max_depth_m": float(self_pen.max()),
        "foot_slide_mean_m_per_s": float(slide.mean()) if slide.size else 0.0,
        "foot_slide_p95_m_per_s": float(np.percentile(slide, 95)) if slide.size else 0.0,
        "scene_penetration_max_m": float(pen.max()),
        "scene_penetration_mean_m": float(pen.mean()),
        "labelled_contact_float_ratio": float((gap > cfg.float_height).mean()) if gap.size else 0.0,
        "contact_gap_mean_m": float(np.abs(gap).mean()) if gap.size else 0.0,
        "sinking_max_m": float(max(0.0, -gap.min())) if gap.size else 0.0,
        "jitter_mean_jerk_m_s3": float(jerk.mean()) if jerk.size else 0.0,
        "ee_error_mean_m": float(err.mean()),
        "ik_frames_per_s": result.ik_fps,
        "scene_resolved_frames": int(result.resolved_frames),
    }
    # Only the robot's own checks are judged here; contact, penetration, skating, floating and
    # balance are judged once, by the shared physics checks (robot_checks.json "physics").
    passed = {
        "joint_limits": lim_viol == 0,
        "velocity_limits": vel_viol == 0,
        "self_collision": summary["self_collision_frames"] == 0,
    }
    return {
        "robot": robot.config.name,
        "summary": summary,
        "passed": passed,
        "thresholds": asdict(cfg),
        "per_point_error_m": {k: float(e) for k, e in zip(keys, err)},
        "scaling": result.scaling.as_dict(),
        "zmp_path": result.zmp,
        "series": {"scene_penetration_m": pen, "self_penetration_m": self_pen},
        "conventions": {"units": "metres, seconds, radians", "up": "z", "quaternion_order": "wxyz"},
    }


# ----------------------------------------------------------------------------- verdicts
#: a joint saturates when it needs more than its torque limit; pass when at most this share
#: of frames has a saturated joint
MAX_SATURATED_FRAMES_RATIO = 0.05


def joint_torque_limits(model: mujoco.MjModel) -> dict[int, float]:
    """dof index -> torque limit (N m) of each hinge/slide dof that has one.

    From the joint's ``actuatorfrcrange`` when the MJCF gives one (the robot maker's torque
    limit), else from a joint actuator's ``forcerange`` (force-limited), else, for a plain motor
    (fixed gain, no bias, ctrl-limited), ``ctrlrange x gain x gear``. Retargeting MJCFs often
    carry placeholder motors (``ctrlrange="-1 1"``) next to the real ``actuatorfrcrange``, so the
    sources are taken in that order, not the smallest.
    """
    limits: dict[int, float] = {}
    rank: dict[int, int] = {}
    scalar_joints = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))

    def put(dof: int, value: float, source: int = 0) -> None:
        if not (value > 0 and np.isfinite(value)):
            return
        if dof not in limits or source < rank[dof]:
            limits[dof], rank[dof] = float(value), source
        elif source == rank[dof]:
            limits[dof] = min(limits[dof], float(value))

    for j in range(model.njnt):
        if int(model.jnt_type[j]) in scalar_joints and model.jnt_actfrclimited[j]:
            put(int(model.jnt_dofadr[j]), float(np.abs(model.jnt_actfrcrange[j]).max()))
    for a in range(model.nu):
        if int(model.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        j = int(model.actuator_trnid[a, 0])
        if int(model.jnt_type[j]) not in scalar_joints:
            continue
        dof = int(model.jnt_dofadr[j])
        gear = abs(float(model.actuator_gear[a, 0])) or 1.0
        if model.actuator_forcelimited[a]:
            put(dof, float(np.abs(model.actuator_forcerange[a]).max()) * gear, 1)
        elif (model.actuator_ctrllimited[a] and int(model.actuator_gaintype[a]) == int(mujoco.mjtGain.mjGAIN_FIXED)
              and int(model.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE)):
            put(dof, float(np.abs(model.actuator_ctrlrange[a]).max()) * abs(float(model.actuator_gainprm[a, 0])) * gear, 2)
    return limits


def joint_torques(model: mujoco.MjModel, qpos: np.ndarray, fps: float, contacts: list[dict[str, np.ndarray]], window_s: float = 0.2) -> np.ndarray:
    """``(T, nv)`` generalized forces the actuators must supply (N m; the 6 root rows are
    what no actuator can give): inverse dynamics minus the QP contact forces of the physics
    checks, mapped through the contact Jacobians."""
    from lemo_phys.physics.checks import finite_difference_qvel_qacc

    qvel, qacc = finite_difference_qvel_qacc(model, qpos, fps, window_s)
    import copy

    m_inv = copy.deepcopy(model)
    m_inv.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    d = mujoco.MjData(m_inv)
    jacp = np.zeros((3, model.nv))
    out = np.zeros((len(qpos), model.nv))
    for t in range(len(qpos)):
        d.qpos[:], d.qvel[:], d.qacc[:] = qpos[t], qvel[t], qacc[t]
        mujoco.mj_inverse(m_inv, d)
        tau = d.qfrc_inverse.copy()
        rec = contacts[t] if t < len(contacts) else None
        if rec is not None and len(rec["points"]):
            for p, f, b in zip(rec["points"], rec["forces"], rec["body"]):
                mujoco.mj_jac(m_inv, d, jacp, None, np.asarray(p, float), int(b))
                tau -= jacp.T @ np.asarray(f, float)
        out[t] = tau
    return out


def robot_verdicts(model: mujoco.MjModel, qpos: np.ndarray, fps: float, checks: dict, contacts: list[dict[str, np.ndarray]], tracking=None) -> list:
    """Verdicts of the robot-only checks (joint limits, velocity limits, self-collision,
    actuator torque, and with ``tracking`` -- a :class:`lemo_phys.retarget.tracking.RobotTrackingResult`
    -- whether the robot performs the motion in simulation), in the physics report's layout;
    adds the torque numbers to ``checks``."""
    from lemo_phys.physics.checks import Criterion, Verdict

    out = _robot_verdicts(model, qpos, fps, checks, contacts, Criterion, Verdict)
    if tracking is not None:
        out.append(tracking.verdict())
    return out


def _robot_verdicts(model, qpos, fps, checks, contacts, Criterion, Verdict) -> list:

    s = checks["summary"]
    T = int(s["frames"])
    out = []
    lim = Criterion("joint-frames outside the joint range", 100.0 * s["joint_limit_violations"] / max(T * max(model.njnt - 1, 1), 1), 0.0, "%")
    out.append(Verdict.judge("joint_limits", (lim,),
                             f"{s['joint_limit_violations']} joint-frames outside the MJCF range (up to {s['joint_limit_max_excess_rad']:.3f} rad past it)",
                             "every joint inside its MJCF range"))  # fmt: skip
    vel = Criterion("joint-frames faster than the velocity limit", 100.0 * s["velocity_limit_violations"] / max(T * max(model.nv - 6, 1), 1), 0.0, "%")
    out.append(Verdict.judge("velocity_limits", (vel,),
                             f"{s['velocity_limit_violations']} joint-frames faster than the limit (up to {s['velocity_max_rad_s']:.1f} rad/s)",
                             f"joint speeds within the limit (max {s['velocity_max_rad_s']:.1f} rad/s)"))  # fmt: skip
    frames = int(s["self_collision_frames"])
    sc = Criterion("frames with the robot in itself", 100.0 * frames / max(T, 1), 0.0, "%")
    out.append(Verdict.judge("self_collision", (sc,),
                             f"the robot passes through itself in {frames} of {T} frames, up to {100 * s['self_collision_max_depth_m']:.1f} cm deep",
                             "no self-collision"))  # fmt: skip
    limits = joint_torque_limits(model)
    if not limits:
        out.append(Verdict("actuator_torque", "not judged", (), "the MJCF gives no actuator torque limits (actuatorfrcrange, forcerange or a ctrl-limited motor)"))
        return out
    tau = joint_torques(model, qpos, fps, contacts)
    dofs = np.array(sorted(limits))
    lim_v = np.array([limits[d] for d in dofs])
    ratio = np.abs(tau[:, dofs]) / lim_v
    sat = ratio > 1.0
    sat_frames = float(sat.any(axis=1).mean())
    names = {int(model.jnt_dofadr[j]): mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}" for j in range(model.njnt)}
    per_joint = {names.get(int(d), str(d)): {"limit_n_m": float(lim_v[i]), "max_n_m": float(np.abs(tau[:, d]).max()),
                                              "saturated_frames_ratio": float(sat[:, i].mean())} for i, d in enumerate(dofs)}  # fmt: skip
    worst = max(per_joint.items(), key=lambda kv: kv[1]["max_n_m"] / kv[1]["limit_n_m"])
    checks["actuator_torque"] = {"per_joint": per_joint, "saturated_frames_ratio": sat_frames, "max_torque_ratio": float(ratio.max())}
    crit = Criterion("frames with a joint needing more than its torque limit", 100.0 * sat_frames, 100.0 * MAX_SATURATED_FRAMES_RATIO, "%")
    out.append(Verdict.judge(
        "actuator_torque", (crit,),
        f"{worst[0]} needs {worst[1]['max_n_m']:.0f} N m against its {worst[1]['limit_n_m']:.0f} N m limit; a joint saturates in {100 * sat_frames:.0f} % of frames",
        f"torques within limits (worst {worst[0]}: {worst[1]['max_n_m']:.0f} of {worst[1]['limit_n_m']:.0f} N m)",
    ))  # fmt: skip
    return out
