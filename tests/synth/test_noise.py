"""Sensor-effect models of the synthesiser (depth noise, dropouts, quantisation, keypoints)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from lemo_phys.errors import ConfigError
from lemo_phys.io.prox import DEPTH_UNITS_PER_METRE, MAX_DEPTH_M
from lemo_phys.io.body25 import BODY25_LR_PAIRS
from lemo_phys.synth.noise import (
    DRIFT_COMPONENTS,
    NoiseConfig,
    apply_depth_noise,
    apply_keypoint_noise,
    edge_mask,
    keypoint_drift,
    quantize_depth,
)

depth_maps = arrays(
    np.float32,
    st.tuples(st.integers(2, 24), st.integers(2, 24)),
    elements=st.one_of(st.just(0.0), st.floats(0.25, 8.0, width=32)),
)


@settings(max_examples=60, deadline=None)
@given(depth=depth_maps, seed=st.integers(0, 2**31 - 1), frame=st.integers(0, 10_000))
def test_zero_noise_is_exact_quantisation(depth, seed, frame):
    out = apply_depth_noise(depth, NoiseConfig.none(), seed, frame)
    expected = np.round(depth.astype(np.float64) * DEPTH_UNITS_PER_METRE) / DEPTH_UNITS_PER_METRE
    np.testing.assert_array_equal(out, expected)
    # the PROX writer's rounding of the result gives the same file values
    np.testing.assert_array_equal(np.round(out * DEPTH_UNITS_PER_METRE), np.round(depth.astype(np.float64) * DEPTH_UNITS_PER_METRE))


@settings(max_examples=60, deadline=None)
@given(depth=depth_maps, seed=st.integers(0, 2**31 - 1))
def test_default_noise_properties(depth, seed):
    cfg = NoiseConfig()
    out = apply_depth_noise(depth, cfg, seed, 7)
    assert out.shape == depth.shape
    # missing stays missing, values are on the file grid and inside the range
    assert np.all(out[depth == 0] == 0)
    valid = out > 0
    assert np.all((out[valid] >= cfg.min_range_m) & (out[valid] <= cfg.max_range_m))
    np.testing.assert_allclose(out * DEPTH_UNITS_PER_METRE, np.round(out * DEPTH_UNITS_PER_METRE), atol=1e-6)
    # deterministic per (seed, frame)
    np.testing.assert_array_equal(out, apply_depth_noise(depth, cfg, seed, 7))


@settings(max_examples=40, deadline=None)
@given(depth=arrays(np.float64, st.integers(1, 50), elements=st.floats(0.0, MAX_DEPTH_M)))
def test_quantize_idempotent(depth):
    q = quantize_depth(depth)
    assert np.all(np.abs(q - depth) <= 0.5 / DEPTH_UNITS_PER_METRE + 1e-12)
    np.testing.assert_array_equal(quantize_depth(q), q)


def test_noise_grows_quadratically_with_depth():
    cfg = dataclasses.replace(NoiseConfig.none(), depth_sigma_1m_m=0.0015, depth_sigma_quadratic_m=0.001, max_range_m=8.0)
    assert cfg.depth_sigma(1.0) == pytest.approx(0.0015)
    assert cfg.depth_sigma(3.0) == pytest.approx(0.0055)
    for z in (1.0, 2.0, 4.0):
        plane = np.full((200, 200), z, np.float32)
        noisy = apply_depth_noise(plane, cfg, seed=1, frame=0)
        assert np.std(noisy - z) == pytest.approx(cfg.depth_sigma(z), rel=0.05)
        assert abs(np.mean(noisy - z)) < 3 * cfg.depth_sigma(z) / 200


def test_edge_and_random_dropouts():
    depth = np.full((60, 80), 4.0, np.float32)
    depth[:, 40:] = 2.0  # a 2 m step at column 40
    e = edge_mask(depth, 0.03)
    assert e[:, 39].all() and e[:, 40].all()
    assert not e[:, :38].any() and not e[:, 42:].any()
    cfg = dataclasses.replace(NoiseConfig.none(), edge_relative=0.03, dropout_prob=0.1)
    out = apply_depth_noise(depth, cfg, seed=0, frame=0)
    assert np.all(out[:, 39:41] == 0)
    lost = np.mean(out[:, :38] == 0)
    assert 0.07 < lost < 0.13
    # a smooth slanted plane (a floor seen at an angle) keeps its pixels
    ramp = np.tile(np.linspace(2.0, 3.0, 80, dtype=np.float32), (60, 1))
    assert not edge_mask(ramp, 0.03).any()


def test_keypoint_noise():
    K = 25
    rng = np.random.default_rng(0)
    uv = rng.uniform(50, 300, (K, 2))
    in_view = np.ones(K, bool)
    in_view[3] = False
    occluded = np.zeros(K, bool)
    occluded[10:14] = True
    exact, swapped = apply_keypoint_noise(uv, in_view, occluded, NoiseConfig.none(), 0, 0, BODY25_LR_PAIRS)
    assert not swapped
    np.testing.assert_array_equal(exact[in_view, :2], uv[in_view])
    assert np.all(exact[in_view, 2] == 1.0) and np.all(exact[3] == 0.0)
    cfg = NoiseConfig()
    confs, errs = [], []
    for frame in range(300):
        kp, _ = apply_keypoint_noise(uv, in_view, occluded, dataclasses.replace(cfg, lr_swap_prob=0.0), 5, frame, BODY25_LR_PAIRS)
        confs.append(kp[:, 2])
        det = kp[:, 2] > 0
        errs.append(np.where(det[:, None], kp[:, :2] - uv, np.nan))
    confs, errs = np.array(confs), np.array(errs)
    assert np.all(confs[:, 3] == 0)  # out of view: never detected
    vis = ~occluded & in_view
    assert confs[:, vis][confs[:, vis] > 0].min() >= cfg.kp_conf_visible[0]
    assert confs[:, occluded][confs[:, occluded] > 0].max() <= cfg.kp_conf_occluded[1]
    assert np.mean(confs[:, occluded] == 0) == pytest.approx(cfg.kp_dropout_occluded, abs=0.06)
    assert np.nanstd(errs[:, vis]) == pytest.approx(cfg.kp_sigma_px, rel=0.1)
    # a swap exchanges every left/right pair
    kp_a, s_a = apply_keypoint_noise(uv, in_view, occluded, dataclasses.replace(NoiseConfig.none(), lr_swap_prob=1.0), 0, 0, BODY25_LR_PAIRS)
    assert s_a
    for a, b in BODY25_LR_PAIRS:
        np.testing.assert_array_equal(kp_a[a], exact[b])


def test_hidden_keypoint_drift_is_slow_bounded_and_frame_independent():
    cfg = NoiseConfig()
    frames = np.arange(3000)
    d = keypoint_drift(cfg, 7, 25, frames)  # (T, K, 2) px
    assert d.shape == (3000, 25, 2)
    assert np.abs(d).max() <= np.sqrt(2 * DRIFT_COMPONENTS) * cfg.kp_drift_occluded_px + 1e-9
    assert np.std(d) == pytest.approx(cfg.kp_drift_occluded_px, rel=0.2)
    # correlated in time: the frame-to-frame change is a small fraction of the offset
    assert np.std(np.diff(d, axis=0)) < 0.25 * np.std(d)  # white noise: sqrt(2)
    # the value at a frame does not depend on the other frames asked for; another seed differs
    np.testing.assert_allclose(keypoint_drift(cfg, 7, 25, np.array([1234]))[0], d[1234])
    assert not np.allclose(keypoint_drift(cfg, 8, 25, frames), d)
    assert not np.any(keypoint_drift(NoiseConfig.none(), 7, 25, frames))
    # applied to hidden keypoints only: visible ones keep their white noise
    uv = np.full((25, 2), 200.0)
    occluded = np.zeros(25, bool)
    occluded[:5] = True
    quiet = dataclasses.replace(cfg, kp_sigma_px=0.0, kp_sigma_occluded_px=0.0, kp_dropout_occluded=0.0,
                                kp_dropout_visible=0.0, lr_swap_prob=0.0)
    kp, _ = apply_keypoint_noise(uv, np.ones(25, bool), occluded, quiet, 7, 1234)
    np.testing.assert_allclose(kp[:5, :2] - uv[:5], d[1234, :5])
    np.testing.assert_array_equal(kp[5:, :2], uv[5:])
    with pytest.raises(ConfigError):
        NoiseConfig(kp_drift_period_s=(0.0, 1.0))
    with pytest.raises(ConfigError):
        NoiseConfig(kp_drift_occluded_px=-1.0)


def test_config_validation():
    with pytest.raises(ConfigError):
        NoiseConfig(dropout_prob=1.5)
    with pytest.raises(ConfigError):
        NoiseConfig(kp_conf_visible=(0.9, 0.5))
    with pytest.raises(ConfigError):
        NoiseConfig(min_range_m=5.0, max_range_m=4.0)
