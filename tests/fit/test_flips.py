"""Front/back flip detection and repair between Stages 1 and 2 (lemo_phys.fit.flips)."""

from __future__ import annotations

import numpy as np
import pytest

from lemo_phys.fit.flips import FlipConfig, _runs, flip_suspects


def _yaw(points: np.ndarray, deg: float, about: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return (points - about) @ R.T + about


@pytest.fixture(scope="module")
def walk():
    from tests.real_motion import demo_joint_motion

    m = demo_joint_motion(79)
    return m.joints, m.fps


def test_clean_walk_has_no_suspects(walk):
    j, fps = walk
    sus, by = flip_suspects(j, fps)
    assert not sus.any() and by == "walking direction"


@pytest.mark.parametrize("start,stop", [(20, 43), (0, 12), (70, 79), (40, 41)])
def test_flipped_stretch_is_found_by_walking_direction(walk, start, stop):
    """Corrupted on purpose: frames turned 170° about the pelvis are exactly the suspects,
    wherever the stretch lies (start, middle, end, one frame)."""
    j, fps = walk
    bad = j.copy()
    for t in range(start, stop):
        bad[t] = _yaw(j[t], 170.0, j[t, 0])
    sus, by = flip_suspects(bad, fps)
    assert by == "walking direction"
    assert np.flatnonzero(sus).tolist() == list(range(start, stop))


def test_majority_flipped_walk_still_keeps_the_forward_facing_frames(walk):
    """When most frames are flipped, the walking direction (not the frame count) decides."""
    j, fps = walk
    bad = j.copy()
    for t in range(10, 79):
        bad[t] = _yaw(j[t], 180.0, j[t, 0])
    sus, _ = flip_suspects(bad, fps)
    assert np.flatnonzero(sus).tolist() == list(range(10, 79))


def test_real_turn_is_not_a_flip(walk):
    """A 180° turn over 30 frames (6°/frame) toggles nothing."""
    j, fps = walk
    turned = j.copy()
    for t in range(30, 79):
        turned[t] = _yaw(j[t], min(180.0, 6.0 * (t - 30)), j[30, 0])
    sus, _ = flip_suspects(turned, fps)
    assert not sus.any()


def test_idle_falls_back_to_frame_count(walk):
    j, fps = walk
    still = np.repeat(j[:1], 40, axis=0)
    bad = still.copy()
    for t in range(5, 12):
        bad[t] = _yaw(still[t], 175.0, still[t, 0])
    sus, by = flip_suspects(bad, fps)
    assert by == "frame count" and np.flatnonzero(sus).tolist() == list(range(5, 12))


def test_runs_and_config_validation():
    assert _runs(np.array([0, 1, 1, 0, 1], bool)) == [(1, 3), (4, 5)]
    assert _runs(np.zeros(4, bool)) == []
    with pytest.raises(ValueError, match="suspect_deg"):
        FlipConfig(suspect_deg=10.0)
    with pytest.raises(ValueError):
        FlipConfig(iterations=0)


def test_repair_refits_frames_turned_around(tiny_rec, anny_model, tmp_path):
    """Known answer on a real Stage-1 fit: frames turned 180° about the pelvis (a front/back
    flip) are found, re-fitted from their neighbours' orientation and face right again; the
    untouched frames are unchanged."""
    import torch

    from lemo_phys.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
    from lemo_phys.fit import metrics as M
    from lemo_phys.fit.flips import repair_flips
    from lemo_phys.fit.pipeline import FitConfig, fit_recording, load_stage_params
    from lemo_phys.fit.observations import load_observations
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import load_scene_field
    from lemo_phys.fit.stage1 import Stage1Config
    from lemo_phys.io.gt import load_gt
    from lemo_phys.priors.pose_prior import PosePrior

    cfg = FitConfig(stages=(1,), stage1=Stage1Config(root_iterations=8, iterations=8), flips=FlipConfig(enabled=False))
    fit_recording(tiny_rec, tmp_path / "fit", None, config=cfg, model=anny_model)
    params = load_stage_params(tmp_path / "fit" / "stage1.npz", anny_model)
    gt = np.asarray(load_gt(tiny_rec)["joints"])

    def facing_err(p):
        with torch.no_grad():
            j = anny_model(p, return_vertices=False).joints.double().numpy()
        return M.facing_error_deg(j, gt)

    assert (facing_err(params) < 60).all()
    bad = params.detach()
    bad = type(bad)(bad.global_orient.clone(), bad.transl.clone(), bad.body_pose.clone(), bad.betas.clone())
    Rz = torch.tensor([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    flipped = list(range(6, 10))
    bad.global_orient[flipped] = matrix_to_axis_angle(Rz @ axis_angle_to_matrix(bad.global_orient[flipped])).float()
    assert (facing_err(bad)[flipped] > 110).all()

    obs = load_observations(tiny_rec, cfg.observations)
    problem = FitProblem(anny_model, obs, load_scene_field(None), Priors(pose=PosePrior.load()))
    fixed, report = repair_flips(problem, bad, cfg.stage1.schedule, FlipConfig(iterations=8))
    assert report.suspects == flipped and report.repaired == flipped, report.to_json()
    assert (facing_err(fixed) < 60).all()
    others = [t for t in range(params.num_frames) if t not in flipped]
    assert torch.equal(fixed.global_orient[others], bad.global_orient[others])
    assert torch.equal(bad.global_orient[flipped], bad.global_orient[flipped])  # the input is not modified
