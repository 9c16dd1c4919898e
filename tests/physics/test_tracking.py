"""Tests for the tracking controller (lemo_phys.physics.tracking): a standing body tracks with
almost no residual root force, a floating one needs its weight; limits, output file, check.

World z-up, metres, seconds; quaternions wxyz.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from lemo_phys.errors import ConfigError, InputError
from lemo_phys.physics.tracking import TrackingControlConfig, default_config, track_motion, write_simulated_npz
from tests.physics.floor_world import CONTACT_SITES, standing_qpos


@pytest.fixture(scope="module")
def stand_result(world):
    hum, model = world
    t0 = time.perf_counter()
    res = track_motion(model, standing_qpos(hum, model, 45), 30.0)
    return res, time.perf_counter() - t0


def test_standing_body_needs_no_residual(stand_result):
    res, seconds = stand_result
    assert seconds < 15.0
    s = res.summary()
    assert not res.fell and s["frames_simulated"] == 45
    assert s["mean_joint_error_m"] < 0.02
    assert s["median_residual_force_m_g"] < 0.05, s
    # the floor carries the weight (MuJoCo's contact forces in the simulation)
    assert np.median(res.contact_force_n[:, 2]) / (res.mass_kg * 9.81) == pytest.approx(1.0, abs=0.15)
    T = 45
    assert res.qpos.shape == (T, 7 + 4 * 21) and res.joint_error_m.shape == (T,) and res.residual_force_n.shape == (T, 3)
    assert res.joint_torques_n_m.shape == (T, 63) and len(res.dof_names) == 63 and res.saturation.shape == (T, 21)
    assert res.residual_torque_m_g_m.shape == (T,) and res.time_to_fall_s is None and res.fall_reason is None


def test_floating_body_needs_its_weight(world):
    """A reference hovering 30 cm above the floor has no contact: the residual carries it."""
    hum, model = world
    res = track_motion(model, standing_qpos(hum, model, 20, lift=0.3), 30.0)
    assert not res.fell
    assert res.summary()["median_residual_force_m_g"] > 0.9
    # with a residual budget of 0.3 m g it cannot hover: it drops
    low = track_motion(model, standing_qpos(hum, model, 20, lift=0.3), 30.0, replace(default_config(), max_residual_force_m_g=0.3))
    assert np.nanmax(low.residual_force_m_g) <= 0.3 + 1e-9
    assert low.root_height_m[-1] < res.root_height_m[-1] - 0.1
    # a dead-band root feedback leaves the hover to the reference's ghost wrench, within the tolerance
    db = track_motion(model, standing_qpos(hum, model, 20, lift=0.3), 30.0, replace(default_config(), root_tolerance_m=0.05, root_tolerance_rad=0.2))
    assert not db.fell and db.summary()["median_residual_force_m_g"] > 0.9
    assert np.nanmax(np.abs(db.root_height_m - res.root_height_m)) < 0.06
    with pytest.raises(ConfigError):
        TrackingControlConfig(root_tolerance_m=-0.01)


def test_torque_limits_are_applied_and_reported(world):
    hum, model = world
    cfg = TrackingControlConfig(torque_limits_n_m={"knee": 1.0, "hip": 1.0}, default_torque_limit_n_m=math.inf)
    res = track_motion(model, standing_qpos(hum, model, 10), 30.0, cfg)
    parts = res.per_part()
    assert parts["left_knee"]["limit_n_m"] == 1.0 and parts["left_knee"]["peak_n_m"] <= 1.0 + 1e-6
    assert parts["left_knee"]["saturated_ratio"] > 0.5
    assert math.isinf(parts["neck"]["limit_n_m"])
    assert res.summary()["torque_saturation_ratio"] > 0.0
    assert default_config().to_json()["torque_limits_n_m"]["knee"] == 300.0


def test_simulated_npz_round_trip(world, stand_result, tmp_path):
    from lemo_phys.io.amass import read_amass

    hum, _ = world
    res, _ = stand_result
    path = write_simulated_npz(tmp_path / "simulated.npz", hum, res)
    m = read_amass(path)
    assert m.n_frames == 45 and m.fps == 30.0
    assert np.allclose(m.trans[:, 2], res.qpos[:, 2] - hum.rest_joints[0][2], atol=1e-5)


def test_nnls_matches_the_contact_qp():
    """The per-step NNLS solves the problem of contact_qp.solve_contact_forces (daqp)."""
    from scipy.optimize import nnls

    from lemo_phys.physics.contact_qp import ContactFrame, friction_pyramid, solve_contact_forces

    rng = np.random.default_rng(0)
    C = 4
    jac = np.zeros((C, 3, 6))
    pts = rng.uniform(-0.1, 0.1, (C, 3))
    pts[:, 2] = -0.9
    for c in range(C):
        jac[c, :, :3] = np.eye(3)
        jac[c, :, 3:] = -np.array([[0, -pts[c, 2], pts[c, 1]], [pts[c, 2], 0, -pts[c, 0]], [-pts[c, 1], pts[c, 0], 0]])
    nrm = np.tile([0.0, 0.0, 1.0], (C, 1))
    b = np.array([[30.0, -10.0, 600.0, 5.0, -3.0, 1.0]])
    fr = ContactFrame(pts, nrm, jac, np.zeros(C, int), np.zeros(C, int), np.zeros(C))
    sol = solve_contact_forces([fr], b, weight=600.0)
    D = friction_pyramid(nrm, 0.8, 4)
    A = np.einsum("cij,cki->jck", jac, D).reshape(6, C * 4)
    lam, _ = nnls(np.vstack([A, 1e-2 * np.eye(C * 4)]), np.concatenate([b[0] / 600.0, np.zeros(C * 4)]))
    assert np.allclose(600.0 * (A @ lam) - b[0], sol.residual[0], atol=1e-3)


def test_bad_inputs(world):
    hum, model = world
    q = standing_qpos(hum, model, 5)
    with pytest.raises(InputError, match="qpos"):
        track_motion(model, q[:2], 30.0)
    with pytest.raises(InputError, match="fps"):
        track_motion(model, q, 0.0)
    with pytest.raises(InputError, match="non-finite"):
        bad = q.copy()
        bad[2, 0] = np.nan
        track_motion(model, bad, 30.0)
    with pytest.raises(ConfigError, match="kp_root"):
        TrackingControlConfig(kp_root_per_s2=-1.0)
    with pytest.raises(ConfigError, match="knee"):
        TrackingControlConfig(torque_limits_n_m={"knee": -1.0})


def test_tracking_check_judged_on_request(world):
    from lemo_phys.physics.checks import CheckConfig, check_motion

    hum, model = world
    q = standing_qpos(hum, model, 20)
    r = check_motion(model, q, 30.0, contact_sites=CONTACT_SITES, simulate=True)
    assert r.verdicts["tracking"].status == "not judged" and "tracking" not in r.passed
    r = check_motion(model, q, 30.0, CheckConfig(judge_tracking=True), contact_sites=CONTACT_SITES, simulate=True)
    assert r.verdicts["tracking"].status == "pass", r.verdicts["tracking"]
    assert r.series["tracking_residual_force_m_g"].shape == (20,) and r.summary["tracking_fell"] is False
    r = check_motion(model, standing_qpos(hum, model, 20, lift=0.3), 30.0, CheckConfig(judge_tracking=True), contact_sites=CONTACT_SITES, simulate=True)
    assert r.verdicts["tracking"].status == "fail" and "root force" in r.verdicts["tracking"].reason


def test_tracking_check_reads_the_support_criteria(world):
    """With a finite sink limit the judged check (MPC, dead-band residual) fails a hovering motion
    on the sink (1.8 cm: inside the dead band, no residual); a standing motion passes the same limits."""
    from lemo_phys.physics.checks import CheckConfig, check_motion

    hum, model = world
    cfg = CheckConfig(judge_tracking=True, tracking_controller="mpc", max_median_residual_force=10.0, max_tracking_error=1.0, max_tracking_support_sink=0.01)
    r = check_motion(model, standing_qpos(hum, model, 20), 30.0, cfg, contact_sites=CONTACT_SITES, simulate=True)
    assert r.verdicts["tracking"].status == "pass", r.verdicts["tracking"]
    assert any("support foot" in c.label for c in r.verdicts["tracking"].criteria)
    r = check_motion(model, standing_qpos(hum, model, 30, lift=0.018), 30.0, cfg, contact_sites=CONTACT_SITES, simulate=True)
    v = r.verdicts["tracking"]
    assert v.status == "fail" and "hovers" in v.reason, v


def test_tracking_check_judges_a_given_tracking(world):
    """A tracking already run (as the refinement against the simulation does) is judged as the
    check would judge its own run of the same tracker; a tracking of other frames is a bug."""
    from lemo_phys.physics.checks import CheckConfig, check_motion
    from lemo_phys.physics.tracking_mpc import MpcTrackingConfig, track_motion_mpc

    hum, model = world
    q = standing_qpos(hum, model, 20, lift=0.018)
    cfg = CheckConfig(judge_tracking=True, tracking_controller="mpc", max_tracking_support_sink=0.01)
    own = check_motion(model, q, 30.0, cfg, contact_sites=CONTACT_SITES, simulate=True)
    given = track_motion_mpc(model, q, 30.0, MpcTrackingConfig().with_floor_z(0.0))
    reused = check_motion(model, q, 30.0, cfg, contact_sites=CONTACT_SITES, simulate=True, tracking_result=given)
    assert reused.simulation is given
    assert reused.verdicts["tracking"] == own.verdicts["tracking"] and reused.verdicts["tracking"].status == "fail"
    with pytest.raises(ValueError, match="frames"):
        check_motion(model, q[:10], 30.0, cfg, contact_sites=CONTACT_SITES, simulate=True, tracking_result=given)
