"""Tests of ``lemo-phys batch``: local process pool and a real local Ray cluster on loopback.

Items are tiny (16-frame synthetic walks, a 16-frame synthetic recording with a few-iteration
fit) so the whole file stays well under two minutes on a small machine.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lemo_phys.app.batch import BatchConfig, discover_items, run_batch, write_summary
from lemo_phys.app.commands.batch import CRASH_ONCE_ENV
from lemo_phys.app.batch.summary import summary_rows
from lemo_phys.errors import ConfigError, InputError

FAST = BatchConfig(simulate=False)  # physics checks without the PD-tracking simulation


def _cli():
    from lemo_phys.app.cli import app

    return app


def _csv(path: Path) -> dict[str, dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return {row["name"]: row for row in csv.DictReader(fh)}


@pytest.fixture(scope="module")
def walks(tmp_path_factory, anny_model) -> dict[str, Path]:
    """Two valid motion files and one corrupt one."""
    from lemo_phys.io.amass import write_motion_npz
    from lemo_phys.synth.motion import synthetic_walk

    d = tmp_path_factory.mktemp("walks")
    paths = {"walk_a": d / "walk_a.npz", "walk_b": d / "walk_b.npz", "broken": d / "broken.npz"}
    write_motion_npz(paths["walk_a"], synthetic_walk(anny_model, 16, speed_m_per_s=0.8))
    write_motion_npz(paths["walk_b"], synthetic_walk(anny_model, 12, speed_m_per_s=0.4, heading=0.5))
    paths["broken"].write_bytes(paths["walk_a"].read_bytes()[:300])  # truncated archive
    return paths


def _folder(tmp_path: Path, walks: dict[str, Path], names: list[str]) -> Path:
    root = tmp_path / "motions"
    root.mkdir()
    for n in names:
        (root / f"{n}.npz").write_bytes(walks[n].read_bytes())
    return root


# --------------------------------------------------------------------------- unit


def test_summary_table_escapes_and_blanks_nan(tmp_path):
    results = [
        {"name": "b", "kind": "motion", "status": "error", "seconds": 1.0, "metrics": {}, "checks_failed": [], "error": "InputError: <bad> & worse\ntrace"},
        {"name": "a", "kind": "recording", "status": "fail", "seconds": 2.5, "checks_failed": ["skating"],
         "metrics": {"MPJPE_m": 0.0421, "NonColl": float("nan"), "median_ghost_force": 0.2, "max_penetration_m": 0.01}},
    ]  # fmt: skip
    csv_path, html_path = write_summary(results, tmp_path)
    rows = _csv(csv_path)
    assert list(rows) == ["a", "b"]  # sorted by name
    assert float(rows["a"]["MPJPE_mm"]) == pytest.approx(42.1)
    assert float(rows["a"]["max_penetration_mm"]) == pytest.approx(10.0)
    assert rows["a"]["NonColl"] == "" and rows["a"]["checks_failed"] == "skating"
    assert rows["b"]["error"] == "InputError: <bad> & worse"  # first line only
    page = html_path.read_text(encoding="utf-8")
    assert "&lt;bad&gt; &amp; worse" in page and "<bad>" not in page
    assert "<script" not in page and "http" not in page  # self-contained
    assert "1 fail" in page and "1 error" in page
    assert not list(tmp_path.glob(".tmp-*"))
    assert summary_rows([]) == []


def test_config_key_tracks_settings():
    from lemo_phys.fit.stage1 import Stage1Config

    base = BatchConfig()
    assert base.key("motion") == BatchConfig().key("motion")
    assert base.key("motion") != BatchConfig(robot="g1").key("motion")
    assert base.key("recording") != BatchConfig(stages=(1, 2)).key("recording")
    assert base.key("recording") != BatchConfig(fit_config=base.fit_config.__class__(stage1=Stage1Config(iterations=3))).key("recording")
    assert BatchConfig(stages=(2, 1)).stages == (1, 2)


def test_discover_items(tmp_path, walks):
    root = _folder(tmp_path, walks, ["walk_b", "walk_a"])
    items = discover_items(root)
    assert [i.name for i in items] == ["walk_a", "walk_b"]
    assert all(i.kind == "motion" and i.path.is_absolute() and i.scene is None for i in items)


# --------------------------------------------------------------------------- bad input


def test_bad_inputs(tmp_path, monkeypatch, walks):
    with pytest.raises(InputError, match="not found"):
        run_batch(tmp_path / "nope", tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="nothing to process"):
        run_batch(tmp_path / "empty", tmp_path / "out")
    root = _folder(tmp_path, walks, ["walk_a"])
    with pytest.raises(InputError, match="unknown executor"):
        run_batch(root, tmp_path / "out", executor="dask")
    with pytest.raises(InputError, match="jobs"):
        run_batch(root, tmp_path / "out", jobs=0)
    with pytest.raises(InputError, match="nothing to do"):
        run_batch(root, tmp_path / "out", config=BatchConfig(physics=False))
    with pytest.raises(ConfigError, match="stages"):
        BatchConfig(stages=(2, 3))
    from lemo_phys.app.batch.run import check_address

    with pytest.raises(InputError, match="no Ray cluster answers"):
        check_address(f"127.0.0.1:{_free_port()}")
    with pytest.raises(InputError, match="HOST:PORT"):
        check_address("localhost")
    check_address("auto")  # left to Ray
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(InputError, match="pip install 'ray"):
        run_batch(root, tmp_path / "out", executor="ray")
    res = CliRunner().invoke(_cli(), ["batch", str(tmp_path / "nope"), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and "batch root not found" in res.output
    assert not (tmp_path / "out" / "walk_a").exists()  # nothing ran


# --------------------------------------------------------------------------- local executor


def test_local_broken_item_does_not_stop_others_and_rerun_resumes(tmp_path, walks):
    root = _folder(tmp_path, walks, ["walk_a", "broken"])
    out = tmp_path / "out"
    res = CliRunner().invoke(_cli(), ["batch", str(root), "--out", str(out), "--executor", "local", "--jobs", "2", "--no-simulate"])
    assert res.exit_code == 0, res.output  # not all items failed
    rows = _csv(out / "summary.csv")
    assert set(rows) == {"walk_a", "broken"}
    assert rows["broken"]["status"] == "error" and "not a readable .npz" in rows["broken"]["error"]
    assert rows["walk_a"]["status"] in ("pass", "fail") and rows["walk_a"]["ghost_force"] != ""
    assert "Traceback" in (out / "broken" / "error.txt").read_text()
    assert not (out / "broken" / "DONE.json").exists()
    done = json.loads((out / "walk_a" / "DONE.json").read_text())
    assert done["status"] == rows["walk_a"]["status"] and done["metrics"]["max_penetration_m"] >= 0
    assert (out / "walk_a" / "physics" / "report.json").is_file()
    assert "walk_a" in (out / "summary.html").read_text()
    stamp = (out / "walk_a" / "DONE.json").stat().st_mtime_ns

    # rerun: the finished item is skipped, the failed one rerun; its first worker is killed
    # mid-task (fault injection) and the rebuilt pool reruns it
    marker = tmp_path / "crash.marker"
    again = run_batch(root, out, jobs=1, config=BatchConfig(simulate=False, crash_once_marker=str(marker)), progress=False)
    by_name = {r["name"]: r for r in again.results}
    assert by_name["walk_a"]["skipped"] is True
    assert (out / "walk_a" / "DONE.json").stat().st_mtime_ns == stamp
    assert marker.is_file()  # a worker really was killed
    assert by_name["broken"]["status"] == "error" and "not a readable .npz" in by_name["broken"]["error"]
    assert not again.all_failed


def _children(pid: int) -> dict[int, str]:
    """``{pid: command line}`` of the live child processes of ``pid`` (from /proc)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
            if ppid == pid and stat[stat.rindex(")") + 2] != "Z":
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError):
            continue
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs Linux /proc to find the worker processes")
def test_sigterm_stops_local_pool(tmp_path, walks):
    """SIGTERM to the driver of a local batch (as a scheduler or ``kill PID`` sends it) stops its workers.

    It used to exit 143 at once while its worker, re-parented to PID 1, ran the remaining items and wrote no summary.
    """
    root = _folder(tmp_path, walks, ["walk_a", "walk_b"])
    out = tmp_path / "out"
    env = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    log_path = tmp_path / "driver.log"
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen([sys.executable, "-m", "lemo_phys.app.cli", "batch", str(root), "--out", str(out), "--executor", "local",
                                 "--jobs", "1", "--no-simulate"], env=env, stdout=log_file, stderr=subprocess.STDOUT,
                                start_new_session=True)  # fmt: skip
    try:
        workers: dict[int, str] = {}
        t0 = time.monotonic()
        while time.monotonic() - t0 < 240:  # until a worker runs an item (its folder appears)
            assert proc.poll() is None, log_path.read_text()
            workers = {p: c for p, c in _children(proc.pid).items() if "spawn_main" in c}
            if workers and any((out / n).is_dir() for n in ("walk_a", "walk_b")):
                break
            time.sleep(0.2)
        assert workers, "no worker process started: " + log_path.read_text()
        os.kill(proc.pid, signal.SIGTERM)  # the driver only, not its process group
        rc = proc.wait(timeout=90)
        text = log_path.read_text()
        assert rc == 143, (rc, text)
        assert "terminated" in text and "Traceback" not in text, text
        deadline = time.monotonic() + 15
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(p) for p in workers), f"orphaned workers {workers} still run"
        assert (out / "summary.csv").is_file() and (out / "summary.html").is_file()
        assert not (out / "walk_b" / "DONE.json").exists()  # the second item never ran to the end
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # whatever this test started and is still there
        except ProcessLookupError:
            pass
        proc.wait(timeout=10)


def test_all_items_failing_exits_1(tmp_path, walks):
    root = _folder(tmp_path, walks, ["broken"])
    res = CliRunner().invoke(_cli(), ["batch", str(root), "--out", str(tmp_path / "out")])
    assert res.exit_code == 1, res.output
    assert _csv(tmp_path / "out" / "summary.csv")["broken"]["status"] == "error"


def test_recording_root_end_to_end(tmp_path, anny_model):
    from lemo_phys.fit.pipeline import FitConfig
    from lemo_phys.fit.stage1 import Stage1Config
    from lemo_phys.fit.temporal import TemporalConfig
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    root = tmp_path / "prox"
    walk = synthetic_walk(anny_model, 12, speed_m_per_s=0.8)
    synthesize_recording(walk, load_demo_scene(), root, "SynDemo_s01_01", seed=3, calibration=small_calibration(), body_model=anny_model, progress=False)
    fit = FitConfig(stage1=Stage1Config(root_iterations=6, iterations=6), stage2=TemporalConfig(window=12, stride=6, iterations=3))
    cfg = BatchConfig(stages=(1, 2), fit_config=fit, simulate=False)
    [item] = discover_items(root)
    assert item.kind == "recording" and item.scene is not None and item.scene.name == "SynDemo.ply"
    res = run_batch(root, tmp_path / "out", jobs=1, config=cfg, progress=False)
    [r] = res.results
    assert r["status"] in ("pass", "fail"), r.get("error")
    item_dir = tmp_path / "out" / "SynDemo_s01_01"
    for f in ("fit/stage1.npz", "fit/stage2.npz", "metrics.json", "physics/report.json", "DONE.json"):
        assert (item_dir / f).is_file(), f
    m = r["metrics"]
    assert 0.0 < m["MPJPE_m"] < 0.5  # ground truth is known; a few iterations: fitted, not converged
    assert 0.0 <= m["NonColl"] <= 1.0 and m["median_ghost_force"] >= 0.0
    row = _csv(res.summary_csv)["SynDemo_s01_01"]
    assert float(row["MPJPE_mm"]) == pytest.approx(1000 * m["MPJPE_m"], rel=1e-3)


# --------------------------------------------------------------------------- Ray


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_or_skip():
    try:
        import ray  # noqa: F401
    except ImportError:
        if os.environ.get("CI"):
            pytest.fail("ray is not installed but CI is set: the Ray batch test must run in CI (pip install 'ray==2.60.1')")
        pytest.skip("ray is not installed (pip install 'ray==2.60.1'); CI requires it")


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"ray start exited with {proc.returncode}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.5)
    raise TimeoutError(f"Ray head did not listen on {port} within {timeout} s")


def _stop_cluster(proc: subprocess.Popen) -> None:
    """Stop the head started by this test: its own process group (no machine-wide ``ray stop``)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # gcs/raylet/agents left behind by a slow shutdown
    except ProcessLookupError:
        pass
    proc.wait(timeout=10)


def test_ray_cluster_survives_killed_worker(tmp_path, walks, monkeypatch):
    _ray_or_skip()
    # loopback-only test cluster: no token auth on either side, whatever ~/.ray holds
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    ray_exe = Path(sys.executable).with_name("ray")
    if not ray_exe.is_file():
        pytest.fail(f"ray is importable but its CLI {ray_exe} is missing")
    root = _folder(tmp_path, walks, ["walk_a", "walk_b", "broken"])
    out = tmp_path / "out"
    marker = tmp_path / "crash.marker"
    port = _free_port()
    temp_dir = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # short: Ray's socket paths have a length limit
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cmd = [str(ray_exe), "start", "--head", "--block", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=2",
           "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp_dir}"]  # fmt: skip
    log_file = open(tmp_path / "ray_start.log", "w")
    proc = subprocess.Popen(cmd, env=env, stdout=log_file, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        _wait_port(port, proc)
        res = CliRunner().invoke(
            _cli(),
            ["batch", str(root), "--out", str(out), "--executor", "ray", "--address", f"127.0.0.1:{port}", "--no-simulate"],
            env={CRASH_ONCE_ENV: str(marker)},
        )
        assert res.exit_code == 0, res.output + (tmp_path / "ray_start.log").read_text()[-2000:]
    finally:
        import ray

        if ray.is_initialized():
            ray.shutdown()
        _stop_cluster(proc)
        log_file.close()
        import shutil

        shutil.rmtree(temp_dir, ignore_errors=True)
    assert marker.is_file(), "no worker was killed: the fault injection did not run"
    rows = _csv(out / "summary.csv")
    assert set(rows) == {"walk_a", "walk_b", "broken"}
    assert rows["walk_a"]["status"] in ("pass", "fail") and rows["walk_b"]["status"] in ("pass", "fail")
    assert rows["broken"]["status"] == "error" and "not a readable .npz" in rows["broken"]["error"]
    for n in ("walk_a", "walk_b"):
        assert json.loads((out / n / "DONE.json").read_text())["metrics"]["median_ghost_force"] >= 0.0
