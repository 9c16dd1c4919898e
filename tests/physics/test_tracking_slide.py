"""Tests for what lets the tracking check see a sliding stance foot: the stance-gap rate of
:class:`lemo_phys.physics.tracking.TrackingResult` (how fast the reference's planted soles move
away from the simulated planted ones over each stance) and the MPC's stance-sole term
(:func:`lemo_phys.physics.tracking_mpc.sole_slip_cost`), on constructed cases: soles that hold
give ~0, a reference sole gliding at 0.15 m/s over a held one gives 0.15 m/s; a standing body
simulated with the defaults stays up for 1 s and its stance gap stays ~0, and a reference that
glides at 0.15 m/s is flagged.

World z-up, metres, seconds; quaternions wxyz.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lemo_phys.physics.tracking import stance_gap_rates
from lemo_phys.physics.tracking_mpc import default_config, reference_soles_down, sole_slip_cost, track_motion_mpc
from tests.physics.floor_world import standing_qpos


def _soles(T: int, v_ref_m_per_s: float, v_sim_m_per_s: float = 0.0, lift_from: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Two sole points on the floor at 30 fps: the reference's move along y at ``v_ref``, the
    simulated ones at ``v_sim``; from frame ``lift_from`` on both lift 10 cm (a swing)."""
    t = np.arange(T) / 30.0
    base = np.array([[0.0, 0.0, 0.005], [0.2, 0.0, 0.005]])
    sim = np.repeat(base[None], T, axis=0)
    ref = sim.copy()
    ref[:, :, 1] += v_ref_m_per_s * t[:, None]
    sim[:, :, 1] += v_sim_m_per_s * t[:, None]
    if lift_from is not None:
        sim[lift_from:, :, 2] += 0.1
        ref[lift_from:, :, 2] += 0.1
    return sim, ref


def _mean_rate(soles: tuple[np.ndarray, np.ndarray], **kw) -> float | None:
    rate, dur = stance_gap_rates(*soles, 30.0, **kw)
    return float(np.sum(rate * dur) / np.sum(dur)) if len(rate) else None


def test_stance_gap_rate_is_zero_for_held_soles_and_the_glide_speed_under_a_gliding_reference():
    rate, dur = stance_gap_rates(*_soles(30, 0.0), 30.0)
    assert len(rate) == 2 and np.allclose(rate, 0.0) and np.allclose(dur, 29 / 30)
    assert _mean_rate(_soles(30, 0.15)) == pytest.approx(0.15, abs=1e-9)
    # a simulated sole dragged along with the reference is not planted: no stance, nothing measured
    assert _mean_rate(_soles(30, 0.15, v_sim_m_per_s=0.15), speed_m_per_s=0.1) is None
    # a stance ends when the soles lift
    rate, dur = stance_gap_rates(*_soles(30, 0.15, lift_from=12), 30.0)
    assert len(rate) == 2 and np.allclose(dur, 11 / 30) and np.allclose(rate, 0.15)
    assert _mean_rate(_soles(30, 0.15, lift_from=3)) is None  # 2 frame pairs < 0.1 s: too short to count


def test_stance_gap_rate_cancels_jitter_over_a_stance():
    rng = np.random.default_rng(0)
    sim, ref = _soles(60, 0.0)
    ref[:, :, :2] += rng.normal(0.0, 0.003, ref[:, :, :2].shape)  # 3 mm jitter: ~0.13 m/s frame to frame
    assert _mean_rate((sim, ref)) < 0.01


def test_sole_slip_cost_counts_simulated_soles_on_the_floor_where_the_reference_is_down():
    n, F, K = 2, 3, 2
    xs = np.zeros((n, F + 1, K, 3))
    xs[1, :, 0, 0] = 0.1 * np.arange(F + 1) / 30.0  # rollout 1 drags sole 0 at 0.1 m/s
    down = np.ones((F + 1, K), dtype=bool)
    per_s = np.full(F, 30.0)
    c = sole_slip_cost(xs, down, per_s, 0.03)
    assert np.allclose(c[0], 0.0) and np.allclose(c[1], 0.1**2 / 2)  # mean over the 2 counted soles
    assert np.allclose(sole_slip_cost(xs, np.zeros_like(down), per_s, 0.03), 0.0)  # reference in the air
    xs_air = xs.copy()
    xs_air[..., 2] = 0.1
    assert np.allclose(sole_slip_cost(xs_air, down, per_s, 0.03), 0.0)  # simulated foot in swing: free


def test_reference_soles_down_needs_low_and_slow():
    T = 10
    ref = np.zeros((T, 3, 3))
    ref[:, 1, 0] = 0.5 * np.arange(T) / 30.0  # 0.5 m/s: a swing foot skimming the floor
    ref[:, 2, 2] = 0.05  # 5 cm up
    down = reference_soles_down(ref, 30.0, 0.0, 0.03, 0.3)
    assert down[:, 0].all() and not down[:, 1].any() and not down[:, 2].any()


@pytest.fixture(scope="module")
def runs(world):
    hum, model = world
    cfg = default_config()
    return {
        "stand": track_motion_mpc(model, standing_qpos(hum, model, 30), 30.0, cfg),
        "slide": track_motion_mpc(model, standing_qpos(hum, model, 45, vx=0.15), 30.0, replace(cfg, samples=16)),
    }


def test_standing_body_stays_up_for_1s_with_the_defaults_and_its_stance_gap_is_zero(runs):
    r = runs["stand"]
    s = r.summary()
    assert not r.fell and r.n_frames == 30
    assert s["mean_joint_error_m"] < 0.02, s
    assert s["stance_gap_rate_m_per_s"] is not None and s["stance_gap_rate_m_per_s"] < 0.04, s  # the simulated soles creep a little
    assert s["stance_seconds"] > 3.0  # six sole points planted most of the second


def test_reference_gliding_at_015_m_per_s_is_flagged_by_the_stance_glide(runs):
    from lemo_phys.physics.checks import CheckConfig
    from lemo_phys.physics.checks.tracking_rule import MPC_RULE_LIMITS, failure_reason, support_criteria

    s, stand = runs["slide"].summary(), runs["stand"].summary()
    assert not runs["slide"].fell
    assert s["stance_gap_rate_m_per_s"] > 0.1 > 0.04 > stand["stance_gap_rate_m_per_s"], (s, stand)
    assert s["stance_glide_m_per_s"] > 0.1 > 0.04 > stand["stance_glide_m_per_s"], (s, stand)  # the rule's glide criterion
    cfg = CheckConfig(judge_tracking=True, tracking_controller="mpc", **MPC_RULE_LIMITS)
    crit = {c.label: c for c in support_criteria(s, cfg)}
    gap = [c for label, c in crit.items() if "planted soles" in label]
    assert len(gap) == 1 and "one direction" in gap[0].label and not gap[0].passed, gap
    assert "glides" in failure_reason(tuple(crit.values()))
    assert all(c.passed for c in support_criteria(stand, cfg))
