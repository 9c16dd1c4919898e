"""A tiny synthetic walk recording (PROX layout with gt.npz, small calibration) for the fit tests."""

from __future__ import annotations

from pathlib import Path


def tiny_walk_recording(root: Path, model, n_frames: int, rec: str, seed: int) -> Path:
    """Render ``n_frames`` of a 0.8 m/s synthetic walk in the demo room into ``root``; returns
    ``root/recordings/<rec>``."""
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    walk = synthetic_walk(model, n_frames, speed_m_per_s=0.8)
    synthesize_recording(walk, load_demo_scene(), root, rec, seed=seed, calibration=small_calibration(), body_model=model, progress=False)
    return root / "recordings" / rec
