"""Tests for composing AWS small-house / Poly Haven scenes and for the shipped demo room.

Tests that read ../shared use the ``shared`` fixture (skipped when it is absent); the
parsers and the demo scene are tested without it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from lemo_phys.errors import InputError
from lemo_phys.scene import DEMO_SCENE_PLY, load_demo_scene
from lemo_phys.scene.compose import (
    load_aws_small_house,
    load_polyhaven,
    parse_model_sdf,
    parse_world,
    pose_matrix,
)


def aws_root(shared: Path) -> Path:
    return shared / "data" / "scenes" / "aws_small_house"


# ---------------------------------------------------------------------- parsers (no data)
def test_pose_matrix_follows_sdf_convention() -> None:
    yaw = pose_matrix([1.0, 2.0, 3.0, 0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(yaw[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(yaw[:3, 3], [1, 2, 3])
    # roll then pitch then yaw about fixed axes: R = Rz Ry Rx
    r, p, y = 0.3, -0.2, 0.7
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(pose_matrix([0, 0, 0, r, p, y])[:3, :3], rz @ ry @ rx, atol=1e-12)
    with pytest.raises(InputError, match="6 finite numbers"):
        pose_matrix([0, 0, 0])


def _write_model(models: Path, name: str, body: str) -> Path:
    folder = models / name
    (folder / "meshes").mkdir(parents=True)
    (folder / "model.sdf").write_text(f'<?xml version="1.0"?><sdf version="1.6"><model name="{name}">{body}</model></sdf>')
    return folder / "model.sdf"


def test_model_and_world_parsing(tmp_path: Path) -> None:
    import trimesh

    models = tmp_path / "models"
    sdf = _write_model(
        models,
        "Cube",
        "<link name='l'><pose>0 0 1 0 0 0</pose><collision name='c'><pose>1 0 0 0 0 0</pose>"
        "<geometry><mesh><uri>model://Cube/meshes/c.obj</uri><scale>2 2 2</scale></mesh></geometry></collision>"
        "<visual name='v'><geometry><sphere><radius>0.5</radius></sphere></geometry></visual></link>",
    )
    trimesh.creation.box(extents=(1, 1, 1)).export(models / "Cube" / "meshes" / "c.obj")
    (coll,) = parse_model_sdf(sdf, models, "collision")
    np.testing.assert_allclose(coll.model_from_mesh @ [0.5, 0.5, 0.5, 1], [2.0, 1.0, 2.0, 1.0])
    (vis,) = parse_model_sdf(sdf, models, "visual")
    assert vis.path is None and np.isclose(vis.load().extents.max(), 1.0, atol=1e-3)
    world = tmp_path / "worlds" / "w.world"
    world.parent.mkdir()
    world.write_text(
        "<sdf version='1.6'><world name='default'>"
        "<model name='cube_a'><include><uri>model://Cube</uri></include><pose>1 2 0 0 0 1.5707963</pose></model>"
        "<include><uri>model://Cube</uri><name>cube_b</name><pose>0 0 0 0 0 0</pose></include>"
        "<!-- <model name='gone'><include><uri>model://Cube</uri></include></model> -->"
        "</world></sdf>"
    )
    insts = parse_world(world)
    assert [(i.name, i.model) for i in insts] == [("cube_a", "Cube"), ("cube_b", "Cube")]
    assert insts[0].yaw == pytest.approx(math.pi / 2)


def test_parse_errors_name_the_file(tmp_path: Path) -> None:
    models = tmp_path / "models"
    bad_pose = _write_model(
        models, "Bad", "<link name='l'><collision name='c'><pose>0 0 x</pose><geometry><box><size>1 1 1</size></box></geometry></collision></link>"
    )
    with pytest.raises(InputError, match=r"Bad/model.sdf: <pose> must hold 6 numbers"):
        parse_model_sdf(bad_pose, models)
    missing_mesh = _write_model(
        models, "NoMesh", "<link name='l'><collision name='c'><geometry><mesh><uri>model://NoMesh/meshes/x.dae</uri></mesh></geometry></collision></link>"
    )
    with pytest.raises(InputError, match="NoMesh/model.sdf: mesh 'model://NoMesh/meshes/x.dae' not found"):
        parse_model_sdf(missing_mesh, models)
    broken = tmp_path / "broken.world"
    broken.write_text("<sdf><world>")
    with pytest.raises(InputError, match="broken.world: cannot parse XML"):
        parse_world(broken)
    with pytest.raises(InputError, match="no such world file"):
        load_aws_small_house(tmp_path / "nowhere")


# ---------------------------------------------------------------------- demo scene (no data)
def test_demo_scene_ships_with_the_package() -> None:
    scene = load_demo_scene()
    size = DEMO_SCENE_PLY.stat().st_size + DEMO_SCENE_PLY.with_suffix(".json").stat().st_size
    assert size < 1_500_000
    categories = {o.category for o in scene.objects}
    assert {"sofa", "table", "chair", "floor"} <= categories
    sofa = next(o for o in scene.objects if o.category == "sofa")
    assert sofa.seat is not None and 0.4 < sofa.seat.height < 0.55
    assert len(sofa.seat_parts) == 2  # L-shaped sofa
    np.testing.assert_allclose(sorted(sofa.seat.size), [0.86, 2.2], atol=0.05)
    chairs = [o for o in scene.objects if o.category == "chair"]
    assert all(c.seat is not None and 0.35 < c.seat.height < 0.5 for c in chairs)
    assert scene.floor_z == pytest.approx(0.0, abs=1e-6)
    assert "MIT-0" in scene.source["attribution"]
    assert scene.mesh.vertex_colors is not None
    # everything stands on the floor inside the region
    b = scene.mesh.bounds
    assert b[0, 2] == pytest.approx(-0.2, abs=1e-6) and b[1, 2] < 3.0  # 0.2 m floor slab


# ---------------------------------------------------------------------- AWS small house
@pytest.mark.shared
def test_whole_small_house(shared: Path) -> None:
    insts = parse_world(aws_root(shared) / "worlds" / "small_house.world")
    assert len(insts) == 87  # 89 in the file, 2 commented out
    scene = load_aws_small_house(aws_root(shared))
    assert len(scene.objects) == 87
    np.testing.assert_allclose(scene.mesh.bounds[0, :2], [-9.5, -5.7], atol=0.01)
    np.testing.assert_allclose(scene.mesh.bounds[1], [9.5, 5.7, 3.0], atol=0.01)
    assert scene.floor_z == pytest.approx(0.0, abs=1e-3)
    # COLLADA units differ per file: the door is authored in metres, most models in cm
    door = scene.object("Door_01_001")
    assert 2.1 < door.bbox_max[2] - door.bbox_min[2] < 2.3
    bed = scene.object("Bed_01_001")
    assert bed.category == "bed" and bed.seat is not None and 0.5 < bed.seat.height < 0.7
    ball = scene.object("Ball_01_001")  # a <sphere> geometry, not a mesh
    assert ball.bbox_max[2] - ball.bbox_min[2] == pytest.approx(0.62, abs=0.01)


@pytest.mark.shared
def test_living_room_region(shared: Path) -> None:
    scene = load_aws_small_house(aws_root(shared), rooms="living_room_west", exclude=("HouseWallB_01",))
    labels = {o.label for o in scene.objects}
    assert {"SofaC_01_001", "CoffeeTable_01_001", "ChairD_01_001", "ChairD_01_002", "FloorB_01_001"} <= labels
    assert "TVCabinet_01_001" not in labels  # outside the region
    b = scene.mesh.bounds
    assert b[0, 0] >= -2.3 - 1e-9 and b[1, 0] <= 2.7 + 1e-9 and b[0, 1] >= -3.4 - 1e-9 and b[1, 1] <= 4.6 + 1e-9
    sofa = scene.object("SofaC_01_001")
    assert sofa.seat is not None and 0.45 < sofa.seat.height < 0.52
    chair = scene.object("ChairD_01_002")
    assert chair.seat is not None and chair.seat.height == pytest.approx(0.40, abs=0.03)
    assert chair.yaw == pytest.approx(-3.138741)
    # the floor slab was cut by manifold3d and is still closed
    floor = scene.mesh.select(["FloorB_01_001"]).to_trimesh()
    floor.merge_vertices()
    assert floor.is_watertight
    with pytest.raises(InputError, match="unknown small-house room"):
        load_aws_small_house(aws_root(shared), rooms="attic")
    box = load_aws_small_house(aws_root(shared), rooms=(0.0, -2.5, 2.5, -1.0))
    assert "CoffeeTable_01_001" in {o.label for o in box.objects}


def test_demo_scene_sdf_signs() -> None:
    """Inside the sofa seat and the floor is negative, the free air is positive."""
    from lemo_phys.scene.sdf import build_sdf

    scene = load_demo_scene()
    sdf = build_sdf(scene.mesh, dim=48, normals=False)
    sofa = next(o for o in scene.objects if o.category == "sofa")
    c = sofa.seat.center  # the largest rectangle lies on the seat (not in the L's corner)
    pts = np.array([[c[0], c[1], sofa.seat.height - 0.1], [c[0], c[1], 1.8], [0.0, 1.0, -0.02], [0.0, 1.0, 0.5]])
    d, _ = sdf.query_numpy(pts)
    assert d[0] < 0 and d[1] > 0 and d[2] < 0 and d[3] > 0.3


# ---------------------------------------------------------------------- Poly Haven
@pytest.mark.shared
def test_polyhaven_pieces_on_a_floor(shared: Path) -> None:
    root = shared / "data" / "scenes" / "polyhaven"
    scene = load_polyhaven(
        root,
        ["sofa_03", "wooden_table_02", "painted_wooden_stool", "painted_wooden_stool"],
        [(0.0, 0.0, 0.0), (0.0, 1.4), (1.5, 1.4, math.pi / 2), (-1.5, 1.4)],
    )
    assert scene.mesh.labels == ("floor", "sofa_03", "wooden_table_02", "painted_wooden_stool", "painted_wooden_stool_1")
    sofa = scene.object("sofa_03")
    size = sofa.bbox_max - sofa.bbox_min
    assert size[2] < size[0] and 1.0 < size[2] < 1.2  # Y-up glTF turned z-up (1.12 m back)
    assert sofa.bbox_min[2] == pytest.approx(0.0, abs=1e-6)
    assert sofa.seat is not None and 0.3 < sofa.seat.height < 0.6
    stool = scene.object("painted_wooden_stool")
    assert stool.seat is not None and 0.5 < stool.seat.height < 0.62
    np.testing.assert_allclose((stool.bbox_min[:2] + stool.bbox_max[:2]) / 2, [1.5, 1.4], atol=1e-6)
    assert scene.object("wooden_table_02").seat is None
    floor = scene.object("floor")
    assert floor.bbox_max[2] == 0.0 and (floor.bbox_min[:2] < sofa.bbox_min[:2]).all()
    with pytest.raises(InputError, match="no glTF for Poly Haven asset 'piano'"):
        load_polyhaven(root, ["piano"], [(0, 0)])
    with pytest.raises(InputError, match="2 names but 1 placements"):
        load_polyhaven(root, ["sofa_03", "sofa_03"], [(0, 0)])
