"""A fit knows what it was made from (issue 21, items 1 and 2).

* the resume key of every stage includes a digest of the inputs the fit read, so a recording
  synthesised again under the same name is fitted anew, not "already done" with the old stages;
* a second writer into the same fit folder gets a clear error (an exclusive lock on ``--out``);
* ``fit.json`` states the inputs' digest, frames and camera; ``eval --gt`` refuses a recording
  the fit was not made from;
* ``synth --overwrite`` refuses to move a scene's shared ``cam2world`` under other recordings.

Recordings are tiny synthetic PROX-layout ones (12-20 frames, reduced image sizes); fits use a
few iterations (fitted, not converged).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lemo_phys.app.cli import app
from lemo_phys.errors import InputError
from lemo_phys.utils.locks import folder_lock


def _synth(root: Path, name: str, model, seed: int, frames: int = 12, overwrite: bool = False) -> Path:
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    walk = synthetic_walk(model, frames, speed_m_per_s=0.8)
    return synthesize_recording(walk, load_demo_scene(), root, name, seed=seed, calibration=small_calibration(), body_model=model,
                                progress=False, overwrite=overwrite)  # fmt: skip


def _quick():
    from lemo_phys.fit.pipeline import FitConfig
    from lemo_phys.fit.stage1 import Stage1Config

    return FitConfig(stages=(1,), stage1=Stage1Config(root_iterations=3, iterations=3))


def test_lock_refuses_a_second_writer(tmp_path: Path) -> None:
    from lemo_phys.fit.pipeline import fit_recording

    out = tmp_path / "fit"
    with folder_lock(out, "fit"):
        with pytest.raises(InputError, match=r"another fit \(pid \d+\) is writing into this folder"):
            fit_recording(tmp_path / "prox" / "recordings" / "R_1_1", out)
        assert sorted(p.name for p in out.iterdir()) == [".lock"]  # the second writer wrote nothing
    with folder_lock(out, "fit"):  # released on exit: the next writer gets it
        pass


def test_refit_after_resynthesis_and_eval_check(tmp_path: Path, anny_model) -> None:
    from lemo_phys.fit.pipeline import fit_recording

    root = tmp_path / "prox"
    rec = _synth(root, "SynDemo_s01_01", anny_model, seed=1)
    out = tmp_path / "fit"
    first = fit_recording(rec, out, None, config=_quick(), model=anny_model)
    assert "seconds" in first["stages"]["1"]
    digest = first["inputs"]["digest"]
    assert json.loads((out / "fit.json").read_text())["inputs"]["digest"] == digest and len(digest) == 16
    again = fit_recording(rec, out, None, config=_quick(), model=anny_model)
    assert again["stages"]["1"] == {"resumed": True}  # same inputs: resumed

    _synth(root, "SynDemo_s01_01", anny_model, seed=2, overwrite=True)  # same name, another camera
    res = CliRunner().invoke(app, ["eval", str(out), "--gt", str(rec)])
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "not the recording this fit was made from" in errors[0] and "cam2world" in errors[0], res.output
    assert not (out / "metrics.json").exists()

    third = fit_recording(rec, out, None, config=_quick(), model=anny_model)
    assert "seconds" in third["stages"]["1"], third["stages"]  # not "already done" with the old stage file
    assert third["inputs"]["digest"] != digest
    from lemo_phys.fit.evaluate import _open_recording, check_fit_matches_recording

    check_fit_matches_recording(out, rec, _open_recording(rec))  # the new fit matches


def test_overwrite_refuses_to_move_a_shared_camera(tmp_path: Path, anny_model) -> None:
    root = tmp_path / "prox"
    _synth(root, "SynDemo_s01_01", anny_model, seed=1)
    cam = (root / "cam2world" / "SynDemo.json").read_bytes()
    with pytest.raises(InputError, match=r"shared by 1 other recording\(s\) \(SynDemo_s01_01\)"):
        _synth(root, "SynDemo_s02_01", anny_model, seed=2, overwrite=True)
    assert (root / "cam2world" / "SynDemo.json").read_bytes() == cam
    assert not (root / "recordings" / "SynDemo_s02_01").exists()
    _synth(root, "SynDemo_s01_01", anny_model, seed=2, overwrite=True)  # its own camera only: allowed
    assert (root / "cam2world" / "SynDemo.json").read_bytes() != cam
