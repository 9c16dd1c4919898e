"""scripts/infill_gap.py: each condition hides and scores the entries it names."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def gap():
    spec = importlib.util.spec_from_file_location("infill_gap", REPO / "scripts" / "infill_gap.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class _Recorder:
    """A stand-in infiller: returns ``truth`` shifted by ``offset_m`` along x at the hidden entries; records the masks."""

    def __init__(self, truth, offset_m):
        self.truth, self.offset_m, self.hidden = truth, offset_m, []

    def infill(self, markers67, visible, finetune_steps=0):
        hid = ~np.asarray(visible)
        self.hidden.append(hid)
        out = np.array(markers67, np.float32)
        out[hid] = self.truth[: len(out)][hid] + np.array([self.offset_m, 0, 0], np.float32)
        return SimpleNamespace(markers=out)


def test_window_conditions_hide_and_score_what_they_name(gap):
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(20, 67, 3)).astype(np.float32)
    s2 = gt + np.array([0, 0.05, 0], np.float32)  # Stage 2 5 cm off everywhere
    g = gap.marker_groups()
    unobs = np.zeros((20, 67), bool)
    unobs[:, g["feet"]] = True
    gt_hidden = np.zeros((20, 67), bool)
    gt_hidden[10:, g["feet"]] = True
    inf = _Recorder(gt, 0.02)
    res = gap.window_conditions(inf, gt, s2, unobs, gt_hidden)
    np.testing.assert_allclose(res["Stage 2 on E"], 50.0, rtol=1e-4)
    assert len(res["Stage 2 on E"]) == 10 * g["feet"].sum()
    for k in ("LC mask, its entries", "+ RSTBEEF hidden", "+ scored on the feet", "fit mask, GT input, on E"):
        np.testing.assert_allclose(res[k], 20.0, rtol=1e-4)
    assert len(res["LC mask, its entries"]) == 20 * g["legs"].sum()
    assert len(res["+ RSTBEEF hidden"]) == 20 * (g["legs"] | g["rstbeef"]).sum()
    assert len(res["+ scored on the feet"]) == 20 * g["feet"].sum()  # the feet all lie in legs | RSTBEEF
    assert len(res["+ scored on E"]) == 10 * g["feet"].sum()
    lc, beef, fit_gt, fit_s2 = inf.hidden
    assert lc[:, g["legs"]].all() and not lc[:, g["rstbeef"]].any() and lc.sum() == 20 * g["legs"].sum()
    assert beef[:, g["rstbeef"]].all()
    np.testing.assert_array_equal(fit_gt, unobs)
    np.testing.assert_array_equal(fit_s2, unobs)
    assert "Stage 3 on E" not in res
    s3 = gt + np.array([0.03, 0, 0], np.float32)  # Stage 3 3 cm off everywhere
    res3 = gap.window_conditions(_Recorder(gt, 0.02), gt, s2, unobs, gt_hidden, s3)
    np.testing.assert_allclose(res3["Stage 3 on E"], 30.0, rtol=1e-4)
    assert len(res3["Stage 3 on E"]) == 10 * g["feet"].sum()


def test_clip_conditions_window_rule_and_stretches(gap):
    gt = np.random.default_rng(1).normal(size=(120, 67, 3)).astype(np.float32)
    inf = _Recorder(gt, 0.01)
    res = gap.clip_conditions(inf, gt)
    for v in res.values():
        assert v == pytest.approx(10.0, rel=1e-4)
    g = gap.marker_groups()
    full120, full100, beef, feet_scored, feet_only, end, mid, rule = inf.hidden
    assert full120.shape == (120, 67) and full100.shape == (100, 67)
    assert end[70:, g["feet"]].all() and not end[:70].any()
    assert mid[35:65, g["feet"]].all() and not mid[:35].any() and not mid[65:].any()
    assert rule[:, g["feet"]].all() and rule.sum() == 100 * g["feet"].sum()  # 30 % > 0.1: hidden in every frame
