"""Shared pytest fixtures.

Tests never write into the repository or ``../shared``: the lemo-phys cache is pointed
at a session-wide folder (``$LEMO_PHYS_TEST_CACHE``, which this file copies into
``$LEMO_PHYS_CACHE``, or else the user cache) so Anny's ~800 MB
first-build cache is made once per machine, not once per test.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from lemo_phys.paths import shared_dir

# CI runs property tests derandomised (the same examples every run) so a landing never
# depends on luck; locally they explore new examples each run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

# ``LEMO_PHYS_TEST_CACHE`` points the tests' lemo-phys cache (lemo_phys.paths.cache_dir) at a
# folder of its own, e.g. one kept between CI runs; unset, the tests use the user cache.
if os.environ.get("LEMO_PHYS_TEST_CACHE"):
    os.environ["LEMO_PHYS_CACHE"] = os.environ["LEMO_PHYS_TEST_CACHE"]


@pytest.fixture(scope="session")
def shared() -> Path:
    """Path to ``../shared``; skips the test when it is absent."""
    path = shared_dir()
    if path is None:
        pytest.skip("../shared is not present (development data only)")
    return path


@pytest.fixture(scope="session")
def anny_model():
    """The default Anny body model (built once per session, cached on disk)."""
    from lemo_phys.body import load_body_model

    return load_body_model("anny")


@pytest.fixture(autouse=True)
def _no_repo_writes(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MPLBACKEND", "Agg")
    os.environ.setdefault("MUJOCO_GL", "egl")
