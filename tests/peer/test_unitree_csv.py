"""The robot CSV read the way BeyondMimic / unitree_rl_lab's ``csv_to_npz.py`` read it.

Their loader (``MotionLoader`` in ``scripts/csv_to_npz.py``) is reproduced below in numpy, line
for line: ``np.loadtxt(f, delimiter=",")`` (no header skipping), root xyz ``[:, :3]``,
root quaternion xyzw ``[:, 3:7]`` reordered ``[3, 0, 1, 2]`` to wxyz, joints ``[:, 7:]``,
``duration = (frames - 1) / input_fps``, output times ``arange(0, duration, 1 / output_fps)``,
lerp of positions and joints, per-frame slerp of the root quaternion (Isaac Lab's
``quat_slerp``).
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lemo_phys.errors import InputError
from lemo_phys.io.amass import AmassMotion, write_motion_npz
from lemo_phys.retarget.export import resample_qpos, resample_result, sidecar_path, write_csv
from tests.real_motion import demo_joint_motion
from lemo_phys.retarget.pipeline import RetargetConfig, retarget_motion
from lemo_phys.retarget.robots import load_robot

N_FRAMES = 24


# --- BeyondMimic's csv_to_npz MotionLoader, in numpy -------------------------------------------


def _isaaclab_quat_slerp(q1: np.ndarray, q2: np.ndarray, tau: float) -> np.ndarray:
    eps = np.finfo(np.float32).eps
    if tau == 0.0:
        return q1
    if tau == 1.0:
        return q2
    d = float((q1 * q2).sum())
    if abs(abs(d) - 1.0) < eps * 4.0:
        return q1
    if d < 0.0:
        d = -d
        q2 = -q2
    angle = np.arccos(np.clip(d, -1, 1))
    if abs(angle) < eps * 4.0:
        return q1
    isin = 1.0 / np.sin(angle)
    return q1 * np.sin((1.0 - tau) * angle) * isin + q2 * np.sin(tau * angle) * isin


class BeyondMimicMotionLoader:
    def __init__(self, motion_file: str, input_fps: float, output_fps: float):
        self.motion_file = motion_file
        self.input_dt = 1.0 / input_fps
        self.output_dt = 1.0 / output_fps
        self._load_motion()
        self._interpolate_motion()

    def _load_motion(self):
        motion = np.loadtxt(self.motion_file, delimiter=",").astype(np.float32)
        self.motion_base_poss_input = motion[:, :3]
        self.motion_base_rots_input = motion[:, 3:7]
        self.motion_base_rots_input = self.motion_base_rots_input[:, [3, 0, 1, 2]]  # convert to wxyz
        self.motion_dof_poss_input = motion[:, 7:]
        self.input_frames = motion.shape[0]
        self.duration = (self.input_frames - 1) * self.input_dt

    def _compute_frame_blend(self, times):
        phase = times / self.duration
        index_0 = np.floor(phase * (self.input_frames - 1)).astype(int)
        index_1 = np.minimum(index_0 + 1, self.input_frames - 1)
        blend = phase * (self.input_frames - 1) - index_0
        return index_0, index_1, blend

    def _interpolate_motion(self):
        times = np.arange(0, self.duration, self.output_dt, dtype=np.float32)
        self.output_frames = times.shape[0]
        i0, i1, blend = self._compute_frame_blend(times)
        lerp = lambda a, b, t: a * (1 - t) + b * t  # noqa: E731
        self.motion_base_poss = lerp(self.motion_base_poss_input[i0], self.motion_base_poss_input[i1], blend[:, None])
        self.motion_base_rots = np.stack(
            [_isaaclab_quat_slerp(self.motion_base_rots_input[a], self.motion_base_rots_input[b], float(t)) for a, b, t in zip(i0, i1, blend)]
        )
        self.motion_dof_poss = lerp(self.motion_dof_poss_input[i0], self.motion_dof_poss_input[i1], blend[:, None])


# --- fixtures --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walk() -> AmassMotion:
    """The embedded CMU 07_01 walk (first frames) with joints and contact labels."""
    return demo_joint_motion(N_FRAMES)


@pytest.fixture(scope="module")
def result(walk):
    return retarget_motion(walk, load_robot("cmu_humanoid"), cfg=RetargetConfig.baseline())


# --- tests -----------------------------------------------------------------------------------


def test_csv_loads_with_plain_loadtxt_and_sidecar(tmp_path: Path, result):
    path = write_csv(tmp_path / "robot_motion.csv", result)
    motion = np.loadtxt(path, delimiter=",")  # BeyondMimic's call: no skiprows, no header handling
    side = json.loads(sidecar_path(path).read_text())
    n = len(result.robot.joint_names)
    assert motion.shape == (N_FRAMES, 7 + n)
    assert side["header"] is False and side["quaternion_order"] == "xyzw"
    assert side["fps"] == result.fps and side["frames"] == N_FRAMES
    assert side["columns"][:7] == ["root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw"]
    assert side["columns"][7:] == list(result.robot.joint_names) and len(side["columns"]) == motion.shape[1]
    np.testing.assert_allclose(motion[:, :3], result.qpos[:, :3], atol=1e-6)
    np.testing.assert_allclose(motion[:, 3:7][:, [3, 0, 1, 2]], result.qpos[:, 3:7], atol=1e-6)  # their xyzw -> wxyz
    np.testing.assert_allclose(motion[:, 7:], result.qpos[:, 7:], atol=1e-6)


def test_resampled_csv_matches_beyondmimic_resampling(tmp_path: Path, result):
    """Our --fps 50 CSV, read at its sidecar fps, equals what their loader makes of our 30 fps CSV at 50 fps."""
    src = write_csv(tmp_path / "src" / "robot_motion.csv", result)
    ours = write_csv(tmp_path / "50" / "robot_motion.csv", resample_result(result, 50.0))
    side = json.loads(sidecar_path(ours).read_text())
    assert side["fps"] == 50.0
    theirs_from_30 = BeyondMimicMotionLoader(str(src), input_fps=30, output_fps=50)
    ours_at_50 = BeyondMimicMotionLoader(str(ours), input_fps=side["fps"], output_fps=50)
    assert 0 <= theirs_from_30.duration - ours_at_50.duration < 1 / 50  # same length, up to the last partial output frame
    n = min(theirs_from_30.output_frames, ours_at_50.output_frames)
    assert n >= theirs_from_30.output_frames - 1 and n > 30
    np.testing.assert_allclose(ours_at_50.motion_base_poss[:n], theirs_from_30.motion_base_poss[:n], atol=2e-5)
    np.testing.assert_allclose(ours_at_50.motion_dof_poss[:n], theirs_from_30.motion_dof_poss[:n], atol=2e-5)
    a, b = ours_at_50.motion_base_rots[:n], theirs_from_30.motion_base_rots[:n]
    dot = np.abs(np.sum(a * b, axis=1)) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    assert np.degrees(2 * np.arccos(np.clip(dot, -1, 1))).max() < 0.01
    # Read at their default --input_fps 60 instead, the clip would be played too fast: the sidecar matters.
    wrong = BeyondMimicMotionLoader(str(src), input_fps=60, output_fps=50)
    assert wrong.duration < 0.6 * theirs_from_30.duration


def test_resample_qpos_slerps_root_and_keeps_source_frames(result):
    model = result.robot.model
    q60 = resample_qpos(model, result.qpos, 30.0, 60.0)
    assert len(q60) == 2 * N_FRAMES - 1
    np.testing.assert_allclose(q60[::2], result.qpos, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q60[:, 3:7], axis=1), 1.0, atol=1e-12)
    mid = q60[1::2, 3:7]
    q0, q1 = result.qpos[:-1, 3:7], result.qpos[1:, 3:7]
    ang = lambda a, b: 2 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=1)), -1, 1))  # noqa: E731
    np.testing.assert_allclose(ang(mid, q0), ang(mid, q1), atol=1e-7)  # halfway on the great circle
    np.testing.assert_allclose(ang(mid, q0), 0.5 * ang(q0, q1), atol=1e-7)
    np.testing.assert_allclose(q60[1::2, 7:], 0.5 * (result.qpos[:-1, 7:] + result.qpos[1:, 7:]), atol=1e-12)
    with pytest.raises(InputError, match="--fps"):
        resample_qpos(model, result.qpos, 30.0, 0.0)


def test_cli_fps_resamples_all_robot_outputs(tmp_path: Path, walk):
    from lemo_phys.app.cli import app

    motion_path = write_motion_npz(tmp_path / "walk.npz", walk)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["retarget", str(motion_path), "--robot", "cmu_humanoid", "--out", str(out), "--baseline",
                                   "--no-video", "--no-physics-report", "--fps", "60"])
    assert res.exit_code == 0, res.output
    frames = 2 * N_FRAMES - 1
    npz = np.load(out / "robot_motion.npz")
    assert float(npz["fps"]) == 60.0 and npz["qpos"].shape[0] == frames and npz["qvel"].shape[0] == frames
    assert npz["contacts"].shape[0] == frames and npz["body_pos"].shape[0] == frames
    with open(out / "robot_motion.pkl", "rb") as fh:
        gmr = pickle.load(fh)
    assert gmr["fps"] == 60.0 and gmr["root_pos"].shape == (frames, 3)
    csv = np.loadtxt(out / "robot_motion.csv", delimiter=",")
    assert csv.shape == (frames, npz["qpos"].shape[1])
    assert json.loads((out / "robot_motion.csv.json").read_text())["fps"] == 60.0
    checks = json.loads((out / "robot_checks.json").read_text())
    assert checks["outputs_fps"] == {"motion_fps": 30.0, "robot_outputs_fps": 60.0, "robot_output_frames": frames}
    bad = CliRunner().invoke(app, ["retarget", str(motion_path), "--out", str(tmp_path / "bad"), "--no-video", "--fps", "0"])
    assert bad.exit_code == 2
