"""Ordinary mistakes with outputs and file names (issue 21, item 3): one line, exit 2, nothing half-written.

The cases, as a user makes them:

* ``--out`` that is an existing file (physics, fit, export-mjcf, batch, demo, synth, ingest,
  retarget, train-priors);
* ``--out`` in a folder that cannot be written (physics, fit, synth);
* a truncated ``gt.npz`` for ``eval --gt`` and ``physics --recording``;
* a motion file whose name has non-UTF-8 bytes (``physics`` used to write ``report.json`` and
  then fail on ``report.html``).

Each must exit 2 with exactly one ``error:`` line naming the flag or file, without a traceback,
and leave no output (no report files, no empty ``--out`` folder made by the failed run).
Motion files made here are AMASS-style npz (world z-up, metres, axis-angle).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.app.cli import app
from lemo_phys.app.clitools import prepare_out_dir, prepare_out_file, printable
from lemo_phys.errors import InputError
from lemo_phys.io.amass import AmassMotion, write_motion_npz
from tests.cli_errors import assert_one_error_line  # noqa: E402


def _motion(path: Path, T: int = 4) -> Path:
    rng = np.random.default_rng(1)
    motion = AmassMotion(trans=np.c_[np.zeros((T, 2)), np.full(T, 0.9)], root_orient=np.zeros((T, 3)),
                         poses=rng.normal(size=(T, 63)) * 0.05, betas=np.full(6, 0.5), fps=30.0, gender="neutral",
                         body_model="anny", joint_names=CANONICAL_JOINTS[1:])  # fmt: skip
    return write_motion_npz(path, motion)



def _unwritable(tmp_path: Path) -> Path:
    """A folder path whose parent cannot be written (chmod for a normal user; /sys for root)."""
    if os.geteuid() != 0:
        ro = tmp_path / "readonly"
        ro.mkdir()
        ro.chmod(0o500)
        return ro / "out"
    return Path("/sys/lemo-phys-test-unwritable/out")


# --------------------------------------------------------------------------- the shared checks


def test_prepare_out_dir_rejects_file_and_cleans_up(tmp_path: Path) -> None:
    f = tmp_path / "file.txt"
    f.write_text("keep me")
    with pytest.raises(InputError, match="--out .*file.txt.*existing file"):
        prepare_out_dir(f)
    with pytest.raises(InputError, match="file.txt is a file"):
        prepare_out_dir(f / "sub" / "dir")
    assert f.read_text() == "keep me"
    created = prepare_out_dir(tmp_path / "a" / "b")
    assert created == [tmp_path / "a" / "b", tmp_path / "a"] and (tmp_path / "a" / "b").is_dir()
    assert list((tmp_path / "a" / "b").iterdir()) == []  # the write probe is removed
    with pytest.raises(InputError, match="is a folder"):
        prepare_out_file(tmp_path / "a", "--sheet")


def test_prepare_out_dir_unwritable(tmp_path: Path) -> None:
    target = _unwritable(tmp_path)
    with pytest.raises(InputError, match="cannot"):
        prepare_out_dir(target)
    assert not target.exists()


def test_printable_folds_lines_and_bytes() -> None:
    name = os.fsdecode(b"walk\xff.npz")
    assert printable(f"bad {name}\n  second line\n") == "bad walk\\xff.npz; second line"


# --------------------------------------------------------------------------- --out is an existing file


def _out_file_cases(tmp_path: Path) -> dict[str, list[str]]:
    motion = str(_motion(tmp_path / "walk.npz"))
    out = str(tmp_path / "taken")
    rec = str(tmp_path / "prox" / "recordings" / "Room_00001_01")
    return {
        "physics": ["physics", motion, "--out", out, "--no-simulate", "--frames", "0"],
        "fit": ["fit", rec, "--out", out],
        "export-mjcf": ["export-mjcf", motion, "--out", out],
        "batch": ["batch", str(tmp_path), "--out", out],
        "demo": ["demo", "--out", out],
        "synth": ["synth", "--clip", motion, "--out", out, "--rec", "SynDemo01_00001_01"],
        "ingest": ["ingest", "--src", str(tmp_path), "--out", out],
        "retarget": ["retarget", motion, "--out", out, "--no-video"],
        "train-priors": ["train-priors", "--data", str(tmp_path), "--out", out],
    }


@pytest.mark.parametrize("command", ["physics", "fit", "export-mjcf", "batch", "demo", "synth", "ingest", "retarget", "train-priors"])
def test_out_is_an_existing_file(tmp_path: Path, command: str) -> None:
    args = _out_file_cases(tmp_path)[command]
    taken = tmp_path / "taken"
    taken.write_text("not a folder")
    before = sorted(p.name for p in tmp_path.iterdir())
    res = CliRunner().invoke(app, args)
    assert_one_error_line(res, "--out", "taken", "existing file")
    assert taken.read_text() == "not a folder"
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_out_file_option_is_a_folder(tmp_path: Path) -> None:
    """``eval --out`` and ``body-figure --out`` are files: a folder there is refused before any work."""
    (tmp_path / "fit").mkdir()
    _motion(tmp_path / "fit" / "stage1.npz")
    res = CliRunner().invoke(app, ["eval", str(tmp_path / "fit"), "--out", str(tmp_path)])
    assert_one_error_line(res, "--out", "is a folder")
    res = CliRunner().invoke(app, ["body-figure", "--out", str(tmp_path)])
    assert_one_error_line(res, "--out", "is a folder")


# --------------------------------------------------------------------------- --out cannot be written


@pytest.mark.parametrize("command", ["physics", "fit", "synth"])
def test_out_in_unwritable_folder(tmp_path: Path, command: str) -> None:
    target = _unwritable(tmp_path)
    motion = str(_motion(tmp_path / "walk.npz"))
    args = {
        "physics": ["physics", motion, "--out", str(target), "--no-simulate", "--frames", "0"],
        "fit": ["fit", str(tmp_path / "prox" / "recordings" / "Room_00001_01"), "--out", str(target)],
        "synth": ["synth", "--clip", motion, "--out", str(target), "--rec", "SynDemo01_00001_01"],
    }[command]
    res = CliRunner().invoke(app, args)
    assert_one_error_line(res, "--out", str(target), "cannot")
    assert not target.exists()


def test_failed_run_leaves_no_empty_out(tmp_path: Path) -> None:
    """A fit that fails on its input does not leave the ``--out`` it would have written."""
    out = tmp_path / "new" / "fit"
    res = CliRunner().invoke(app, ["fit", str(tmp_path / "nope"), "--out", str(out)])
    assert_one_error_line(res, "nope")
    assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------- damaged ground truth


def _recording_with_truncated_gt(tmp_path: Path) -> Path:
    good = _motion(tmp_path / "gt_source.npz", T=6)
    rec = tmp_path / "prox" / "recordings" / "SynDemo01_00001_01"
    rec.mkdir(parents=True)
    raw = good.read_bytes()
    (rec / "gt.npz").write_bytes(raw[: len(raw) // 2])
    return rec


def test_physics_recording_truncated_gt(tmp_path: Path) -> None:
    rec = _recording_with_truncated_gt(tmp_path)
    motion = _motion(tmp_path / "walk.npz")
    out = tmp_path / "phys"
    res = CliRunner().invoke(app, ["physics", str(motion), "--recording", str(rec), "--out", str(out), "--no-simulate", "--frames", "0"])
    assert_one_error_line(res, "gt.npz", "truncated or corrupt")
    assert not out.exists()


def test_eval_truncated_gt(tmp_path: Path) -> None:
    rec = _recording_with_truncated_gt(tmp_path)
    fit_dir = tmp_path / "fit"
    fit_dir.mkdir()
    _motion(fit_dir / "stage1.npz")
    res = CliRunner().invoke(app, ["eval", str(fit_dir), "--gt", str(rec)])
    assert_one_error_line(res, "gt.npz", "truncated or corrupt")
    assert not (fit_dir / "metrics.json").exists()


# --------------------------------------------------------------------------- non-UTF-8 names


def test_physics_non_utf8_motion_name(tmp_path: Path) -> None:
    name = os.fsdecode(b"walk_\xe9t\xe9.npz")  # Latin-1 bytes: not UTF-8
    motion = _motion(tmp_path / name)
    out = tmp_path / "phys"
    res = CliRunner().invoke(app, ["physics", str(motion), "--out", str(out), "--no-simulate", "--frames", "0"])
    line = assert_one_error_line(res, "MOTIONS", "not valid UTF-8", "walk_\\xe9t\\xe9.npz")
    assert "rename" in line
    assert not out.exists()  # neither report.json nor report.html


def test_subprocess_one_line(tmp_path: Path) -> None:
    """As a user runs it: the real console script prints one line on stderr and exits 2."""
    taken = tmp_path / "taken"
    taken.write_text("x")
    env = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    proc = subprocess.run([sys.executable, "-m", "lemo_phys.app.cli", "physics", str(tmp_path / "m.npz"), "--out", str(taken)],
                          capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: --out") and "taken" in lines[0], proc.stderr
    assert proc.stdout == ""
