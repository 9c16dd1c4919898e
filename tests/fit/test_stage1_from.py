"""``fit_recording(stage1_from=...)``: Stages 2-3 rerun from another fit's saved Stage 1."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lemo_phys.errors import InputFileError
from lemo_phys.fit.flips import FlipConfig
from lemo_phys.fit.pipeline import fit_recording, load_stage_params

from tests.fit.test_pipeline import quick_config


def test_stage2_from_a_saved_stage1(tiny_rec, tmp_path, anny_model):
    """The saved Stage 1 is taken as it is (the repair off: nothing re-fitted), Stage 2 is fitted
    from it, a rerun resumes, and the fits never pass for a fit of their own (another key)."""
    scene = tiny_rec.parent.parent / "scenes" / "SynDemo.ply"
    cfg = quick_config(stages=(1, 2), flips=FlipConfig(enabled=False))
    fit_recording(tiny_rec, tmp_path / "a", scene, config=cfg, model=anny_model)
    src = tmp_path / "a" / "stage1.npz"
    rec = fit_recording(tiny_rec, tmp_path / "b", scene, config=cfg, model=anny_model, stage1_from=src)
    assert rec["stage1_from"] == str(src.resolve()) and "seconds" in rec["stages"]["2"]
    a = load_stage_params(src, anny_model)
    b = load_stage_params(tmp_path / "b" / "stage1.npz", anny_model)
    np.testing.assert_allclose(b.global_orient.numpy(), a.global_orient.numpy(), atol=1e-6)
    np.testing.assert_allclose(b.body_pose.numpy(), a.body_pose.numpy(), atol=1e-6)
    assert isinstance(rec["stages"]["2"]["start_filled"], list) and isinstance(rec["stages"]["2"]["facing_suspects"], list)
    again = fit_recording(tiny_rec, tmp_path / "b", scene, config=cfg, model=anny_model, stage1_from=src)
    assert again["stages"]["1"] == {"resumed": True} and again["stages"]["2"] == {"resumed": True}
    with np.load(src) as d1, np.load(tmp_path / "b" / "stage1.npz") as d2:
        assert str(d1["fit_key"]) != str(d2["fit_key"])
    assert json.loads((tmp_path / "b" / "fit.json").read_text())["stage1_from"] == str(src.resolve())


def test_missing_stage1_file_is_an_input_error(tiny_rec, tmp_path, anny_model):
    with pytest.raises(InputFileError, match="stage1_from"):
        fit_recording(tiny_rec, tmp_path / "c", None, config=quick_config(stages=(1,)), model=anny_model, stage1_from=tmp_path / "nope.npz")
