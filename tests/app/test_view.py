"""``lemo-phys view`` (issue 19 item 5): a saved Rerun recording of a demo-layout folder reloads
with the expected entities, timeline and values, and the Rerun viewer's own loader accepts it.

The inputs are tiny and made here: a 6-frame synthetic PROX-layout recording in the demo room
(ground truth, keypoints, camera), three "stage" motion files and a "refined" one (the ground
truth shifted, so each entity can be told apart), a fit.json naming the recording and the
scene, and the CMU humanoid retargeted to four frames of it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

rr = pytest.importorskip("rerun", reason='rerun-sdk is not installed (pip install -e ".[view]")')

from lemo_phys.app.cli import app  # noqa: E402

N_FRAMES = 6
REC = "SynDemo_v01_01"
OFFSETS = {"stage1": (0.30, 0.0, 0.0), "stage2": (0.0, 0.30, 0.0), "stage3": (0.0, 0.0, 0.0)}
REFINED_OFFSET = (0.0, -0.30, 0.0)
ROBOT_FRAMES = 4


def _shifted(motion, offset):
    import dataclasses

    return dataclasses.replace(motion, trans=motion.trans + np.asarray(offset), markers=None, marker_names=None,
                               joints=None, joint_positions_names=None, contacts=None, contact_names=None)  # fmt: skip


@pytest.fixture(scope="module")
def capture(tmp_path_factory, anny_model) -> Path:
    from lemo_phys.io.amass import read_amass, write_motion_npz
    from lemo_phys.app.runs import run_retarget
    from lemo_phys.scene import DEMO_SCENE_PLY, load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    root = tmp_path_factory.mktemp("view_rec")
    walk = synthetic_walk(anny_model, N_FRAMES, speed_m_per_s=0.8)
    rec_dir = synthesize_recording(walk, load_demo_scene(), root, REC, seed=3, calibration=small_calibration(), body_model=anny_model, progress=False)
    gt = read_amass(rec_dir / "gt.npz")
    out = tmp_path_factory.mktemp("view_demo")
    (out / "fit").mkdir()
    for name, off in OFFSETS.items():
        write_motion_npz(out / "fit" / f"{name}.npz", _shifted(gt, off))
    (out / "fit" / "fit.json").write_text(json.dumps({"scene": str(DEMO_SCENE_PLY), "inputs": {"recording_dir": str(rec_dir)}}))
    (out / "physics").mkdir()
    write_motion_npz(out / "physics" / "refined.npz", _shifted(gt, REFINED_OFFSET))
    run_retarget(rec_dir / "gt.npz", "cmu_humanoid", out / "retarget", scene=DEMO_SCENE_PLY, frames=f"0:{ROBOT_FRAMES}", video=False, physics_report=False)
    return out


@pytest.fixture(scope="module")
def saved(capture, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("view_out") / "view.rrd"
    res = CliRunner().invoke(app, ["view", str(capture), "--save", str(path)])
    assert res.exit_code == 0, res.output
    assert "wrote" in res.output and "rerun" in res.output
    return path


def _rows(path: Path, entity: str, column: str, static: bool = False) -> tuple[list[int], list]:
    """(frame numbers, values of ``column``) of ``entity``'s chunks in the file, sorted by frame."""
    from rerun.chunk import RrdReader

    frames: list[int] = []
    values: list = []
    for chunk in RrdReader(path).stream().collect().stream():
        if chunk.entity_path != entity or chunk.is_static != static:
            continue
        batch = chunk.to_record_batch()
        if column not in batch.schema.names:
            continue
        frames += [0] * batch.num_rows if static else batch.column("frame").to_pylist()
        values += batch.column(column).to_pylist()
    order = np.argsort(frames, kind="stable")
    return [frames[i] for i in order], [values[i] for i in order]


def _entities(path: Path) -> set[str]:
    from rerun.chunk import RrdReader

    return {c.entity_path for c in RrdReader(path).stream().collect().stream()}


def test_saved_recording_has_every_source_on_one_timeline(saved: Path, capture: Path, anny_model) -> None:
    ents = _entities(saved)
    motions = ["ground_truth", "stage1", "stage2", "stage3", "refined"]
    for m in motions:
        for part in ("mesh", "joints", "skeleton"):
            assert f"/world/{m}/{part}" in ents, (m, part)
    assert "/world/ground_truth/contacts" in ents  # gt.npz has contact labels and markers
    assert any(e.startswith("/world/scene/") for e in ents)
    assert {"/world/camera", "/world/camera/image", "/world/camera/image/keypoints", "/world/camera/image/skeleton", "/info"} <= ents
    robot = [e for e in ents if e.startswith("/world/robot/") and e != "/world/robot/skeleton"]
    assert len(robot) > 10  # the CMU humanoid's capsules

    # z-up declared, once, statically
    _, coords = _rows(saved, "/world", "ViewCoordinates:xyz", static=True)
    assert coords and list(coords[0][0]) == [d.value for d in rr.ViewCoordinates.RIGHT_HAND_Z_UP.coordinates]

    # every motion on frames 0..T-1 of the "frame" timeline
    for m in motions:
        frames, joints = _rows(saved, f"/world/{m}/joints", "Points3D:positions")
        assert frames == list(range(N_FRAMES)), (m, frames)
        assert all(len(j) == 22 for j in joints)
        mframes, verts = _rows(saved, f"/world/{m}/mesh", "Mesh3D:vertex_positions")
        assert mframes == list(range(N_FRAMES))  # 6 frames x 5 bodies fit the mesh budget: every frame
        assert len(verts[0]) == anny_model.num_vertices

    # the values are the motions' own: stage1 is the ground truth shifted by +0.3 m in x
    _, gt_j = _rows(saved, "/world/ground_truth/joints", "Points3D:positions")
    for name, off in {**OFFSETS, "refined": REFINED_OFFSET}.items():
        _, j = _rows(saved, f"/world/{name}/joints", "Points3D:positions")
        np.testing.assert_allclose(np.asarray(j[3]) - np.asarray(gt_j[3]), np.broadcast_to(off, (22, 3)), atol=2e-4)
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import motion_params
    from lemo_phys.body.model import pose_motion

    gt = read_amass(capture / "fit" / "stage3.npz")
    joints, verts, _ = pose_motion(anny_model, motion_params(gt, anny_model), all_vertices=True)
    _, j3 = _rows(saved, "/world/stage3/joints", "Points3D:positions")
    _, v3 = _rows(saved, "/world/stage3/mesh", "Mesh3D:vertex_positions")
    np.testing.assert_allclose(np.asarray(j3), joints, atol=1e-5)
    np.testing.assert_allclose(np.asarray(v3[N_FRAMES - 1]), verts[N_FRAMES - 1], atol=1e-5)


def test_robot_geoms_follow_mujoco_forward_kinematics(saved: Path, capture: Path) -> None:
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(capture / "retarget" / "robot_scene.xml"))
    data = mujoco.MjData(model)
    with np.load(capture / "retarget" / "robot_motion.npz") as d:
        qpos = d["qpos"]
    assert len(qpos) == ROBOT_FRAMES
    head = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "head")
    assert head >= 0
    frames, trans = _rows(saved, "/world/robot/head", "Transform3D:translation")
    _, mats = _rows(saved, "/world/robot/head", "Transform3D:mat3x3")
    assert frames == list(range(ROBOT_FRAMES))
    for t in range(ROBOT_FRAMES):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(trans[t][0], data.geom_xpos[head], atol=1e-5)
        # rerun's mat3x3 is column-major: the flat 9 values are the matrix's columns
        np.testing.assert_allclose(np.asarray(mats[t][0]).reshape(3, 3).T, data.geom_xmat[head].reshape(3, 3), atol=1e-5)
    assert not np.allclose(trans[0][0], trans[-1][0])  # the robot walks
    # shorter than the capture: cleared (shape and pose) after its last frame, nothing left at the origin
    frames, clear = _rows(saved, "/world/robot", "Clear:is_recursive")
    assert frames == [ROBOT_FRAMES] and clear[0] == [True]
    frames, _ = _rows(saved, "/world/robot/head", "Capsules3D:radii")
    assert frames == [0]  # the shape is temporal (from frame 0), so the Clear removes it too
    from rerun.chunk import RrdReader

    timelines = {t for c in RrdReader(saved).stream().collect().stream() for t in c.timeline_names}
    assert timelines == {"frame", "time"}


def test_keypoints_and_camera_come_from_the_recording(saved: Path, capture: Path) -> None:
    from lemo_phys.io.prox import ProxRecording

    rec_dir = Path(json.loads((capture / "fit" / "fit.json").read_text())["inputs"]["recording_dir"])
    prox = ProxRecording.open(rec_dir.parent.parent, rec_dir.name)
    kps = prox.load_all_keypoints()
    frames, pts = _rows(saved, "/world/camera/image/keypoints", "Points2D:positions")
    assert frames == list(range(N_FRAMES))
    for t in range(N_FRAMES):
        seen = kps[t, kps[t, :, 2] > 0, :2]
        assert len(seen) > 10
        np.testing.assert_allclose(np.asarray(pts[t]), seen, atol=1e-3)
    _, T = _rows(saved, "/world/camera", "Transform3D:translation", static=True)
    np.testing.assert_allclose(T[0][0], prox.T_world_camera[:3, 3], atol=1e-5)


def test_rerun_viewer_loader_accepts_the_file(saved: Path) -> None:
    """``rerun rrd verify``: the viewer's own loader (the binary that ``rerun view.rrd`` runs)."""
    exe = Path(sys.executable).with_name("rerun")
    if not exe.is_file():
        pytest.skip("the rerun executable is not beside this Python")
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    proc = subprocess.run([str(exe), "rrd", "verify", str(saved)], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "verified without error" in proc.stdout + proc.stderr


def test_mesh_every_and_motion_option(capture: Path, tmp_path: Path) -> None:
    path = tmp_path / "v.rrd"
    res = CliRunner().invoke(app, ["view", "--motion", str(capture / "fit" / "stage2.npz"), "--mesh-every", "4", "--save", str(path)])
    assert res.exit_code == 0, res.output
    ents = _entities(path)
    assert "/world/stage2/joints" in ents and not any(e.startswith("/world/robot") or e.startswith("/world/camera") for e in ents)
    frames, _ = _rows(path, "/world/stage2/mesh", "Mesh3D:vertex_positions")
    assert frames == [0, 4, N_FRAMES - 1]  # every 4th frame and the last
    frames, _ = _rows(path, "/world/stage2/joints", "Points3D:positions")
    assert frames == list(range(N_FRAMES))
    # a motion file as the argument, joints only
    res = CliRunner().invoke(app, ["view", str(capture / "fit" / "stage1.npz"), "--mesh-every", "0", "--save", str(path)])
    assert res.exit_code == 0, res.output
    ents = _entities(path)
    assert "/world/stage1/joints" in ents and "/world/stage1/mesh" not in ents


def test_user_errors_are_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    res = CliRunner().invoke(app, ["view", str(tmp_path), "--save", str(tmp_path / "v.rrd")])
    assert res.exit_code == 2
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "nothing to show" in errors[0], res.output
    res = CliRunner().invoke(app, ["view", str(tmp_path), "--save", str(tmp_path / "v.html")])
    assert res.exit_code == 2 and "must end in .rrd" in res.output
    monkeypatch.setitem(sys.modules, "rerun", None)  # as if rerun-sdk were not installed
    res = CliRunner().invoke(app, ["view", str(tmp_path), "--save", str(tmp_path / "v.rrd")])
    assert res.exit_code == 2
    assert [ln for ln in res.output.splitlines() if ln.strip()] == ['error: the viewer needs rerun-sdk: pip install -e ".[view]"'], res.output
    assert not (tmp_path / "v.rrd").exists()


def test_view_help_imports_nothing_heavy() -> None:
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from lemo_phys.app.cli import app\n"
        "r = CliRunner().invoke(app, ['view', '--help'])\n"
        "assert r.exit_code == 0 and '--save' in r.output, r.output\n"
        "print(' '.join(m for m in ('rerun', 'torch', 'mujoco', 'trimesh', 'pyarrow') if m in sys.modules))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == ""


def test_mesh_stride_keeps_the_budget() -> None:
    from lemo_phys.app.view.bodies import mesh_frame_indices, mesh_stride

    assert mesh_stride([79] * 5, 13718) == 1  # the demo: every frame (~65 MB)
    s = mesh_stride([3000] * 5, 13718)
    assert s > 1 and 5 * (3000 / s) * 13718 * 12 <= 96e6 * 1.01
    assert list(mesh_frame_indices(10, 4)) == [0, 4, 8, 9]
    assert list(mesh_frame_indices(10, 0)) == []
