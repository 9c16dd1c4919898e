"""The CLI surface and the demo."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from lemo_phys.app.cli import app
from lemo_phys.io.amass import read_amass


def test_help_lists_commands() -> None:
    res = CliRunner().invoke(app, ["--help"])
    assert res.exit_code == 0
    for cmd in ("ingest", "demo", "body-figure", "synth", "synth-suite", "fit", "eval", "export-mjcf", "retarget", "physics", "train-priors"):
        assert cmd in res.output


def test_smplx_without_files_is_a_clear_error(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["body-figure", "--body-model", "smplx", "--model-path", str(tmp_path), "--out", str(tmp_path / "x.png")])
    assert res.exit_code == 2 and "SMPLX_NEUTRAL.npz" in res.output and "Traceback" not in res.output


@pytest.fixture(scope="module")
def demo_run(anny_model, tmp_path_factory):
    """One demo run (recording, three fit stages, retargeting) shared by the tests below."""
    tmp = tmp_path_factory.mktemp("demo")
    mp = pytest.MonkeyPatch()
    mp.setenv("LEMO_PHYS_CACHE", str(tmp / "cache"))
    try:
        res = CliRunner().invoke(app, ["demo", "--out", str(tmp / "out")])
    finally:
        mp.undo()
    return tmp, res


def test_demo_end_to_end(demo_run) -> None:
    tmp, res = demo_run
    assert res.exit_code == 0, res.output
    out = tmp / "out"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fit_mean_joint_error_m"] < 0.04
    motion = read_amass(out / "demo_walk.npz")
    assert motion.markers.shape[1:] == (81, 3)
    # walking: each foot is in contact for part of the clip, not always and not never
    for i in range(4):
        assert 0.05 < motion.contacts[:, i].mean() < 0.95
    img = np.asarray(Image.open(out / "body_markers.png").convert("RGB"), dtype=np.float32)
    assert img.shape[0] > 200 and img.std() > 10  # not blank


def test_demo_writes_recording_and_sheet(demo_run) -> None:
    tmp, res = demo_run
    assert res.exit_code == 0, res.output
    (root,) = (tmp / "cache" / "demo").glob("prox-*")  # keyed by the demo motion's content
    rec = root / "recordings" / "SynDemo00_00001_01"
    assert (rec / "gt.npz").is_file() and len(list((rec / "Depth").glob("*.png"))) == 79
    assert (tmp / "out" / "recording_contact_sheet.png").is_file()


def test_demo_recording_is_reused(demo_run, monkeypatch) -> None:
    from lemo_phys.app.demo import DEMO_RECORDING, demo_recording

    from lemo_phys.io.amass import read_amass

    tmp, _ = demo_run
    monkeypatch.setenv("LEMO_PHYS_CACHE", str(tmp / "cache"))
    (root0,) = (tmp / "cache" / "demo").glob("prox-*")
    rec = root0 / "recordings" / DEMO_RECORDING
    mtime = (rec / "gt.npz").stat().st_mtime_ns
    motion = read_amass(tmp / "out" / "demo_walk.npz")
    root, name = demo_recording(motion)  # cached: the same motion is not rendered again
    assert name == DEMO_RECORDING and root == root0 and (rec / "gt.npz").stat().st_mtime_ns == mtime


def test_demo_fits_three_stages(demo_run) -> None:
    tmp, res = demo_run
    assert res.exit_code == 0, res.output
    out = tmp / "out"
    metrics = json.loads((out / "fit" / "metrics.json").read_text())["stages"]
    for stage in ("stage1", "stage2", "stage3"):
        assert (out / "fit" / f"{stage}.npz").is_file()
        assert metrics[stage]["MPJPE_m"] < 0.12, (stage, metrics[stage]["MPJPE_m"])
    # the temporal stages remove Stage 1's frame-to-frame jitter
    assert metrics["stage3"]["mean_accel_m_per_s2"] < 0.5 * metrics["stage1"]["mean_accel_m_per_s2"]
    sheet = np.asarray(Image.open(out / "fit_overlay.png").convert("RGB"), dtype=np.float32)
    assert sheet.shape[0] > 3 * 150 and sheet.std() > 10


def test_demo_physics_report_compares_stages(demo_run) -> None:
    tmp, res = demo_run
    assert res.exit_code == 0, res.output
    report = json.loads((tmp / "out" / "physics" / "report.json").read_text())
    text = json.dumps(report)
    for name in ("stage1", "stage2", "stage3", "refined", "ground_truth"):
        assert name in text, name
    html = (tmp / "out" / "physics" / "report.html").read_text()
    assert "<svg" in html or "data:image/png;base64" in html
    # the demo's ground truth (a clean mocap walk, grounded on its stance phases) is physically plausible
    gt = report["motions"]["ground_truth"]
    assert gt["passed"] == {c: True for c in ("penetration", "ghost_force", "skating", "floating", "balance")}, gt["headline"]
    assert gt["verdicts"]["tracking"]["status"] == "not judged"
    assert "ground_truth: physically plausible" in html and "NOT physically plausible" in html or "ground_truth: physically plausible" in html


def test_demo_retargets_to_a_robot(demo_run) -> None:
    tmp, res = demo_run
    assert res.exit_code == 0, res.output
    rdir = tmp / "out" / "retarget"
    for name in ("robot_motion.npz", "robot_motion.pkl", "robot_motion.csv", "robot_scene.xml"):
        assert (rdir / name).is_file(), name
    summary = json.loads((tmp / "out" / "summary.json").read_text())
    assert summary["retarget"]["robot"] in ("g1", "cmu_humanoid")


def test_synth_cli_bad_input(tmp_path: Path) -> None:
    bad = tmp_path / "clip.npz"
    bad.write_bytes(b"not an npz")
    res = CliRunner().invoke(app, ["synth", "--clip", str(bad), "--out", str(tmp_path / "o"), "--rec", "SynX01_00001_01"])
    assert res.exit_code == 2 and "clip.npz" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(app, ["synth-suite", "--clips", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
