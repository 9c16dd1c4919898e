"""Robot tracking by sampling MPC (lemo_phys.retarget.tracking_mpc): known answers on G1 and a one-joint model."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.retarget.robots import load_robot
from lemo_phys.retarget.tracking import RobotTrackingConfig, motor_limits
from lemo_phys.physics.tracking_balance import StanceLegs
from lemo_phys.retarget.tracking_mpc import RobotMpcConfig, horizon_frames, root_drift_torques, servo_model, servo_saturation, track_robot_mpc
from lemo_phys.retarget.world import build_world
from tests.retarget.test_tracking import FPS, standing_qpos

#: a small MPC (fast in tests): 8 samples over 0.1 s
SMALL = dict(samples=8, horizon_s=0.1, threads=1)

PENDULUM = """
<mujoco>
  <option timestep="0.002"/>
  <worldbody>
    <body name="link" pos="0 0 1">
      <joint name="hinge" type="hinge" axis="0 1 0" actuatorfrcrange="-5 5"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="hinge" ctrlrange="-1 1"/></actuator>
</mujoco>
"""


@pytest.fixture(scope="module")
def g1_world(shared):
    robot = load_robot("g1", shared / "robots")
    return robot, build_world(robot, None)


def _track(robot, world, qpos, nominal=None, **kw):
    sites = tuple(f.site for f in robot.config.frames)
    feet = tuple(ft.body for ft in robot.config.feet)
    cfg = RobotMpcConfig(nominal=nominal or RobotTrackingConfig(judge=True), **{**SMALL, **kw})
    return track_robot_mpc(world.model, qpos, FPS, sites, world.floor_z, cfg, feet)


def test_servo_clips_at_the_torque_limit_and_counts_saturation():
    """Known answer: a servo asked for 100 N m on a 5 N m joint applies 5 N m and is saturated;
    asked for 1 N m it applies 1 N m and is not."""
    m = mujoco.MjModel.from_xml_string(PENDULUM)
    m.opt.gravity[:] = 0.0
    dofs = np.array([0])
    kp, kd, lim = np.array([100.0]), np.array([0.0]), np.array([5.0])
    ms, act_of = servo_model(m, kp, kd, lim, dofs)
    assert act_of.tolist() == [0] and ms.actuator_ctrllimited[0] == 0
    d = mujoco.MjData(ms)
    for err_rad, want_n_m, sat_want in ((1.0, 5.0, True), (-1.0, -5.0, True), (0.01, 1.0, False)):
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.ctrl[0] = err_rad
        mujoco.mj_forward(ms, d)
        tau, sat = servo_saturation(d.qpos[:1], d.qvel[:1], np.array([err_rad]), kp, kd, lim)
        assert d.qfrc_actuator[0] == pytest.approx(want_n_m, rel=1e-6)
        assert tau[0] == pytest.approx(100.0 * err_rad) and bool(sat[0]) is sat_want
    # damping is part of the servo: -kd v at zero position error
    ms2, _ = servo_model(m, kp, np.array([2.0]), lim, dofs)
    d2 = mujoco.MjData(ms2)
    d2.qvel[0] = 1.0
    mujoco.mj_forward(ms2, d2)
    assert d2.qfrc_actuator[0] == pytest.approx(-2.0)
    # the original model is untouched
    assert m.actuator_gainprm[0, 0] == 1.0 and m.actuator_ctrllimited[0] == 1


def test_config_is_validated():
    with pytest.raises(ConfigError):
        RobotMpcConfig(samples=0)
    with pytest.raises(ConfigError):
        RobotMpcConfig(horizon_s=0.0)
    with pytest.raises(ConfigError):
        RobotMpcConfig(w_foot=-1.0)
    with pytest.raises(ConfigError):
        RobotMpcConfig(knots=1)
    with pytest.raises(ConfigError):
        RobotMpcConfig(cost_past_end=1)
    assert RobotMpcConfig().to_json()["controller"] == "mpc"


def test_mpc_keeps_g1_standing(g1_world):
    """Known answer: G1 standing still on a flat floor stays up for 1 s, within millimetres, no motor saturated."""
    robot, world = g1_world
    res = _track(robot, world, standing_qpos(world, 31))
    s = res.summary()
    assert not res.fell and s["frames_simulated"] == 31
    assert s["mean_site_error_m"] < 0.01 and s["mean_joint_error_rad"] < 0.01
    assert s["saturated_frames_ratio"] == 0.0
    assert res.verdict().status == "pass"
    assert res.rollouts == 30 * SMALL["samples"] and res.controller == "mpc"
    assert abs(np.nanmean(res.contact_force_n[10:, 2]) / (res.mass_kg * 9.81) - 1.0) < 0.05


def test_floating_reference_is_flagged_and_torques_stay_within_limits(g1_world):
    """Known answer: a reference floated 10 cm cannot be held with joint torques (fall or large
    error, verdict fail), and no applied torque exceeds its limit while the motors saturate."""
    robot, world = g1_world
    q = standing_qpos(world, 31)
    q[:, 2] += 0.10
    q[:, 7:] += 0.3 * np.sin(np.linspace(0, 2 * math.pi, 31))[:, None]  # and a joint motion that saturates some motors
    res = _track(robot, world, q)
    assert res.verdict().status == "fail"
    _, motor, limit = motor_limits(world.model)
    ok = np.isfinite(res.torques_n_m).all(axis=1)
    assert (np.abs(res.torques_n_m[ok][:, motor]) <= limit[motor] + 1e-6).all()
    assert res.saturated_frames_ratio() > 0.0


def test_static_noise_schedule_leaves_a_still_reference_to_the_servo(g1_world):
    """A still reference (sites at rest) with the noise scaled to 0 samples only the current plan
    and no offset: the MPC then executes exactly the nominal servo, as with no sampling at all;
    with the full noise (fraction 1) it does not."""
    robot, world = g1_world
    q = standing_qpos(world, 8)
    servo = _track(robot, world, q, iterations=0)
    still = _track(robot, world, q, static_sigma_fraction=0.0)
    noisy = _track(robot, world, q, static_sigma_fraction=1.0)
    np.testing.assert_array_equal(still.qpos, servo.qpos)
    assert not np.array_equal(noisy.qpos, servo.qpos)


def test_horizon_frames_drop_the_frames_past_the_clip_end():
    """Known answer: 4 physics steps per frame, a horizon of 12 steps (boundaries at steps 3, 7, 11)
    on a 10-frame clip. From frame 2 all three land in the clip (frames 3, 4, 5); from frame 8
    (step 32) they land on frames 9, 10, 11: without ``past_end`` only the first stays, with it all
    three stay, compared with the last frame (9)."""
    fh = np.array([3, 7, 11])
    steps, frames = horizon_frames(fh, 8, 4, 10, past_end=False)
    assert steps.tolist() == [3, 7, 11] and frames.tolist() == [3, 4, 5]
    steps, frames = horizon_frames(fh, 32, 4, 10, past_end=False)
    assert steps.tolist() == [3] and frames.tolist() == [9]
    steps, frames = horizon_frames(fh, 32, 4, 10, past_end=True)
    assert steps.tolist() == [3, 7, 11] and frames.tolist() == [9, 9, 9]
    # the last step the tracker plans from (frame T - 2) keeps its first boundary
    steps, frames = horizon_frames(fh, 8 * 4, 4, 10, past_end=False)
    assert len(steps) >= 1


def test_cost_past_end_changes_only_the_last_horizon_of_the_clip(g1_world):
    """The same moving reference tracked with and without costing past the clip's end: identical
    (same draws, same costs) until the horizon (3 frames) reaches past the last frame, different
    after it, because a held last frame is no longer asked for."""
    robot, world = g1_world
    T = 16
    q = standing_qpos(world, T)
    q[:, 7:] += 0.15 * np.sin(np.linspace(0, math.pi, T))[:, None]  # a joint motion still moving at the end
    held = _track(robot, world, q, cost_past_end=True)
    dropped = _track(robot, world, q, cost_past_end=False)
    n_h = round(SMALL["horizon_s"] * FPS)
    last = T - 1 - n_h  # the last frame planned from whose horizon stays in the clip
    np.testing.assert_array_equal(held.qpos[: last + 2], dropped.qpos[: last + 2])  # up to the state that plan leads to
    assert not np.array_equal(held.qpos[last + 2 :], dropped.qpos[last + 2 :])


def test_root_drift_torques_need_a_foot_on_the_ground(g1_world):
    """Known answer: standing G1 (both feet on the floor) gets leg torques for a horizontal root
    force, and twice the force gives twice the torques; lifted 0.5 m off the floor it gets none."""
    robot, world = g1_world
    m = world.model
    dofs, motor, _ = motor_limits(m)
    md = dofs[motor]
    env = np.zeros(m.ngeom, dtype=bool)
    env[world.scene_geoms] = True  # the floor
    legs = StanceLegs(m, env, tuple(ft.body for ft in robot.config.feet), actuated_dofs=md)
    d = mujoco.MjData(m)
    d.qpos[:] = standing_qpos(world, 1)[0]
    d.qpos[2] -= 0.002  # the soles just in contact
    mujoco.mj_forward(m, d)
    assert d.ncon > 0
    one = root_drift_torques(legs, m, d, np.array([0.05, 0.0]), np.zeros(2), 30.0, 10.0, 0.0, len(md))
    two = root_drift_torques(legs, m, d, np.array([0.10, 0.0]), np.zeros(2), 30.0, 10.0, 0.0, len(md))
    assert np.abs(one).max() > 0.1
    np.testing.assert_allclose(two, 2.0 * one, rtol=1e-9)
    d.qpos[2] += 0.5
    mujoco.mj_forward(m, d)
    assert not root_drift_torques(legs, m, d, np.array([0.05, 0.0]), np.zeros(2), 30.0, 10.0, 0.0, len(md)).any()


def test_root_drift_feedback_moves_the_root_towards_a_drifting_reference(g1_world):
    """Known answer: a standing reference whose root (feet and all) slides 3 cm forward over 1 s.
    The nominal servo alone (no sampling) leaves the root where it was; with the root drift feedback
    the robot leans the root towards the reference, so its root moves forward and the site error is smaller."""
    robot, world = g1_world
    T = 31
    q = standing_qpos(world, T)
    q[:, 0] += np.linspace(0.0, 0.03, T)
    off = _track(robot, world, q, iterations=0)
    on = _track(robot, world, q, iterations=0, kp_root_xy_per_s2=10.0, kd_root_xy_per_s=3.0)
    assert not off.fell and not on.fell
    dx_off, dx_on = off.qpos[-1, 0] - off.qpos[0, 0], on.qpos[-1, 0] - on.qpos[0, 0]
    assert abs(dx_off) < 0.005 and dx_on > 0.01
    assert np.nanmean(on.site_error_m) < 0.8 * np.nanmean(off.site_error_m)
    with pytest.raises(ConfigError):
        RobotMpcConfig(kp_root_xy_per_s2=-1.0)
