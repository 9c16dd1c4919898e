"""End-to-end tests of the three-stage fit on a tiny synthetic recording (no external data)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from lemo_phys.errors import ConfigError, InputError
from lemo_phys.fit.observations import load_observations
from lemo_phys.fit.pipeline import FitConfig, fit_recording
from lemo_phys.fit.stage1 import Stage1Config
from lemo_phys.fit.temporal import TemporalConfig
from lemo_phys.paths import PRIORS_DIR

from tests.fit.conftest import N_FRAMES


def quick_config(stages=(1, 2), **kw) -> FitConfig:
    return FitConfig(
        stages=stages,
        stage1=Stage1Config(root_iterations=8, iterations=8),
        stage2=TemporalConfig(window=10, stride=6, iterations=6),
        stage3=TemporalConfig(window=16, stride=10, iterations=4, init_sigma_frames=0.0),
        **kw,
    )


def _mpjpe(path: Path, rec: Path) -> float:
    from lemo_phys.io.gt import load_gt

    with np.load(path) as d:
        j = d["joints"]
    return float(np.linalg.norm(j - load_gt(rec)["joints"], axis=-1).mean())


def test_observations_read_from_recording(tiny_rec):
    obs = load_observations(tiny_rec)
    assert obs.num_frames == N_FRAMES
    assert obs.keypoints.shape == (N_FRAMES, 25, 3)
    assert obs.points_valid.any(1).all()  # the person is seen in depth in every frame
    assert obs.masks is not None and obs.masks[:].any()  # streamed: [:] reads the frames


def test_stages_1_2_write_outputs_and_resume(tiny_rec, tmp_path, anny_model, caplog):
    scene = tiny_rec.parent.parent / "scenes" / "SynDemo.ply"
    out = tmp_path / "fit"
    cfg = quick_config()
    rec = fit_recording(tiny_rec, out, scene, config=cfg, model=anny_model)
    for s in (1, 2):
        assert (out / f"stage{s}.npz").is_file()
        with np.load(out / f"stage{s}.npz") as d:
            assert d["joints"].shape == (N_FRAMES, 22, 3)
            assert d["markers"].shape == (N_FRAMES, 81, 3)
            assert d["contacts"].shape == (N_FRAMES, 4)
            conv = json.loads(str(d["conventions"]))
            assert conv["up"] == "z" and conv["units"] == "metres" and conv["quaternion_order"] == "wxyz"
            assert int(d["stage"]) == s
    e1 = _mpjpe(out / "stage1.npz", tiny_rec)
    e2 = _mpjpe(out / "stage2.npz", tiny_rec)
    # a few iterations only: far from converged, but clearly fitted (rest pose at the
    # torso initialisation is ~0.15 m off) and Stage 2 does not wreck Stage 1
    assert e1 < 0.20, e1
    assert e2 < e1 + 0.03, (e1, e2)
    assert rec["stages"]["1"]["seconds"] > 0
    # a rerun resumes: nothing refitted
    caplog.set_level("INFO")
    rec2 = fit_recording(tiny_rec, out, scene, config=cfg, model=anny_model)
    assert rec2["stages"]["1"] == {"resumed": True} and rec2["stages"]["2"] == {"resumed": True}
    # a changed Stage 2 setting refits Stage 2 only
    cfg3 = dataclasses.replace(cfg, smooth="l2_velocity")
    rec3 = fit_recording(tiny_rec, out, scene, config=cfg3, model=anny_model)
    assert rec3["stages"]["1"] == {"resumed": True} and "seconds" in rec3["stages"]["2"]


def test_interrupted_stage_resumes_from_finished_windows(tiny_rec, tmp_path, anny_model):
    scene = tiny_rec.parent.parent / "scenes" / "SynDemo.ply"
    out = tmp_path / "fit"
    cfg = quick_config()
    fit_recording(tiny_rec, out, scene, config=cfg, model=anny_model)
    ref = np.load(out / "stage2.npz")["poses"]
    # simulate a crash after the first Stage-2 window: drop the stage file and the 2nd window
    (out / "stage2.npz").unlink()
    windows = sorted((out / ".windows" / "stage2").glob("w*.npz"))
    assert len(windows) == 2
    windows[1].unlink()
    fit_recording(tiny_rec, out, scene, config=cfg, model=anny_model)
    np.testing.assert_allclose(np.load(out / "stage2.npz")["poses"], ref, atol=1e-5)


def test_ground_plane_and_rgb_only_modes(tiny_rec, tmp_path, anny_model, caplog):
    from lemo_phys.fit.observations import ObservationConfig

    caplog.set_level("WARNING")
    cfg = quick_config(stages=(1,), observations=ObservationConfig(use_depth=False))
    fit_recording(tiny_rec, tmp_path / "fit", None, config=cfg, model=anny_model)
    assert (tmp_path / "fit" / "stage1.npz").is_file()
    assert any("ground plane" in r.message for r in caplog.records)
    assert _mpjpe(tmp_path / "fit" / "stage1.npz", tiny_rec) < 0.35


@pytest.mark.skipif(not (PRIORS_DIR / "infill_v1.pt").is_file(), reason="the motion infiller weights priors/infill_v1.pt are not shipped")
def test_stage3_uses_recording_occlusion(tiny_rec, tmp_path, anny_model):
    scene = tiny_rec.parent.parent / "scenes" / "SynDemo.ply"
    out = tmp_path / "fit"
    fit_recording(tiny_rec, out, scene, config=quick_config(stages=(1, 2, 3)), model=anny_model)
    with np.load(out / "stage3.npz") as d:
        assert d["marker_occluded"].shape == (N_FRAMES, 81)
    assert _mpjpe(out / "stage3.npz", tiny_rec) < 0.25


def test_bad_stage_lists_are_rejected():
    with pytest.raises(ConfigError, match="stages"):
        FitConfig(stages=(2, 3))
    with pytest.raises(ConfigError, match="stages"):
        FitConfig(stages=(1, 4))


def test_cli_fit_errors_are_one_line(tmp_path):
    from lemo_phys.app.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["fit", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "recording folder not found" in res.output
    (tmp_path / "recordings" / "X_1_1").mkdir(parents=True)
    res = runner.invoke(app, ["fit", str(tmp_path / "recordings" / "X_1_1"), "--out", str(tmp_path / "o"), "--stages", "1,x"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["fit", str(tmp_path / "recordings" / "X_1_1"), "--out", str(tmp_path / "o"), "--smooth", "bogus"])
    assert res.exit_code == 2 and "--smooth" in res.output


def _problem_and_truth(tiny_rec, model):
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.priors.pose_prior import PosePrior
    from lemo_phys.io.motion import motion_params
    from lemo_phys.io.amass import read_amass

    obs = load_observations(tiny_rec)
    problem = FitProblem(model, obs, GroundPlane(0.0), Priors(pose=PosePrior.load()))
    truth = motion_params(read_amass(tiny_rec / "gt.npz"), model)
    return problem, truth


def test_start_pose_choice_prefers_the_pose_the_keypoints_show(tiny_rec, anny_model):
    from lemo_phys.body.model import BodyParams
    from lemo_phys.fit.init import choose_start_poses

    problem, truth = _problem_and_truth(tiny_rec, anny_model)
    T = truth.num_frames
    start = BodyParams(truth.global_orient, truth.transl, torch.zeros_like(truth.body_pose), truth.betas)
    wrong = torch.zeros(21, 3)
    wrong[[0, 1], 0] = 1.6  # both hips bent 90 deg: a sitting pose the walk never shows
    wrong[[3, 4], 0] = -1.6
    cands = np.stack([wrong.numpy(), truth.body_pose[5].numpy()])
    chosen, idx = choose_start_poses(problem, start, cands)
    assert chosen.shape == (T, 21, 3) and idx.shape == (T,)
    assert idx[5] == 2  # the true pose of frame 5 beats the rest pose and the sit
    torch.testing.assert_close(chosen[5], truth.body_pose[5])
    assert not np.any(idx == 1)
    same, idx0 = choose_start_poses(problem, start, None)
    assert (idx0 == 0).all() and torch.equal(same, start.body_pose)


def test_shipped_start_pose_bank_and_clustering():
    from lemo_phys.errors import MissingModelFilesError
    from lemo_phys.priors.start_poses import CLUSTER_JOINTS, StartPoses, cluster_start_poses

    bank = StartPoses.load()
    assert bank.poses.shape[1:] == (21, 3) and bank.body_model == "anny"
    assert bank.weights.sum() == pytest.approx(1.0)
    names = list(bank.joint_names)
    knee = np.degrees(np.linalg.norm(bank.poses[:, names.index("left_knee")], axis=-1))
    assert knee.min() < 20 and knee.max() > 60  # standing and deeply bent poses are both in it
    with pytest.raises(MissingModelFilesError, match="train_start_poses"):
        StartPoses.load("/nonexistent/pose_init.npz")
    # k-means recovers well-separated clusters of the lower body
    rng = np.random.default_rng(0)
    centres = np.zeros((3, 21, 3))
    idx = [names.index(n) for n in CLUSTER_JOINTS]
    centres[1, idx[:2], 0], centres[2, idx[:4], 0] = 1.2, -0.8
    poses = np.concatenate([c + rng.normal(0, 0.02, (50, 21, 3)) for c in centres])
    got, frac = cluster_start_poses(poses, tuple(names), 3, seed=1)
    err = np.abs(got[:, None] - centres[None]).max((-1, -2))  # (3 got, 3 true)
    assert (err.min(1) < 0.05).all() and np.allclose(frac, 1 / 3)
    with pytest.raises(InputError, match="at least"):
        cluster_start_poses(poses[:2], tuple(names), 3)


def test_friction_contact_set_leaves_out_moving_vertices(tiny_rec, anny_model):
    from lemo_phys.body.model import BodyParams

    problem, truth = _problem_and_truth(tiny_rec, anny_model)
    T, half = truth.num_frames, truth.num_frames // 2
    # one standing frame held still, then the whole body sliding at 0.15 m/s
    rep = lambda x: x[:1].expand(T, *x.shape[1:]).clone()  # noqa: E731
    tr = rep(truth.transl)
    tr[half:, 0] += 0.15 / problem.obs.fps * torch.arange(1, T - half + 1)
    params = BodyParams(rep(truth.global_orient), tr, rep(truth.body_pose), truth.betas)
    problem.friction_speed_m_per_s = float("inf")
    problem.set_friction_contacts(params)
    near = problem.friction_contacts.clone()
    problem.friction_speed_m_per_s = 0.1
    problem.set_friction_contacts(params)
    gated = problem.friction_contacts
    assert near[0].any() and torch.equal(near[0], near[1])  # the same vertices touch the floor in every frame
    assert torch.equal(gated[: half - 1], near[: half - 1])  # still: kept
    assert not gated[half - 1 :].any()  # sliding (from the step into frame `half`): left out
    # Stage 3's predicted contacts hold one foot's soles despite the speed gate
    held = torch.zeros(T, 4, dtype=torch.bool)
    held[:, [1, 3]] = True  # the right foot (the one on the floor in this pose)
    problem.set_friction_contacts(params, held=(held, 0.01))
    kept = problem.friction_contacts
    with torch.no_grad():
        flags = problem.foot_contact_flags(problem.forward(params), held)
    assert flags[0].any() and not flags[:, ~problem.points.contact_is_foot].any()
    with torch.no_grad():  # the infiller's probabilities: in contact above 0.5
        out = problem.forward(params)
        assert torch.equal(problem.foot_contact_flags(out, held * 0.6), flags)
        assert not problem.foot_contact_flags(out, held * 0.4).any()
    assert torch.equal(kept, near & (gated | flags))  # only near-floor vertices, only the right foot's
    assert kept[half:].any() and not (kept[half:] & ~flags[half:]).any()
    problem.set_friction_contacts(params, held=(~held, 0.01))  # the left foot, off the floor: nothing added
    assert torch.equal(problem.friction_contacts, gated)
    # a held foot hovering 2 cm up joins only within the held distance
    from lemo_phys.mocap.grounding import foot_sole_points

    low = float(min(side[..., 2].min() for side in foot_sole_points(anny_model, params)))  # the soles' lowest point
    lifted = dataclasses.replace(params, transl=params.transl + torch.tensor([0.0, 0.0, 0.02 - low]))
    problem.set_friction_contacts(lifted, held=(held, 0.01))
    assert not problem.friction_contacts.any()
    problem.set_friction_contacts(lifted, held=(held, 0.05))
    assert problem.friction_contacts.any() and not (problem.friction_contacts & ~flags).any()


@pytest.mark.parametrize("precondition", [1.0, 0.1])
def test_temporal_fit_lowers_the_energy_with_and_without_dct_preconditioning(tiny_rec, anny_model, precondition):
    from lemo_phys.fit.temporal import fit_temporal, smooth_params

    problem, truth = _problem_and_truth(tiny_rec, anny_model)
    noisy = dataclasses.replace(truth, body_pose=truth.body_pose + 0.05 * torch.randn(truth.body_pose.shape, generator=torch.Generator().manual_seed(0)))
    cfg = TemporalConfig(window=N_FRAMES, stride=N_FRAMES, iterations=5, init_sigma_frames=0.0, smooth="l2_acceleration",
                         friction=False, dct_preconditioning=precondition)  # fmt: skip
    w = cfg.resolved_weights()
    assert w.dct == 0 and w.l2_acceleration > 0  # a baseline keeps its single term
    lat = TemporalConfig().resolved_weights()
    assert lat.smooth > 0 and lat.dct > 0 and lat.l2_acceleration > 0  # the learned prior comes with its floors
    problem.set_depth_reference(noisy)
    with torch.no_grad():
        before, _ = problem.energy(noisy, w)
    out = fit_temporal(problem, noisy, cfg, "test")
    with torch.no_grad():
        after, _ = problem.energy(out, w)
    assert torch.isfinite(out.body_pose).all() and float(after) < 0.9 * float(before)
    assert smooth_params(out, 0.0).body_pose.shape == truth.body_pose.shape


def test_fit_key_follows_the_prior_files_contents(tmp_path):
    import os

    from lemo_phys.fit.stage3 import Stage3InfillConfig

    src = (PRIORS_DIR / "infill_v1.pt").read_bytes()
    path = tmp_path / "infill.pt"
    key = lambda stage=3: FitConfig(stage3_infill=Stage3InfillConfig(infiller=str(path))).key(stage, "anny", "scene")  # noqa: E731
    path.write_bytes(src)
    k3, k2 = key(), key(2)
    path.write_bytes(src[:-1] + bytes([src[-1] ^ 1]))  # "retrained" under the same name
    os.utime(path, ns=(1, 1))
    assert key() != k3 and key(2) == k2  # Stage 2 does not read the infiller
    path.write_bytes(src)
    assert key() == k3
    files = FitConfig().prior_files(3)
    assert {f.name for f in files} == {"pose_gmm_v1.npz", "pose_init_v1.npz", "smoothness_v1.pt", "infill_v1.pt"}
    assert all(f.is_file() for f in files)
    assert "smoothness_v1.pt" not in {f.name for f in FitConfig(smooth="dct").prior_files(3)}


def test_stage3_keypoint_scale_weighs_e_j(tiny_rec, anny_model):
    from lemo_phys.body.model import BodyParams
    from lemo_phys.fit.problem import FitProblem, InfillTargets, Priors, Weights
    from lemo_phys.fit.scene_field import GroundPlane
    from lemo_phys.fit.stage3 import InfillProvider, Stage3InfillConfig
    from lemo_phys.fit.windows import Window

    obs = load_observations(tiny_rec)
    problem = FitProblem(anny_model, obs, GroundPlane(0.0), Priors())
    T = obs.num_frames
    from lemo_phys.io.gt import load_gt

    trans = torch.as_tensor(load_gt(tiny_rec)["trans"], dtype=torch.float32)
    params = BodyParams(torch.zeros(T, 3), trans, torch.zeros(T, anny_model.num_joints, 3), torch.zeros(1, anny_model.num_betas))
    targets = lambda scale: InfillTargets(torch.zeros(T, 67, 3), torch.zeros(T, 67, dtype=torch.bool),  # noqa: E731
                                          torch.zeros(T, 4, dtype=torch.bool), keypoint_scale=scale)
    w = Weights(joints=1.0)
    base = problem.energy(params, w)[1]["joints"]
    assert base > 0
    assert problem.energy(params, w, infill=targets(torch.ones(T, 25)))[1]["joints"] == pytest.approx(base)
    assert problem.energy(params, w, infill=targets(torch.zeros(T, 25)))[1]["joints"] == 0.0
    half = problem.energy(params, w, infill=targets(torch.full((T, 25), 0.5)))[1]["joints"]
    assert 0 < half < base
    # the provider lowers only keypoints the recording's depth says are hidden
    prov = InfillProvider(problem, Stage3InfillConfig(occluded_keypoint_weight=0.1))
    out = prov(Window(0, 0, T, 0), params)
    assert set(np.unique(out.keypoint_scale.numpy())) <= {np.float32(0.1), np.float32(1.0)}
    assert InfillProvider(problem, Stage3InfillConfig(occluded_keypoint_weight=1.0))(Window(0, 0, T, 0), params).keypoint_scale is None  # 1 = LEMO
