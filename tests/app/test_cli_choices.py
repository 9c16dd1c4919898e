"""CLI conventions (issue 19 item 6): options with fixed values list them in ``--help`` and a bad
value fails while the command line is parsed -- one ``error:`` line, exit 2, before Anny, Warp or
MuJoCo load -- and a command at the default verbosity prints no start-up noise of the libraries
under it (Warp's banner and CUDA warning, PyOpenGL's accelerate line, Anny's cache hit), which
``-v`` still shows."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import typer

from lemo_phys.app.clitools import check_robot_name, shipped_robot_names

ENV = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "COLUMNS": "250", "NO_COLOR": "1"}
HEAVY = ("torch", "mujoco", "warp", "anny", "trimesh", "scipy")

CHOICES = [
    ("export-mjcf", "--geometry", "<primitives|hulls>"),
    ("export-mjcf", "--joints", "<ball|hinge3>"),
    ("retarget", "--robot", "<cmu_humanoid|g1|t1|PATH.yaml>"),
    ("fit", "--body-model", "<anny|smplx>"),
    ("fit", "--smooth", "<latent|l2_velocity|l2_acceleration|dct|none>"),
    ("ingest", "--body-model", "<anny|smplx>"),
    ("body-figure", "--body-model", "<anny|smplx>"),
    ("synth", "--mode", "<auto|walk|sit|stand>"),
    ("synth", "--occlusion", "<none|partial|heavy>"),
]


def _cli(*args: str, timeout: float = 120) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "lemo_phys.app.cli", *args], capture_output=True, text=True, env=ENV, timeout=timeout)
    return proc, time.perf_counter() - t0


def test_help_lists_the_choices() -> None:
    """Every choice option shows its values in --help (one process for all, nothing heavy imported)."""
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from lemo_phys.app.cli import app\n"
        f"for cmd, flag, meta in {CHOICES!r}:\n"
        "    r = CliRunner().invoke(app, [cmd, '--help'], env={'COLUMNS': '250', 'NO_COLOR': '1'})\n"
        "    assert r.exit_code == 0, (cmd, r.output)\n"
        "    line = next((ln for ln in r.output.splitlines() if flag + ' ' in ln), '')\n"
        "    assert meta in line, (cmd, flag, meta, line)\n"
        f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "", f"--help imported {proc.stdout.strip()}"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["export-mjcf", "motion.npz", "--out", "OUT", "--geometry", "bad"], "error: --geometry 'bad': choose primitives or hulls"),
        (["export-mjcf", "motion.npz", "--out", "OUT", "--joints", "hinge"], "error: --joints 'hinge': choose ball or hinge3"),
        (["retarget", "motion.npz", "--out", "OUT", "--robot", "h1"], "error: --robot 'h1': choose one of cmu_humanoid, g1 or t1, or give a robot YAML file (PATH.yaml)"),
        (["retarget", "motion.npz", "--out", "OUT", "--robot", "missing.yaml"], "error: --robot missing.yaml: robot YAML file not found"),
        (["fit", "REC", "--out", "OUT", "--body-model", "smpl"], "error: --body-model 'smpl': choose anny or smplx"),
        (["body-figure", "--out", "OUT/x.png", "--body-model", "smpl"], "error: --body-model 'smpl': choose anny or smplx"),
    ],
)
def test_bad_choice_fails_fast_with_one_line(args: list[str], message: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = [a.replace("OUT", str(out)) for a in args]
    proc, wall = _cli(*args, timeout=60)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert proc.stderr.strip().splitlines() == [message], proc.stderr
    assert proc.stdout == ""
    assert not out.exists(), "the output folder was made before the option was checked"
    assert wall < 2.0, f"a bad value took {wall:.2f} s to be rejected"


def test_robot_yaml_path_passes_the_check(tmp_path: Path) -> None:
    yaml = tmp_path / "my_robot.yaml"
    yaml.write_text("name: my_robot\n")
    assert check_robot_name(str(yaml)) == str(yaml)
    assert {"g1", "t1", "cmu_humanoid"} <= set(shipped_robot_names())
    for name in shipped_robot_names():
        assert check_robot_name(name) == name
    with pytest.raises(typer.Exit) as exc:
        check_robot_name(str(tmp_path / "other.yaml"))
    assert exc.value.exit_code == 2
    with pytest.raises(typer.Exit):
        check_robot_name(str(yaml.with_suffix(".txt")))


def test_native_stderr_filter_drops_only_the_named_lines(capfd) -> None:
    from lemo_phys.utils.logs import WARP_NOISE, filtered_native_stderr

    with filtered_native_stderr(WARP_NOISE):
        os.write(2, b"Warp CUDA warning: Could not find or load the NVIDIA CUDA driver. GPU execution will not be available.\n")
        os.write(2, b"something else a library said\n")
    err = capfd.readouterr().err
    assert "something else a library said" in err
    assert "CUDA" not in err


NOISE = ("Warp", "CUDA", "OpenGL_accelerate", "Loading cached model data", "first use")


@pytest.mark.slow
def test_default_verbosity_has_no_library_noise(tmp_path: Path, anny_model) -> None:  # noqa: ARG001 (Anny's cache exists)
    """``body-figure`` loads Anny (and so Warp) and renders with MuJoCo through PyOpenGL."""
    proc, _ = _cli("body-figure", "--out", str(tmp_path / "quiet.png"), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "quiet.png").is_file()
    noisy = [ln for ln in (proc.stderr + proc.stdout).splitlines() if any(n in ln for n in NOISE)]
    assert noisy == [], noisy
    assert "wrote" in proc.stderr and proc.stdout == ""  # log lines go to stderr, stdout is for results
    proc, _ = _cli("-v", "body-figure", "--out", str(tmp_path / "verbose.png"), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    both = proc.stdout + proc.stderr  # Warp prints its banner to stdout
    assert "Warp" in both and "initialized" in both  # the banner is still there under -v
    assert "OpenGL_accelerate" in both
    assert "Loading cached model" in both  # Anny's cache hit


# ----------------------------------------------------------------------------- progress of the fit


def _quadratic_problem():
    import torch

    torch.manual_seed(0)
    a = torch.randn(12, dtype=torch.float64)
    x = torch.zeros(12, dtype=torch.float64)

    def energy():
        total = ((x - a) ** 2).sum() + 0.1 * (x**4).sum()
        return total, {"total": float(total.detach())}

    return x, energy


def test_progress_only_observes_the_optimiser() -> None:
    """The same L-BFGS run with and without progress gives bit-identical variables and terms."""
    import torch

    from lemo_phys.fit.optim import minimise
    from lemo_phys.utils.progress import OptimProgress

    x1, e1 = _quadratic_problem()
    terms1 = minimise([x1], e1, 15, "plain")
    x2, e2 = _quadratic_problem()
    progress = OptimProgress("test", 15, tty=False)
    terms2 = minimise([x2], e2, 15, "observed", progress=progress, phase="p0")
    assert torch.equal(x1, x2) and terms1 == terms2
    (row,) = progress.rows
    assert row.name == "p0" and 1 <= row.iterations <= 15 and row.evaluations >= row.iterations
    assert row.energy_last < row.energy_first
    assert abs(row.energy_last - terms2["total"]) < 1e-9
    table = progress.table()
    assert "p0" in table and f"{row.iterations}/15" in table and "energy first" in table


def test_progress_logs_periodically_without_a_terminal(caplog) -> None:
    import logging

    from lemo_phys.utils.progress import OptimProgress

    now = [0.0]
    progress = OptimProgress("SynX stage 2", 40, interval_s=10.0, tty=False, clock=lambda: now[0])
    progress.start_phase("window 0", 20)
    with caplog.at_level(logging.INFO, logger="lemo_phys.progress"):
        for it in range(20):
            now[0] += 4.0  # one evaluation every 4 s: a line every 3rd evaluation (>= 10 s apart)
            progress.evaluation(it, 100.0 - it)
    lines = [r.getMessage() for r in caplog.records if r.name == "lemo_phys.progress"]
    assert len(lines) == 6, lines
    assert lines[0].startswith("SynX stage 2: window 0 iteration 2/20, energy 98")
    progress.end_phase(20, 31)
    progress.skip(20)  # a resumed window
    assert progress._done == 40
    assert progress.rows[0].energy_first == 100.0 and progress.rows[0].energy_last == 81.0


def test_progress_bar_on_a_terminal(capsys) -> None:
    from lemo_phys.utils.progress import OptimProgress

    progress = OptimProgress("SynX stage 1", 10, tty=True)
    progress.start_phase("1.0", 10)
    progress.evaluation(3, 12.5)
    progress.close()
    err = capsys.readouterr().err
    assert "SynX stage 1" in err and "1.0 it 3/10 E=12.5" in err
