"""Physically invalid values are refused at the boundary (issue 21, item 5), and JSON never holds NaN.

As a user gives them: Anny betas of 7.0 (physics, retarget, export-mjcf, synth), ``--mu -1`` /
``nan`` / ``inf``, int8 translations, a 1e6-rad pose, ``--frames -5``. Each exits 2 with one
``error:`` line naming the flag or the file and key, and writes no output.
Motion files: AMASS-style npz (world z-up, metres, axis-angle radians).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.app.cli import app
from lemo_phys.errors import InputError
from lemo_phys.io.amass import AmassMotion, write_motion_npz
from lemo_phys.utils.atomic import json_safe, write_json
from lemo_phys.app.validate import check_count, check_motion_values, check_number, npz_dtypes, read_motion_checked
from tests.cli_errors import assert_one_error_line  # noqa: E402



def _arrays(T: int = 4) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(2)
    motion = AmassMotion(trans=np.c_[np.zeros((T, 2)), np.full(T, 0.9)], root_orient=np.zeros((T, 3)),
                         poses=rng.normal(size=(T, 63)) * 0.05, betas=np.full(6, 0.5), fps=30.0, gender="neutral",
                         body_model="anny", joint_names=CANONICAL_JOINTS[1:])  # fmt: skip
    return {"motion": motion}


def _write(path: Path, **changes) -> Path:
    """A valid 4-frame Anny motion with ``changes`` applied to its stored arrays."""
    good = write_motion_npz(path.with_name("_good_" + path.name), _arrays()["motion"])
    with np.load(good) as d:
        arrays = {k: d[k] for k in d.files}
    arrays.update(changes)
    np.savez(path, **arrays)
    good.unlink()
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("values")
    good = _write(d / "good.npz")
    with np.load(good) as g:
        trans = g["trans"]
    motion = _arrays()["motion"]
    motion.poses[2, 3:6] = [1e6, 0.0, 0.0]  # body joint 1 (right hip)
    return {
        "good": good,
        "betas7": _write(d / "betas7.npz", betas=np.array([0.5, 0.5, 0.5, 7.0, 0.5, 0.5])),
        "int8": _write(d / "int8.npz", trans=np.round(trans).astype(np.int8)),
        "huge_pose": write_motion_npz(d / "huge_pose.npz", motion),
    }


# --------------------------------------------------------------------------- unit


def test_check_number() -> None:
    assert check_number("0.8", "--mu", minimum=0.0) == 0.8
    for bad in (-1.0, float("nan"), float("inf"), "x"):
        with pytest.raises(InputError, match="--mu"):
            check_number(bad, "--mu", minimum=0.0)
    with pytest.raises(InputError, match="> 0"):
        check_number(0.0, "--threshold", above=0.0)
    assert check_count(0, "--frames") == 0
    with pytest.raises(InputError, match="--frames must be >= 0, got -5"):
        check_count(-5, "--frames")


def test_motion_checks(files) -> None:
    assert read_motion_checked(files["good"]).n_frames == 4
    assert npz_dtypes(files["int8"])["trans"] == np.int8
    with pytest.raises(InputError, match=r"betas\[3\] = 7 is outside \[0, 1\]"):
        read_motion_checked(files["betas7"])
    with pytest.raises(InputError, match="'trans' is stored as int8"):
        read_motion_checked(files["int8"])
    with pytest.raises(InputError, match="'poses' holds a 1e\\+06 rad rotation \\(frame 2, joint 1\\)"):
        read_motion_checked(files["huge_pose"])
    m = _arrays()["motion"]
    m.betas[:] = 1.03  # a fit may step a little past the box
    check_motion_values(m)


# --------------------------------------------------------------------------- the CLI


@pytest.mark.parametrize("case", ["betas7", "int8", "huge_pose"])
@pytest.mark.parametrize("command", ["physics", "retarget", "export-mjcf", "synth"])
def test_cli_rejects_bad_motion(files, tmp_path: Path, command: str, case: str) -> None:
    path = str(files[case])
    out = tmp_path / "o"
    args = {
        "physics": ["physics", path, "--out", str(out), "--no-simulate", "--frames", "0"],
        "retarget": ["retarget", path, "--out", str(out), "--no-video", "--no-physics-report"],
        "export-mjcf": ["export-mjcf", path, "--out", str(out)],
        "synth": ["synth", "--clip", path, "--out", str(out), "--rec", "SynDemo01_00001_01"],
    }[command]
    res = CliRunner().invoke(app, args)
    assert_one_error_line(res, f"{case}.npz", {"betas7": "betas[3]", "int8": "'trans'", "huge_pose": "'poses'"}[case])
    assert not out.exists()


@pytest.mark.parametrize("mu", ["-1", "nan", "inf"])
def test_physics_bad_mu(files, tmp_path: Path, mu: str) -> None:
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["physics", str(files["good"]), "--out", str(out), "--mu", mu, "--no-simulate", "--frames", "0"])
    assert_one_error_line(res, "--mu", mu)
    assert not out.exists()


def test_negative_frames(files, tmp_path: Path) -> None:
    out = tmp_path / "o"
    runner = CliRunner()
    res = runner.invoke(app, ["physics", str(files["good"]), "--out", str(out), "--frames", "-5"])
    assert_one_error_line(res, "--frames", "-5")
    res = runner.invoke(app, ["retarget", str(files["good"]), "--out", str(out), "--frames", "-5:2", "--no-video"])
    assert_one_error_line(res, "--frames", "-5:2")
    res = runner.invoke(app, ["synth", "--clip", str(files["good"]), "--out", str(out), "--rec", "SynDemo01_00001_01", "--frames", "-5:2"])
    assert_one_error_line(res, "--frames", "-5:2")
    res = runner.invoke(app, ["batch", str(files["good"].parent), "--out", str(out), "--frames", "-5"])
    assert_one_error_line(res, "--frames", "-5")
    assert not out.exists()


# --------------------------------------------------------------------------- JSON


def test_write_json_never_writes_nan(tmp_path: Path) -> None:
    doc = {"mu": float("nan"), "a": [1.0, float("inf"), -float("inf")], "np": np.float32("nan"),
           "arr": np.array([[0.5, np.nan]]), "ints": np.arange(3), "nested": {"t": (np.float64(2.0), math.nan)}, "s": "NaN"}  # fmt: skip
    path = write_json(tmp_path / "x.json", doc)
    text = path.read_text()
    assert "NaN" not in text.replace('"NaN"', "") and "Infinity" not in text

    def strict(token):
        raise ValueError(f"non-standard JSON token {token}")

    back = json.loads(text, parse_constant=strict)
    assert back == {"mu": None, "a": [1.0, None, None], "np": None, "arr": [[0.5, None]], "ints": [0, 1, 2],
                    "nested": {"t": [2.0, None]}, "s": "NaN"}  # fmt: skip
    assert json_safe({"x": 1.5}) == {"x": 1.5}
