"""Refinement (torch) and the end-to-end physics pipeline / CLI on the Anny body.

Motions are tiny (a few frames of a standing body placed on or off the floor) so the
whole file runs in well under a minute. Quaternions wxyz (MuJoCo qpos)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.io.amass import motion_arrays, read_amass, write_motion_npz
from lemo_phys.mocap.grounding import ground_params
from lemo_phys.io.motion import body_motion
from lemo_phys.physics.refine import RefineConfig, refine_motion
from lemo_phys.io.motion import motion_params

FPS = 30.0


def _standing(body, T: int = 8, dz: float = 0.0, vx: float = 0.0):
    """A standing (rest-pose, arms as Anny's A-pose) motion with the soles on z = 0 + dz."""
    p = body.empty_params(T)  # Anny's rest pose is upright in z-up world axes, facing -y
    ground_params(body, p, FPS)
    p.transl[:, 2] += dz
    p.transl[:, 0] += vx * torch.arange(T) / FPS
    return body_motion(body, p, FPS)


@pytest.fixture(scope="module")
def sunk(anny_model):
    return _standing(anny_model, dz=-0.04)


def test_motion_params_round_trip(anny_model, sunk):
    p = motion_params(sunk, anny_model)
    assert p.body_pose.shape == (8, anny_model.num_joints, 3)
    assert torch.allclose(p.transl, torch.as_tensor(sunk.trans, dtype=torch.float32))


def test_refine_lifts_a_sunk_body_out_of_the_floor(anny_model, sunk):
    cfg = RefineConfig(iterations=40, lr=0.01, vertex_stride=25)
    refined, info = refine_motion(sunk, anny_model, None, smoothness_prior=False, cfg=cfg, progress=False)
    assert refined.n_frames == sunk.n_frames
    # the soles were 4 cm under the floor; afterwards the body is (almost) out of it
    assert info["terms_before"]["penetration"] > 10 * info["terms_after"]["penetration"]
    lift = float(np.mean(refined.trans[:, 2] - sunk.trans[:, 2]))
    assert 0.02 < lift < 0.06
    assert info["mean_joint_displacement_m"] < 0.06
    assert refined.contacts.shape == (8, 4) and refined.contacts.all()  # standing still on the floor


def test_refine_uses_the_smoothness_prior_and_scene_sdf(anny_model):
    from lemo_phys.scene.mesh import SceneMesh
    from lemo_phys.scene.primitives import floor_slab

    motion = _standing(anny_model, T=12, dz=0.03)  # hovering 3 cm
    slab = floor_slab((-1.0, -1.0), (1.0, 1.0))
    assert isinstance(slab, SceneMesh)
    cfg = RefineConfig(iterations=30, lr=0.01, vertex_stride=25, floor_z=None, sdf_dim=48)
    refined, info = refine_motion(motion, anny_model, slab, cfg=cfg, progress=False)
    assert "smooth" in info["terms_before"]
    assert info["terms_after"]["contact"] < 0.5 * info["terms_before"]["contact"]
    assert float(np.mean(refined.trans[:, 2] - motion.trans[:, 2])) < -0.01  # pulled down onto the slab


def test_refine_bad_input(anny_model, sunk):
    import dataclasses

    with pytest.raises(OptionError, match="scene"):
        refine_motion(sunk, anny_model, None, smoothness_prior=False, cfg=RefineConfig(floor_z=None), progress=False)
    with pytest.raises(InputFileError, match="key 'body_model' is 'smplx'"):
        refine_motion(dataclasses.replace(sunk, body_model="smplx"), anny_model, None, smoothness_prior=False, progress=False)
    with pytest.raises(InputFileError, match="3 frames"):
        short = _standing(anny_model, T=2)
        refine_motion(short, anny_model, None, smoothness_prior=False, progress=False)


def test_check_human_motion_end_to_end(anny_model):
    from lemo_phys.physics.human import PipelineConfig, check_human_motion

    motion = _standing(anny_model, T=10)
    r = check_human_motion(motion, None, body=anny_model, cfg=PipelineConfig(simulate=True), name="stand")
    assert r.summary["mass_kg"] > 20
    assert r.passed["penetration"] and r.passed["skating"], r.summary
    assert r.summary["unsupported_ratio"] == 0.0
    assert "tracking" not in r.passed and r.verdicts["tracking"].status == "not judged" and "tracking_error_m" in r.series
    hover = check_human_motion(_standing(anny_model, T=10, dz=0.2), None, body=anny_model, cfg=PipelineConfig(simulate=False))
    assert hover.summary["median_ghost_force"] > 0.9 and not hover.passed["floating"]


def test_physics_cli(anny_model, tmp_path):
    from lemo_phys.app.cli import app

    stand = tmp_path / "stand.npz"
    sunk = tmp_path / "sunk.npz"
    write_motion_npz(stand, _standing(anny_model, T=6))
    write_motion_npz(sunk, _standing(anny_model, T=6, dz=-0.03))
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["physics", str(stand), str(sunk), "--out", str(out), "--no-simulate", "--frames", "1",
                                   "--refine", "--refine-method", "proxy", "--iterations", "5"])
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "report.json").read_text())
    assert list(doc["motions"]) == ["stand", "sunk", "refined"]
    assert doc["motions"]["sunk"]["passed"]["penetration"] is False
    assert doc["motions"]["stand"]["passed"]["penetration"] is True
    assert "refinement" in doc["extra"] and "before_after" in doc["extra"]["refinement"]
    page = (out / "report.html").read_text()
    assert page.count("<svg") >= 3 and "Refinement of sunk" in page
    ba = doc["extra"]["refinement"]["before_after"]["mean_penetration_m"]
    assert ba["after"] < ba["before"]
    assert read_amass(out / "refined.npz").n_frames == 6


def test_physics_cli_bad_input(anny_model, tmp_path):
    from lemo_phys.app.cli import app

    arrays = motion_arrays(_standing(anny_model, T=6))
    arrays["poses"] = arrays["poses"].copy()
    arrays["poses"][3, 5] = np.nan
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    res = CliRunner().invoke(app, ["physics", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "(3, 5)" in res.output or "frame 3" in res.output
    res = CliRunner().invoke(app, ["physics", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2


def test_far_from_scene_warns(caplog):
    import logging

    from lemo_phys.io.amass import AmassMotion
    from lemo_phys.physics.human import warn_if_far
    from lemo_phys.scene.primitives import floor_slab

    T = 4
    motion = AmassMotion(trans=np.tile([30.0, 0.0, 1.0], (T, 1)), root_orient=np.zeros((T, 3)), poses=np.zeros((T, 3)),
                         betas=np.zeros(6), fps=FPS, gender="neutral", body_model="anny", joint_names=("left_hip",))
    slab = floor_slab((-2.0, -2.0), (2.0, 2.0))
    with caplog.at_level(logging.WARNING, logger="lemo_phys.physics.human"):
        assert warn_if_far(motion, slab, 1.0)
    assert "far from the scene" in caplog.text
    near = AmassMotion(trans=np.tile([0.5, 0.0, 1.0], (T, 1)), root_orient=np.zeros((T, 3)), poses=np.zeros((T, 3)),
                       betas=np.zeros(6), fps=FPS, gender="neutral", body_model="anny", joint_names=("left_hip",))
    assert not warn_if_far(near, slab, 1.0)
