"""Tests of lemo_phys.retarget: robots, scaling, contacts, IK, outputs, CLI."""

from __future__ import annotations

import csv
import json
import pickle
from pathlib import Path

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from lemo_phys.errors import ConfigError, InputError, MissingModelFilesError
from lemo_phys.io.amass import AmassMotion, write_motion_npz
from lemo_phys.paths import PACKAGE_DATA_DIR
from lemo_phys.retarget.contacts import ContactConfig, close_gaps, contact_runs, flat_surface, foot_geometry, plant_feet
from lemo_phys.retarget.export import csv_header, wxyz_to_xyzw
from lemo_phys.body.rotations import log_so3
from lemo_phys.retarget.ik import smooth_qpos
from tests.real_motion import demo_joint_motion
from lemo_phys.retarget.pipeline import RetargetConfig, retarget_motion
from lemo_phys.retarget.robots import load_robot, load_robot_config, shipped_robots
from lemo_phys.retarget.scaling import fit_scaling, scale_joints
from tests.retarget.helpers import site_positions

N_FRAMES = 40


@pytest.fixture(scope="module")
def demo_motion() -> AmassMotion:
    """The embedded CMU 07_01 walk (first 40 frames) as a motion with joints and contacts."""
    return demo_joint_motion(N_FRAMES)


@pytest.fixture(scope="module")
def cmu():
    return load_robot("cmu_humanoid")


def test_shipped_robots_listed():
    assert {"g1", "t1", "cmu_humanoid"} <= set(shipped_robots())


def test_contact_runs():
    flags = np.array([0, 1, 1, 0, 1, 0, 1, 1, 1], bool)
    assert contact_runs(flags, min_run=2) == [(1, 3), (6, 9)]
    assert contact_runs(flags, min_run=1) == [(1, 3), (4, 5), (6, 9)]


def test_log_so3_matches_mujoco():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5, 3))
    v *= (rng.uniform(0.1, 3.0, 5) / np.linalg.norm(v, axis=1))[:, None]
    R = np.empty((5, 3, 3))
    for i, w in enumerate(v):
        q, m = np.empty(4), np.empty(9)
        mujoco.mju_axisAngle2Quat(q, w / np.linalg.norm(w), np.linalg.norm(w))
        mujoco.mju_quat2Mat(m, q)
        R[i] = m.reshape(3, 3)
    np.testing.assert_allclose(log_so3(R), v, atol=1e-6)


def test_smooth_keeps_unit_quaternions_and_sign():
    T = 20
    q = np.zeros((T, 8))
    q[:, 3] = 1.0
    q[::2, 3:7] *= -1  # same rotation, flipped sign
    q[:, 7] = np.sin(np.arange(T))
    s = smooth_qpos(q, 1.0)
    np.testing.assert_allclose(np.linalg.norm(s[:, 3:7], axis=1), 1.0)
    assert np.all(np.abs(np.abs(s[:, 3]) - 1.0) < 1e-9)
    assert np.abs(np.diff(s[:, 7])).max() < np.abs(np.diff(q[:, 7])).max()


def test_scaling_matches_robot_segment_lengths(cmu, demo_motion):
    scaling = fit_scaling(cmu, demo_motion.joints)
    pts = scale_joints(scaling, demo_motion.joints)
    data = mujoco.MjData(cmu.model)
    mujoco.mj_kinematics(cmu.model, data)
    keys = scaling.keys
    k, p = keys.index("left_knee"), keys.index("left_hip")
    robot_len = np.linalg.norm(data.site("retarget/left_knee").xpos - data.site("retarget/left_hip").xpos)
    np.testing.assert_allclose(np.median(np.linalg.norm(pts[:, k] - pts[:, p], axis=1)), robot_len, rtol=1e-3)
    # Root keeps the human's horizontal position.
    np.testing.assert_allclose(pts[:, keys.index("pelvis"), :2], demo_motion.joints[:, 0, :2])


def test_planted_feet_do_not_slide_or_sink(cmu, demo_motion):
    scaling = fit_scaling(cmu, demo_motion.joints)
    pts = scale_joints(scaling, demo_motion.joints)
    ft = plant_feet(pts, scaling.keys, demo_motion.contacts, demo_motion.contact_names, cmu, flat_surface(0.0))
    geo = {g.ankle_key: g for g in foot_geometry(cmu)}
    c = demo_motion.contact_names.index("LHEE")
    k = scaling.keys.index("left_ankle")
    runs = contact_runs(demo_motion.contacts[:, c], 2)
    assert runs, "test motion should have a left-heel contact"
    for a, b in runs:
        seg = ft.points[a:b, k]
        assert np.ptp(seg[:, 0]) < 1e-9 and np.ptp(seg[:, 1]) < 1e-9
        np.testing.assert_allclose(seg[:, 2], geo["left_ankle"].ankle_height + ContactConfig().sole_offset, atol=1e-9)
    assert ft.points[..., 2].min() >= -1e-9


def test_cmu_retarget_contact_aware_beats_baseline(cmu, demo_motion):
    ours = retarget_motion(demo_motion, cmu)
    base = retarget_motion(demo_motion, cmu, cfg=RetargetConfig.baseline())
    assert ours.qpos.shape == (N_FRAMES, cmu.model.nq)
    np.testing.assert_allclose(np.linalg.norm(ours.qpos[:, 3:7], axis=1), 1.0, atol=1e-9)
    m = cmu.model
    for j in range(1, m.njnt):
        a = m.jnt_qposadr[j]
        assert np.all(ours.qpos[:, a] >= m.jnt_range[j, 0] - 1e-6) and np.all(ours.qpos[:, a] <= m.jnt_range[j, 1] + 1e-6)
    c = demo_motion.contact_names.index("LHEE")
    on = demo_motion.contacts[:, c]
    both = on[1:] & on[:-1]

    def slide(res):
        p = site_positions(res.world.model, res.qpos, ["retarget/left_ankle"])[:, 0, :2]
        return (np.linalg.norm(np.diff(p, axis=0), axis=1) * demo_motion.fps)[both].mean()

    assert slide(ours) < 0.5 * slide(base)
    assert slide(ours) < 0.05
    # End effectors still follow the human (scaled) within a few cm on average.
    err = np.linalg.norm(site_positions(ours.world.model, ours.qpos, [f.site for f in cmu.config.frames]) - ours.free_points, axis=-1)
    assert err.mean() < 0.12  # planted feet + body-follows-feet trade some tracking for contact


def test_cli_end_to_end_cmu(tmp_path: Path, demo_motion):
    from lemo_phys.app.cli import app

    motion_path = write_motion_npz(tmp_path / "walk.npz", demo_motion)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["retarget", str(motion_path), "--robot", "cmu_humanoid", "--out", str(out), "--frames", "0:24", "--video-stride", "6"])
    assert res.exit_code == 0, res.output
    npz = np.load(out / "robot_motion.npz")
    assert npz["qpos"].shape[0] == 24 and float(npz["fps"]) == demo_motion.fps
    assert json.loads(str(npz["conventions"]))["quaternion_order"] == "wxyz"
    assert len(npz["joint_names"]) == npz["qpos"].shape[1] - 7
    with open(out / "robot_motion.pkl", "rb") as fh:
        gmr = pickle.load(fh)
    assert set(gmr) == {"fps", "root_pos", "root_rot", "dof_pos", "local_body_pos", "link_body_list"}
    np.testing.assert_allclose(gmr["root_rot"], wxyz_to_xyzw(npz["qpos"][:, 3:7]))
    assert gmr["local_body_pos"].shape == (24, len(gmr["link_body_list"]), 3)
    with open(out / "robot_motion.csv") as fh:
        rows = list(csv.reader(fh))
    assert len(rows) == 24  # no header row: np.loadtxt(f, delimiter=",") reads it (tests/peer/test_unitree_csv.py)
    side = json.loads((out / "robot_motion.csv.json").read_text())
    assert side["columns"] == csv_header(tuple(str(n) for n in npz["joint_names"])) and side["fps"] == demo_motion.fps
    np.testing.assert_allclose(np.array(rows[0], float)[3:7], wxyz_to_xyzw(npz["qpos"][0, 3:7]), atol=1e-5)
    model = mujoco.MjModel.from_xml_path(str(out / "robot_scene.xml"))
    assert model.nq == npz["qpos"].shape[1]
    checks = json.loads((out / "robot_checks.json").read_text())
    assert checks["summary"]["joint_limit_violations"] == 0
    assert (out / "retarget.mp4").stat().st_size > 1000
    assert "physics_summary" in checks
    # the robot report: the shared checks plus the robot's own, one verdict each, one name each
    v = checks["verdicts"]
    assert {"penetration", "ghost_force", "skating", "floating", "balance", "joint_limits", "velocity_limits",
            "self_collision", "actuator_torque"} <= set(v)  # fmt: skip
    assert set(checks["passed"]) == {"joint_limits", "velocity_limits", "self_collision"}  # contact physics judged once
    assert v["actuator_torque"]["status"] in ("pass", "fail")  # the CMU humanoid's motors give torque limits
    assert v["actuator_torque"]["criteria"][0]["unit"] == "%" and checks["actuator_torque"]["per_joint"]
    assert checks["headline"].startswith("cmu_humanoid: ")
    page = (out / "report.html").read_text()
    assert "Robot plausibility report: cmu_humanoid" in page and "physically plausible" in page
    checks_table = page[page.index("<h2>Checks</h2>"):page.index("Side-by-side") if "Side-by-side" in page else page.index("<h2>Metrics</h2>")]
    for c in ("self_collision", "joint_limits", "actuator_torque"):
        assert f"<th>{c}</th>" in checks_table, c  # the robot's own checks are columns of the checks table
    assert f'<source src="{checks["video"]}"' in page  # the side-by-side video plays in the report
    # the robot tracked in simulation with its own motors (on by default): verdict, numbers, trajectory
    assert v["robot_tracking"]["status"] in ("pass", "fail") and "<th>robot_tracking</th>" in checks_table  # judged by default
    assert any(c["unit"] == "m g" for c in v["robot_tracking"]["criteria"])  # the reference's unsupplied root force is a criterion
    t = checks["tracking"]["summary"]
    assert t["frames"] == 24 and t["mean_site_error_m"] is not None and checks["tracking"]["per_joint"]
    sim = np.load(out / "robot_tracked.npz")
    assert sim["qpos"].shape[1] == npz["qpos"].shape[1] and len(sim["qpos"]) == t["frames_simulated"]
    report = json.loads((out / "report.json").read_text())
    assert report["extra"]["robot_tracking"]["summary"]["frames"] == 24
    assert checks["tracking"]["reference_demand"]["per_joint"]  # what the reference needs, per joint


def test_missing_robot_file_is_clear_error(tmp_path: Path, monkeypatch):
    monkeypatch.setenv("LEMO_PHYS_SHARED", str(tmp_path / "nowhere"))
    monkeypatch.delenv("LEMO_PHYS_ROBOTS", raising=False)
    with pytest.raises(MissingModelFilesError, match="unitreerobotics|GMR"):
        load_robot_config("g1", robot_path=tmp_path)


def test_bad_yaml_is_clear_error(tmp_path: Path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nmjcf: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_robot_config(bad)
    cfg = yaml_with(tmp_path, frames="  pelvis: {body: root, human: belly}\n")
    with pytest.raises(ConfigError, match="not a canonical joint"):
        load_robot_config(cfg)
    cfg = yaml_with(tmp_path, frames="  pelvis: {body: root, human: pelvis}\n  head: {body: no_such_body, human: head}\n")
    with pytest.raises(ConfigError, match="no_such_body"):
        load_robot(cfg)
    with pytest.raises(InputError, match="unknown robot"):
        load_robot_config("no_such_robot")


def yaml_with(tmp_path: Path, frames: str) -> Path:
    text = (PACKAGE_DATA_DIR / "robots" / "cmu_humanoid.yaml").read_text()
    head, _, rest = text.partition("frames:\n")
    feet = rest[rest.index("feet:") :]
    p = tmp_path / "robot.yaml"
    p.write_text(head + "frames:\n" + frames + "  left_ankle: {body: lfoot, human: left_ankle}\n  right_ankle: {body: rfoot, human: right_ankle}\n"
                 "  left_toe: {body: ltoes, human: left_foot}\n  right_toe: {body: rtoes, human: right_foot}\n" + feet)
    return p


def test_bad_motion_cli_exit_code_2(tmp_path: Path):
    from lemo_phys.app.cli import app

    bad = tmp_path / "bad.npz"
    np.savez(bad, foo=np.zeros(3))
    res = CliRunner().invoke(app, ["retarget", str(bad), "--out", str(tmp_path / "o"), "--no-video"])
    assert res.exit_code == 2


@pytest.mark.parametrize("name", ["g1", "t1"])
def test_shared_robots_retarget(shared, name, demo_motion):
    robot = load_robot(name, shared / "robots")
    res = retarget_motion(demo_motion, robot, frames=slice(0, 20))
    assert res.qpos.shape == (20, robot.model.nq)
    assert np.isfinite(res.qpos).all()
    err = np.linalg.norm(site_positions(res.world.model, res.qpos, [f.site for f in robot.config.frames]) - res.free_points, axis=-1)
    assert err.mean() < 0.1


def test_close_gaps():
    flags = np.array([1, 1, 0, 0, 1, 0, 0, 0, 0, 0, 1], bool)
    np.testing.assert_array_equal(close_gaps(flags, 2), [1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 1])


def test_joints_from_body_model_when_file_has_none(anny_model):
    import dataclasses

    import torch

    from lemo_phys.io.motion import body_motion
    from lemo_phys.retarget.pipeline import human_joints

    params = anny_model.empty_params(4)
    g = torch.Generator().manual_seed(0)
    params.body_pose[:] = 0.2 * torch.randn(params.body_pose.shape, generator=g)
    params.transl[:, 2] = 0.9
    motion = body_motion(anny_model, params, fps=30.0)
    stripped = dataclasses.replace(motion, joints=None, joint_positions_names=None)
    np.testing.assert_allclose(human_joints(stripped, anny_model), motion.joints[:, :22], atol=1e-5)


def test_joint_torque_limits_prefer_the_joint_actuatorfrcrange():
    """A retargeting MJCF's placeholder motor (ctrlrange -1..1) does not hide the joint's real limit."""
    from lemo_phys.retarget.checks import joint_torque_limits

    xml = """<mujoco><worldbody><body><freejoint/><geom size="0.1"/>
      <body pos="0 0 -0.2"><joint name="a" axis="0 1 0" actuatorfrcrange="-88 88"/><geom size="0.05"/>
        <body pos="0 0 -0.2"><joint name="b" axis="0 1 0"/><geom size="0.05"/>
          <body pos="0 0 -0.2"><joint name="c" axis="0 1 0"/><geom size="0.05"/></body></body></body>
      </body></worldbody>
      <actuator><motor joint="a" ctrlrange="-1 1" ctrllimited="true"/><motor joint="b" ctrlrange="-1 1" ctrllimited="true" gear="40"/>
        <motor joint="c" ctrllimited="false"/></actuator></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    limits = joint_torque_limits(model)
    dof = {n: int(model.jnt_dofadr[model.joint(n).id]) for n in "abc"}
    assert limits[dof["a"]] == pytest.approx(88.0) and limits[dof["b"]] == pytest.approx(40.0)
    assert dof["c"] not in limits  # no limit given: not judged for that joint
