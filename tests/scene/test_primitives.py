"""Tests for the seeded primitive rooms and the Scene container (no external data)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from lemo_phys.errors import InputError
from lemo_phys.scene import load_scene
from lemo_phys.scene.primitives import FURNITURE_KINDS, floor_slab, make_room
from lemo_phys.scene.scene import SeatRegion, category_of, estimate_seat, estimate_seats

ALL = ("sofa", "table", "chair", "stool", "bed")


def _label_trimesh(scene, label):
    tm = scene.mesh.select([label]).to_trimesh()
    tm.merge_vertices()
    return tm


def test_room_is_deterministic_and_seed_dependent() -> None:
    a = make_room(3)
    b = make_room(3)
    c = make_room(4)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
    assert a.mesh.vertices.shape != c.mesh.vertices.shape or not np.allclose(a.mesh.vertices, c.mesh.vertices)


def test_room_layout_and_labels() -> None:
    scene = make_room(0, size=(6.0, 5.0), furniture=ALL)
    assert scene.mesh.labels[:5] == ("floor", "wall_south", "wall_north", "wall_west", "wall_east")
    assert [o.label for o in scene.objects][5:] == ["sofa_0", "table_0", "chair_0", "stool_0", "bed_0"]
    assert scene.floor_z == 0.0
    floor = scene.object("floor")
    assert floor.bbox_max[2] == 0.0 and floor.bbox_min[2] < 0.0
    for obj in scene.objects:
        tm = _label_trimesh(scene, obj.label)
        assert tm.is_watertight and tm.volume > 0, obj.label
        np.testing.assert_allclose(tm.bounds, [obj.bbox_min, obj.bbox_max], atol=1e-9)
    with pytest.raises(InputError, match="no object 'piano'"):
        scene.object("piano")


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), kinds=st.lists(st.sampled_from(FURNITURE_KINDS), min_size=1, max_size=4))
def test_furniture_does_not_overlap_and_stays_inside(seed: int, kinds: list[str]) -> None:
    scene = make_room(seed, size=(7.0, 6.0), furniture=kinds, clearance=0.2)
    pieces = scene.objects[5:]
    assert len(pieces) == len(kinds)
    for i, a in enumerate(pieces):
        assert (a.bbox_min[:2] >= np.array([-3.5, -3.0]) + 0.1 - 1e-9).all(), a.label  # half clearance to walls
        assert (a.bbox_max[:2] <= np.array([3.5, 3.0]) - 0.1 + 1e-9).all(), a.label
        assert a.bbox_min[2] >= -1e-9
        for b in pieces[i + 1 :]:
            gap = np.maximum(b.bbox_min[:2] - a.bbox_max[:2], a.bbox_min[:2] - b.bbox_max[:2]).max()
            assert gap >= 0.2 - 1e-9, (a.label, b.label)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(("sofa", "chair", "stool", "bed")))
@example(seed=6665, kind="stool")
def test_geometric_seat_estimate_matches_construction(seed: int, kind: str) -> None:
    scene = make_room(seed, furniture=(kind,))
    obj = scene.object(f"{kind}_0")
    assert obj.sittable and obj.seat is not None
    faces = scene.mesh.faces[scene.mesh.face_labels == scene.mesh.label_id(obj.label)]
    est = estimate_seat(scene.mesh.vertices, faces, floor_z=0.0, yaw=obj.yaw)
    assert est is not None
    assert abs(est.height - obj.seat.height) < 1e-6
    # the estimate is rasterised on 2 cm cells (and a stool's disc is a 24-gon)
    np.testing.assert_allclose(est.center, obj.seat.center, atol=0.025)
    if kind == "stool":
        # a rectangle inside the round seat may be longer than the inscribed square on one
        # side (seed 6665); it can never be larger in area than the disc
        assert float(np.prod(est.size)) <= obj.seat_area + 1e-9
        np.testing.assert_allclose(np.prod(est.size), np.prod(obj.seat.size), rtol=0.25)
    else:
        np.testing.assert_allclose(est.size, obj.seat.size, atol=0.045)
        assert (est.size <= obj.seat.size + 0.005).all()  # never larger than the true seat
    assert obj.seat_parts == [obj.seat] and obj.seat_area >= obj.seat.area - 1e-9
    assert 0.35 < obj.seat.height < 0.7
    # the rectangle lies over the object and the seat corners sit at the seat height
    corners = obj.seat.corners()
    assert (corners[:, :2] >= obj.bbox_min[:2] - 1e-6).all() and (corners[:, :2] <= obj.bbox_max[:2] + 1e-6).all()
    np.testing.assert_allclose(corners[:, 2], obj.seat.height)


def test_tables_have_no_seat() -> None:
    scene = make_room(1, furniture=("table",))
    assert scene.object("table_0").seat is None and not scene.object("table_0").sittable
    assert scene.sittable_objects() == []


def test_l_shaped_seat_gives_two_rectangles() -> None:
    import manifold3d

    from lemo_phys.scene.primitives import solid_to_mesh

    base = manifold3d.Manifold.cube((2.0, 0.8, 0.45)) + manifold3d.Manifold.cube((0.8, 2.0, 0.45))
    mesh = solid_to_mesh(base, "l_sofa")
    parts, area = estimate_seats(mesh.vertices, mesh.faces)
    assert len(parts) == 2 and area == pytest.approx(2.0 * 0.8 + 0.8 * 1.2)
    assert all(p.height == pytest.approx(0.45) for p in parts)
    np.testing.assert_allclose(sorted(parts[0].size), [0.8, 2.0], atol=0.02)
    np.testing.assert_allclose(sorted(parts[1].size), [0.8, 1.2], atol=0.03)
    corner = np.array([[1.5, 1.5]])  # the empty corner of the L
    assert not any(p.contains(corner)[0] for p in parts)


def test_seat_region_geometry() -> None:
    seat = SeatRegion(0.45, [1.0, 2.0], [0.4, 0.2], yaw=math.pi / 2)
    corners = seat.corners()
    np.testing.assert_allclose(corners[:, :2].min(axis=0), [0.9, 1.8], atol=1e-12)
    np.testing.assert_allclose(corners[:, :2].max(axis=0), [1.1, 2.2], atol=1e-12)
    inside = seat.contains(np.array([[1.0, 2.15], [1.15, 2.0], [1.0, 2.0]]))
    np.testing.assert_array_equal(inside, [True, False, True])
    assert not seat.contains(np.array([[1.0, 2.15]]), margin=0.1)[0]
    assert SeatRegion.from_json(seat.to_json()).to_json() == seat.to_json()


def test_category_names() -> None:
    assert category_of("SofaC_01_001") == "sofa"
    assert category_of("aws_robomaker_residential_ChairD_01") == "chair"
    assert category_of("painted_wooden_stool") == "stool"
    assert category_of("Bed_01_001") == "bed"
    assert category_of("KitchenTable_01") == "table"
    assert category_of("NightStand_01") == "cabinet"
    assert category_of("Tablet_01_001") == "other"
    assert category_of("DeskPortraitA_02") == "decor"


def test_bad_requests() -> None:
    with pytest.raises(InputError, match="unknown furniture kind 'piano'"):
        make_room(0, furniture=("piano",))
    with pytest.raises(InputError, match="could not place"):
        make_room(0, size=(1.5, 1.5), furniture=("bed", "sofa"))
    with pytest.raises(InputError, match="room size"):
        make_room(0, size=(0.2, 3.0))


def test_scene_save_load_roundtrip(tmp_path: Path) -> None:
    scene = make_room(5, furniture=("sofa", "chair"))
    ply, meta = scene.save(tmp_path / "room.ply")
    assert ply.is_file() and meta.is_file()
    back = load_scene(ply)
    assert back.name == scene.name and back.mesh.labels == scene.mesh.labels
    assert [o.to_json() for o in back.objects] == [o.to_json() for o in scene.objects]
    np.testing.assert_allclose(back.mesh.vertices, scene.mesh.vertices, atol=1e-5)
    meta.unlink()
    with pytest.raises(InputError, match="room.json: scene metadata file is missing"):
        load_scene(ply)


def test_floor_slab() -> None:
    slab = floor_slab((-1, -2), (1, 2), thickness=0.05, floor_z=0.3)
    np.testing.assert_allclose(slab.bounds, [[-1, -2, 0.25], [1, 2, 0.3]])
    assert slab.to_trimesh().is_volume
