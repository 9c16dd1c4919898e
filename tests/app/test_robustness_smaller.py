"""The smaller cases of issue 21, item 6, as a user meets them.

* ``ingest`` where every clip is rejected exits 2 (the manifest with the reasons is still written);
* ``synth`` into an existing recording names the ``--overwrite`` flag, not a Python argument;
* ``--color-scale`` offers what it accepts (1 or 2);
* ``fit`` refuses a recording shorter than Stage 3's infiller window before any stage runs;
* ``fit --body-model smplx --model-path DIR`` is accepted (the SMPL-X error used to ask for a flag
  ``fit`` did not have);
* ``eval`` without ``--scene`` scores NonColl against the fit's (or the recording's) scene;
* an explicit ``--robot-path`` that does not hold the robot is an error, not a fallback to ``../shared``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lemo_phys.app.cli import app
from lemo_phys.app.commands.fit import INFILL_MIN_FRAMES, _fit_scene
from tests.cli_errors import assert_one_error_line  # noqa: E402



def test_ingest_nothing_accepted_exits_2(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    res = CliRunner().invoke(app, ["ingest", "--src", str(src), "--out", str(tmp_path / "o")])
    assert_one_error_line(res, "no clip was accepted", "broken.bvh", "manifest.json")
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert [c["accepted"] for c in manifest["clips"]] == [False]


def test_synth_existing_recording_names_the_flag(tmp_path: Path) -> None:
    rec = tmp_path / "root" / "recordings" / "SynDemo01_00001_01"
    rec.mkdir(parents=True)
    (rec / "gt.npz").write_bytes(b"old")
    clip = tmp_path / "clip.npz"
    clip.write_bytes(b"x")
    res = CliRunner().invoke(app, ["synth", "--clip", str(clip), "--out", str(tmp_path / "root"), "--rec", "SynDemo01_00001_01"])
    line = assert_one_error_line(res, "exists already", "--overwrite")
    assert "overwrite=True" not in line
    assert (rec / "gt.npz").read_bytes() == b"old"


def test_color_scale_range_matches_help(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["synth", "--help"])
    assert "(1 or 2)" in res.output
    clip = tmp_path / "clip.npz"
    clip.write_bytes(b"x")
    res = CliRunner().invoke(app, ["synth", "--clip", str(clip), "--out", str(tmp_path / "o"), "--rec", "SynDemo01_00001_01", "--color-scale", "3"])
    assert res.exit_code == 2 and "less than or equal to 2" in res.output


def test_fit_accepts_model_path(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["fit", str(tmp_path / "recordings" / "R_1_1"), "--out", str(tmp_path / "o"),
                                   "--body-model", "smplx", "--model-path", str(tmp_path / "none")])  # fmt: skip
    assert res.exit_code == 2 and "No such option" not in res.output, res.output
    res = CliRunner().invoke(app, ["fit", str(tmp_path / "recordings" / "R_1_1"), "--out", str(tmp_path / "o"), "--model-path", str(tmp_path)])
    assert_one_error_line(res, "--model-path", "smplx")
    res = CliRunner().invoke(app, ["fit", str(tmp_path / "recordings" / "R_1_1"), "--out", str(tmp_path / "o"), "--body-model", "smpl"])
    assert_one_error_line(res, "--body-model", "anny or smplx")


def test_fit_short_recording_refused_before_stage1(tmp_path: Path, anny_model) -> None:
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    n = INFILL_MIN_FRAMES - 4
    root = tmp_path / "prox"
    synthesize_recording(synthetic_walk(anny_model, n, speed_m_per_s=0.8), load_demo_scene(), root, "SynDemo_s01_01", seed=1,
                         calibration=small_calibration(), body_model=anny_model, progress=False)  # fmt: skip
    out = tmp_path / "fit"
    res = CliRunner().invoke(app, ["fit", str(root / "recordings" / "SynDemo_s01_01"), "--out", str(out)])
    assert_one_error_line(res, f"{n} frames", "at least 16", "--stages 1,2")
    assert not out.exists()  # nothing ran, nothing was left


def test_eval_default_scene(tmp_path: Path) -> None:
    fit_dir = tmp_path / "fit"
    fit_dir.mkdir()
    scene = tmp_path / "Room.ply"
    scene.write_bytes(b"ply")
    (fit_dir / "fit.json").write_text(json.dumps({"scene": str(scene)}))
    assert _fit_scene(fit_dir, None) == scene
    (fit_dir / "fit.json").write_text(json.dumps({"scene": "ground-plane"}))
    assert _fit_scene(fit_dir, None) is None
    rec = tmp_path / "root" / "recordings" / "Room_00001_01"
    rec.mkdir(parents=True)
    (tmp_path / "root" / "scenes").mkdir()
    (tmp_path / "root" / "scenes" / "Room.ply").write_bytes(b"ply")
    assert _fit_scene(fit_dir, rec) == tmp_path / "root" / "scenes" / "Room.ply"


def test_robot_path_without_the_robot_is_an_error(tmp_path: Path) -> None:
    from lemo_phys.paths import shared_dir

    shared = shared_dir()
    if shared is None or not (shared / "robots" / "unitree_g1").is_dir():
        pytest.skip("../shared/robots/unitree_g1 is not present: nothing to fall back to")
    from lemo_phys.body.model import CANONICAL_JOINTS
    from lemo_phys.io.amass import AmassMotion, write_motion_npz

    T = 4
    motion = write_motion_npz(tmp_path / "m.npz", AmassMotion(
        trans=np.c_[np.zeros((T, 2)), np.full(T, 0.9)], root_orient=np.zeros((T, 3)), poses=np.zeros((T, 63)),
        betas=np.full(6, 0.5), fps=30.0, gender="neutral", body_model="anny", joint_names=CANONICAL_JOINTS[1:]))  # fmt: skip
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["retarget", str(motion), "--robot", "g1", "--robot-path", str(empty), "--out", str(out), "--no-video"])
    assert_one_error_line(res, "--robot-path", "empty")
    assert not out.exists()
    res = CliRunner().invoke(app, ["retarget", str(motion), "--robot", "g1", "--robot-path", str(tmp_path / "nope"), "--out", str(out), "--no-video"])
    assert_one_error_line(res, "--robot-path", "nope", "not found")
