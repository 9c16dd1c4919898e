"""The scene as the fit sees it: a signed distance field with normals, or a ground plane.

Both answer ``query(points (..., 3) world metres) -> (sdf (...), normals (..., 3))``,
differentiable in the points; positive outside objects, z-up.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch

from lemo_phys.scene.sdf import SceneSDF

log = logging.getLogger(__name__)


@dataclass
class GroundPlane:
    """The floor ``z = floor_z`` (metres) as a signed distance field (no scene mesh given)."""

    floor_z: float = 0.0

    def query(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sdf = points[..., 2] - self.floor_z
        normals = torch.zeros_like(points)
        normals[..., 2] = 1.0
        return sdf, normals


SceneField = SceneSDF | GroundPlane


def load_scene_field(scene: str | Path | None, dim: int = 128) -> SceneField:
    """SDF of the scene mesh at ``scene`` (cached under the user cache dir), or the ground
    plane z = 0 with a warning when ``scene`` is None."""
    if scene is None:
        log.warning("no scene mesh given: fitting against the ground plane z = 0 only (no furniture contact or collision)")
        return GroundPlane(0.0)
    from lemo_phys.scene.mesh import load_scene_mesh
    from lemo_phys.scene.sdf import cached_sdf

    mesh = load_scene_mesh(scene)
    return cached_sdf(mesh, dim=dim)
