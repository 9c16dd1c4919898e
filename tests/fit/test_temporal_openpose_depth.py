"""E_D in Stages 2 and 3 for OpenPose keypoints (TemporalConfig.openpose_depth_weight): set by FitConfig's
Stage 2 and Stage 3 defaults, and the weight the temporal stages fit with -- OpenPose keypoints take it,
BlazePose keypoints take TemporalConfig.blazepose_depth_weight in both stages."""

from __future__ import annotations

import shutil
from dataclasses import replace

import pytest

from lemo_phys.fit import temporal
from lemo_phys.fit.observations import ObservationConfig, load_observations
from lemo_phys.fit.pipeline import STAGE2_OPENPOSE_DEPTH_WEIGHT, STAGE3_OPENPOSE_DEPTH_WEIGHT, FitConfig
from lemo_phys.fit.temporal import BLAZEPOSE_DEPTH_WEIGHT, TemporalConfig
from lemo_phys.io.body25 import write_keypoints_source


def test_fit_config_sets_it_for_stages_2_and_3():
    cfg = FitConfig()
    assert STAGE2_OPENPOSE_DEPTH_WEIGHT > 0.0
    assert cfg.temporal(2).openpose_depth_weight == STAGE2_OPENPOSE_DEPTH_WEIGHT
    assert cfg.temporal(3).openpose_depth_weight == STAGE3_OPENPOSE_DEPTH_WEIGHT > 0.0
    assert cfg.stage3_infill.depth_exclude_radius_m is not None  # Stage 3's E_D leaves the infilled parts
    assert cfg.temporal(2).blazepose_depth_weight == cfg.temporal(3).blazepose_depth_weight == BLAZEPOSE_DEPTH_WEIGHT
    assert cfg.temporal(2).weights.depth == 0.0 and cfg.temporal(3).weights.depth == 0.0


def _weights_seen(rec, anny_model, monkeypatch, config: TemporalConfig):
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import motion_params
    from lemo_phys.priors.pose_prior import PosePrior

    obs = load_observations(rec, ObservationConfig())
    problem = FitProblem(anny_model, obs, GroundPlane(0.0), Priors(pose=PosePrior.load()))
    truth = motion_params(read_amass(rec / "gt.npz"), anny_model)
    seen = []
    monkeypatch.setattr(temporal, "_fit_windows", lambda problem, init, config, weights, *a, **k: seen.append(weights))
    temporal.fit_temporal(problem, truth, config, "test")
    return seen[0]


@pytest.mark.parametrize("blazepose", [False, True])
def test_fit_configs_stages_reach_the_weights(tiny_rec, tmp_path, anny_model, monkeypatch, blazepose):
    rec = tiny_rec
    if blazepose:
        root = tmp_path / "root"
        shutil.copytree(tiny_rec.parent.parent, root)
        rec = root / "recordings" / tiny_rec.name
        write_keypoints_source(rec, "blazepose", "test")
    small = dict(window=8, stride=4, iterations=1, init_sigma_frames=0.0, friction=False, blazepose_depth_weight=3e4)
    cfg = FitConfig()
    stage2 = _weights_seen(rec, anny_model, monkeypatch, replace(cfg.temporal(2), **small))
    stage3 = _weights_seen(rec, anny_model, monkeypatch, replace(cfg.temporal(3), **small))
    if blazepose:
        assert stage2.depth == 3e4 and stage3.depth == 3e4
    else:
        assert stage2.depth == STAGE2_OPENPOSE_DEPTH_WEIGHT and stage3.depth == STAGE3_OPENPOSE_DEPTH_WEIGHT
    assert stage2.scaled(depth=0.0) == replace(cfg.temporal(2), **small).resolved_weights()
    # a stage's own depth weight still wins over either source's
    own = _weights_seen(rec, anny_model, monkeypatch, replace(cfg.temporal(2), **small, weights=cfg.stage2.weights.scaled(depth=5.0)))
    assert own.depth == 5.0
    # no OpenPose weight: none (LEMO)
    lemo = _weights_seen(rec, anny_model, monkeypatch, replace(cfg.temporal(2), **small, openpose_depth_weight=0.0))
    assert lemo.depth == (3e4 if blazepose else 0.0)
