"""The scene as a signed distance field: its SDF, its floor plane, or the smaller of both.

One :class:`SceneField` serves the fit (:mod:`lemo_phys.fit`) and the physics refinement
(:mod:`lemo_phys.physics.refine`): ``query(points (..., 3) world metres) -> (sdf (...),
normals (..., 3))`` and ``distance(points) -> sdf``, differentiable in the points;
positive outside objects, z-up. With both an SDF and the floor plane the distance is
``min(sdf, z - floor_z)`` and the normal that of the nearer one (the plane's is +z).

The fit queries the scene SDF alone when there is a scene mesh (its floor is part of the
mesh) and the plane alone without one; the refinement takes the minimum of both.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch

from lemo_phys.scene.sdf import SceneSDF

log = logging.getLogger(__name__)


@dataclass
class SceneField:
    """Signed distance (m) to a scene SDF and/or the floor plane ``z = floor_z``.

    Attributes:
        sdf: the scene's signed distance grid, or None (the floor plane alone).
        floor_z: the scene's floor height, metres (world frame).
        floor_plane: whether the plane ``z = floor_z`` is part of the field (always when
            ``sdf`` is None).
    """

    sdf: SceneSDF | None = None
    floor_z: float = 0.0
    floor_plane: bool = True

    def __post_init__(self) -> None:
        if self.sdf is None and not self.floor_plane:
            raise ValueError("a scene field needs a scene SDF or the floor plane")
        self.floor_z = float(self.floor_z)

    def query(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(sdf (...), normals (..., 3))`` of world points ``(..., 3)``, metres."""
        if self.sdf is None:
            sdf = points[..., 2] - self.floor_z
            normals = torch.zeros_like(points)
            normals[..., 2] = 1.0
            return sdf, normals
        sdf, normals = self.sdf.query(points)
        if not self.floor_plane:
            return sdf, normals
        height = points[..., 2] - self.floor_z
        up = torch.zeros_like(normals)
        up[..., 2] = 1.0
        return torch.minimum(sdf, height), torch.where((height < sdf)[..., None], up, normals)

    def distance(self, points: torch.Tensor) -> torch.Tensor:
        """``(...)`` signed distance of world points ``(..., 3)`` (the first output of :meth:`query`)."""
        height = points[..., 2] - self.floor_z if self.floor_plane else None
        if self.sdf is None:
            assert height is not None
            return height
        sdf = self.sdf.distance(points)
        return sdf if height is None else torch.minimum(sdf, height)

    def penetration(self, points: torch.Tensor) -> torch.Tensor:
        """``(T,)`` per frame, the summed penetration depth ``relu(-distance)`` (m) of world points
        ``(T, P, 3)``; differentiable in the points.

        The same values and gradients as ``torch.relu(-self.distance(points)).sum(-1)`` (up to
        the order of the float sum), for less: all points are looked up without gradients, then
        only those inside the scene again with them (outside, the term and its gradient are 0).
        """
        if points.ndim != 3:
            raise ValueError(f"penetration needs points (T, P, 3), got {tuple(points.shape)}")
        if not (points.requires_grad and torch.is_grad_enabled()):
            return torch.relu(-self.distance(points)).sum(-1)
        with torch.no_grad():
            inside = self.distance(points) < 0
        frame, point = inside.nonzero(as_tuple=True)
        depth = torch.relu(-self.distance(points[frame, point]))
        return points.new_zeros(points.shape[0]).index_add(0, frame, depth)


def GroundPlane(floor_z: float = 0.0) -> SceneField:
    """The floor plane ``z = floor_z`` (metres) alone, as a :class:`SceneField`."""
    return SceneField(None, floor_z)


def load_scene_field(scene: str | Path | None, dim: int = 128) -> SceneField:
    """The fit's field of the scene file ``scene`` (opened by :func:`lemo_phys.scene.open_scene`):
    its SDF (``dim^3``, cached under the user cache dir) with the scene's ``floor_z``
    recorded but no separate plane, as the fit has always used it; or the ground plane
    z = 0 with a warning when ``scene`` is None."""
    if scene is None:
        log.warning("no scene mesh given: fitting against the ground plane z = 0 only (no furniture contact or collision)")
        return GroundPlane(0.0)
    from lemo_phys.scene import open_scene

    opened = open_scene(scene)
    return SceneField(opened.sdf(dim), opened.floor_z, floor_plane=False)
