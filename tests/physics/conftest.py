"""Fixtures of the physics tests."""

from __future__ import annotations

import pytest

from lemo_phys.physics.humanoid import build_humanoid
from lemo_phys.physics.world import build_world


@pytest.fixture(scope="module")
def world(anny_model):
    """``(humanoid, compiled MjModel)``: Anny's mean shape on a floor plane at z = 0."""
    hum = build_humanoid(anny_model, None)
    return hum, build_world(hum, None, floor_z=0.0).compile()
