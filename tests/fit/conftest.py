"""Fixtures of the fit tests: a tiny synthetic recording (no external data)."""

from __future__ import annotations

from pathlib import Path

import pytest

N_FRAMES = 16
REC = "SynDemo_s02_01"


@pytest.fixture(scope="module")
def tiny_rec(tmp_path_factory, anny_model) -> Path:
    """A 16-frame synthetic walk in the demo room, PROX layout with gt.npz (small calibration)."""
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    root = tmp_path_factory.mktemp("fit_rec")
    walk = synthetic_walk(anny_model, N_FRAMES, speed_m_per_s=0.8)
    synthesize_recording(walk, load_demo_scene(), root, REC, seed=5, calibration=small_calibration(), body_model=anny_model, progress=False)
    return root / "recordings" / REC
