"""Tests for the MPC tracker's foot-phase term (lemo_phys.physics.tracking_mpc: support_weights,
support_cost, MpcTrackingConfig.w_support) and for the default controller keeping a standing body
up for 1 s.

World z-up, metres, seconds; quaternions wxyz.
"""

from __future__ import annotations

import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.physics.tracking_mpc import (
    MpcTrackingConfig,
    default_config,
    foot_bodies,
    perturbations,
    support_cost,
    support_weights,
    track_motion_mpc,
)
from tests.physics.floor_world import standing_qpos

NAMES = ["pelvis", "left_ankle", "left_foot", "right_ankle", "right_foot"]


def _ref(left_z: float, right_z: float) -> np.ndarray:
    """(1, 5, 3) body origins: pelvis at 0.9 m, each side's ankle 5 cm above its foot body."""
    return np.array([[[0.0, 0.0, 0.9], [0.0, 0.1, left_z + 0.05], [0.1, 0.1, left_z], [0.0, -0.1, right_z + 0.05], [0.1, -0.1, right_z]]])


def test_foot_bodies_finds_both_sides_or_none():
    feet = foot_bodies(NAMES)
    assert feet.tolist() == [[1, 2], [3, 4]]
    assert foot_bodies(["pelvis", "left_ankle", "left_foot"]) is None


def test_support_weights_mark_the_lower_side_and_both_in_double_support():
    feet = foot_bodies(NAMES)
    single = support_weights(_ref(0.03, 0.20), feet, 0.02)  # right foot swinging 17 cm higher
    assert single.tolist() == [[0, 1, 1, 0, 0]]
    double = support_weights(_ref(0.03, 0.04), feet, 0.02)  # within the tolerance: both support
    assert double.tolist() == [[0, 1, 1, 1, 1]]
    assert support_weights(_ref(0.03, 0.04), feet, 0.005).tolist() == [[0, 1, 1, 0, 0]]
    assert not support_weights(_ref(0.03, 0.2), None, 0.02).any()


def test_support_cost_is_the_mean_squared_distance_of_the_support_foot_only():
    feet = foot_bodies(NAMES)
    ref = _ref(0.03, 0.20)[0]
    w = support_weights(ref[None], feet, 0.02)[0]
    sim = ref.copy()
    sim[[3, 4], 0] += 0.3  # the swinging foot elsewhere: no cost
    sim[0, 2] -= 0.1  # nor for the pelvis
    assert support_cost(sim, ref, w) == pytest.approx(0.0, abs=1e-15)
    sim[1, 0] += 0.1  # the support ankle 10 cm off, the support foot body 20 cm off
    sim[2, 1] += 0.2
    assert support_cost(sim, ref, w) == pytest.approx((0.1**2 + 0.2**2) / 2)
    # batched over rollouts and frames, no support body: zero
    batch = np.stack([sim, ref])[:, None]  # (2, 1, 5, 3)
    assert support_cost(batch, ref[None, None], w[None, None]).shape == (2, 1)
    assert support_cost(sim, ref, np.zeros(5)) == 0.0


def test_perturbations_keep_the_plan_and_mirror_pairs():
    sigma = np.array([0.1, 0.2, 0.05])
    plain = perturbations(np.random.default_rng(3), 400, 2, sigma)
    assert plain.shape == (400, 2, 3) and not plain[0].any()
    assert np.std(plain[1:], axis=(0, 1)) == pytest.approx(sigma, rel=0.1)
    anti = perturbations(np.random.default_rng(3), 8, 2, sigma, antithetic=True)
    assert not anti[0].any()
    np.testing.assert_array_equal(anti[2], -anti[1])
    np.testing.assert_array_equal(anti[6], -anti[5])
    assert np.abs(anti[7]).min() > 0  # n - 1 = 7 draws: the last one unpaired
    assert np.abs(anti[1:7:2] + anti[2:8:2]).max() == 0.0


def test_support_options_are_checked():
    with pytest.raises(ConfigError):
        MpcTrackingConfig(w_support=-1.0)
    with pytest.raises(ConfigError):
        MpcTrackingConfig(support_tolerance_m=float("nan"))
    with pytest.raises(ConfigError):
        MpcTrackingConfig(w_foot_height=-2.0)
    d = default_config().to_json()
    assert "w_support" in d and "support_tolerance_m" in d and "w_foot_height" in d and "antithetic" in d


def test_default_controller_keeps_a_standing_body_up_for_one_second(world):
    hum, model = world
    res = track_motion_mpc(model, standing_qpos(hum, model, 31), 30.0, default_config())
    s = res.summary()
    assert not res.fell and s["frames_simulated"] == 31
    assert s["mean_joint_error_m"] < 0.02, s
    assert s["median_residual_force_m_g"] < 0.02, s
    # the simulated support foot stands where the reference's does (within the contact's softness)
    assert abs(s["mean_support_height_error_m"]) < 0.015, s
