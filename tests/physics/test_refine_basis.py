"""Low-pass bases of the refinement's update (``lemo_phys.physics.refine_basis``) and the fit
that uses them (``RefineConfig.update_basis``). 30 fps; frequencies in Hz."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.physics.refine_basis import bspline_basis, dct_basis, projection, update_projection

FPS = 30.0
T = 100


def _sine(f_hz: float, phase: float = 0.3) -> np.ndarray:
    return np.sin(2 * np.pi * f_hz * np.arange(T) / FPS + phase)


def _kept(P: np.ndarray, x: np.ndarray) -> float:
    """Share of the energy of ``x`` that survives the projection."""
    return float(np.sum((P @ x) ** 2) / np.sum(x**2))


@pytest.mark.parametrize("kind", ["dct", "bspline"])
def test_basis_reproduces_a_smooth_motion_and_removes_15_hz(kind):
    P = update_projection(T, FPS, kind, cutoff_hz=6.0, knot_frames=3.0)
    t = np.arange(T) / FPS
    smooth = 0.2 * np.sin(2 * np.pi * 0.8 * t) + 0.05 * t  # a slow sway and a drift, metres
    err = np.abs(P @ smooth - smooth).max()
    assert err < (1e-2 if kind == "dct" else 1e-4), err  # the DCT's even extension bends a drift at the ends (5.5 mm)
    assert _kept(P, _sine(15.0)) < 0.02  # alternating frames: projected out
    assert _kept(P, _sine(12.0)) < 0.05
    assert _kept(P, _sine(2.0)) > 0.98


def test_dct_cutoff_is_sharp():
    B = dct_basis(T, FPS, 6.0)
    assert B.shape == (T, 41)  # k fps / (2 T) <= 6 Hz: k = 0..40
    assert np.allclose(B.T @ B, np.eye(B.shape[1]), atol=1e-10)  # orthonormal
    P = projection(B)
    assert _kept(P, _sine(8.0)) < 0.05
    assert _kept(P, _sine(4.0)) > 0.95


def test_bspline_reproduces_cubics_up_to_the_ends():
    P = projection(bspline_basis(37, 4.0))
    t = np.linspace(-1, 1, 37)
    cubic = 1 - 2 * t + 0.5 * t**2 + 3 * t**3
    assert np.allclose(P @ cubic, cubic, atol=1e-9)
    alternating = (-1.0) ** np.arange(37)
    assert _kept(P, alternating) < 0.05  # 15 Hz at 30 fps


def test_frame_is_the_identity_and_bad_options_are_config_errors():
    assert update_projection(10, FPS, "frame", 6.0, 3.0) is None
    with pytest.raises(ConfigError):
        update_projection(10, FPS, "wavelet", 6.0, 3.0)
    with pytest.raises(ConfigError):
        update_projection(10, FPS, "dct", 0.0, 3.0)
    with pytest.raises(ConfigError):
        update_projection(10, FPS, "bspline", 6.0, 0.5)


def test_refine_with_a_smooth_update_adds_no_fast_motion(anny_model):
    """The fit's update under ``bspline`` lies in the span: its 10-15 Hz share stays ~0, while
    the per-frame fit of the same problem (a one-frame contact target) adds some."""
    from lemo_phys.io.motion import body_motion
    from lemo_phys.mocap.grounding import ground_params
    from lemo_phys.physics.refine import RefineConfig, refine_motion

    n = 30
    p = anny_model.empty_params(n)
    ground_params(anny_model, p, FPS)
    p.transl[:, 2] += 0.05  # hovering 5 cm: the contact terms pull the feet down
    motion = body_motion(anny_model, p, FPS)
    base = RefineConfig(iterations=15, lr=0.01, vertex_stride=25, w_flight=0.0, w_balance=0.0, w_accel=0.0)
    out = {}
    for kind in ("frame", "bspline"):
        cfg = dataclasses.replace(base, update_basis=kind, update_knot_frames=4.0)
        refined, info = refine_motion(motion, anny_model, None, smoothness_prior=False, cfg=cfg, progress=False)
        d = np.asarray(refined.trans) - np.asarray(motion.trans)
        out[kind] = d
    d = out["bspline"]
    P = projection(bspline_basis(n, 4.0))
    assert np.abs(P @ d - d).max() < 1e-5  # the update is in the span
    assert np.abs(d[:, 2]).mean() > 1e-3  # and it moved the body
