"""Tests of lemo_phys.retarget.tracking: the robot tracking its retargeted motion with its own motors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from lemo_phys.errors import ConfigError, InputError
from lemo_phys.retarget.robots import load_robot
from lemo_phys.retarget.tracking import RobotTrackingConfig, motor_limits, track_robot, write_tracked_npz
from lemo_phys.retarget.world import build_world

FPS = 30.0


@pytest.fixture(scope="module")
def g1_world(shared):
    robot = load_robot("g1", shared / "robots")
    return robot, build_world(robot, None)


def standing_qpos(world, T: int) -> np.ndarray:
    """The robot's rest pose (G1: straight legs) with its lowest collision geom on the floor, for T frames."""
    m = world.model
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    mujoco.mj_forward(m, d)
    low = []
    for g in world.robot_geoms:
        if int(m.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_SPHERE):
            low.append(d.geom_xpos[g, 2] - m.geom_size[g, 0])
    q = m.qpos0.copy()
    q[2] -= min(low) - world.floor_z
    return np.tile(q, (T, 1))


def _track(robot, world, qpos, **kw):
    sites = tuple(f.site for f in robot.config.frames)
    feet = tuple(ft.body for ft in robot.config.feet)
    return track_robot(world.model, qpos, FPS, sites, world.floor_z, RobotTrackingConfig(**kw), feet)


def test_standing_pose_is_held(g1_world):
    """Known answer: the G1 standing still on a flat floor stays up for 3 s, within millimetres."""
    robot, world = g1_world
    res = _track(robot, world, standing_qpos(world, 90), judge=True)
    s = res.summary()
    assert not res.fell and s["frames_simulated"] == 90
    assert s["mean_site_error_m"] < 0.01 and s["mean_joint_error_rad"] < 0.01
    assert s["saturated_frames_ratio"] == 0.0
    assert res.verdict().status == "pass"
    # the floor carries the robot's weight
    assert abs(np.nanmean(res.contact_force_n[10:, 2]) / (res.mass_kg * 9.81) - 1.0) < 0.05


def test_floating_robot_is_flagged(g1_world):
    """Corrupted on purpose: the standing robot floated 10 cm drops to the floor and is flagged."""
    robot, world = g1_world
    q = standing_qpos(world, 60)
    q[:, 2] += 0.10
    res = _track(robot, world, q, judge=True)
    s = res.summary()
    assert res.fell or s["mean_site_error_m"] > 0.08
    assert res.verdict().status == "fail"
    assert s["median_unsupplied_root_force_m_g"] > 0.9  # no contact holds the floated reference up


def test_teleported_robot_is_flagged(g1_world):
    """Corrupted on purpose: a 0.3 m sideways jump of the reference cannot be followed with joint torques."""
    robot, world = g1_world
    q = standing_qpos(world, 60)
    q[30:, 1] += 0.30
    res = _track(robot, world, q, judge=True)
    assert res.verdict().status == "fail"
    # judged by default; judge=False reports the measurement only
    default = _track(robot, world, q).verdict()
    assert default.status == "fail" and default.passed is False
    off = _track(robot, world, q, judge=False).verdict()
    assert off.status == "not judged" and off.passed is None and "falls" in off.reason
    assert res.fell or res.summary()["mean_site_error_m"] > 0.1


def test_torque_limits_respected(g1_world):
    """Every applied motor torque stays inside the MJCF's actuatorfrcrange, also when the
    reference asks for far more (a 1 rad knee step); saturation is reported for that joint."""
    robot, world = g1_world
    dofs, motor, limit = motor_limits(world.model)
    assert motor.all() and np.isfinite(limit).all()
    names = robot.joint_names
    assert limit[names.index("left_knee_joint")] == 139.0  # G1's actuatorfrcrange
    q = standing_qpos(world, 30)
    q[10:, 7 + names.index("left_knee_joint")] += 1.0
    res = _track(robot, world, q, stop_on_fall=False)
    ok = np.isfinite(res.torques_n_m).all(axis=1)
    assert (np.abs(res.torques_n_m[ok]) <= limit + 1e-9).all()
    pj = res.per_joint()
    assert pj["left_knee_joint"]["saturated_frames_ratio"] > 0.0
    assert 0.5 * 139.0 < pj["left_knee_joint"]["peak_n_m"] <= 139.0  # frame means of steps at +-139 N m


def test_tracked_npz_round_trips(g1_world, tmp_path: Path):
    robot, world = g1_world
    q = standing_qpos(world, 20)
    res = _track(robot, world, q)
    path = write_tracked_npz(tmp_path / "robot_tracked.npz", res, "g1")
    z = np.load(path)
    np.testing.assert_array_equal(z["qpos"], res.qpos[: res.valid_frames()])
    np.testing.assert_array_equal(z["reference_qpos"], q)
    assert tuple(z["joint_names"]) == robot.joint_names
    assert json.loads(str(z["conventions"]))["quaternion_order"] == "wxyz"
    np.testing.assert_allclose(np.linalg.norm(z["qpos"][:, 3:7], axis=1), 1.0, atol=1e-9)
    assert float(z["fps"]) == FPS and math.isnan(float(z["time_to_fall_s"]))
    assert z["torques_n_m"].shape == (20, len(robot.joint_names))


def test_bad_inputs_and_config(g1_world):
    robot, world = g1_world
    with pytest.raises(InputError, match="robot qpos"):
        track_robot(world.model, np.zeros((2, world.model.nq)), FPS)
    q = standing_qpos(world, 5)
    q[2, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        track_robot(world.model, q, FPS)
    with pytest.raises(ConfigError):
        RobotTrackingConfig(kd_s=-1.0)
    with pytest.raises(InputError, match="site 'no_such_site' is not in the robot model"):
        track_robot(world.model, standing_qpos(world, 5), FPS, site_names=("no_such_site",))


def test_cmu_humanoid_motors_and_limits():
    """Without ../shared: the dm_control CMU humanoid's motors are found, and its torques stay in their limits."""
    robot = load_robot("cmu_humanoid")
    world = build_world(robot, None)
    dofs, motor, limit = motor_limits(world.model)
    assert motor.sum() == world.model.nu and np.isfinite(limit[motor]).all()
    q = np.tile(world.model.qpos0, (6, 1))
    q[:, 2] += 0.2
    res = track_robot(world.model, q, FPS, config=RobotTrackingConfig(stop_on_fall=False))
    ok = np.isfinite(res.torques_n_m).all(axis=1)
    assert (np.abs(res.torques_n_m[ok]) <= limit + 1e-9).all()


def test_seconds_per_100_frames_counts_the_frames_simulated():
    """A run that stopped at a fall after 10 of 100 frames costs its seconds per 11 simulated frames
    (frame 0 and the 10 stepped), not per 100."""
    from lemo_phys.retarget.tracking_result import RobotTrackingResult

    T, J = 100, 2
    q = np.full((T, 9), np.nan)
    q[:11] = 0.0
    nan_t = np.full(T, np.nan)
    res = RobotTrackingResult(
        qpos=q, reference_qpos=np.zeros((T, 9)), joint_names=("a", "b"), motor_joints=np.ones(J, bool), joint_error_rad=nan_t,
        site_names=(), site_error_m=nan_t, torques_n_m=np.zeros((T, J)), torque_limit_n_m=np.ones(J), saturation=np.zeros((T, J)),
        contact_force_n=np.zeros((T, 3)), unsupplied_root_force_m_g=np.zeros(T), root_height_m=nan_t, torso_tilt_deg=nan_t,
        fall_frame=10, time_to_fall_s=10 / FPS, fall_reason="lost", mass_kg=1.0, fps=FPS, seconds=2.2, n_substeps=1,
    )  # fmt: skip
    s = res.summary()
    assert s["frames_simulated"] == 11
    assert math.isclose(s["seconds_per_100_frames"], 100.0 * 2.2 / 11)
