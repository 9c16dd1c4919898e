"""Canonicalisation and local representation of LEMO's priors (no data needed)."""

from __future__ import annotations

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lemo_phys.body.markers import SSM2_67, SSM2_81
from lemo_phys.priors.canonical import (
    NormStats,
    canonicalise,
    compute_norm_stats,
    gaussian_smooth_time,
    smooth_features,
    to_global,
    to_local,
)


def _motion(seed: int, t: int = 24, m: int = 81) -> torch.Tensor:
    """A body-like marker cloud (hips apart along x) walking and turning."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(m, 3, generator=g, dtype=torch.float64) * 0.3 + torch.tensor([0, 0, 1.0], dtype=torch.float64)
    names = SSM2_81 if m == 81 else SSM2_67
    for n in names:  # make the L/R structure explicit so the heading is well defined
        if n[0] in "LR":
            base[names.index(n), 0] += -0.15 if n[0] == "L" else 0.15
    time = torch.arange(t, dtype=torch.float64)[:, None]
    yaw = 0.02 * time
    c, s = torch.cos(yaw), torch.sin(yaw)
    x = base[None, :, 0] * c - base[None, :, 1] * s
    y = base[None, :, 0] * s + base[None, :, 1] * c
    pts = torch.stack([x, y, base[None, :, 2].expand(t, m)], -1)
    pts = pts + 0.01 * torch.randn(t, m, 3, generator=g, dtype=torch.float64)
    pts[..., 1] += 0.04 * time
    return pts[None]


def _rotate(x: torch.Tensor, yaw: float, shift: tuple[float, float, float]) -> torch.Tensor:
    c, s = math.cos(yaw), math.sin(yaw)
    r = torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=x.dtype)
    return x @ r.T + torch.tensor(shift, dtype=x.dtype)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 1000), st.floats(-math.pi, math.pi), st.floats(-5, 5), st.floats(-5, 5), st.floats(-1, 1))
def test_smooth_features_invariant_to_yaw_and_translation(seed, yaw, dx, dy, dz) -> None:
    x = _motion(seed)
    stats = NormStats(torch.zeros(243, dtype=torch.float64), 0.7)
    a = smooth_features(x, stats)
    b = smooth_features(_rotate(x, yaw, (dx, dy, dz)), stats)
    assert a.shape == (1, 1, 243, 23)
    torch.testing.assert_close(a, b, atol=1e-9, rtol=0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 1000), st.floats(-math.pi, math.pi), st.floats(-5, 5), st.floats(-5, 5))
def test_local_representation_invariant_to_yaw_and_translation(seed, yaw, dx, dy) -> None:
    x = _motion(seed, m=67)
    a, b = to_local(x), to_local(_rotate(x, yaw, (dx, dy, 0.0)))
    torch.testing.assert_close(a.body, b.body, atol=1e-8, rtol=0)
    torch.testing.assert_close(a.vel, b.vel, atol=1e-8, rtol=0)


def test_canonical_frame_convention() -> None:
    x = _rotate(_motion(3), 1.0, (2.0, -1.0, 0.0))
    c = canonicalise(x)
    i = {n: k for k, n in enumerate(SSM2_81)}
    torch.testing.assert_close(c[0, 0, i["C7"]], torch.zeros(3, dtype=c.dtype), atol=1e-12, rtol=0)
    right = c[0, 0, [i["RFWT"], i["RBWT"]]].mean(0) - c[0, 0, [i["LFWT"], i["LBWT"]]].mean(0)
    assert right[0] > 0 and abs(float(right[1])) < 1e-9


def test_local_global_round_trip() -> None:
    x = _rotate(_motion(7, t=60, m=67), 2.5, (3.0, 4.0, 0.0))
    lm = to_local(x)
    assert lm.body.shape == (1, 60, 204) and lm.vel.shape == (1, 60, 3)
    back = to_global(lm.body, lm.vel, lm.anchor)
    assert back.shape == (1, 60, 68, 3)
    torch.testing.assert_close(back[:, :, 1:], x, atol=1e-9, rtol=0)


def test_gaussian_smoothing_is_differentiable_and_preserves_constants() -> None:
    x = torch.ones(2, 50, 3, dtype=torch.float64, requires_grad=True)
    y = gaussian_smooth_time(x, 20.0)
    torch.testing.assert_close(y, torch.ones_like(y))
    y.sum().backward()
    assert torch.isfinite(x.grad).all()


def test_norm_stats_shapes() -> None:
    st_ = compute_norm_stats(canonicalise(_motion(1)))
    assert st_.mean.shape == (243,) and st_.std > 0
    again = NormStats.from_dict(st_.to_dict())
    torch.testing.assert_close(again.mean, st_.mean)
