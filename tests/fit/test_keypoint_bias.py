"""E_J's per-window keypoint offsets (BlazePose keypoints only): a constant per-keypoint bias is
recovered and no longer pulls the body; OpenPose keypoints are fitted exactly as before."""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lemo_phys.errors import ConfigError
from lemo_phys.fit import energies as E
from lemo_phys.fit.observations import ObservationConfig, load_observations
from lemo_phys.fit.terms.joints import Joints, keypoint_offset_curves, keypoint_offsets, offset_basis
from lemo_phys.io.body25 import write_keypoints_source
from lemo_phys.io.keypoints import BODY25_NAMES

T, K = 120, 25


def _scene(seed: int = 0, bias_px: float = 15.0, noise_px: float = 3.0):
    """True keypoints ``(T, K, 2)`` and detections: a known constant offset per keypoint plus white noise."""
    g = torch.Generator().manual_seed(seed)
    truth = 400.0 + 300.0 * torch.rand(T, K, 2, generator=g)
    bias = bias_px * torch.randn(K, 2, generator=g)
    kp = torch.ones(T, K, 3)
    kp[..., :2] = truth + bias + noise_px * torch.randn(T, K, 2, generator=g)
    kp[::7, 4, 2] = 0.0  # a keypoint missed in some frames
    return truth, bias, kp


def _ctx(uv: torch.Tensor, kp: torch.Tensor, prior_frames: float, bias: tuple[int, ...] | None = None, order: int = 1):
    """A stand-in EvalContext whose camera maps the body keypoints' first two coordinates to
    pixels; offsets on ``bias`` (default: every keypoint; none with ``prior_frames`` 0)."""
    if bias is None:
        bias = tuple(range(K)) if prior_frames > 0 else ()
    weights = torch.ones(K)
    weights[10] = 0.5
    weights[12] = 0.0  # off (Stage 1's torso-only phase zeroes the other keypoints' weights)
    problem = SimpleNamespace(
        projector=SimpleNamespace(project=lambda p: p[..., :2]), keypoints=kp, points=SimpleNamespace(weights=weights),
        obs=SimpleNamespace(keypoint_bias=bias, keypoint_bias_prior_frames=prior_frames, keypoint_bias_order=order),
    )  # fmt: skip
    body = torch.cat([uv, torch.zeros(*uv.shape[:-1], 1)], -1)
    return SimpleNamespace(problem=problem, keypoints=body, frames=slice(None), infill=None)


def test_constant_per_keypoint_bias_is_recovered():
    truth, bias, kp = _scene()
    b = keypoint_offsets(truth, kp, torch.ones(K), prior_frames=1.0)
    # the detections' mean offset, shrunk by ~1/T: within the noise's standard error (3 px / sqrt(120))
    assert torch.allclose(b, bias, atol=1.0)
    assert (b - bias).norm(dim=-1).median() < 0.5
    # a strong prior shrinks it towards zero: as if 120 frames had shown no offset, half of it
    half = keypoint_offsets(truth, kp, torch.ones(K), prior_frames=float(T))
    assert torch.allclose(half[5], bias[5] / 2, atol=0.5)


def test_offsets_minimise_the_quadratic_energy():
    truth, _, kp = _scene(seed=1)
    w = torch.rand(K) + 0.5
    b = keypoint_offsets(truth, kp, w, prior_frames=20.0).requires_grad_(True)
    a = (kp[..., 2] * w).square()
    energy = (a * (truth + b - kp[..., :2]).square().sum(-1)).sum() + 20.0 * (w.square() * b.square().sum(-1)).sum()
    (grad,) = torch.autograd.grad(energy, b)
    assert grad.abs().max() < 1e-2 * float(energy.detach()) / b.numel()


def test_biased_keypoint_no_longer_pulls_the_body():
    """At the true body, E_J's gradient on the biased keypoints is the full pull without the
    offsets and all but gone with them, and the truth costs little more than the body moved
    onto the detections (which it costs a lot without them)."""
    truth, _, kp = _scene(noise_px=0.0)

    def grad_at(uv, prior_frames):
        uv = uv.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(Joints().value(_ctx(uv, kp, prior_frames)), uv)
        return g

    off = grad_at(truth, 0.0).sum(0).norm(dim=-1)  # summed over frames: the pull of a constant shift
    on = grad_at(truth, 5.0)
    assert torch.isfinite(on).all() and (on[:, 12] == 0).all()  # a keypoint of weight 0: no pull, no NaN
    on = on.sum(0).norm(dim=-1)
    weighted = torch.arange(K) != 12
    assert (on[weighted] < 0.1 * off[weighted]).all()
    e_truth_on = float(Joints().value(_ctx(truth, kp, 5.0)))
    e_truth_off = float(Joints().value(_ctx(truth, kp, 0.0)))
    assert float(Joints().value(_ctx(kp[..., :2], kp, 5.0))) == pytest.approx(0.0, abs=1e-3)
    assert e_truth_on < 0.1 * e_truth_off


def test_offsets_off_is_the_plain_keypoint_energy():
    truth, _, kp = _scene(seed=2)
    uv = truth + 2.0
    ctx = _ctx(uv, kp, 0.0)
    expected = E.keypoint_energy(uv, kp, ctx.problem.points.weights).mean()
    assert torch.equal(Joints().value(ctx), expected)


def test_offsets_only_on_the_chosen_keypoints():
    """Offsets on keypoints 3 and 5 only: the others pull as without offsets."""
    truth, _, kp = _scene(seed=3, noise_px=0.0)
    uv = truth.clone().requires_grad_(True)
    (g_sub,) = torch.autograd.grad(Joints().value(_ctx(uv, kp, 5.0, bias=(3, 5))), uv)
    (g_off,) = torch.autograd.grad(Joints().value(_ctx(uv, kp, 0.0)), uv)
    others = [k for k in range(K) if k not in (3, 5)]
    torch.testing.assert_close(g_sub[:, others], g_off[:, others])
    assert (g_sub[:, [3, 5]].sum(0).norm(dim=-1) < 0.1 * g_off[:, [3, 5]].sum(0).norm(dim=-1)).all()


def test_only_blazepose_recordings_get_the_offsets(tiny_rec, tmp_path):
    config = ObservationConfig(blazepose_bias_keypoints=("LShoulder", "RHip"), blazepose_bias_prior_frames=30.0)
    assert load_observations(tiny_rec, config).keypoint_bias == ()  # OpenPose (no marker)
    root = tmp_path / "root"
    shutil.copytree(tiny_rec.parent.parent, root)
    rec = root / "recordings" / tiny_rec.name
    write_keypoints_source(rec, "blazepose", "test")
    obs = load_observations(rec, config)
    assert obs.keypoints_source == "blazepose" and obs.keypoint_bias == (5, 9) and obs.keypoint_bias_prior_frames == 30.0
    assert obs.slice(2, 6).keypoint_bias == (5, 9) and obs.take([3, 1]).keypoint_bias_prior_frames == 30.0
    assert load_observations(rec, ObservationConfig()).keypoint_bias == tuple(
        BODY25_NAMES.index(n) for n in ObservationConfig().blazepose_bias_keypoints
    )
    for bad in (dict(blazepose_bias_prior_frames=0.0), dict(blazepose_bias_prior_frames=float("nan")), dict(blazepose_bias_keypoints=("Spine",))):
        with pytest.raises(ConfigError):
            ObservationConfig(**bad)
    np.testing.assert_array_equal(obs.keypoints, load_observations(tiny_rec).keypoints)


def test_openpose_recording_is_fitted_exactly_as_before(tiny_rec, tmp_path, anny_model):
    """Stages 1-3 of an OpenPose recording with the BlazePose-only options set (the offsets, slowly
    varying offsets, E_D in Stages 2-3, keypoints off the mask scaled): the same arrays, bit for bit, as with them off (only the
    settings' record and key differ)."""
    from lemo_phys.fit.pipeline import FitConfig, fit_recording
    from lemo_phys.fit.stage1 import Stage1Config
    from lemo_phys.fit.temporal import BLAZEPOSE_DEPTH_WEIGHT, TemporalConfig

    def config(keypoints, order=1, depth=0.0, off_mask_px=None):
        return FitConfig(
            stages=(1, 2, 3),
            observations=ObservationConfig(blazepose_bias_keypoints=keypoints, blazepose_bias_order=order,
                                           blazepose_off_mask_px=off_mask_px, blazepose_off_mask_weight=0.25),
            stage1=Stage1Config(root_iterations=4, iterations=4),
            stage2=TemporalConfig(window=10, stride=6, iterations=3, blazepose_depth_weight=depth),
            stage3=TemporalConfig(window=16, stride=8, iterations=2, init_sigma_frames=0.0, blazepose_depth_weight=depth),
        )  # fmt: skip

    scene = tiny_rec.parent.parent / "scenes" / "SynDemo.ply"
    fit_recording(tiny_rec, tmp_path / "off", scene, config=config((), off_mask_px=None), model=anny_model)
    fit_recording(tiny_rec, tmp_path / "on", scene, config=config(tuple(BODY25_NAMES), depth=BLAZEPOSE_DEPTH_WEIGHT, off_mask_px=0.0),
                  model=anny_model)
    fit_recording(tiny_rec, tmp_path / "curve", scene, config=config(tuple(BODY25_NAMES), order=4, depth=2e5), model=anny_model)
    for s, other in ((s, o) for s in (1, 2, 3) for o in ("on", "curve")):
        with np.load(tmp_path / "off" / f"stage{s}.npz") as a, np.load(tmp_path / other / f"stage{s}.npz") as b:
            assert a.files == b.files
            for k in a.files:
                if k not in ("fit_key", "fit_config"):
                    np.testing.assert_array_equal(a[k], b[k], err_msg=f"stage {s} {k}")


def _slow_scene(seed: int = 4, noise_px: float = 2.0):
    """Detections = truth + a slowly varying offset per keypoint (4 DCT terms) + white noise."""
    g = torch.Generator().manual_seed(seed)
    truth = 400.0 + 300.0 * torch.rand(T, K, 2, generator=g)
    coef = 8.0 * torch.randn(K, 4, 2, generator=g)
    slow = torch.einsum("tj,kjc->tkc", offset_basis(T, 4), coef)
    kp = torch.ones(T, K, 3)
    kp[..., :2] = truth + slow + noise_px * torch.randn(T, K, 2, generator=g)
    return truth, slow, kp


def test_offset_basis_is_orthonormal_in_the_mean():
    B = offset_basis(50, 5)
    torch.testing.assert_close(B.T @ B / 50, torch.eye(5), atol=1e-5, rtol=0)
    assert torch.equal(B[:, 0], torch.ones(50))


def test_order_one_curve_is_the_constant_offset():
    truth, _, kp = _scene(seed=5)
    w = torch.rand(K) + 0.5
    w[12] = 0.0
    curve, coef = keypoint_offset_curves(truth, kp, w, prior_frames=20.0, order=1)
    const = keypoint_offsets(truth, kp, w, prior_frames=20.0)
    torch.testing.assert_close(coef[:, 0], const, atol=1e-3, rtol=1e-5)
    torch.testing.assert_close(curve, const[None].expand(T, K, 2), atol=1e-3, rtol=1e-5)
    assert (curve[:, 12] == 0).all()


def test_slow_offset_is_recovered_and_a_constant_is_not_enough():
    truth, slow, kp = _slow_scene()
    curve, _ = keypoint_offset_curves(truth, kp, torch.ones(K), prior_frames=1.0, order=4)
    err_curve = (curve - slow).norm(dim=-1)
    const = keypoint_offsets(truth, kp, torch.ones(K), prior_frames=1.0)
    err_const = (const[None] - slow).norm(dim=-1)
    assert err_curve.median() < 1.0  # noise 2 px per axis, 4 coefficients from 120 frames
    assert err_const.median() > 5.0 * err_curve.median()


def test_curve_coefficients_minimise_the_quadratic_energy():
    truth, _, kp = _slow_scene(seed=6)
    w = torch.rand(K) + 0.5
    _, coef = keypoint_offset_curves(truth, kp, w, prior_frames=20.0, order=3)
    coef = coef.detach().requires_grad_(True)
    b = torch.einsum("tj,kjc->tkc", offset_basis(T, 3), coef)
    a = (kp[..., 2] * w).square()
    energy = (a * (truth + b - kp[..., :2]).square().sum(-1)).sum() + 20.0 * (w.square() * coef.square().sum((-1, -2))).sum()
    (grad,) = torch.autograd.grad(energy, coef)
    assert grad.abs().max() < 1e-2 * float(energy.detach()) / coef.numel()


def test_slow_offset_no_longer_pulls_the_body_where_a_constant_still_does():
    """At the true body with a slowly varying detector offset: E_J's per-frame pull on the
    biased keypoints is mostly gone with 4 DCT terms and mostly left with a constant offset."""
    truth, _, kp = _slow_scene(noise_px=0.0)

    def pull(order):
        uv = truth.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(Joints().value(_ctx(uv, kp, 2.0, order=order)), uv)
        assert torch.isfinite(g).all() and (g[:, 12] == 0).all()
        return g[:, torch.arange(K) != 12].norm(dim=-1).mean()

    off = pull(1)
    assert pull(4) < 0.1 * off
    uv = truth.clone().requires_grad_(True)
    (g0,) = torch.autograd.grad(Joints().value(_ctx(uv, kp, 0.0)), uv)
    assert off > 0.3 * g0[:, torch.arange(K) != 12].norm(dim=-1).mean()


def test_bias_order_is_checked_and_carried(tiny_rec, tmp_path):
    for bad in (0, -1, 2.5):
        with pytest.raises(ConfigError):
            ObservationConfig(blazepose_bias_order=bad)
    root = tmp_path / "root"
    shutil.copytree(tiny_rec.parent.parent, root)
    rec = root / "recordings" / tiny_rec.name
    write_keypoints_source(rec, "blazepose", "test")
    obs = load_observations(rec, ObservationConfig(blazepose_bias_keypoints=("LShoulder",), blazepose_bias_order=3))
    assert obs.keypoint_bias_order == 3 and obs.slice(1, 4).keypoint_bias_order == 3 and obs.take([2, 0]).keypoint_bias_order == 3
