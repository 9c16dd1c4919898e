"""Fixtures of the fit tests: a tiny synthetic recording (no external data)."""

from __future__ import annotations

from pathlib import Path

import pytest

N_FRAMES = 16
REC = "SynDemo_s02_01"


@pytest.fixture(scope="module")
def tiny_rec(tmp_path_factory, anny_model) -> Path:
    """A 16-frame synthetic walk in the demo room, PROX layout with gt.npz (small calibration)."""
    from tests.tiny_recording import tiny_walk_recording

    return tiny_walk_recording(tmp_path_factory.mktemp("fit_rec"), anny_model, N_FRAMES, REC, seed=5)
