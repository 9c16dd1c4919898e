"""LEMO smoothness prior: network shapes, energy, shipped weights."""

from __future__ import annotations

import math

import pytest
import torch

from lemo_phys.errors import MissingModelFilesError
from lemo_phys.priors.canonical import NormStats
from lemo_phys.priors.smoothness import DEFAULT_WEIGHTS, SmoothnessAE, SmoothnessPrior, smoothness_loss

from tests.priors.test_canonical import _motion


@pytest.mark.parametrize("t", [120, 40])
def test_shapes_keep_full_time_resolution(t) -> None:
    torch.manual_seed(0)
    net = SmoothnessAE()
    x = torch.randn(2, 1, 243, t - 1)
    rec, zp = net(x)
    assert rec.shape == x.shape
    assert zp.shape == (2, 64, 8, t - 1 + 16)
    assert net.encode(x).shape == (2, 64, 8, t - 1)
    assert 280_000 < sum(p.numel() for p in net.encoder.parameters()) < 295_000
    loss, parts = smoothness_loss(net, x, 1000.0)
    loss.backward()
    assert set(parts) == {"l1", "latent_smooth"}


def test_energy_is_differentiable() -> None:
    torch.manual_seed(0)
    prior = SmoothnessPrior(SmoothnessAE(), NormStats(torch.zeros(243), 0.7))
    x = _motion(0, t=30).float().requires_grad_(True)
    e = prior.energy(x)
    e.backward()
    assert e.ndim == 0 and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    assert prior.energy(_motion(0, t=70).float(), window=30) > 0  # sliding windows
    assert not any(p.requires_grad for p in prior.model.parameters())


def test_missing_weights_message(tmp_path) -> None:
    with pytest.raises(MissingModelFilesError, match="train_priors.py"):
        SmoothnessPrior.load(tmp_path / "nope.pt")


def _anny_walk(model, t: int = 120) -> torch.Tensor:
    from lemo_phys.body.markers import SSM2_81

    p = model.empty_params(t)
    time = torch.arange(t, dtype=torch.float32) / 30.0
    ph = 2 * math.pi * 1.0 * time
    names = model.joint_names
    pose = p.body_pose.clone()
    for name, amp, sign in (("left_hip", 0.4, 1), ("right_hip", 0.4, -1), ("left_knee", 0.3, 1),
                            ("right_knee", 0.3, -1), ("left_shoulder", 0.2, -1), ("right_shoulder", 0.2, 1)):
        pose[:, names.index(name), 0] = sign * amp * torch.sin(ph)
    p.body_pose = pose
    p.transl = p.transl.clone()
    p.transl[:, 1] = 1.0 * time
    out = model(p, markers=SSM2_81)
    return out.markers.detach()[None]


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="shipped smoothness weights not present")
def test_shipped_weights_prefer_smooth_motion(anny_model) -> None:
    prior = SmoothnessPrior.load()  # no data or network needed
    assert prior.config["window"] == 120
    smooth = _anny_walk(anny_model)
    g = torch.Generator().manual_seed(0)
    jitter = smooth + 0.02 * torch.randn(smooth.shape, generator=g)
    with torch.no_grad():
        e_s, e_j = float(prior.energy(smooth)), float(prior.energy(jitter))
    assert e_s < e_j


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="shipped smoothness weights not present")
def test_shipped_weights_prefer_real_heldout_clip_over_jittered() -> None:
    """CMU 07_05 (test split, never seen in training): clean < 2 cm jittered, three noise draws."""
    import numpy as np
    from pathlib import Path

    m = np.load(Path(__file__).parents[1] / "data" / "priors_cmu07_05_window.npz")["markers81"].astype(np.float32)
    clean = torch.from_numpy(m)[None]
    prior = SmoothnessPrior.load()
    with torch.no_grad():
        e_clean = float(prior.energy(clean))
        for seed in range(3):
            g = torch.Generator().manual_seed(seed)
            assert e_clean < float(prior.energy(clean + 0.02 * torch.randn(clean.shape, generator=g)))
        assert prior.energy(clean, window=60) > 0  # sliding windows on a real clip
