"""Per-instance fine-tuning of the infiller: the masked self-supervised objective on a tiny random net."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lemo_phys.errors import ConfigError
from lemo_phys.priors.canonical import N_LOCAL_BODY
from lemo_phys.priors.infill import (
    FinetuneConfig,
    LEG_MARKERS,
    InfillTCN,
    MotionInfiller,
    compute_infill_stats,
    finetune_masked,
    masked_rows_loss,
)

from tests.priors.test_canonical import _motion


@pytest.fixture(scope="module")
def setup():
    motion = _motion(7, t=48, m=67).float()
    stats = compute_infill_stats([motion])
    torch.manual_seed(0)
    net = InfillTCN(width=24)
    for p in net.out.parameters():  # a random, not-identity net, so fine-tuning has something to change
        torch.nn.init.normal_(p, std=0.02)
    m = motion[0].numpy()
    vis = np.ones(m.shape[:2], bool)
    vis[10:40, np.concatenate([LEG_MARKERS["L"], LEG_MARKERS["R"]])] = False  # both shanks and feet, 1 s
    vis[:, :4] = False  # some markers hidden in every frame
    return net, stats, m, vis


def _params(net: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in net.parameters()])


def test_loss_counts_only_observed_entries_the_net_did_not_see() -> None:
    torch.manual_seed(0)
    pred = torch.randn(2, 1, 208, 20, requires_grad=True)
    target = torch.randn(1, 208, 20)
    observed = torch.ones(1, 208, 20, dtype=torch.bool)
    observed[:, 30:40] = False  # truly hidden rows: their target is an interpolation
    shown = torch.ones(2, 208, 20, dtype=torch.bool)
    shown[:, 20:50, 5:15] = False  # hidden by the training mask
    loss = masked_rows_loss(pred, target, observed, shown)
    loss.backward()
    g = pred.grad[:, 0]
    assert g[:, 20:30, 5:15].abs().min() > 0 and g[:, 40:50, 5:15].abs().min() > 0  # observed, not shown
    assert (g[:, 30:40] == 0).all()  # truly hidden: never in the loss
    assert (g[:, :20] == 0).all() and (g[:, 50:N_LOCAL_BODY] == 0).all()  # shown: not in the loss
    assert (g[:, N_LOCAL_BODY:] == 0).all()  # contact rows: not in the loss
    t2 = target.clone()
    t2[:, 30:40] += 100.0  # change the targets of truly hidden entries: the loss does not move
    assert float(masked_rows_loss(pred.detach(), t2, observed, shown)) == pytest.approx(float(loss.detach()))
    t3 = target.clone()
    t3[:, 25, 8] += 1.0  # an observed entry the net did not see: the loss moves
    assert float(masked_rows_loss(pred.detach(), t3, observed, shown)) > float(loss.detach())


def test_hidden_inputs_never_reach_the_fine_tuning(setup) -> None:
    net, stats, m, vis = setup
    cfg = FinetuneConfig(steps=6, lr=1e-4, batch=2, eval_every=2)
    a, info_a = finetune_masked(net, m, vis, stats, cfg)
    m2 = m.copy()
    m2[~vis] += np.random.default_rng(2).normal(0, 5.0, m2[~vis].shape).astype(np.float32)  # garbage where hidden
    b, info_b = finetune_masked(net, m2, vis, stats, cfg)
    assert info_a["chosen_step"] > 0, "fine-tuning should change this random net"
    assert not torch.equal(_params(a), _params(net))
    torch.testing.assert_close(_params(a), _params(b), rtol=0, atol=0)
    assert info_a["heldout_err"] == info_b["heldout_err"]
    assert _params(net).abs().sum() > 0 and a is not net  # the original is left alone


def test_heldout_entries_select_but_never_train(setup) -> None:
    net, stats, m, vis = setup
    cfg = FinetuneConfig(steps=6, lr=1e-4, batch=2, eval_every=2)
    trace = []
    _, info = finetune_masked(net, m, vis, stats, cfg, probe=lambda n: trace.append(_params(n).clone()) or 0.0)
    held = info["heldout_mask"]
    assert held.any() and not (held & ~vis).any()  # held-out entries are visible ones
    m2 = m.copy()
    m2[held, :2] += 0.3  # move the held-out markers horizontally (the masks read heights only)
    trace2 = []
    _, info2 = finetune_masked(net, m2, vis, stats, cfg, probe=lambda n: trace2.append(_params(n).clone()) or 0.0)
    assert len(trace) == len(trace2) == 4
    for p, q in zip(trace, trace2):  # the same weights at every evaluation: the training never saw them
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    assert info["heldout_err"] != info2["heldout_err"]  # but the selection does


def test_no_gain_keeps_the_network(setup) -> None:
    net, stats, m, vis = setup
    same, info = finetune_masked(net, m, vis, stats, FinetuneConfig(steps=4, lr=1e-3, batch=1, eval_every=2,
                                                                     min_gain=0.99))
    assert same is net and info["chosen_step"] == 0
    same, info = finetune_masked(net, m, vis, stats, FinetuneConfig(steps=0))
    assert same is net


def test_infill_api_with_finetune_config(setup) -> None:
    net, stats, m, vis = setup
    inf = MotionInfiller(net, stats, {"arch": "tcn"})
    obs = np.where(vis[..., None], m, np.nan)
    r0 = inf.infill(obs, vis, finetune_steps=0)
    r1 = inf.infill(obs, vis, finetune_config=FinetuneConfig(steps=4, lr=1e-3, batch=2, eval_every=2))
    assert r0.finetune_info is None and r1.finetune_info["objective"] == "masked"
    assert r1.markers.shape == m.shape and np.isfinite(r1.markers).all()
    np.testing.assert_array_equal(r1.markers[vis], obs[vis])  # keep_visible
    r2 = inf.infill(obs, vis, finetune_config=FinetuneConfig(objective="visible_l1", steps=0))
    np.testing.assert_allclose(r2.markers, r0.markers)


def test_config_validation() -> None:
    with pytest.raises(ConfigError):
        FinetuneConfig(objective="l2")
    with pytest.raises(ConfigError):
        FinetuneConfig(trainable="first")
    with pytest.raises(ConfigError):
        FinetuneConfig(batch=0)
