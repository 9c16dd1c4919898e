"""The reference's own demand (lemo_phys.retarget.tracking_demand): known answers on G1 and constructed feed-forwards."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lemo_phys.retarget.robots import load_robot
from lemo_phys.retarget.tracking_demand import demand_from_feedforward
from lemo_phys.retarget.tracking_result import RobotTrackingConfig, RobotTrackingResult, motor_limits, reference_demand
from lemo_phys.retarget.world import build_world
from tests.retarget.test_tracking import FPS, standing_qpos


@pytest.fixture(scope="module")
def g1_world(shared):
    robot = load_robot("g1", shared / "robots")
    return robot, build_world(robot, None)


def test_standing_robot_needs_gravity_torques_within_limits_and_no_root_wrench(g1_world):
    """Known answer: G1 standing still on the floor needs only gravity torques (nonzero at the
    legs, well inside every limit) and the floor carries it: ~0 unsupplied root force."""
    _, world = g1_world
    d = reference_demand(world.model, standing_qpos(world, 30), FPS)
    s = d.summary()
    assert s["over_limit_frames_ratio"] == 0.0
    assert s["max_root_force_m_g"] < 0.01 and s["median_root_torque_m"] < 0.01
    assert 0.0 < s["peak_limit_ratio"] < 0.5
    knee = d.joint_names.index("left_knee_joint")
    assert np.abs(d.joint_torque_n_m[:, knee]).max() > 0.1  # gravity acts on the straight leg's knee too
    assert d.mass_kg > 20.0


def test_floating_reference_needs_a_root_force_of_its_weight(g1_world):
    """Corrupted on purpose: the standing pose 3 cm above the floor has no contact to stand on,
    so the root must be held up by about one body weight."""
    _, world = g1_world
    q = standing_qpos(world, 30)
    q[:, 2] += 0.03
    s = reference_demand(world.model, q, FPS).summary()
    assert 0.9 < s["median_root_force_m_g"] < 1.1
    assert s["root_force_frames_ratio"] == 1.0


def test_teleported_reference_needs_a_root_force_spike(g1_world):
    """Corrupted on purpose: a 10 cm sideways jump at mid-clip needs a horizontal root force no
    friction cone supplies in the frames around the jump, and none elsewhere."""
    _, world = g1_world
    q = standing_qpos(world, 40)
    q[20:, 1] += 0.10
    d = reference_demand(world.model, q, FPS)
    assert d.root_force_m_g.max() > 0.15
    assert d.root_force_m_g[:12].max() < 0.01 and d.root_force_m_g[-12:].max() < 0.01


def test_joint_over_its_limit_is_counted():
    """Constructed feed-forward: a joint that needs 150 N m against a 139 N m limit in one of
    four frames is over its limit in 25 % of frames; an unlimited or passive joint never is."""
    T, nv = 4, 6 + 3
    tau = np.zeros((T, nv))
    tau[:, 6] = 100.0
    tau[2, 6] = -150.0  # over the 139 N m limit (sign does not matter)
    tau[:, 7] = 1e4  # unlimited motor
    tau[:, 8] = 50.0  # passive joint
    tau[:, 2] = 9.81 * 10.0 * 0.5  # half the weight of a 10 kg robot on the root, vertical
    d = demand_from_feedforward(tau, ("a", "b", "c"), np.array([6, 7, 8]), np.array([True, True, False]), np.array([139.0, np.inf, 0.0]), 10.0, 9.81)
    assert d.over_limit_frames_ratio() == pytest.approx(0.25)
    assert d.over_limit()[:, 1:].sum() == 0
    pj = d.per_joint()
    assert set(pj) == {"a", "b"}
    assert pj["a"]["over_limit_frames_ratio"] == pytest.approx(0.25) and pj["a"]["peak_n_m"] == pytest.approx(150.0)
    assert pj["a"]["peak_limit_ratio"] == pytest.approx(150.0 / 139.0)
    assert pj["b"]["limit_n_m"] is None and pj["b"]["peak_limit_ratio"] is None
    np.testing.assert_allclose(d.root_force_m_g, 0.5)
    assert d.summary(0.4)["root_force_frames_ratio"] == 1.0 and d.summary(0.6)["root_force_frames_ratio"] == 0.0
    with pytest.raises(ValueError):
        demand_from_feedforward(tau[:, :4], ("a",), np.array([3]), np.array([True]), np.array([1.0]), 10.0, 9.81)


def _result(demand, fell: bool, site_m: float, judge: bool = True) -> RobotTrackingResult:
    """A tracking result with the given demand, fall and site error (the other fields neutral)."""
    T, J = demand.n_frames, len(demand.joint_names)
    q = np.zeros((T, 7 + J))
    q[:, 3] = 1.0
    return RobotTrackingResult(
        qpos=q, reference_qpos=q.copy(), joint_names=demand.joint_names, motor_joints=demand.motor_joints, joint_error_rad=np.zeros(T),
        site_names=(), site_error_m=np.full(T, site_m), torques_n_m=np.zeros((T, J)), torque_limit_n_m=demand.torque_limit_n_m,
        saturation=np.ones((T, J)), contact_force_n=np.zeros((T, 3)), unsupplied_root_force_m_g=demand.root_force_m_g, root_height_m=np.ones(T),
        torso_tilt_deg=np.zeros(T), fall_frame=T // 2 if fell else None, time_to_fall_s=0.5 if fell else None, fall_reason="lost" if fell else None,
        mass_kg=demand.mass_kg, fps=FPS, seconds=1.0, n_substeps=15, config=RobotTrackingConfig(judge=judge), demand=demand,
    )  # fmt: skip


def test_verdict_judges_the_reference_not_the_controllers_saturation():
    """The verdict passes a performed motion whose controller is saturated in every frame (a
    measurement, not a criterion), and fails a reference over a torque limit or needing a root
    force, a fall, or a site error over the limit; with ``judge=False`` it is "not judged"."""
    T = 50
    tau = np.zeros((T, 7))
    tau[:, 6] = 10.0
    ok = demand_from_feedforward(tau, ("a",), np.array([6]), np.array([True]), np.array([139.0]), 10.0, 9.81)
    assert _result(ok, False, 0.05).verdict().status == "pass"
    assert "100 % of frames" in _result(ok, False, 0.05).verdict().reason  # the saturation is reported
    over = tau.copy()
    over[:5, 6] = 200.0  # 10 % of frames over the limit
    assert _result(replace(ok, joint_torque_n_m=over[:, 6:]), False, 0.05).verdict().status == "fail"
    rf = ok.root_force_m_g.copy()
    rf[25] = 0.3  # one frame needing 0.3 m g from nothing
    v = _result(replace(ok, root_force_m_g=rf), False, 0.05).verdict()
    assert v.status == "fail" and "beyond the robot" in v.reason
    assert _result(ok, True, 0.05).verdict().status == "fail"
    assert _result(ok, False, 0.15).verdict().status == "fail"
    off = _result(ok, False, 0.05, judge=False).verdict()
    assert off.status == "not judged" and off.passed is None
    assert RobotTrackingConfig().judge  # judged by default
    j = _result(ok, False, 0.05).to_json()
    assert j["reference_demand"]["summary"]["over_limit_frames_ratio"] == 0.0 and "a" in j["reference_demand"]["per_joint"]


def test_tracker_results_carry_the_demand(g1_world):
    """Both trackers attach the reference's demand (the PD tracker here, with the feed-forward off:
    the demand is computed either way)."""
    from lemo_phys.retarget.tracking import track_robot

    robot, world = g1_world
    dofs, motor, limit = motor_limits(world.model)
    res = track_robot(world.model, standing_qpos(world, 10), FPS, (), world.floor_z, RobotTrackingConfig(feedforward=False))
    assert res.demand is not None and res.demand.n_frames == 10
    np.testing.assert_array_equal(res.demand.torque_limit_n_m, limit)
    assert res.summary()["reference_over_limit_frames_ratio"] == 0.0
