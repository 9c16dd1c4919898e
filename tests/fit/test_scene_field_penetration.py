"""SceneField.penetration (E_coll's surface sum): the same values and gradients as the
reference ``relu(-distance).sum(-1)`` over all points."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from lemo_phys.fit.scene_field import GroundPlane, SceneField
from lemo_phys.scene.mesh import SceneMesh
from lemo_phys.scene.sdf import build_sdf


def _box_field() -> SceneField:
    """A 1.0 x 0.6 x 0.4 m box centred on the origin."""
    tm = trimesh.creation.box(extents=(1.0, 0.6, 0.4))
    mesh = SceneMesh(tm.vertices, tm.faces, np.zeros(len(tm.faces)), ("box",))
    return SceneField(build_sdf(mesh, dim=32, padding=0.25), floor_plane=False)


def _reference(field: SceneField, points: torch.Tensor) -> torch.Tensor:
    return torch.relu(-field.distance(points)).sum(-1)


@pytest.mark.parametrize("which", ["box", "box+floor", "floor"])
def test_penetration_matches_reference(which: str) -> None:
    field = _box_field() if which != "floor" else GroundPlane(0.0)
    if which == "box+floor":
        field = SceneField(field.sdf, floor_z=-0.1, floor_plane=True)
    g = torch.Generator().manual_seed(3)
    points = (torch.rand(5, 400, 3, generator=g) - 0.5) * torch.tensor([1.6, 1.0, 0.8])
    points[3] += 5.0  # a frame far outside: nothing penetrates
    inside = (field.distance(points) < 0).sum()
    assert 100 < int(inside) < 5 * 400 - 100  # both kinds of points present
    a = points.clone().requires_grad_(True)
    b = points.clone().requires_grad_(True)
    got, want = field.penetration(a), _reference(field, b)
    assert got.shape == (5,) and float(got[3].detach()) == 0.0
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)
    w = torch.arange(1.0, 6.0)
    (got * w).sum().backward()
    (want * w).sum().backward()
    assert torch.equal(a.grad, b.grad)  # per point: the same look-up, or exactly 0 outside
    assert a.grad.abs().sum() > 0
    with torch.no_grad():  # the no-gradient path is the reference itself
        assert torch.equal(field.penetration(points), _reference(field, points))
