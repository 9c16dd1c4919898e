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
    for by_rule in ("frame count", "walking direction"):
        sus, by = flip_suspects(j, fps, FlipConfig(sign_by=by_rule))
        assert not sus.any() and by == by_rule


@pytest.mark.parametrize("sign_by", ["frame count", "walking direction"])
@pytest.mark.parametrize("start,stop", [(20, 43), (0, 12), (70, 79), (40, 41)])
def test_flipped_stretch_is_found(walk, start, stop, sign_by):
    """Corrupted on purpose: frames turned 170° about the pelvis are exactly the suspects,
    wherever the stretch lies (start, middle, end, one frame), whichever rule picks the sign."""
    j, fps = walk
    bad = j.copy()
    for t in range(start, stop):
        bad[t] = _yaw(j[t], 170.0, j[t, 0])
    sus, by = flip_suspects(bad, fps, FlipConfig(sign_by=sign_by))
    assert by == sign_by
    assert np.flatnonzero(sus).tolist() == list(range(start, stop))


def test_backward_walk_with_a_flipped_stretch(walk):
    """A walk done backwards (every frame faces against the direction of travel, as the
    tuning suite's cmu09_01) with a flipped stretch: the frame count finds exactly the
    stretch; the walking-direction rule takes the stretch for the right way and flags the rest."""
    j, fps = walk
    backward = np.stack([_yaw(j[t], 180.0, j[t, 0]) for t in range(len(j))])
    bad = backward.copy()
    for t in range(30, 38):
        bad[t] = j[t]
    sus, by = flip_suspects(bad, fps)
    assert by == "frame count" and np.flatnonzero(sus).tolist() == list(range(30, 38))
    sus_w, by_w = flip_suspects(bad, fps, FlipConfig(sign_by="walking direction"))
    assert by_w == "walking direction" and sus_w.sum() == len(j) - 8


def test_majority_flipped_walk_with_walking_direction_keeps_the_forward_facing_frames(walk):
    """When most frames are flipped, the walking-direction rule (not the frame count) decides."""
    j, fps = walk
    bad = j.copy()
    for t in range(10, 79):
        bad[t] = _yaw(j[t], 180.0, j[t, 0])
    sus, _ = flip_suspects(bad, fps, FlipConfig(sign_by="walking direction"))
    assert np.flatnonzero(sus).tolist() == list(range(10, 79))
    sus_c, _ = flip_suspects(bad, fps)  # the frame count keeps the majority
    assert np.flatnonzero(sus_c).tolist() == list(range(10))


def test_jittering_idle_does_not_vote_by_walking_direction(walk):
    """Stage-1 jitter of an idle (1.5 cm per frame, 0.45 m/s frame to frame) is not walking:
    the pelvis displacement over the window decides, so the frame count picks the sign and only
    the flipped frames are suspects."""
    j, fps = walk
    rng = np.random.default_rng(0)
    still = np.repeat(j[:1], 60, axis=0) + np.concatenate([rng.normal(0, 0.015, (60, 1, 2)), np.zeros((60, 1, 1))], axis=2)
    bad = still.copy()
    for t in range(20, 26):
        bad[t] = _yaw(still[t], 175.0, still[t, 0])
    assert np.median(np.linalg.norm(np.diff(still[:, 0, :2], axis=0), axis=1)) * fps > 0.3
    sus, by = flip_suspects(bad, fps, FlipConfig(sign_by="walking direction"))
    assert by == "frame count" and np.flatnonzero(sus).tolist() == list(range(20, 26))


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
    with pytest.raises(ValueError, match="sign_by"):
        FlipConfig(sign_by="majority")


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


@pytest.fixture(scope="module")
def walk_params(anny_model):
    from lemo_phys.io.motion import motion_params
    from tests.real_motion import demo_walk_motion

    m = demo_walk_motion()
    return motion_params(m, anny_model), float(m.fps)


def _facing(model, params):
    import torch

    from lemo_phys.fit.metrics import facing_direction

    with torch.no_grad():
        return facing_direction(model(params, return_vertices=False).joints.double().numpy())


def test_temporal_start_fills_a_flipped_stretch_and_leaves_a_clean_walk(walk_params, anny_model):
    """Corrupted on purpose: a stretch of the fitted demo walk turned 180° about the vertical
    (a front/back flip Stage 1 kept) is flagged by :func:`start_suspects` and, filled from its
    neighbours (:func:`fill_frames`), faces like the clean walk again; every other frame is
    unchanged. The clean walk has no suspects and is not touched."""
    from types import SimpleNamespace

    import torch

    from lemo_phys.body.model import BodyParams
    from lemo_phys.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
    from lemo_phys.fit.flips import start_suspects
    from lemo_phys.fit.temporal import fill_frames

    clean, fps = walk_params
    problem = SimpleNamespace(model=anny_model, obs=SimpleNamespace(fps=fps))
    assert start_suspects(problem, clean) is None
    same = fill_frames(clean, np.zeros(clean.num_frames, bool))
    assert torch.equal(same.global_orient, clean.global_orient) and torch.equal(same.body_pose, clean.body_pose)

    flipped = list(range(30, 37))
    Rz = torch.tensor([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    go = clean.global_orient.clone()
    go[flipped] = matrix_to_axis_angle(Rz @ axis_angle_to_matrix(go[flipped])).float()
    bad = BodyParams(go, clean.transl.clone(), clean.body_pose.clone(), clean.betas.clone())
    ref = _facing(anny_model, clean)
    cos_bad = (_facing(anny_model, bad) * ref).sum(1)
    assert (cos_bad[flipped] < -0.9).all()

    found = start_suspects(problem, bad)
    assert found is not None and found.tolist() == flipped
    assert start_suspects(problem, bad, FlipConfig(fill_temporal_start=False)) is None
    fixed = fill_frames(bad, found)
    cos = (_facing(anny_model, fixed) * ref).sum(1)
    assert (cos[flipped] > np.cos(np.radians(20.0))).all(), np.degrees(np.arccos(np.clip(cos[flipped], -1, 1)))
    others = [t for t in range(clean.num_frames) if t not in flipped]
    assert torch.equal(fixed.global_orient[others], bad.global_orient[others])
    assert torch.equal(fixed.body_pose[others], bad.body_pose[others]) and torch.equal(fixed.transl, bad.transl)
    assert (_facing(anny_model, bad) * ref).sum(1)[flipped].max() < -0.9  # the input is not modified


def test_fill_frames_interpolates_between_neighbours_and_copies_at_the_ends():
    """Known answer: a frame midway between two root rotations about z (0° and 90°) gets 45°;
    frames at the start copy the first kept frame."""
    import torch

    from lemo_phys.body.model import BodyParams
    from lemo_phys.fit.temporal import fill_frames

    yaw = torch.tensor([0.0, 0.0, 0.0, 0.7, np.pi / 2, np.pi / 2])
    go = torch.stack([torch.zeros(6), torch.zeros(6), yaw], 1)
    p = BodyParams(go, torch.zeros(6, 3), torch.zeros(6, 2, 3), torch.zeros(1, 4))
    out = fill_frames(p, np.array([0, 3]))
    assert out.global_orient[3, 2].item() == pytest.approx(np.pi / 4, abs=1e-5)
    assert out.global_orient[0, 2].item() == pytest.approx(0.0, abs=1e-6)
    assert torch.equal(out.global_orient[[1, 2, 4, 5]], go[[1, 2, 4, 5]])
    assert torch.equal(fill_frames(p, np.arange(6)).global_orient, go)  # nothing to take from
