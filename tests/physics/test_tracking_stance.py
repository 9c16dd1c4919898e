"""Tests for the stance-foot hold (lemo_phys.physics.tracking_stance): a standing body whose sole
is pushed keeps it nearer its anchor with the hold than without; the hold's torque is zero where
the reference's foot is not in stance or the simulated one is off the floor; it acts on the legs
only (no root rows); the MPC tracker runs with it.

World z-up, metres, seconds; quaternions wxyz.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.physics.tracking_mpc import default_config as mpc_default, track_motion_mpc
from lemo_phys.physics.tracking_stance import StanceFootConfig, StanceFootTask, level_stance_feet, reference_stance
from tests.physics.floor_world import standing_qpos

HOLD = StanceFootConfig(kp_per_s2=3000.0, kd_per_s=150.0, max_force_m_g=1.0)


def _soles(model: mujoco.MjModel) -> np.ndarray:
    return np.array([i for i in range(model.nsite) if model.site(i).name.startswith("contact/")], dtype=int)


def _ref_soles(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    d = mujoco.MjData(model)
    ids = _soles(model)
    out = np.empty((len(qpos), len(ids), 3))
    for t, q in enumerate(qpos):
        d.qpos[: q.shape[0]] = q
        mujoco.mj_kinematics(model, d)
        out[t] = d.site_xpos[ids]
    return out


def _push_left_foot(model: mujoco.MjModel, qpos0: np.ndarray, task: StanceFootTask | None, push_n: float, steps: int) -> float:
    """Stand the body (joints held by stiff springs at the rest pose), push the left foot along +x
    with ``push_n`` newtons for ``steps`` steps; returns how far the left heel moved (m)."""
    m = copy.deepcopy(model)
    m.opt.timestep = 1.0 / 150.0
    nj = [j for j in range(m.njnt) if int(m.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_FREE)]
    for j in nj:
        m.jnt_stiffness[j] = 3000.0
        m.dof_damping[int(m.jnt_dofadr[j]) : int(m.jnt_dofadr[j]) + 3] = 60.0
    d = mujoco.MjData(m)
    d.qpos[: qpos0.shape[0]] = qpos0
    m.qpos_spring[:] = d.qpos
    mujoco.mj_forward(m, d)
    heel = m.site("contact/l_heel").id
    foot = m.body("left_ankle").id
    for _ in range(30):  # settle
        mujoco.mj_step(m, d)
    p0 = d.site_xpos[heel].copy()
    for _ in range(steps):
        d.xfrc_applied[foot, 0] = push_n
        d.qfrc_applied[:] = task.torques(m, d, 0) if task is not None else 0.0
        mujoco.mj_step(m, d)
    return float(np.linalg.norm(d.site_xpos[heel, :2] - p0[:2]))


def test_reference_stance_needs_a_low_still_sole():
    T = 10
    sole = np.zeros((T, 2, 3))
    sole[:, 1, 0] = np.arange(T) * 0.05  # 1.5 m/s at 30 fps
    sole[5:, 0, 2] = 0.1  # lifted from frame 5
    st = reference_stance(sole, 30.0, 0.0, 0.03, 0.1)
    assert st[:5, 0].all() and not st[5:, 0].any()
    assert not st[:, 1].any()


def test_config_is_checked():
    with pytest.raises(ConfigError):
        StanceFootConfig(kd_per_s=-1.0)
    with pytest.raises(ConfigError):
        StanceFootConfig(max_force_m_g=float("nan"))
    assert not StanceFootConfig().active and HOLD.active
    assert mpc_default().stance_foot() == StanceFootConfig()


def test_pushed_sole_is_held_and_the_torque_stays_on_the_leg(world):
    hum, model = world
    q = standing_qpos(hum, model, 5)
    ref = _ref_soles(model, q)
    mass = float(sum(model.body_mass[: model.nbody]))
    task = StanceFootTask(model, ref, _soles(model), 30.0, 0.0, mass, 9.81, HOLD)
    assert task.ref_in_stance.all()
    free = _push_left_foot(model, q[0], None, 200.0, 45)
    held = _push_left_foot(model, q[0], task, 200.0, 45)
    assert free > 0.05, free  # 0.3 s of 200 N slide an unheld foot
    assert held < 0.7 * free, (held, free)
    # the torques act on the left leg's hip, knee and ankle only: no root rows, no residual
    d = mujoco.MjData(model)
    d.qpos[: q.shape[1]] = q[0]
    mujoco.mj_forward(model, d)
    d.qvel[0] = 0.3  # the whole body moving along x: both soles move
    task2 = StanceFootTask(model, ref, _soles(model), 30.0, 0.0, mass, 9.81, HOLD)
    tau = task2.torques(model, d, 0)
    assert np.abs(tau[:6]).max() == 0.0
    nz = np.flatnonzero(np.abs(tau) > 1e-9)
    legs = set(task2.dofs[0].tolist()) | set(task2.dofs[1].tolist())
    assert len(nz) and set(nz.tolist()) <= legs


def test_no_torque_where_the_reference_foot_is_not_in_stance_or_the_sole_is_up(world):
    hum, model = world
    q = standing_qpos(hum, model, 5)
    ref = _ref_soles(model, q)
    mass = float(sum(model.body_mass[: model.nbody]))
    lifted = ref.copy()
    lifted[..., 2] += 0.2  # the reference's feet in the air: no stance
    d = mujoco.MjData(model)
    d.qpos[: q.shape[1]] = q[0]
    mujoco.mj_forward(model, d)
    d.qvel[0] = 0.3
    task = StanceFootTask(model, lifted, _soles(model), 30.0, 0.0, mass, 9.81, HOLD)
    assert not task.ref_in_stance.any()
    assert np.all(task.torques(model, d, 0) == 0.0)
    # the reference in stance but the simulated body 10 cm above the floor: no torque, no anchor
    d.qpos[2] += 0.1
    mujoco.mj_forward(model, d)
    task = StanceFootTask(model, ref, _soles(model), 30.0, 0.0, mass, 9.81, HOLD)
    assert np.all(task.torques(model, d, 0) == 0.0) and task.anchors == [None, None]
    # the hold off (default gains): zero
    d.qpos[2] -= 0.1
    mujoco.mj_forward(model, d)
    off = StanceFootTask(model, ref, _soles(model), 30.0, 0.0, mass, 9.81, StanceFootConfig())
    assert np.all(off.torques(model, d, 0) == 0.0)


def test_flat_target_gives_the_foot_the_reference_orientation_from_the_simulated_shank(world):
    hum, model = world
    q = standing_qpos(hum, model, 5)
    ref = _ref_soles(model, q)
    mass = float(sum(model.body_mass[: model.nbody]))
    task = StanceFootTask(model, ref, _soles(model), 30.0, 0.0, mass, 9.81, StanceFootConfig(flat_gain=1.0))
    full = np.tile(model.qpos0, (len(q), 1))
    full[:, : q.shape[1]] = q
    task.set_reference(model, full)
    d = mujoco.MjData(model)
    d.qpos[:] = full[0]
    knee = model.jnt_qposadr[model.body_jntadr[model.body("left_knee").id]]
    d.qpos[knee : knee + 4] = [np.cos(0.2), np.sin(0.2), 0.0, 0.0]  # the simulated left shank turned 0.4 rad
    mujoco.mj_kinematics(model, d)
    foot = model.body("left_ankle").id
    before = _angle(d.xquat[foot], task.ref_foot_quat[0, 0])
    target = task.flat_targets(model, d, full[0], 0)
    d.qpos[:] = target
    d.qpos[knee : knee + 4] = [np.cos(0.2), np.sin(0.2), 0.0, 0.0]
    mujoco.mj_kinematics(model, d)
    assert before > 0.3
    assert _angle(d.xquat[foot], task.ref_foot_quat[0, 0]) < 1e-6
    # only the ankles change; a reference not in stance leaves the target alone
    changed = np.flatnonzero(np.abs(target - full[0]) > 1e-12)
    ankles = {int(model.jnt_qposadr[model.body_jntadr[model.body(n).id]]) + k for n in ("left_ankle", "right_ankle") for k in range(4)}
    assert set(changed.tolist()) <= ankles
    task.ref_in_stance[:] = False
    assert np.array_equal(task.flat_targets(model, d, full[0], 0), full[0])


def test_levelled_reference_stands_its_sole_boxes_flat_on_the_floor(world):
    hum, model = world
    q = standing_qpos(hum, model, 6)
    ankle = model.jnt_qposadr[model.body_jntadr[model.body("left_ankle").id]]
    q[:, ankle : ankle + 4] = [np.cos(0.09), 0.0, np.sin(0.09), 0.0]  # the left foot turned 0.18 rad about y
    d = mujoco.MjData(model)
    box = model.geom("body/left_ankle/box").id

    def tilt_and_corners(qq):
        d.qpos[: qq.shape[0]] = qq
        mujoco.mj_kinematics(model, d)
        R = d.geom_xmat[box].reshape(3, 3)
        z = [(d.geom_xpos[box] + R @ (model.geom_size[box] * np.array([sx, sy, -1.0])))[2] for sx in (-1, 1) for sy in (-1, 1)]
        return float(np.degrees(np.arccos(min(1.0, R[2, 2])))), np.array(z)

    # lower the turned reference until its heel and ball sites touch the floor (it stands on them)
    d.qpos[: q.shape[1]] = q[0]
    mujoco.mj_kinematics(model, d)
    q[:, 2] -= min(d.site_xpos[model.site(n).id][2] for n in ("contact/l_heel", "contact/l_ball", "contact/r_heel", "contact/r_ball"))
    before, _ = tilt_and_corners(q[0])
    lv, done = level_stance_feet(model, q, 30.0, 0.0)
    after, corners = tilt_and_corners(lv[0])
    assert done[:, 0].all() and before > 5.0
    assert after < 0.5 and np.abs(corners).max() < 0.005, (after, corners)
    assert np.array_equal(lv[:, :7], q[:, :7])  # the root is left alone
    # a reference in the air is not touched
    up = q.copy()
    up[:, 2] += 0.2
    lv_up, done_up = level_stance_feet(model, up, 30.0, 0.0)
    assert not done_up.any() and np.array_equal(lv_up, up)


def _angle(qa: np.ndarray, qb: np.ndarray) -> float:
    return float(2.0 * np.arccos(min(1.0, abs(float(np.dot(qa, qb))))))


def test_mpc_runs_with_the_hold(world):
    hum, model = world
    fast = replace(mpc_default(), samples=6, horizon_s=0.1, sigma_offset_rad=0.05, foot_hold_kp_per_s2=400.0, foot_hold_kd_per_s=40.0,
                   foot_hold_flat=1.0, foot_hold_ik=0.5)
    res = track_motion_mpc(model, standing_qpos(hum, model, 20), 30.0, fast)
    s = res.summary()
    assert not res.fell and s["mean_joint_error_m"] < 0.03, s
    assert s["median_residual_force_m_g"] < 0.05, s
    assert fast.to_json()["foot_hold_kd_per_s"] == 40.0
    # the other round-9 options of the nominal controller run too (bounce damping, continuous plan, no-slip)
    other = replace(mpc_default(), samples=6, horizon_s=0.1, sigma_offset_rad=0.05, bounce_kd_per_s=10.0, continuous_plan=True,
                    noslip_iterations=5, foot_hold_flat=1.0, foot_hold_flat_floor=True, level_reference_feet=True)
    s2 = track_motion_mpc(model, standing_qpos(hum, model, 20), 30.0, other).summary()
    assert not s2["fell"] and s2["mean_joint_error_m"] < 0.03, s2
    with pytest.raises(ConfigError):
        replace(mpc_default(), noslip_iterations=-1)
    with pytest.raises(ConfigError):
        replace(mpc_default(), bounce_kd_per_s=-1.0)
