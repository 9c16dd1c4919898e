"""The CLI under bad paths and corrupt files (issue 8, robustness).

Every case must exit with status 2 and one ``error:`` line naming the file and the
problem -- never a traceback (exit 1, an exception escaping the command).

Files made here: AMASS-style motion npz (world z-up, metres, axis-angle; no quaternions).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.app.cli import app
from lemo_phys.io.amass import AmassMotion, write_motion_npz

JOINTS = CANONICAL_JOINTS[1:]  # the Anny body joints below the pelvis


def _good_motion(path: Path, T: int = 4, trans_scale: float = 1.0) -> Path:
    rng = np.random.default_rng(1)
    trans = np.c_[np.zeros((T, 2)), np.full(T, 0.9)] * trans_scale
    motion = AmassMotion(trans=trans, root_orient=np.zeros((T, 3)), poses=rng.normal(size=(T, 63)) * 0.05, betas=np.full(6, 0.5),
                         fps=30.0, gender="neutral", body_model="anny", joint_names=JOINTS)  # fmt: skip
    return write_motion_npz(path, motion)


def _bad_motions(folder: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, a piece of the expected message)."""
    good = _good_motion(folder / "good.npz")
    raw = good.read_bytes()
    out: dict[str, tuple[Path, str]] = {}
    (folder / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    out["truncated"] = (folder / "truncated.npz", "truncated.npz")
    (folder / "garbage.npz").write_bytes(b"\x00\x01not a zip" * 50)
    out["garbage"] = (folder / "garbage.npz", "not a zip archive")
    (folder / "empty.npz").write_bytes(b"")
    out["empty_file"] = (folder / "empty.npz", "empty.npz")
    with np.load(good) as d:
        arrays = {k: d[k] for k in d.files}
    nan = dict(arrays, trans=np.where(np.arange(4)[:, None] == 2, np.nan, arrays["trans"]))
    np.savez(folder / "nan.npz", **nan)
    out["nan"] = (folder / "nan.npz", "non-finite")
    shape = dict(arrays, poses=arrays["poses"][:, :10])
    np.savez(folder / "shape.npz", **shape)
    out["wrong_shape"] = (folder / "shape.npz", "poses")
    zero = dict(arrays, trans=np.zeros((0, 3)), root_orient=np.zeros((0, 3)), poses=np.zeros((0, 63)))
    np.savez(folder / "zero.npz", **zero)
    out["no_frames"] = (folder / "zero.npz", "zero.npz")
    out["millimetres"] = (_good_motion(folder / "mm.npz", trans_scale=1000.0), "mm.npz")
    out["missing"] = (folder / "does_not_exist.npz", "does_not_exist.npz")
    # an archive whose trans.npy header claims 10^9 frames (the data holds one row)
    import io
    import zipfile

    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (10**9, 3)})
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(folder / "huge.npz", "w") as dst:
        for item in src.namelist():
            dst.writestr(item, header.getvalue() + np.zeros(3).tobytes() if item == "trans.npy" else src.read(item))
    out["billion_frames"] = (folder / "huge.npz", "huge.npz")
    return out


@pytest.fixture(scope="module")
def bad(tmp_path_factory) -> dict[str, tuple[Path, str]]:
    return _bad_motions(tmp_path_factory.mktemp("bad_motions"))


def _assert_user_error(res, *pieces: str) -> None:
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    assert "Traceback" not in res.output
    for piece in pieces:
        assert piece in res.output, (piece, res.output)


CASES = ["truncated", "garbage", "empty_file", "nan", "wrong_shape", "no_frames", "millimetres", "missing", "billion_frames"]

# read_amass only warns about a millimetre file (it returns what is stored); the commands that put a
# body into a scene should reject it with lemo_phys.io.amass.check_metres -- not done yet in physics/
# retarget (owned elsewhere): they write a result for a body ~1 km away. Strict: passes once fixed.
SCENE_CASES = list(CASES)


@pytest.mark.parametrize("case", SCENE_CASES)
def test_physics_bad_motion(bad, tmp_path: Path, case: str) -> None:
    path, piece = bad[case]
    res = CliRunner().invoke(app, ["physics", str(path), "--out", str(tmp_path / "o"), "--no-simulate", "--frames", "0"])
    _assert_user_error(res, piece)
    assert not (tmp_path / "o" / "report.json").exists()


@pytest.mark.parametrize("case", SCENE_CASES)
def test_retarget_bad_motion(bad, tmp_path: Path, case: str) -> None:
    path, piece = bad[case]
    res = CliRunner().invoke(app, ["retarget", str(path), "--out", str(tmp_path / "o"), "--no-video", "--no-physics-report"])
    _assert_user_error(res, piece)


@pytest.mark.parametrize("case", SCENE_CASES)
def test_export_mjcf_bad_motion(bad, tmp_path: Path, case: str) -> None:
    path, piece = bad[case]
    res = CliRunner().invoke(app, ["export-mjcf", str(path), "--out", str(tmp_path / "o")])
    _assert_user_error(res, piece)


@pytest.mark.parametrize("case", [c for c in CASES if c != "missing"])
def test_synth_bad_clip(bad, tmp_path: Path, case: str) -> None:
    path, piece = bad[case]
    res = CliRunner().invoke(app, ["synth", "--clip", str(path), "--out", str(tmp_path / "o"), "--rec", "SynDemo01_00001_01"])
    _assert_user_error(res, piece)
    assert not (tmp_path / "o" / "recordings").exists() or not any((tmp_path / "o" / "recordings").iterdir())


def test_one_frame_motions(tmp_path: Path) -> None:
    """1-frame motions: documented minimum lengths are clear errors; export-mjcf handles one frame."""
    one = _good_motion(tmp_path / "one.npz", T=1)
    runner = CliRunner()
    res = runner.invoke(app, ["physics", str(one), "--out", str(tmp_path / "p"), "--no-simulate", "--frames", "0"])
    _assert_user_error(res, "at least 3 frames")
    res = runner.invoke(app, ["retarget", str(one), "--out", str(tmp_path / "r"), "--no-video", "--no-physics-report"])
    _assert_user_error(res, "at least 2")
    res = runner.invoke(app, ["export-mjcf", str(one), "--out", str(tmp_path / "m")])
    assert res.exit_code == 0, res.output
    with np.load(tmp_path / "m" / "motion_qpos.npz") as d:
        assert d["qpos"].shape[0] == 1 and np.isfinite(d["qpos"]).all()


def test_synth_bad_options(bad, tmp_path: Path) -> None:
    good = _good_motion(tmp_path / "good.npz")
    runner = CliRunner()
    res = runner.invoke(app, ["synth", "--clip", str(tmp_path / "nope.npz"), "--out", str(tmp_path / "o"), "--rec", "SynDemo01_00001_01"])
    _assert_user_error(res, "nope.npz")
    res = runner.invoke(app, ["synth", "--clip", str(good), "--out", str(tmp_path / "o"), "--rec", "SynDemo01_00001_01", "--frames", "a:b"])
    _assert_user_error(res, "--frames")
    res = runner.invoke(app, ["synth", "--clip", str(good), "--out", str(tmp_path / "o"), "--rec", "SynDemo01_00001_01", "--frames", "3:3"])
    _assert_user_error(res)
    res = runner.invoke(app, ["synth", "--clip", str(good), "--out", str(tmp_path / "o"), "--rec", "SynDemo01_00001_01", "--scene", str(tmp_path / "no_scene.ply")])
    _assert_user_error(res, "no_scene.ply")


def _prox_root(tmp_path: Path) -> Path:
    """A PROX-layout skeleton recording (folders only) to damage."""
    rec = tmp_path / "recordings" / "Room_00001_01"
    for sub in ("Color", "Depth", "BodyIndexColor"):
        (rec / sub).mkdir(parents=True)
    (tmp_path / "keypoints" / "Room_00001_01").mkdir(parents=True)
    return rec


def test_fit_bad_recordings(tmp_path: Path) -> None:
    runner = CliRunner()
    out = str(tmp_path / "fit")
    res = runner.invoke(app, ["fit", str(tmp_path / "nope"), "--out", out])
    _assert_user_error(res, "nope", "recording folder not found")
    (tmp_path / "loose").mkdir()
    res = runner.invoke(app, ["fit", str(tmp_path / "loose"), "--out", out])
    _assert_user_error(res, "recordings")
    rec = _prox_root(tmp_path)
    res = runner.invoke(app, ["fit", str(rec), "--out", out, "--scene", str(tmp_path / "missing.ply")])
    _assert_user_error(res, "missing.ply")
    # no calibration: the recording cannot be read
    res = runner.invoke(app, ["fit", str(rec), "--out", out, "--no-scene", "--stages", "1"])
    _assert_user_error(res, "calibration")
    assert not (tmp_path / "fit" / "stage1.npz").exists()


def test_fit_corrupt_scene_mesh(tmp_path: Path) -> None:
    rec = _prox_root(tmp_path)
    bad = tmp_path / "scene.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\n")
    res = CliRunner().invoke(app, ["fit", str(rec), "--out", str(tmp_path / "fit"), "--scene", str(bad), "--stages", "1"])
    _assert_user_error(res)
    assert "scene.ply" in res.output or "calibration" in res.output


def test_eval_bad_inputs(bad, tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["eval", str(tmp_path / "nofit")])
    _assert_user_error(res, "nofit")
    fit_dir = tmp_path / "fit"
    fit_dir.mkdir()
    res = runner.invoke(app, ["eval", str(fit_dir)])
    _assert_user_error(res)
    (fit_dir / "stage1.npz").write_bytes(bad["truncated"][0].read_bytes())
    res = runner.invoke(app, ["eval", str(fit_dir)])
    _assert_user_error(res, "stage1.npz")


def test_ingest_bad_sources(tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["ingest", "--src", str(tmp_path / "nosrc"), "--out", str(tmp_path / "o")])
    _assert_user_error(res, "nosrc")
    empty = tmp_path / "empty_src"
    empty.mkdir()
    res = runner.invoke(app, ["ingest", "--src", str(empty), "--out", str(tmp_path / "o")])
    _assert_user_error(res, "empty_src")


def test_ingest_corrupt_clip_is_reported_not_crashing(tmp_path: Path) -> None:
    """A corrupt BVH among the sources: a clear error naming it, or recorded as rejected in the manifest."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    res = CliRunner().invoke(app, ["ingest", "--src", str(src), "--out", str(tmp_path / "o")])
    assert "Traceback" not in res.output and res.exception is None or isinstance(res.exception, SystemExit), res.output
    if res.exit_code == 0:
        manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
        rows = manifest["clips"]
        assert len(rows) == 1 and not rows[0]["accepted"] and "broken.bvh" in json.dumps(rows[0])
    else:
        _assert_user_error(res, "broken.bvh")
