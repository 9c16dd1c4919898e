"""Tests for the tracking statistics that do not depend on the residual (support-foot sink and
slip, root error; lemo_phys.physics.tracking) and for the stance-leg balance feedback of the MPC
(lemo_phys.physics.tracking_balance): a standing body stays within its tolerance at zero
residual; a reference floating 3 cm, which the dead-band residual lets sink onto the floor at no
cost, is flagged by the sink; a sliding reference by the slip.

World z-up, metres, seconds; quaternions wxyz.
"""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.physics.tracking_mpc import MpcTrackingConfig, default_config, track_motion_mpc
from tests.physics.floor_world import standing_qpos

#: few samples: the tests check the mechanics, not the calibration
FAST = replace(default_config(), samples=6, horizon_s=0.1, sigma_offset_rad=0.05)


@pytest.fixture(scope="module")
def runs(world):
    hum, model = world
    # the float stays within the feed-forward's 2 cm contact margin (as a 3 cm float of mocap feet
    # that sit ~1 cm into the floor does): the reference's contacts carry it, no ghost wrench
    return {name: track_motion_mpc(model, standing_qpos(hum, model, T, lift=lift, vx=vx), 30.0, FAST)
            for name, T, lift, vx in (("stand", 30, 0.0, 0.0), ("float", 15, 0.018, 0.0), ("slide", 30, 0.0, 0.15))}  # fmt: skip


def test_standing_body_stays_within_its_tolerance_at_zero_residual(runs):
    r = runs["stand"]
    s = r.summary()
    assert not r.fell and s["median_residual_force_m_g"] < 1e-3 and s["mean_residual_force_m_g"] < 0.005, s
    assert s["max_root_error_m"] < FAST.root_tolerance_m, s
    assert abs(s["mean_support_height_error_m"]) < 0.005 and s["median_support_slip_m_per_s"] < 0.06, s
    assert r.root_error_m.shape == (30, 3) and r.support_height_error_m.shape == (30,) and r.support_error_xy_m.shape == (30, 2)
    assert set(np.unique(r.support_side)) <= {0, 1} and r.support_slip_m_per_s().shape == (29,)


def test_floating_reference_sinks_at_no_cost_and_the_sink_flags_it(runs):
    """1.8 cm is inside the 5 cm dead band: the body stands on the floor, no residual, so the
    residual cannot tell; the support foot is ~1.8 cm below the reference's."""
    stand, flt = runs["stand"].summary(), runs["float"].summary()
    assert not runs["float"].fell
    assert flt["median_residual_force_m_g"] < 0.01, flt  # the residual alone does not see it
    assert flt["mean_support_height_error_m"] == pytest.approx(-0.018, abs=0.006), flt
    assert flt["mean_root_height_error_m"] == pytest.approx(-0.018, abs=0.008), flt
    assert flt["mean_support_height_error_in_contact_m"] == pytest.approx(-0.018, abs=0.006), flt
    assert runs["float"].support_contact.mean() > 0.6 and runs["stand"].support_contact.mean() > 0.9
    assert -flt["mean_support_height_error_m"] > 0.01 > abs(stand["mean_support_height_error_m"])


def test_sliding_reference_is_flagged_by_the_slip(runs):
    """The reference glides at 0.15 m/s; the simulated feet stay planted (friction)."""
    stand, slide = runs["stand"].summary(), runs["slide"].summary()
    assert slide["median_support_slip_m_per_s"] > 0.1 > stand["median_support_slip_m_per_s"], (stand, slide)
    assert slide["median_support_slip_in_contact_m_per_s"] > 0.1 > stand["median_support_slip_in_contact_m_per_s"], (stand, slide)


def test_balance_feedback_keeps_a_standing_body_and_is_validated(world):
    from lemo_phys.physics.tracking_balance import StanceLegs

    hum, model = world
    r = track_motion_mpc(model, standing_qpos(hum, model, 20), 30.0, replace(FAST, balance_gain=1.0))
    s = r.summary()
    assert not r.fell and s["mean_joint_error_m"] < 0.02 and s["median_residual_force_m_g"] < 0.01, s
    # the legs' torques make the ground push the root: a standing body has both feet in contact
    d = mujoco.MjData(model)
    d.qpos[: model.nq] = standing_qpos(hum, model, 1)[0]
    mujoco.mj_forward(model, d)
    for _ in range(20):
        mujoco.mj_step(model, d)
    from lemo_phys.physics.checks.replay import analyse_model

    legs = StanceLegs(model, analyse_model(model).env_geom)
    stance = legs.gains(model, d)
    assert len(stance) == 2 and all(G.shape == (len(dofs), 6) for dofs, G in stance)
    tau = StanceLegs.torques(stance, np.array([10.0, 0, 0, 0, 0, 0]), model.nv)
    assert np.all(tau[:6] == 0.0) and np.abs(tau).sum() > 0.0
    with pytest.raises(ConfigError, match="balance_gain"):
        MpcTrackingConfig(balance_gain=-1.0)
    with pytest.raises(ConfigError, match="balance_gain"):
        MpcTrackingConfig(balance_gain=float("nan"))


def test_support_criteria_follow_the_check_config(runs):
    import math

    from lemo_phys.physics.checks import CheckConfig
    from lemo_phys.physics.checks.tracking_rule import failure_reason, support_criteria

    assert support_criteria(runs["stand"].summary(), CheckConfig()) == ()  # inf: no criterion
    cfg = CheckConfig(max_tracking_support_sink=0.01, max_tracking_support_slip=0.1, max_tracking_root_error=0.2)
    stand = support_criteria(runs["stand"].summary(), cfg)
    assert len(stand) == 3 and all(c.passed for c in stand) and failure_reason(stand) is None
    flt = support_criteria(runs["float"].summary(), cfg)
    assert not flt[0].passed and flt[0].unit == "mm" and flt[0].limit == 10.0
    assert "hovers" in failure_reason(flt)
    slide = support_criteria(runs["slide"].summary(), cfg)
    assert not slide[1].passed and "slides" in failure_reason(slide)
    missing = support_criteria({}, cfg)
    assert not any(c.passed for c in missing) and "not measured" in failure_reason(missing)
    assert cfg.thresholds()["max_tracking_root_error"] == 0.2 and CheckConfig().thresholds()["max_tracking_support_sink"] is None
    for bad in (-0.01, math.nan, -math.inf):
        with pytest.raises(ValueError, match="max_tracking_support_slip must be a number >= 0 or inf"):
            CheckConfig(max_tracking_support_slip=bad)
