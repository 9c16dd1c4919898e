"""Tests for the sampling-based MPC tracker (lemo_phys.physics.tracking_mpc): a standing body
tracks with almost no residual root force, a body floating 30 cm needs its weight (or falls);
the tracking check runs it when CheckConfig.tracking_controller == "mpc".

World z-up, metres, seconds; quaternions wxyz.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.physics.tracking import TrackingResult
from lemo_phys.physics.tracking_mpc import MpcTrackingConfig, default_config, track_motion_mpc
from tests.physics.floor_world import standing_qpos

#: few samples: the tests check the mechanics, not the calibration
FAST = replace(default_config(), samples=6, horizon_s=0.1, sigma_offset_rad=0.05)


def test_standing_body_needs_no_residual_and_a_floating_one_does(world):
    hum, model = world
    t0 = time.perf_counter()
    res = track_motion_mpc(model, standing_qpos(hum, model, 30), 30.0, FAST)
    stand_s = time.perf_counter() - t0
    assert isinstance(res, TrackingResult)
    s = res.summary()
    assert s["controller"] == "mpc" and s["rollouts"] > 0
    assert not res.fell and s["frames_simulated"] == 30
    assert s["mean_joint_error_m"] < 0.02, s
    assert s["median_residual_force_m_g"] < 0.05, s
    assert np.median(res.contact_force_n[:, 2]) / (res.mass_kg * 9.81) == pytest.approx(1.0, abs=0.2)
    assert res.qpos.shape == (30, 7 + 4 * 21) and res.residual_force_n.shape == (30, 3) and res.joint_torques_n_m.shape == (30, 63)
    # 30 cm above the floor no contact can carry the body: the residual does, or it drops
    up = track_motion_mpc(model, standing_qpos(hum, model, 20, lift=0.3), 30.0, FAST)
    assert up.fell or up.summary()["median_residual_force_m_g"] > 0.5
    # with a residual budget of 0.3 m g it cannot hover
    low = track_motion_mpc(model, standing_qpos(hum, model, 20, lift=0.3), 30.0, replace(FAST, nominal=replace(FAST.nominal, max_residual_force_m_g=0.3)))
    assert np.nanmax(low.residual_force_m_g) <= 0.3 + 1e-9
    assert low.fell or low.root_height_m[-1] < up.root_height_m[-1] - 0.1
    # without the reference's ghost wrench the dead-band root feedback alone holds the body up
    fb = track_motion_mpc(model, standing_qpos(hum, model, 20, lift=0.3), 30.0, replace(FAST, residual_nominal="zero"))
    assert not fb.fell and np.nanmedian(fb.residual_force_m_g[5:]) > 0.5
    assert 0.05 < np.nanmax(np.abs(fb.root_height_m - up.root_height_m)) < 0.15  # it sags to the tolerance, no further
    assert stand_s < 60.0


def test_config_is_checked_and_serialisable():
    with pytest.raises(ConfigError):
        MpcTrackingConfig(samples=0)
    with pytest.raises(ConfigError):
        MpcTrackingConfig(residual_nominal="half")
    d = default_config().with_floor_z(0.25).to_json()
    assert d["controller"] == "mpc" and d["nominal"]["floor_z_m"] == 0.25 and isinstance(d["offset_parts"], list)


def test_check_selects_the_mpc_controller(world):
    from lemo_phys.physics.checks import CheckConfig
    from lemo_phys.physics.checks import tracking as tracking_check

    hum, model = world
    with pytest.raises(ValueError):
        CheckConfig(tracking_controller="pid")
    out = tracking_check.evaluate(model, standing_qpos(hum, model, 10), 30.0, CheckConfig(tracking_controller="mpc"))
    assert out.details["tracking"]["controller"] == "mpc"
    assert out.summary["median_residual_force_m_g"] < 0.05


def test_deadband_root_wrench_is_zero_within_the_tolerance_and_grows_beyond():
    from lemo_phys.physics.tracking_mpc import deadband_root_wrench

    M = np.diag([70.0, 70.0, 70.0, 10.0, 10.0, 5.0])
    de = np.array([0.3, 0.0, 0.0, 0.0, 0.5, 0.0])
    inside = deadband_root_wrench(M, np.array([0.03, 0.03, 0.0, 0.1, 0.0, 0.0]), de, 100.0, 20.0, 0.05, 0.2)
    assert np.all(inside == 0.0)
    # 8 cm along x: 3 cm beyond a 5 cm tolerance, damping ramped in to 3/5
    w = deadband_root_wrench(M, np.array([0.08, 0.0, 0.0, 0.0, 0.0, 0.0]), de, 100.0, 20.0, 0.05, 0.2)
    assert w[:3] == pytest.approx([70.0 * (100.0 * 0.03 + 20.0 * 0.6 * 0.3), 0.0, 0.0])
    assert np.all(w[3:] == 0.0)
    # continuous at the tolerance
    edge = deadband_root_wrench(M, np.array([0.0500001, 0, 0, 0, 0, 0]), de, 100.0, 20.0, 0.05, 0.2)
    assert np.linalg.norm(edge) < 1e-2
    # orientation beyond its tolerance: a torque through the rotational block
    r = deadband_root_wrench(M, np.array([0.0, 0.0, 0.0, 0.0, 0.4, 0.0]), de, 100.0, 20.0, 0.05, 0.2)
    assert r[4] == pytest.approx(10.0 * (100.0 * 0.2 + 20.0 * 1.0 * 0.5)) and np.all(r[:3] == 0.0)
