"""Per-stage fit metrics (lemo_phys.fit.evaluate) on a tiny synthetic recording.

The recording (8 frames, small images) is a person standing behind a crate (lower body
occluded); the "fit" files are its ground truth itself (-> zero errors) and the ground truth
with noise on the pose and translation, without joints/markers (-> recomputed, errors > 0).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from lemo_phys.errors import InputError
from lemo_phys.fit.evaluate import EvalConfig, evaluate_fit, markdown_table, write_metrics
from lemo_phys.io.amass import read_amass, write_motion_npz

REC = "Box_s01_01"


@pytest.fixture(scope="module")
def rec_dir(tmp_path_factory, anny_model) -> Path:
    from lemo_phys.synth.camera_rig import CameraConfig, look_at
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.noise import NoiseConfig
    from lemo_phys.synth.placement import Placement
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import box_scene, small_calibration

    root = tmp_path_factory.mktemp("eval_rec")
    walk = synthetic_walk(anny_model, 8, speed_m_per_s=0.3)
    cam = look_at(np.array([0.0, -3.2, 1.3]), np.array([0.0, 0.0, 0.85]))
    synthesize_recording(
        walk, box_scene(), root, REC, placement=Placement(0.0, [0.0, 0.0, 0.0]),
        camera=CameraConfig(T_world_camera=cam.tolist()), noise=NoiseConfig.none(),
        calibration=small_calibration(), body_model=anny_model, progress=False,
    )  # fmt: skip
    return root / "recordings" / REC


@pytest.fixture(scope="module")
def scene_sdf():
    from lemo_phys.scene.sdf import build_sdf
    from lemo_phys.synth.testing import box_scene

    return build_sdf(box_scene().mesh, dim=40)


@pytest.fixture(scope="module")
def fit_dir(tmp_path_factory, rec_dir) -> Path:
    out = tmp_path_factory.mktemp("fit")
    gt = read_amass(rec_dir / "gt.npz")
    write_motion_npz(out / "stage1.npz", dataclasses.replace(gt, source="stage1"))
    rng = np.random.default_rng(0)
    noisy = dataclasses.replace(
        gt, poses=gt.poses + rng.normal(0, 0.05, gt.poses.shape), trans=gt.trans + [0.03, 0.0, 0.0],
        joints=None, joint_positions_names=None, markers=None, marker_names=None, contacts=None,
        contact_names=None, extras={"frame_names": gt.extras["frame_names"]}, source="stage2",
    )  # fmt: skip
    write_motion_npz(out / "stage2.npz", noisy)
    (out / "fit.json").write_text(json.dumps({"stages": {"1": {"file": "stage1.npz", "seconds": 1.5}}}))
    return out


@pytest.fixture(scope="module")
def result(fit_dir, rec_dir, scene_sdf, anny_model):
    return evaluate_fit(fit_dir, rec_dir, scene_sdf, anny_model)


def test_ground_truth_scores_zero(result):
    s1 = result["stages"]["stage1"]
    assert s1["MPJPE_m"] == 0.0
    assert s1["PVE_m"] < 1e-6
    assert s1["2DJE_gt_px"] < 0.05  # exact projections of the same body
    assert s1["2DJE_px"] < 1.0  # noise-free keypoints
    assert s1["MPJPE_occluded_m"] == 0.0  # the crate hides some joints
    assert 0.9 < s1["NonColl"] <= 1.0
    for k in ("PSKL_J_PA", "PSKL_J_AP", "PSKL_M_PA", "PSKL_M_AP", "skating_ratio", "mean_accel_m_per_s2"):
        assert np.isfinite(s1[k]), k
    assert s1["seconds"] == 1.5
    # the gt row is the same motion
    assert result["stages"]["gt"]["PSKL_J_PA"] == pytest.approx(s1["PSKL_J_PA"])


def test_noisy_fit_scores_worse(result):
    s1, s2 = result["stages"]["stage1"], result["stages"]["stage2"]
    assert s2["MPJPE_m"] > 0.03  # 3 cm translation + pose noise
    assert s2["PVE_m"] > 0.03
    assert s2["MPJPE_occluded_m"] > 0.01
    assert s2["2DJE_gt_px"] > 1.0 and s2["2DJE_px"] > s1["2DJE_px"]
    assert s2["mean_accel_m_per_s2"] > s1["mean_accel_m_per_s2"]  # per-frame pose noise is jitter
    assert "seconds" not in s2


def test_write_and_table(result, tmp_path):
    path = write_metrics(result, tmp_path / "metrics.json")
    back = json.loads(path.read_text())
    assert set(back["stages"]) == {"stage1", "stage2", "gt"}
    table = markdown_table(result)
    lines = table.splitlines()
    assert lines[0].startswith("| method | 2DJE px | PSKL-M (P,A)")
    assert len(lines) == 2 + 3 and lines[2].startswith("| stage1 |")
    rows = [{"name": "S3", "MPJPE_m": 0.0123, "NonColl": float("nan")}]
    assert markdown_table(rows).splitlines()[2] == "| S3 | - | 12.3 |"


def test_bad_inputs(tmp_path, rec_dir, anny_model, fit_dir):
    with pytest.raises(InputError, match="no stage"):
        evaluate_fit(tmp_path, rec_dir, None, anny_model)
    with pytest.raises(InputError, match="not found"):
        evaluate_fit(tmp_path / "missing", rec_dir, None, anny_model)
    gt = read_amass(rec_dir / "gt.npz")
    short = tmp_path / "short"
    short.mkdir()
    cut = dataclasses.replace(gt, trans=gt.trans[:5], root_orient=gt.root_orient[:5], poses=gt.poses[:5],
                              joints=None, joint_positions_names=None, markers=None, marker_names=None,
                              contacts=None, contact_names=None, extras={})  # fmt: skip
    write_motion_npz(short / "stage1.npz", cut)
    with pytest.raises(InputError, match="frame_names"):
        evaluate_fit(short, rec_dir, None, anny_model)
    with pytest.raises(TypeError, match="markdown_table"):
        markdown_table({"x": 1})


def test_eval_without_recording_or_scene(fit_dir, anny_model):
    res = evaluate_fit(fit_dir, None, None, anny_model, EvalConfig(files=("stage2.npz",)))
    s = res["stages"]["stage2"]
    assert "MPJPE_m" not in s and "NonColl" not in s and "2DJE_px" not in s
    assert np.isfinite(s["PSKL_J_PA"]) and np.isfinite(s["skating_ratio"])


def test_cli_eval(fit_dir, rec_dir, tmp_path):
    from typer.testing import CliRunner

    from lemo_phys.app.cli import app

    out = tmp_path / "m.json"
    r = CliRunner().invoke(app, ["eval", str(fit_dir), "--gt", str(rec_dir), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "| stage1 |" in r.output
    assert json.loads(out.read_text())["stages"]["stage1"]["MPJPE_m"] == 0.0
    bad = CliRunner().invoke(app, ["eval", str(tmp_path / "nope")])
    assert bad.exit_code == 2
