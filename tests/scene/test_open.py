"""One scene opener (issue 17 item 3): :func:`lemo_phys.scene.open_scene`, and the one
SDF-plus-floor field (:class:`lemo_phys.fit.scene_field.SceneField`) of the fit and the refinement.

The same scene file gives the same floor height to the fit, the physics export and the
retargeting world: the sidecar's ``floor_z`` when there is one, else z = 0.
World frame z-up, metres.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch

from lemo_phys.errors import InputError
from lemo_phys.scene import Scene, concatenate, open_scene
from lemo_phys.scene.primitives import floor_slab, solid_to_mesh

FLOOR_Z = 0.3


def _mesh(floor_z: float):
    """A 2 m x 2 m floor slab with its top at ``floor_z`` and a box on it."""
    import manifold3d

    box = manifold3d.Manifold.cube((0.4, 0.4, 0.5)).translate((0.2, 0.2, floor_z))
    return concatenate([floor_slab((-1.0, -1.0), (1.0, 1.0), floor_z=floor_z), solid_to_mesh(box, "box")])


@pytest.fixture(scope="module")
def scene_files(tmp_path_factory) -> dict[str, Path]:
    """``with_sidecar``: a lemo-phys scene (PLY + JSON, floor at :data:`FLOOR_Z`);
    ``plain``: the same kind of room as a bare PLY (floor at z = 0, no JSON)."""
    tmp = tmp_path_factory.mktemp("open_scene")
    ply, _ = Scene(_mesh(FLOOR_Z), [], FLOOR_Z, "raised").save(tmp / "raised.ply")
    plain = tmp / "plain.ply"
    _mesh(0.0).save_ply(plain)
    return {"with_sidecar": ply, "plain": plain}


def test_open_scene_with_and_without_sidecar(scene_files, caplog) -> None:
    s = open_scene(scene_files["with_sidecar"])
    assert s.floor_z == pytest.approx(FLOOR_Z) and s.name == "raised" and s.mesh.labels == ("floor", "box")
    with caplog.at_level(logging.INFO, logger="lemo_phys.scene.scene"):
        p = open_scene(scene_files["plain"])
    assert p.floor_z == 0.0 and p.objects == [] and p.name == "plain"
    assert "floor is taken as z = 0" in caplog.text


def test_open_scene_floor_far_from_zero_warns(tmp_path, caplog) -> None:
    path = tmp_path / "high.ply"
    _mesh(2.0).save_ply(path)
    with caplog.at_level(logging.WARNING):
        assert open_scene(path).floor_z == 0.0
    assert "spans z = 1.90 .. 2.50 m" in caplog.text


def test_open_scene_foreign_json_is_ignored(tmp_path, caplog) -> None:
    path = tmp_path / "room.ply"
    _mesh(0.0).save_ply(path)
    (tmp_path / "room.json").write_text(json.dumps({"min": [0, 0, 0], "max": [1, 1, 1], "dim": 8}))
    with caplog.at_level(logging.WARNING):
        assert open_scene(path).floor_z == 0.0
    assert "not a 'lemo-phys scene' sidecar; ignored" in caplog.text
    (tmp_path / "room.json").write_text("{not json")
    with pytest.raises(InputError, match="room.json: cannot read scene metadata"):
        open_scene(path)


def test_open_scene_sidecar_of_another_mesh_format(tmp_path) -> None:
    """An OBJ with a lemo-phys sidecar beside it: the sidecar's floor height."""
    obj = tmp_path / "room.obj"
    _mesh(FLOOR_Z).to_trimesh().export(obj)
    Scene(_mesh(FLOOR_Z), [], FLOOR_Z, "room").save(tmp_path / "room.ply")
    (tmp_path / "room.ply").unlink()
    assert open_scene(obj).floor_z == pytest.approx(FLOOR_Z)


def test_open_scene_unit_check(tmp_path) -> None:
    mm = tmp_path / "mm.ply"
    _mesh(0.0).transformed(np.diag([1000.0, 1000.0, 1000.0, 1.0])).save_ply(mm)
    with pytest.raises(InputError, match=r"mm\.ply: the scene is 2000 m across .* likely in millimetres"):
        open_scene(mm)
    np.testing.assert_allclose(open_scene(mm, scale=0.001).mesh.extents, [2.0, 2.0, 0.6], atol=1e-9)
    with pytest.raises(InputError, match="no.such.ply: scene file not found"):
        open_scene(tmp_path / "no_such.ply")


@pytest.mark.parametrize("which", ["with_sidecar", "plain"])
def test_fit_physics_retarget_see_the_same_floor(which, scene_files, anny_model, tmp_path) -> None:
    """fit (its scene field), physics (export-mjcf's floor plane) and retarget (its world)."""
    from lemo_phys.fit.scene_field import load_scene_field
    from lemo_phys.io.amass import write_motion_npz
    from lemo_phys.physics.world import export_mjcf
    from lemo_phys.retarget.robots import load_robot
    from lemo_phys.retarget.world import build_world
    from lemo_phys.synth.motion import synthetic_walk

    path = scene_files[which]
    expected = FLOOR_Z if which == "with_sidecar" else 0.0
    assert load_scene_field(path, dim=32).floor_z == pytest.approx(expected)
    walk = synthetic_walk(anny_model, n_frames=4)
    walk = dataclasses.replace(walk, trans=walk.trans + [0.0, 0.0, expected], joints=None, markers=None)
    res = export_mjcf(write_motion_npz(tmp_path / "walk.npz", walk), tmp_path / "export", path)
    floor = ET.parse(res["scene_xml"]).getroot().find(".//geom[@name='floor']")
    assert float(floor.get("pos", "0 0 0").split()[2]) == pytest.approx(expected)
    assert build_world(load_robot("cmu_humanoid"), path).floor_z == pytest.approx(expected)


# ---------------------------------------------------------------------- SDF plus floor
def _points() -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    return (torch.rand(4, 50, 3, generator=g, dtype=torch.float32) * torch.tensor([3.0, 3.0, 1.5]) - torch.tensor([1.5, 1.5, 0.2]))


def test_fit_field_is_the_scene_sdf_and_refine_field_its_min_with_the_floor(scene_files) -> None:
    """Numbers identical to what the fit (the SDF alone) and the refinement (min with the
    plane) computed before there was one field."""
    from lemo_phys.fit.scene_field import GroundPlane, SceneField, load_scene_field
    from lemo_phys.physics.refine import RefineConfig, scene_distance
    from lemo_phys.scene.sdf import cached_sdf

    path = scene_files["with_sidecar"]
    scene = open_scene(path)
    sdf = cached_sdf(scene.mesh, dim=32)
    p = _points()
    d_sdf, n_sdf = sdf.query(p)

    fit_field = load_scene_field(path, dim=32)
    d, n = fit_field.query(p)
    assert torch.equal(d, d_sdf) and torch.equal(n, n_sdf)

    cfg = RefineConfig(sdf_dim=32, floor_z=FLOOR_Z)
    h = p[..., 2] - FLOOR_Z
    for source in (scene, scene.mesh, sdf):
        assert torch.equal(scene_distance(source, cfg).distance(p), torch.minimum(d_sdf, h))
    assert torch.equal(scene_distance(None, cfg).distance(p), h)
    assert torch.equal(scene_distance(sdf, RefineConfig(sdf_dim=32, floor_z=None)).distance(p), d_sdf)
    with pytest.raises(InputError, match="needs a scene"):
        scene_distance(None, RefineConfig(floor_z=None))

    both = SceneField(sdf, FLOOR_Z)
    d_b, n_b = both.query(p)
    assert torch.equal(d_b, both.distance(p)) and torch.equal(d_b, torch.minimum(d_sdf, h))
    below = h < d_sdf
    assert torch.equal(n_b[below], torch.tensor([0.0, 0.0, 1.0]).expand_as(n_b[below])) and torch.equal(n_b[~below], n_sdf[~below])

    d_g, n_g = GroundPlane(0.25).query(p)
    assert torch.equal(d_g, p[..., 2] - 0.25) and torch.equal(n_g, torch.tensor([0.0, 0.0, 1.0]).expand_as(p))


def test_scene_sdf_is_built_once(scene_files) -> None:
    scene = open_scene(scene_files["plain"])
    assert scene.sdf(32) is scene.sdf(32)


def test_concavity_threshold_is_one_constant() -> None:
    import inspect

    from lemo_phys.physics import CONCAVITY_THRESHOLD
    from lemo_phys.physics.human import PipelineConfig
    from lemo_phys.physics.scene import decompose_scene
    from lemo_phys.physics.world import export_mjcf
    from lemo_phys.retarget.world import build_world

    assert CONCAVITY_THRESHOLD == 0.05
    for fn in (decompose_scene, export_mjcf, build_world):
        assert inspect.signature(fn).parameters["threshold"].default is CONCAVITY_THRESHOLD
    assert PipelineConfig().decompose_threshold is CONCAVITY_THRESHOLD
