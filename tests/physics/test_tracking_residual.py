"""Tests for the tracking statistics that flag corrupted motion (lemo_phys.physics.tracking):
the residual peak over 0.3 s, the root error's frame-to-frame jump and the sustained slip of the
simulated contacts, on constructed cases: a standing body needs ~0 of each; a body held 3 cm
above the floor needs about its weight vertically; a one-frame 10 cm root jump is flagged; a
body dragged along a reference that glides at 0.15 m/s drags its feet.

World z-up, metres, seconds; quaternions wxyz.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lemo_phys.physics.tracking import _rolling_max
from lemo_phys.physics.tracking_mpc import default_config, track_motion_mpc
from tests.physics.floor_world import standing_qpos

#: few samples: the tests check the mechanics, not the calibration
FAST = replace(default_config(), samples=6, horizon_s=0.1, sigma_offset_rad=0.05)


def _teleport(q: np.ndarray, at: int, dx_m: float) -> np.ndarray:
    out = q.copy()
    out[at:, 0] += dx_m
    return out


@pytest.fixture(scope="module")
def runs(world):
    hum, model = world
    stand = standing_qpos(hum, model, 30)
    return {
        "stand": track_motion_mpc(model, stand, 30.0, FAST),
        "held": track_motion_mpc(model, standing_qpos(hum, model, 20, lift=0.03), 30.0, FAST),
        "teleport": track_motion_mpc(model, _teleport(stand, 15, 0.10), 30.0, FAST),
        "slide": track_motion_mpc(model, standing_qpos(hum, model, 60, vx=0.15), 30.0, FAST),
    }


def test_rolling_max_leaves_nans_out_of_each_mean():
    x = np.array([0.0, 1.0, np.nan, 3.0, 0.0])
    assert _rolling_max(x, 2) == pytest.approx(3.0)  # the window (nan, 3) averages its one value
    assert _rolling_max(x, 3) == pytest.approx(2.0)  # (0, 1, nan) 0.5, (1, nan, 3) 2, (nan, 3, 0) 1.5
    assert _rolling_max(np.array([np.nan, np.nan]), 1) is None
    assert _rolling_max(np.array([2.0]), 5) == pytest.approx(2.0)  # shorter than the window: its mean


def test_standing_body_needs_nothing(runs):
    r = runs["stand"]
    s = r.summary()
    assert not r.fell
    assert s["max_residual_force_03s_m_g"] < 0.01, s
    assert s["max_root_error_jump_m"] < 0.01, s
    assert s["median_contact_drift_1s_m_per_s"] < 0.03, s
    assert r.contact_slip_velocity_m_per_s.shape == (30, 3) and np.isfinite(r.contact_slip_velocity_m_per_s).all()
    assert r.contact_drift_m_per_s(1.0).shape == (1,) and r.contact_drift_m_per_s(0.3).shape == (22,)
    assert r.root_error_jump_m().shape == (29,)


def test_body_held_3cm_above_the_floor_needs_its_weight_vertically(runs):
    """No contact within the feed-forward's 2 cm margin: the reference's ghost wrench, its whole
    weight, holds it up (the root residual's vertical component)."""
    r = runs["held"]
    assert not r.fell
    w = r.mass_kg * 9.81
    fz = r.residual_force_n[5:, 2] / w
    assert np.median(fz) == pytest.approx(1.0, abs=0.15), fz
    assert r.summary()["max_residual_force_03s_m_g"] > 0.85
    assert r.residual_peak_m_g(0.3) > 10 * runs["stand"].residual_peak_m_g(0.3)


def test_one_frame_root_jump_is_flagged(runs):
    from lemo_phys.physics.checks import CheckConfig
    from lemo_phys.physics.checks.tracking_rule import failure_reason, support_criteria

    stand, tele = runs["stand"].summary(), runs["teleport"].summary()
    assert tele["max_root_error_jump_m"] > 0.06 > 0.01 > stand["max_root_error_jump_m"], (stand, tele)
    assert int(np.argmax(runs["teleport"].root_error_jump_m())) == 14  # frames 14 -> 15
    cfg = CheckConfig(max_tracking_root_jump=0.03)
    ok, bad = support_criteria(stand, cfg), support_criteria(tele, cfg)
    assert len(ok) == 1 and ok[0].passed and ok[0].unit == "mm" and ok[0].limit == pytest.approx(30.0)
    assert not bad[0].passed and "jumps" in failure_reason(bad)


def test_body_dragged_along_a_sliding_reference_drags_its_feet(runs):
    """The planted feet hold until the root is 5 cm behind (the dead band); then the residual
    drags the body, and its contact points slide at about the reference's 0.15 m/s."""
    stand, slide = runs["stand"].summary(), runs["slide"].summary()
    assert not runs["slide"].fell
    assert slide["median_contact_drift_1s_m_per_s"] > 0.07 > 0.03 > stand["median_contact_drift_1s_m_per_s"], (stand, slide)
    assert slide["max_contact_drift_1s_m_per_s"] < 0.3, slide


def test_planted_soles_under_a_gliding_reference_show_its_speed(runs):
    """Where the simulated soles stand planted, the reference's glide at 0.15 m/s; a standing
    reference's are still."""
    stand, slide = runs["stand"], runs["slide"]
    assert stand.sole_pos_m.shape == stand.ref_sole_pos_m.shape == (30, 6, 3)
    assert stand.summary()["median_planted_sole_slip_m_per_s"] < 0.02, stand.summary()
    assert stand.summary()["planted_sole_share"] > 0.9
    assert slide.summary()["median_planted_sole_slip_m_per_s"] == pytest.approx(0.15, abs=0.03), slide.summary()


def test_the_tuned_rule_passes_a_standing_body_and_flags_a_teleport(runs):
    from lemo_phys.physics.checks import CheckConfig
    from lemo_phys.physics.checks.tracking_rule import MPC_RULE_LIMITS, failure_reason, support_criteria

    cfg = CheckConfig(judge_tracking=True, tracking_controller="mpc", **MPC_RULE_LIMITS)
    stand = support_criteria(runs["stand"].summary(), cfg)
    assert len(stand) == 3 and all(c.passed for c in stand)  # sink, root jump and stance gap
    tele = support_criteria(runs["teleport"].summary(), cfg)
    assert "jumps" in failure_reason(tele)
