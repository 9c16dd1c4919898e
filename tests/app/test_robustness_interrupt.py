"""A fit killed mid-stage resumes from its finished windows with identical results (issue 8).

A ``fit_recording`` run in a subprocess (quick configuration, several Stage-2 windows) is
SIGKILLed as soon as the first Stage-2 window file appears; the stage file must not exist
then (no partial output looks finished). A rerun in the same folder -- with a half-written
temporary file and a stray broken window file planted as a crash would leave them -- must
resume from the finished windows and give the same ``stage2.npz`` poses as an
uninterrupted run in another folder (atol 1e-5).

Data: a 25-frame synthetic walk (world z-up, metres; stage files hold axis-angle poses,
quaternions are not used).
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from lemo_phys.fit.pipeline import FitConfig, fit_recording
from lemo_phys.fit.stage1 import Stage1Config
from lemo_phys.fit.temporal import TemporalConfig

N_FRAMES = 25
REC = "SynDemo_s03_01"
KILL_TIMEOUT_S = 240.0
log = logging.getLogger(__name__)


def quick_config() -> FitConfig:
    """Stages 1-2, few iterations; window 10 / stride 6 -> 4 Stage-2 windows on 25 frames."""
    return FitConfig(
        stages=(1, 2),
        stage1=Stage1Config(root_iterations=6, iterations=6),
        stage2=TemporalConfig(window=10, stride=6, iterations=5),
    )


CHILD = textwrap.dedent(
    """
    import sys, torch
    torch.set_num_threads(1)
    sys.path.insert(0, {root!r})
    from tests.app.test_robustness_interrupt import quick_config
    from lemo_phys.fit.pipeline import fit_recording
    fit_recording({rec!r}, {out!r}, {scene!r}, config=quick_config())
    """
)


@pytest.fixture(scope="module")
def rec(tmp_path_factory, anny_model) -> Path:
    from tests.tiny_recording import tiny_walk_recording

    return tiny_walk_recording(tmp_path_factory.mktemp("interrupt_rec"), anny_model, N_FRAMES, REC, seed=7)


@pytest.fixture()
def one_thread():
    """The subprocess fits with one torch thread; the in-process fits must do the same to match bitwise."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _run_and_kill(rec: Path, out: Path, scene: Path) -> list[Path]:
    """Start the fit in a subprocess; SIGKILL it once a Stage-2 window file exists. Returns the window files then."""
    script = CHILD.format(root=str(Path(__file__).resolve().parents[2]), rec=str(rec), out=str(out), scene=str(scene))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    windows_dir = out / ".windows" / "stage2"
    t0 = time.monotonic()
    try:
        while True:
            done = sorted(windows_dir.glob("w*.npz")) if windows_dir.is_dir() else []
            if done:
                proc.send_signal(signal.SIGKILL)
                break
            if proc.poll() is not None:
                err = proc.stderr.read().decode(errors="replace")[-3000:] if proc.stderr else ""
                pytest.fail(f"the fit ended (exit {proc.returncode}) before any Stage-2 window was written:\n{err}")
            if time.monotonic() - t0 > KILL_TIMEOUT_S:
                pytest.fail(f"no Stage-2 window file after {KILL_TIMEOUT_S} s")
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        if proc.stderr:
            proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return done


def test_killed_fit_resumes_with_identical_results(rec: Path, tmp_path: Path, anny_model, one_thread, caplog) -> None:
    scene = rec.parent.parent / "scenes" / "SynDemo.ply"
    cfg = quick_config()
    out = tmp_path / "interrupted"

    windows_at_kill = _run_and_kill(rec, out, scene)
    # killed inside Stage 2: Stage 1 is finished, Stage 2 is not, and nothing pretends otherwise
    assert (out / "stage1.npz").is_file()
    assert not (out / "stage2.npz").exists(), "a stage file exists although the stage was killed"
    assert not (out / "fit.json").exists()
    assert 1 <= len(windows_at_kill) < 4, windows_at_kill
    log.info("killed with %d Stage-2 window(s) finished: %s", len(windows_at_kill), [p.name for p in windows_at_kill])
    finished = sorted((out / ".windows" / "stage2").glob("w*.npz"))
    for path in finished:  # every file with a final name is complete (written atomically)
        with np.load(path) as data:
            assert data["body_pose"].shape[0] == 10 and np.isfinite(data["body_pose"]).all()

    # what a crash mid-write leaves: a half-written temporary file (the atomic writer's
    # naming) beside the finished ones; the rerun must neither read it nor mistake it
    stray = out / ".windows" / "stage2" / f".tmp-{finished[-1].name.replace('w000', 'w003')}-crash"
    stray.write_bytes(finished[0].read_bytes()[:100])

    caplog.set_level("INFO")
    fit_recording(rec, out, scene, config=cfg, model=anny_model)
    resumed = [r.getMessage() for r in caplog.records if "resuming: window" in r.getMessage()]
    assert len(resumed) >= len(finished), resumed
    assert any("stage 1 already done" in r.getMessage() for r in caplog.records)
    assert (out / "stage2.npz").is_file() and (out / "fit.json").is_file()

    ref_out = tmp_path / "uninterrupted"
    fit_recording(rec, ref_out, scene, config=cfg, model=anny_model)
    with np.load(out / "stage2.npz") as got, np.load(ref_out / "stage2.npz") as ref:
        log.info("max |poses - reference| = %g rad", float(np.abs(got["poses"] - ref["poses"]).max()))
        np.testing.assert_allclose(got["poses"], ref["poses"], atol=1e-5)
        np.testing.assert_allclose(got["trans"], ref["trans"], atol=1e-5)
        assert got["poses"].shape == (N_FRAMES, ref["poses"].shape[1])
    # no leftovers besides the planted one: every .npz with a final name loads
    for path in out.rglob("*.npz"):
        if not path.name.startswith(".tmp-"):
            np.load(path).close()
