"""Tests for PD-tracking simulation (lemo_phys.physics.simulate) and the export-mjcf command.

World z-up, metres, seconds; quaternions wxyz.
"""

from __future__ import annotations

import json
import time

import mujoco
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from lemo_phys.app.cli import app
from lemo_phys.errors import OptionError
from lemo_phys.io.amass import write_motion_npz
from lemo_phys.io.motion import body_motion
from lemo_phys.physics.humanoid import HumanoidConfig, build_humanoid
from lemo_phys.physics.qpos import params_to_qpos
from lemo_phys.physics.simulate import TrackingConfig, simulate_tracking
from lemo_phys.physics.world import build_world
from tests.physics.floor_world import CONTACT_SITES, standing_qpos


def test_standing_pose_does_not_fall_and_is_fast(world):
    hum, model = world
    qpos = standing_qpos(hum, model, T=100)
    t0 = time.perf_counter()
    res = simulate_tracking(model, qpos, 30.0)
    assert time.perf_counter() - t0 < 5.0
    assert not res.fell and res.time_to_fall is None
    assert res.joint_error.shape == (100,) and np.all(np.isfinite(res.joint_error))
    assert res.joint_error[0] < 1e-6 and res.joint_error.mean() < 0.05
    assert abs(res.root_height[-1] - res.root_height[0]) < 0.03
    assert res.qpos.shape == qpos.shape and res.torques.shape[1] == 63
    assert res.summary()["fell"] is False


def test_standing_with_hinge3_joints(anny_model):
    hum = build_humanoid(anny_model, None, HumanoidConfig(joints="hinge3", geometry="hulls"))
    model = build_world(hum, None).compile()
    res = simulate_tracking(model, standing_qpos(hum, model, T=30), 30.0)
    assert not res.fell and res.joint_error.mean() < 0.05
    assert len(res.dof_names) == 63 and res.dof_names[0].endswith("_x")


def test_tracking_check_is_reported_not_judged(world):
    """The checks run the simulation on request and report it as "not judged" (no pass/fail)."""
    from lemo_phys.physics.checks import check_motion

    hum, model = world
    r = check_motion(model, standing_qpos(hum, model, T=20), 30.0, contact_sites=CONTACT_SITES, simulate=True,
                     tracking_config=TrackingConfig(progress=False))  # fmt: skip
    assert r.verdicts["tracking"].status == "not judged" and "tracking" not in r.passed
    assert r.series["tracking_error_m"].shape == (20,) and r.summary["tracking_fell"] is False
    assert r.ok  # a standing body passes every judged check


def test_floating_motion_cannot_be_tracked(world):
    """A reference hovering 0.8 m above the floor needs a root force: the body drops."""
    hum, model = world
    qpos = standing_qpos(hum, model, T=30, lift=0.8)
    res = simulate_tracking(model, qpos, 30.0)
    assert res.joint_error[-1] > 0.6
    assert res.root_height[-1] < res.root_height[0] - 0.6


def test_leaning_pose_falls(world):
    """A statue leaning 40 degrees forward topples: a fall is detected within ~1 s."""
    hum, model = world
    T = 60
    root = np.tile([np.radians(40.0), 0.0, 0.0], (T, 1))
    qpos = params_to_qpos(hum, root, np.zeros((T, 3)), np.zeros((T, 21, 3)))
    data = mujoco.MjData(model)
    data.qpos[: hum.nq] = qpos[0]
    mujoco.mj_kinematics(model, data)
    qpos[:, 2] -= min(data.site_xpos[model.site(s).id][2] for s in CONTACT_SITES)
    res = simulate_tracking(model, qpos, 30.0, config=TrackingConfig(stop_on_fall=True))
    assert res.fell and 0.1 < res.time_to_fall < 1.8, res.summary()
    assert np.isnan(res.joint_error[-1])  # stopped at the fall
    assert res.summary()["fall_frame"] == res.fall_frame


def test_gains_and_bad_inputs(world):
    hum, model = world
    qpos = standing_qpos(hum, model, T=10)
    weak = simulate_tracking(model, qpos, 30.0, kp=1.0, kd=0.1)
    stiff = simulate_tracking(model, qpos, 30.0)
    assert weak.joint_error[-1] > stiff.joint_error[-1]
    with pytest.raises(ValueError, match="qpos_ref"):
        simulate_tracking(model, qpos[:, :5].repeat(40, axis=1), 30.0)
    with pytest.raises(OptionError, match="fps"):
        simulate_tracking(model, qpos, 0.0)
    with pytest.raises(OptionError, match="kp"):
        simulate_tracking(model, qpos, 30.0, kp=np.ones(5))
    with pytest.raises(ValueError, match="no body"):
        simulate_tracking(mujoco.MjModel.from_xml_string("<mujoco/>"), np.zeros((3, 0)), 30.0)


def test_export_mjcf_cli_loads_in_mujoco_and_dm_control(anny_model, tmp_path):
    from dm_control import mjcf

    res = CliRunner().invoke(app, ["export-mjcf", "--help"])
    assert res.exit_code == 0 and "--geometry" in res.output
    g = torch.Generator().manual_seed(0)
    T = 5
    params = anny_model.empty_params(T)
    params.body_pose = torch.randn(T, 21, 3, generator=g) * 0.2
    params.transl[:, 2] = 0.9
    motion_path = write_motion_npz(tmp_path / "m.npz", body_motion(anny_model, params, fps=30.0))
    # a tiny scene: a box-shaped table as a mesh file
    import trimesh

    box = trimesh.creation.box(extents=[0.8, 0.5, 0.7])
    box.apply_translation([1.5, 0.0, 0.35])
    scene_path = tmp_path / "table.ply"
    box.export(scene_path)
    out = tmp_path / "export"
    res = CliRunner().invoke(app, ["export-mjcf", str(motion_path), "--scene", str(scene_path), "--out", str(out), "--geometry", "hulls", "--joints", "hinge3"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["assets", "humanoid.xml", "motion_qpos.npz", "scene.xml"]
    assert len(list((out / "assets").glob("body_*.stl"))) == 22 - 4  # feet stay boxes (foot="box")
    assert (out / "assets" / "scene_visual.stl").is_file() and list((out / "assets").glob("scene_hull_*.stl"))
    for name in ("humanoid.xml", "scene.xml"):
        model = mujoco.MjModel.from_xml_path(str(out / name))
        physics = mjcf.Physics.from_mjcf_model(mjcf.from_path(str(out / name), escape_separators=True))
        assert physics.model.nq == model.nq == (0 if name == "humanoid.xml" else 7) + 3 * 21  # humanoid.xml: no free joint (dm_control adds it)
    with np.load(out / "motion_qpos.npz") as z:
        qpos = z["qpos"]
        assert qpos.shape == (T, 7 + 63) and float(z["fps"]) == 30.0
        assert "wxyz" in str(z["qpos_layout"]) and json.loads(str(z["conventions"]))["quaternion_order"] == "wxyz"
        assert list(z["body_names"])[0] == "pelvis" and list(z["joint_names"])[0] == "root"
    # replaying the exported qpos in the exported scene reproduces the motion's joints
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    data = mujoco.MjData(model)
    data.qpos[:] = qpos[2]
    mujoco.mj_kinematics(model, data)
    with torch.no_grad():
        joints = anny_model(params, return_vertices=False).joints[2].numpy()
    assert np.abs(data.xpos[model.body("left_wrist").id] - joints[20]).max() < 1e-3
    # user error: exit code 2, one message
    res = CliRunner().invoke(app, ["export-mjcf", str(tmp_path / "missing.npz"), "--out", str(out)])
    assert res.exit_code == 2 and "error" in res.output
    res = CliRunner().invoke(app, ["export-mjcf", str(motion_path), "--out", str(out), "--joints", "euler"])
    assert res.exit_code == 2 and "joints" in res.output
