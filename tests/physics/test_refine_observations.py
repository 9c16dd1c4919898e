"""The recording's data terms of the refinement (``lemo_phys.physics.refine_observations``) and
``lemo-phys physics --refine --recording``'s bad-input errors.

A 6-frame noise-free synthetic PROX-layout recording in the demo room (small calibration); its
ground truth is the true pose of its keypoints. World z-up, metres; pixels of the colour camera.
"""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from lemo_phys.errors import InputFileError
from lemo_phys.fit.body_points import CameraProjector
from lemo_phys.io.amass import read_amass, write_motion_npz
from lemo_phys.physics.refine_observations import ObservationTermsConfig, recording_terms, reprojection_energy

N_FRAMES = 6
REC = "SynDemo_r01_01"


@pytest.fixture(scope="module")
def recording(tmp_path_factory, anny_model):
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.noise import NoiseConfig
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    root = tmp_path_factory.mktemp("refine_rec")
    walk = synthetic_walk(anny_model, N_FRAMES, speed_m_per_s=0.8)
    return synthesize_recording(walk, load_demo_scene(), root, REC, seed=2, noise=NoiseConfig.none(), calibration=small_calibration(),
                                body_model=anny_model, progress=False)  # fmt: skip


def _camera() -> CameraProjector:
    from lemo_phys.synth.testing import small_calibration

    T_world_camera = np.eye(4)
    T_world_camera[:3, 3] = (0.0, 0.0, -3.0)  # camera 3 m behind the origin, looking along +z
    return CameraProjector(small_calibration().color, T_world_camera)


def test_reprojection_energy_zero_at_truth_and_grows_with_offset():
    cam = _camera()
    rng = np.random.default_rng(0)
    p = torch.as_tensor(rng.uniform(-0.5, 0.5, (4, 25, 3)), dtype=torch.float32)
    conf = torch.as_tensor(rng.uniform(0.3, 1.0, (4, 25, 1)), dtype=torch.float32)
    observed = torch.cat([cam.project(p), conf], -1)
    w = torch.ones(25)
    assert float(reprojection_energy(p, observed, w, cam).max()) < 1e-6
    e = [float(reprojection_energy(p + torch.tensor([d, 0.0, 0.0]), observed, w, cam).mean()) for d in (0.005, 0.02, 0.08)]
    assert 0 < e[0] < e[1] < e[2]
    # a keypoint without confidence carries no evidence
    observed[..., 2] = 0.0
    assert float(reprojection_energy(p + 0.1, observed, w, cam).max()) == 0.0


def test_recording_term_small_at_the_true_pose_larger_when_offset(recording, anny_model):
    from lemo_phys.io.motion import motion_params

    gt = read_amass(recording / "gt.npz")
    terms = recording_terms(recording, gt, anny_model, ObservationTermsConfig(w_reproject=1.0))
    assert list(terms.frames) == list(range(N_FRAMES))
    ids = torch.as_tensor(terms.vertex_ids)

    def value(motion) -> float:
        with torch.no_grad():
            out = anny_model(motion_params(motion, anny_model), vertex_ids=ids)
        w, v = terms(out, 0, N_FRAMES)["reproject"]
        assert w == 1.0
        return float(v)

    at_truth = value(gt)
    shifted = [value(dataclasses.replace(gt, trans=gt.trans + np.array([d, 0.0, 0.0]))) for d in (0.02, 0.1)]
    assert at_truth < 1e-6  # the fit's reader and camera reproduce the synthetic keypoints exactly
    assert at_truth < shifted[0] < shifted[1]


def test_depth_term_grows_when_offset(recording, anny_model):
    from lemo_phys.io.motion import motion_params

    gt = read_amass(recording / "gt.npz")
    terms = recording_terms(recording, gt, anny_model, ObservationTermsConfig(w_reproject=0.0, w_depth=1.0))
    assert terms.info["terms"] == ["depth"]
    ids = torch.as_tensor(terms.vertex_ids)

    def value(d: float) -> float:
        m = dataclasses.replace(gt, trans=gt.trans + np.array([d, 0.0, 0.0]))
        with torch.no_grad():
            out = anny_model(motion_params(m, anny_model), vertex_ids=ids)
        return float(terms(out, 0, N_FRAMES)["depth"][1])

    v = [value(d) for d in (0.0, 0.03, 0.1)]
    assert v[0] < v[1] < v[2]
    assert v[0] < 0.5 * v[2]  # at the truth: the surface sample vs point cloud spacing (~7 mm rms); 10 cm off: ~3.5x


def _motion_file(tmp_path, motion, name="motion.npz"):
    path = tmp_path / name
    write_motion_npz(path, motion)
    return path


def _invoke(args):
    from lemo_phys.app.cli import app

    return CliRunner().invoke(app, args)


def _cut(motion, n: int, drop_names: bool):
    extras = {k: v for k, v in motion.extras.items() if k == "frame_names" and not drop_names}
    if "frame_names" in extras:
        extras["frame_names"] = extras["frame_names"][:n]
    return dataclasses.replace(motion, trans=motion.trans[:n], root_orient=motion.root_orient[:n], poses=motion.poses[:n],
                               markers=None, marker_names=None, joints=None, joint_positions_names=None, contacts=None,
                               contact_names=None, extras=extras)  # fmt: skip


def test_cli_refine_recording_frame_mismatch_is_a_clear_error(recording, tmp_path):
    gt = read_amass(recording / "gt.npz")
    path = _motion_file(tmp_path, _cut(gt, 4, drop_names=True))
    res = _invoke(["physics", str(path), "--recording", str(recording), "--refine", "--out", str(tmp_path / "out"), "--frames", "0"])
    assert res.exit_code == 2, res.output
    assert "recording has 6 frames, the motion 4" in res.output
    assert "Traceback" not in res.output
    assert not (tmp_path / "out" / "refined.npz").exists()


def test_cli_refine_recording_unknown_frame_names(recording, tmp_path):
    gt = read_amass(recording / "gt.npz")
    m = _cut(gt, 4, drop_names=False)
    m = dataclasses.replace(m, extras={"frame_names": np.array([f"s001_frame_{i:05d}__00.00.09.000" for i in range(900, 904)])})
    res = _invoke(["physics", str(_motion_file(tmp_path, m)), "--recording", str(recording), "--refine", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    assert "not in the recording" in res.output and "Traceback" not in res.output


def test_recording_without_camera_is_a_clear_error(recording, tmp_path, anny_model):
    root = tmp_path / "copy"
    shutil.copytree(recording.parent.parent, root)
    (root / "cam2world" / f"{REC.split('_')[0]}.json").unlink()
    gt = read_amass(recording / "gt.npz")
    with pytest.raises(InputFileError, match="camera-to-world file not found"):
        recording_terms(root / "recordings" / REC, gt, anny_model)


def test_motion_fitted_to_another_recording_is_refused(recording, anny_model):
    gt = read_amass(recording / "gt.npz")
    m = dataclasses.replace(gt, extras=dict(gt.extras) | {"recording": np.array("SynRoom02_x_01")})
    with pytest.raises(InputFileError, match="fitted to recording 'SynRoom02_x_01'"):
        recording_terms(recording, m, anny_model)


def test_cli_refine_with_recording_uses_its_keypoints(recording, tmp_path):
    import json

    gt = read_amass(recording / "gt.npz")
    shifted = dataclasses.replace(gt, trans=gt.trans + np.array([0.03, 0.0, 0.0]), markers=None, marker_names=None, joints=None,
                                  joint_positions_names=None)  # fmt: skip
    path = _motion_file(tmp_path, shifted, "stage3.npz")
    out = tmp_path / "out"
    res = _invoke(["physics", str(path), "--recording", str(recording), "--refine", "--iterations", "3", "--frames", "0",
                   "--no-simulate", "--out", str(out)])  # fmt: skip
    assert res.exit_code == 0, res.output
    report = json.loads((out / "report.json").read_text())
    ref = report["extra"]["refinement"]
    assert ref["recording_terms"]["terms"] == ["reproject"]
    assert ref["recording_terms"]["frames"] == [0, N_FRAMES - 1]
    assert (out / "refined.npz").is_file()
