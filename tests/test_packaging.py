"""The shipped priors reach users who install a built wheel, not only a source checkout."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import lemo_phys.paths as paths

REPO = Path(__file__).resolve().parents[1]


def test_priors_dir_order(tmp_path, monkeypatch):
    monkeypatch.setenv("LEMO_PHYS_PRIORS", str(tmp_path))
    assert paths.find_priors_dir() == tmp_path
    monkeypatch.delenv("LEMO_PHYS_PRIORS")
    assert paths.find_priors_dir() == REPO / "priors"  # the checkout wins when it exists
    # without a checkout, the wheel's data prefix is used
    monkeypatch.setattr(paths, "REPO_DIR", tmp_path / "no-checkout")
    data = tmp_path / "prefix"
    (data / "share" / "lemo-phys" / "priors").mkdir(parents=True)
    monkeypatch.setattr("sysconfig.get_path", lambda name, *a, **k: str(data))
    assert paths.find_priors_dir() == data / "share" / "lemo-phys" / "priors"


@pytest.mark.slow
def test_wheel_ships_every_prior(tmp_path):
    try:
        importlib.import_module("setuptools")
    except ImportError:
        pytest.skip("setuptools is not installed (needed to build the wheel)")
    src = tmp_path / "src"  # build from a copy: setuptools writes build/ and *.egg-info next to the sources
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build")
    for name in ("lemo_phys", "priors"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md", "NOTICE", "LICENSE"):
        if (REPO / name).is_file():
            shutil.copy2(REPO / name, src / name)
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(src)],
        capture_output=True, text=True, cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    (wheel,) = tmp_path.glob("lemo_phys-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    shipped = {n.rsplit("/", 1)[-1] for n in names if "/share/lemo-phys/priors/" in n}
    wanted = {p.name for p in (REPO / "priors").iterdir() if p.suffix in {".npz", ".pt", ".md", ".json", ".png"}}
    assert wanted and wanted <= shipped, sorted(wanted - shipped)
    assert any(n.startswith("lemo_phys/fit/") for n in names)
