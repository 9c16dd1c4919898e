"""E_D in Stages 2 and 3 by keypoint source (TemporalConfig.openpose_depth_weight,
blazepose_depth_weight): checked, chosen by the recording's keypoint source, and the weight the
temporal stages fit with."""

from __future__ import annotations

import shutil

import pytest
import torch

from lemo_phys.errors import ConfigError
from lemo_phys.fit import temporal
from lemo_phys.fit.observations import ObservationConfig, load_observations
from lemo_phys.fit.temporal import BLAZEPOSE_DEPTH_WEIGHT, TemporalConfig
from lemo_phys.io.body25 import write_keypoints_source


def _blazepose_copy(tiny_rec, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(tiny_rec.parent.parent, root)
    rec = root / "recordings" / tiny_rec.name
    write_keypoints_source(rec, "blazepose", "test")
    return rec


def test_weights_are_checked_and_chosen_by_source():
    for name in ("openpose_depth_weight", "blazepose_depth_weight"):
        for bad in (-1.0, float("nan"), float("inf"), "2e5", True):
            with pytest.raises(ConfigError, match=name):
                TemporalConfig(**{name: bad})
    config = TemporalConfig(openpose_depth_weight=7.0, blazepose_depth_weight=2e5)
    assert config.depth_weight("openpose") == 7.0 and config.depth_weight("blazepose") == 2e5
    assert TemporalConfig().depth_weight("openpose") == 0.0  # LEMO
    assert TemporalConfig().depth_weight("blazepose") == BLAZEPOSE_DEPTH_WEIGHT > 0.0
    with pytest.raises(ValueError, match="kinect"):
        config.depth_weight("kinect")


@pytest.mark.parametrize("blazepose", [False, True])
def test_temporal_stages_fit_with_the_depth_weight_on_blazepose_inputs(tiny_rec, tmp_path, anny_model, monkeypatch, blazepose):
    """The weights Stage 2 fits its windows with: E_D at the set weight for BlazePose keypoints
    (and the visibility that E_D needs refreshed per window), none for OpenPose keypoints."""
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import motion_params
    from lemo_phys.priors.pose_prior import PosePrior

    rec = _blazepose_copy(tiny_rec, tmp_path) if blazepose else tiny_rec
    obs = load_observations(rec, ObservationConfig())
    problem = FitProblem(anny_model, obs, GroundPlane(0.0), Priors(pose=PosePrior.load()))
    truth = motion_params(read_amass(tiny_rec / "gt.npz"), anny_model)
    seen, refreshed = [], []
    inner = temporal._fit_windows

    def spy(problem, init, config, weights, *args, **kwargs):
        seen.append(weights)
        return inner(problem, init, config, weights, *args, **kwargs)

    refresh = problem.refresh_visibility
    monkeypatch.setattr(temporal, "_fit_windows", spy)
    monkeypatch.setattr(problem, "refresh_visibility", lambda *a, **k: (refreshed.append(1), refresh(*a, **k))[1])
    cfg = TemporalConfig(window=8, stride=4, iterations=1, init_sigma_frames=0.0, friction=False, blazepose_depth_weight=3e4)
    out = temporal.fit_temporal(problem, truth, cfg, "test")
    assert torch.isfinite(out.body_pose).all()
    assert seen[0].depth == (3e4 if blazepose else 0.0)
    assert seen[0].joints == cfg.resolved_weights().joints and seen[0].scaled(depth=0.0) == cfg.resolved_weights()
    assert bool(refreshed) == blazepose  # no contact weight here: only E_D refreshes the visibility


def test_a_stage_that_has_its_own_depth_weight_keeps_it(tiny_rec, tmp_path, anny_model, monkeypatch):
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import motion_params
    from lemo_phys.priors.pose_prior import PosePrior

    obs = load_observations(_blazepose_copy(tiny_rec, tmp_path), ObservationConfig())
    problem = FitProblem(anny_model, obs, GroundPlane(0.0), Priors(pose=PosePrior.load()))
    truth = motion_params(read_amass(tiny_rec / "gt.npz"), anny_model)
    seen = []
    monkeypatch.setattr(temporal, "_fit_windows", lambda problem, init, config, weights, *a, **k: seen.append(weights))
    cfg = TemporalConfig(window=8, stride=4, iterations=1, init_sigma_frames=0.0, friction=False, blazepose_depth_weight=3e4)
    temporal.fit_temporal(problem, truth, cfg.__class__(**{**cfg.__dict__, "weights": cfg.weights.scaled(depth=5.0)}), "test")
    assert seen[0].depth == 5.0
