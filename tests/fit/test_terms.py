"""Unit tests of the fit's pieces: energies, windows, initialisation geometry."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lemo_phys.body.model import BodyParams
from lemo_phys.errors import InputError
from lemo_phys.fit import energies as E
from lemo_phys.fit.init import kabsch
from lemo_phys.fit.windows import Window, anchor_weights, blend_into, make_windows


def test_gmof_is_bounded_and_quadratic_near_zero():
    x = torch.tensor([0.0, 1e-4, 1.0, 1e6])
    g = E.gmof(x, rho=1.0)
    assert g[0] == 0
    assert abs(float(g[1]) - 1e-4) < 1e-7
    assert float(g[-1]) < 1.0


def test_keypoint_energy_ignores_zero_confidence():
    uv = torch.zeros(2, 25, 2)
    kp = torch.zeros(2, 25, 3)
    kp[..., :2] = 50.0
    assert float(E.keypoint_energy(uv, kp, torch.ones(25)).sum()) == 0.0
    kp[0, 3, 2] = 1.0
    e = E.keypoint_energy(uv, kp, torch.ones(25))
    assert e[0] > 0 and e[1] == 0


def test_depth_energy_zero_when_points_on_visible_vertices():
    torch.manual_seed(0)
    verts = torch.randn(3, 40, 3)
    visible = torch.ones(3, 40, dtype=torch.bool)
    points = verts[:, :25].clone()
    valid = torch.ones(3, 25, dtype=torch.bool)
    e = E.depth_energy(verts, visible, points, valid)
    # m2s: 15 vertices have no point on them, so only s2m is exactly zero
    assert float(E.depth_energy(verts[:, :25], visible[:, :25], points, valid).abs().max()) < 1e-10
    assert (e > 0).all()
    shifted = E.depth_energy(verts[:, :25], visible[:, :25], points + 0.05, valid)
    assert (shifted > 0).all()


def test_depth_energy_gradient_pulls_towards_points():
    verts = torch.zeros(1, 1, 3, requires_grad=True)
    points = torch.tensor([[[0.1, 0.0, 0.0]]])
    e = E.depth_energy(verts, torch.ones(1, 1, dtype=torch.bool), points, torch.ones(1, 1, dtype=torch.bool))
    e.sum().backward()
    assert verts.grad[0, 0, 0] < 0  # moving +x lowers the energy


def test_friction_static_contact_costs_nothing_sliding_and_sinking_cost():
    T, C = 10, 4
    pos = torch.zeros(T, C, 3)
    contact = torch.ones(T, C, dtype=torch.bool)
    fn, ft = E.friction_energy(pos, contact, None, fps=30.0)
    assert float(fn) == 0 and float(ft) == 0
    slide = pos.clone()
    slide[..., 0] = torch.arange(T, dtype=torch.float32)[:, None] * 0.01  # 0.3 m/s
    fn, ft = E.friction_energy(slide, contact, None, fps=30.0)
    assert float(fn) == 0 and float(ft) == pytest.approx(0.3 - 0.003, rel=1e-3)
    sink = pos.clone()
    sink[..., 2] = -torch.arange(T, dtype=torch.float32)[:, None] * 0.01
    fn, _ = E.friction_energy(sink, contact, None, fps=30.0)
    assert float(fn) == pytest.approx(0.3, rel=1e-4)
    fn, ft = E.friction_energy(slide, torch.zeros_like(contact), None, fps=30.0)
    assert float(fn) == 0 and float(ft) == 0  # nothing in contact


def test_smoothness_baselines_prefer_smooth_signals():
    t = torch.linspace(0, 1, 60)[:, None, None].expand(60, 2, 3)
    smooth = torch.sin(2 * torch.pi * t)
    noisy = smooth + 0.02 * torch.randn(smooth.shape, generator=torch.Generator().manual_seed(1))
    for fn in (lambda x: E.velocity_energy(x, 30.0), lambda x: E.acceleration_energy(x, 30.0), E.dct_energy):
        assert float(fn(smooth)) < float(fn(noisy))


def test_dct_basis_is_orthonormal():
    b = E.dct_basis(17, torch.float64)
    assert torch.allclose(b @ b.T, torch.eye(17, dtype=torch.float64), atol=1e-10)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 1000), size=st.integers(10, 150), frac=st.floats(0.2, 1.0))
def test_windows_cover_every_frame(n, size, frac):
    stride = max(1, int(size * frac))
    ws = make_windows(n, size, stride)
    covered = np.zeros(n, bool)
    for w in ws:
        assert 0 <= w.start < w.stop <= n
        assert w.stop - w.start == min(size, n)
        covered[w.start : w.stop] = True
    assert covered.all()
    assert ws[-1].stop == n
    for a, b in zip(ws, ws[1:]):
        assert b.start > a.start and b.overlap == a.stop - b.start


def test_windows_reject_bad_arguments():
    with pytest.raises(InputError):
        make_windows(0)
    with pytest.raises(ValueError):
        make_windows(200, 100, 0)


def test_blend_of_identical_windows_is_identity():
    T, J = 30, 21
    g = torch.Generator().manual_seed(0)
    full = BodyParams(0.3 * torch.randn(T, 3, generator=g), torch.randn(T, 3, generator=g), 0.3 * torch.randn(T, J, 3, generator=g), torch.zeros(1, 6))
    result = BodyParams(full.global_orient.clone(), full.transl.clone(), full.body_pose.clone(), full.betas)
    w = Window(1, 10, 30, 8)
    blend_into(result, full.slice(10, 30), w)
    assert torch.allclose(result.transl, full.transl, atol=1e-6)
    assert torch.allclose(result.body_pose, full.body_pose, atol=1e-5)
    aw = anchor_weights(w)
    assert aw[0] == 1 and aw[7] > 0 and aw[8:].abs().sum() == 0


def test_blend_crossfades_translation():
    T = 20
    zeros = BodyParams(torch.zeros(T, 3), torch.zeros(T, 3), torch.zeros(T, 21, 3), torch.zeros(1, 6))
    ones = BodyParams(torch.zeros(10, 3), torch.ones(10, 3), torch.zeros(10, 21, 3), torch.zeros(1, 6))
    blend_into(zeros, ones, Window(1, 10, 20, 4))
    x = zeros.transl[:, 0].numpy()
    assert (x[:10] == 0).all() and (x[14:] == 1).all()
    assert np.all(np.diff(x[9:15]) > 0)  # monotone cross-fade, no jump


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_kabsch_recovers_rigid_motion(seed):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(6, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    t = rng.normal(size=3)
    R, tr = kabsch(p, p @ q.T + t)
    np.testing.assert_allclose(R, q, atol=1e-8)
    np.testing.assert_allclose(tr, t, atol=1e-8)


@settings(max_examples=20, deadline=None)
@given(st.integers(4, 40), st.floats(0.01, 0.9))
def test_window_variables_are_an_invertible_change_of_variables(n, precondition):
    """DCT-basis offsets start at the window's values and can reach any other trajectory."""
    from lemo_phys.fit.temporal import window_variables

    g = torch.Generator().manual_seed(n)
    go, tr, bp = torch.randn(n, 3, generator=g), torch.randn(n, 3, generator=g), torch.randn(n, 21, 3, generator=g)
    betas = torch.zeros(1, 4)
    (zg, zt, zb), current = window_variables(go.clone(), tr.clone(), bp.clone(), betas, precondition)
    assert zg.shape == go.shape and zb.shape == bp.shape and float(zb.abs().sum()) == 0.0
    torch.testing.assert_close(current().body_pose, bp)
    target = torch.randn(n, 21, 3, generator=g, dtype=torch.float64)
    from lemo_phys.fit.energies import DCT_KEEP, dct_basis

    scale = torch.ones(n, dtype=torch.float64)
    scale[max(1, int(round(DCT_KEEP * n))) :] = precondition
    synth = dct_basis(n, torch.float64).T * scale
    with torch.no_grad():
        zb.copy_(torch.linalg.solve(synth, (target - bp.double()).reshape(n, -1)).reshape(n, 21, 3).float())
    torch.testing.assert_close(current().body_pose.double(), target, atol=1e-4, rtol=1e-4)
    (vg, _, _), plain = window_variables(go, tr, bp, betas, 1.0)
    assert vg is go and plain().global_orient is go
