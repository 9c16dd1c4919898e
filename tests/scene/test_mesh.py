"""Tests for lemo_phys.scene.mesh and lemo_phys.scene.clip (no external data needed)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from lemo_phys.errors import InputError
from lemo_phys.scene.clip import clip_triangles_halfspace, crop_mesh
from lemo_phys.scene.mesh import Y_UP_TO_Z_UP, SceneMesh, concatenate, load_scene_mesh


def box_mesh(label: str = "box", extents=(1.0, 2.0, 3.0), center=(0.0, 0.0, 0.0)) -> SceneMesh:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(center)
    return SceneMesh(box.vertices, box.faces, np.zeros(len(box.faces), np.int64), (label,))


def two_boxes() -> SceneMesh:
    return concatenate([box_mesh("a"), box_mesh("b", (0.5, 0.5, 0.5), (3.0, 0.0, 0.0))])


# ---------------------------------------------------------------------- SceneMesh basics
def test_bounds_select_concatenate() -> None:
    mesh = two_boxes()
    assert mesh.labels == ("a", "b")
    np.testing.assert_allclose(mesh.bounds, [[-0.5, -1.0, -1.5], [3.25, 1.0, 1.5]])
    b = mesh.select(["b"])
    assert b.labels == ("b",) and b.n_faces == 12 and b.n_vertices == 8
    np.testing.assert_allclose(b.bounds, [[2.75, -0.25, -0.25], [3.25, 0.25, 0.25]])
    both = mesh.select([1, "a"])
    assert both.labels == ("a", "b") and both.n_faces == 24
    merged = concatenate([mesh, box_mesh("a", center=(0, 5, 0))])
    assert merged.labels == ("a", "b")  # same name -> same object
    assert (merged.face_labels == 0).sum() == 24
    with pytest.raises(InputError, match="unknown object label 'c'"):
        mesh.select(["c"])


def test_to_trimesh_keeps_labels_and_order() -> None:
    mesh = two_boxes()
    tm = mesh.to_trimesh()
    np.testing.assert_array_equal(tm.faces, mesh.faces)
    np.testing.assert_array_equal(tm.face_attributes["label"], mesh.face_labels)
    assert tm.metadata["labels"] == ["a", "b"]
    assert tm.is_volume


def test_transformed_flips_faces_for_mirrors() -> None:
    mesh = box_mesh()
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    out = mesh.transformed(mirror)
    assert out.to_trimesh().volume > 0  # still outward oriented


def test_validation_errors() -> None:
    v = np.zeros((3, 3))
    with pytest.raises(InputError, match="NaN"):
        SceneMesh(np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), [[0, 1, 2]], [0], ("x",), source="mem.ply")
    with pytest.raises(InputError, match="mem.ply: face 0 references vertex"):
        SceneMesh(v, [[0, 1, 3]], [0], ("x",), source="mem.ply")
    with pytest.raises(InputError, match="empty"):
        SceneMesh(v, np.zeros((0, 3)), np.zeros(0), ("x",))
    with pytest.raises(InputError, match="label"):
        SceneMesh(v, [[0, 1, 2]], [1], ("x",))


# ---------------------------------------------------------------------- PLY round trip
def test_ply_roundtrip_labels_and_colours(tmp_path: Path) -> None:
    mesh = two_boxes()
    colours = np.tile(np.array([[10, 20, 30, 255]], np.uint8), (mesh.n_vertices, 1))
    mesh = SceneMesh(mesh.vertices, mesh.faces, mesh.face_labels, ("sofa 1", "chair"), colours)
    path = mesh.save_ply(tmp_path / "scene.ply")
    assert not list(tmp_path.glob(".tmp-*"))
    back = load_scene_mesh(path)
    assert back.labels == ("sofa 1", "chair")
    np.testing.assert_array_equal(back.face_labels, mesh.face_labels)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(back.vertex_colors, colours)


def test_plain_ply_gets_file_stem_label_and_up_y(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))  # y is "up" in this file: 2 m tall
    box.export(tmp_path / "scan.ply")
    mesh = load_scene_mesh(tmp_path / "scan.ply")
    assert mesh.labels == ("scan",)
    np.testing.assert_allclose(mesh.extents, [1, 2, 3], atol=1e-6)
    rotated = load_scene_mesh(tmp_path / "scan.ply", up="y", scale=2.0)
    np.testing.assert_allclose(rotated.extents, [2, 6, 4], atol=1e-6)
    assert rotated.to_trimesh().volume > 0


def test_y_up_matrix_is_a_rotation() -> None:
    np.testing.assert_allclose(Y_UP_TO_Z_UP @ Y_UP_TO_Z_UP.T, np.eye(3))
    assert np.isclose(np.linalg.det(Y_UP_TO_Z_UP), 1.0)
    np.testing.assert_allclose(Y_UP_TO_Z_UP @ [1.0, 2.0, 3.0], [1.0, -3.0, 2.0])


# ---------------------------------------------------------------------- scene graphs
def test_glb_nodes_are_labels_and_y_up_is_rotated(tmp_path: Path) -> None:
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=(1, 1, 1)), node_name="table", geom_name="g0")
    lifted = np.eye(4)
    lifted[:3, 3] = [0.0, 2.0, 0.0]  # glTF +y is up
    scene.add_geometry(trimesh.creation.box(extents=(1, 1, 1)), node_name="lamp", geom_name="g1", transform=lifted)
    path = tmp_path / "pieces.glb"
    scene.export(path)
    mesh = load_scene_mesh(path)
    assert set(mesh.labels) == {"table", "lamp"}
    lamp = mesh.select(["lamp"])
    np.testing.assert_allclose(lamp.bounds.mean(axis=0), [0.0, 0.0, 2.0], atol=1e-6)
    assert mesh.select(["table"]).to_trimesh().volume > 0
    as_z = load_scene_mesh(path, up="z")
    np.testing.assert_allclose(as_z.select(["lamp"]).bounds.mean(axis=0), [0.0, 2.0, 0.0], atol=1e-6)


def test_obj_and_single_label_override(tmp_path: Path) -> None:
    trimesh.creation.icosphere().export(tmp_path / "ball.obj")
    mesh = load_scene_mesh(tmp_path / "ball.obj", label="ball")
    assert mesh.labels == ("ball",)
    assert np.isclose(mesh.extents.max(), 2.0, atol=1e-6)


def test_collada_units_and_up_axis_are_applied(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=(100.0, 200.0, 50.0))  # centimetres
    text = trimesh.exchange.dae.export_collada(box).decode()
    assert "<up_axis>Y_UP</up_axis>" in text
    z_up = tmp_path / "sofa_cm.dae"
    z_up.write_text(text.replace("<up_axis>Y_UP</up_axis>", '<unit meter="0.01" name="centimeter"/><up_axis>Z_UP</up_axis>'))
    np.testing.assert_allclose(load_scene_mesh(z_up).extents, [1.0, 2.0, 0.5], atol=1e-6)
    y_up = tmp_path / "sofa_cm_y.dae"
    y_up.write_text(text.replace("<up_axis>Y_UP</up_axis>", '<unit meter="0.01" name="centimeter"/><up_axis>Y_UP</up_axis>'))
    np.testing.assert_allclose(load_scene_mesh(y_up).extents, [1.0, 0.5, 2.0], atol=1e-6)


def test_centimetre_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    trimesh.creation.box(extents=(500.0, 400.0, 250.0)).export(tmp_path / "room_cm.ply")
    with caplog.at_level(logging.WARNING, logger="lemo_phys.scene.mesh"):
        load_scene_mesh(tmp_path / "room_cm.ply")
    assert "room_cm.ply" in caplog.text and "centimetres" in caplog.text and "scale=0.01" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="lemo_phys.scene.mesh"):
        load_scene_mesh(tmp_path / "room_cm.ply", scale=0.01)
    assert "centimetres" not in caplog.text


# ---------------------------------------------------------------------- bad files
def _ascii_ply(path: Path, vertices: list[str], faces: list[str]) -> Path:
    header = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(vertices)}",
        "property float x",
        "property float y",
        "property float z",
        f"element face {len(faces)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    path.write_text("\n".join(header + vertices + faces) + "\n")
    return path


@pytest.mark.parametrize(
    ("name", "make", "message"),
    [
        ("missing.ply", None, "no such mesh file"),
        ("garbage.ply", lambda p: p.write_bytes(b"\x00\x01 not a ply"), "not a PLY|cannot read"),
        ("garbage.glb", lambda p: p.write_bytes(b"glTF nonsense"), "cannot read mesh"),
        ("broken.dae", lambda p: p.write_text("<COLLADA><oops"), "cannot read mesh"),
        ("points.ply", lambda p: _ascii_ply(p, ["0 0 0", "1 0 0", "0 1 0"], []), "no triangle faces"),
        ("empty.obj", lambda p: p.write_text("# nothing\n"), "no triangle meshes|cannot read"),
        ("nan.ply", lambda p: _ascii_ply(p, ["0 0 0", "1 0 0", "nan 1 0"], ["3 0 1 2"]), "NaN"),
        ("index.ply", lambda p: _ascii_ply(p, ["0 0 0", "1 0 0", "0 1 0"], ["3 0 1 7"]), "references vertex|cannot read"),
        ("scene.stl", lambda p: p.write_text("solid x\nendsolid x\n"), "unsupported mesh format"),
    ],
)
def test_bad_files_raise_input_error_naming_the_file(tmp_path: Path, name: str, make, message: str) -> None:
    path = tmp_path / name
    if make is not None:
        make(path)
    with pytest.raises(InputError, match=message) as info:
        load_scene_mesh(path)
    assert name in str(info.value)


def test_bad_arguments(tmp_path: Path) -> None:
    path = box_mesh().save_ply(tmp_path / "b.ply")
    with pytest.raises(InputError, match="scale"):
        load_scene_mesh(path, scale=0.0)
    with pytest.raises(InputError, match="up must be"):
        load_scene_mesh(path, up="x")  # type: ignore[arg-type]


# ---------------------------------------------------------------------- cropping
def test_crop_keeps_closed_parts_closed() -> None:
    mesh = two_boxes()
    cut = crop_mesh(mesh, np.array([-np.inf, -np.inf, -np.inf]), np.array([0.0, np.inf, np.inf]))
    assert cut.labels == ("a",)  # box b lies outside
    tm = cut.to_trimesh()
    tm.merge_vertices()
    assert tm.is_watertight
    assert np.isclose(tm.volume, 0.5 * 1 * 2 * 3)
    np.testing.assert_allclose(cut.bounds, [[-0.5, -1.0, -1.5], [0.0, 1.0, 1.5]], atol=1e-9)


def test_crop_open_parts_are_sliced(caplog: pytest.LogCaptureFixture) -> None:
    sheet = trimesh.creation.box(extents=(2.0, 2.0, 1.0))
    keep = sheet.face_normals[:, 2] > 0.5  # only the top face: an open sheet
    mesh = SceneMesh(sheet.vertices, sheet.faces[keep], np.zeros(int(keep.sum())), ("floor",))
    with caplog.at_level(logging.WARNING, logger="lemo_phys.scene.clip"):
        cut = crop_mesh(mesh, np.array([0.0, -np.inf, -np.inf]), np.array([np.inf, 0.5, np.inf]))
    assert "not closed" in caplog.text
    area = cut.to_trimesh().area
    assert np.isclose(area, 1.0 * 1.5)
    with pytest.raises(InputError, match="contains no geometry"):
        crop_mesh(mesh, np.array([5.0, 5, 5]), np.array([6.0, 6, 6]))


@settings(max_examples=30, deadline=None)
@given(
    normal=st.tuples(*[st.floats(-1, 1) for _ in range(3)]).filter(lambda n: np.linalg.norm(n) > 0.1),
    offset=st.floats(-0.4, 0.4),
)
def test_halfspace_clip_area_matches_exact_cut(normal, offset) -> None:
    """Clipping a unit square's triangles keeps exactly the area on the positive side."""
    normal = np.asarray(normal) / np.linalg.norm(normal)
    square = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    tri = square.triangles
    kept = clip_triangles_halfspace(tri, normal, offset)
    assert (kept @ normal >= offset - 1e-9).all()
    # compare with dense sampling of the surface
    pts, face = trimesh.sample.sample_surface_even(square, 20000, seed=1)
    frac = np.mean(pts @ normal >= offset)
    area = trimesh.triangles.area(kept).sum() if len(kept) else 0.0
    assert abs(area - frac * square.area) < 0.08
