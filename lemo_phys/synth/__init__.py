"""Synthetic PROX-style RGB-D recordings of real mocap in furniture scenes, with ground truth.

PROX is licensed and unavailable, so lemo-phys makes its own recordings in the PROX layout
(see ``docs/prox_format.md``) from ingested mocap clips, with full ground truth
(``docs/synth.md``):

* :mod:`~lemo_phys.synth.placement` -- put a clip in a scene (walk paths, seats, furniture);
* :mod:`~lemo_phys.synth.camera_rig` -- a Kinect pose that sees it, optionally behind furniture;
* :mod:`~lemo_phys.synth.render` -- colour, depth, person mask and point visibility;
* :mod:`~lemo_phys.synth.noise` -- Kinect v2 depth noise/dropouts, OpenPose-like keypoint noise;
* :mod:`~lemo_phys.synth.recording` -- :func:`synthesize_recording` (one recording + ``gt.npz``);
* :mod:`~lemo_phys.synth.suite` -- :func:`synthesize_suite` (the fixed benchmark suite);
* :mod:`~lemo_phys.synth.contact_sheet` -- :func:`contact_sheet_png` (a figure per recording);
* :mod:`~lemo_phys.io.body25` -- BODY_25 keypoints from joints and mesh vertices.

The names below are imported lazily, so ``import lemo_phys.synth`` stays cheap.
"""

from __future__ import annotations

from lemo_phys.utils.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "synthesize_recording": "lemo_phys.synth.recording",
    "plan_recording": "lemo_phys.synth.recording",
    "synthesize_suite": "lemo_phys.synth.suite",
    "SUITE": "lemo_phys.synth.suite",
    "contact_sheet_png": "lemo_phys.synth.contact_sheet",
    "PlacementConfig": "lemo_phys.synth.placement",
    "Placement": "lemo_phys.synth.placement",
    "CameraConfig": "lemo_phys.synth.camera_rig",
    "NoiseConfig": "lemo_phys.synth.noise",
    "RenderConfig": "lemo_phys.synth.render",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
