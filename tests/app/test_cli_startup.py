"""Start-up of the command line (issue 19 item 6, issue 20 "start-up"): ``--help`` is fast and imports nothing heavy.

``lemo-phys --help`` used to take 3.7-4.2 CPU-s (5 s wall here) because ``cli -> batch -> batch.worker ->
fit.pipeline`` imported torch and roma (and through roma ``torch._dynamo``). Commands import their heavy
modules inside the command; the package ``lemo_phys.app.batch`` exports its names lazily.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

COMMANDS = ["ingest", "body-figure", "synth", "synth-suite", "demo", "train-priors", "fit", "eval", "export-mjcf", "physics", "retarget", "batch"]
HEAVY = ("torch", "roma", "mujoco", "warp", "trimesh", "cv2", "scipy", "ray")
ENV = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}


def _heavy_modules_after(code: str) -> str:
    """Run ``code`` in a fresh interpreter; the :data:`HEAVY` modules it imported, space-separated."""
    code += f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


def test_help_of_every_command_imports_nothing_heavy() -> None:
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from lemo_phys.app.cli import app\n"
        f"for args in [['--help']] + [[c, '--help'] for c in {COMMANDS!r}]:\n"
        "    r = CliRunner().invoke(app, args)\n"
        "    assert r.exit_code == 0, (args, r.output)\n"
    )
    heavy = _heavy_modules_after(code)
    assert heavy == "", f"--help imported {heavy}"


@pytest.mark.parametrize("args", [["--help"], ["physics", "--help"], ["--version"]])
def test_help_is_fast(args: list[str]) -> None:
    """Wall time of the real entry point, best of 3 (generous bound for a loaded CI machine; ~0.35 s here)."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "lemo_phys.app.cli", *args], capture_output=True, text=True, env=ENV, timeout=60)
        best = min(best, time.perf_counter() - t0)
        assert proc.returncode == 0, proc.stderr
    assert best < 2.0, f"lemo-phys {' '.join(args)} took {best:.2f} s"
    if args == ["--version"]:
        assert proc.stdout.startswith("lemo-phys ")


def test_path_mistakes_answer_without_heavy_imports(tmp_path) -> None:
    """A mistyped recording, fit folder or scene is reported before torch, MuJoCo or SciPy load."""
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from lemo_phys.app.cli import app\n"
        f"missing = {str(tmp_path / 'nope')!r}\n"
        f"rec = {str(tmp_path)!r}\n"
        "cases = [(['fit', missing, '--out', missing + '_out'], 'recording folder not found'),\n"
        "         (['fit', rec, '--out', missing + '_out', '--scene', missing + '.ply'], 'scene mesh not found'),\n"
        "         (['eval', missing], 'fit output folder not found'),\n"
        "         (['eval', rec, '--gt', missing], 'recording folder not found')]\n"
        "for args, text in cases:\n"
        "    r = CliRunner().invoke(app, args)\n"
        "    assert r.exit_code == 2 and text in r.output, (args, r.exit_code, r.output)\n"
    )
    heavy = _heavy_modules_after(code)
    assert heavy == "", f"a path mistake imported {heavy}"
