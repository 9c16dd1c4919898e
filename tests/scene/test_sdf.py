"""Tests for lemo_phys.scene.sdf: distances, signs, lookup, PROX files and the cache."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from lemo_phys.errors import InputError
from lemo_phys.scene.mesh import SceneMesh, concatenate
from lemo_phys.scene.primitives import make_room
from lemo_phys.scene.sdf import (
    SceneSDF,
    build_sdf,
    cached_sdf,
    load_prox,
    point_triangle_distance,
)


# ---------------------------------------------------------------------- helpers
def box(extents, transform=None, label="box") -> SceneMesh:
    tm = trimesh.creation.box(extents=extents)
    if transform is not None:
        tm.apply_transform(transform)
    return SceneMesh(tm.vertices, tm.faces, np.zeros(len(tm.faces)), (label,))


def box_sdf(points: np.ndarray, half: np.ndarray, world_from_box: np.ndarray | None = None) -> np.ndarray:
    """Analytic signed distance to a box of half sizes ``half`` (metres)."""
    if world_from_box is not None:
        points = (points - world_from_box[:3, 3]) @ world_from_box[:3, :3]
    q = np.abs(points) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def brute_distance(points: np.ndarray, mesh: SceneMesh) -> np.ndarray:
    tri = mesh.triangles
    best = np.full(len(points), np.inf)
    for t in tri:
        tt = np.broadcast_to(t, (len(points), 3, 3))
        best = np.minimum(best, point_triangle_distance(points, tt[:, 0], tt[:, 1], tt[:, 2]))
    return best


def random_pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.eye(4)
    out[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    out[:3, 3] = rng.uniform(-0.3, 0.3, 3)
    return out


@pytest.fixture(scope="module")
def box_grid() -> tuple[SceneSDF, np.ndarray]:
    """An axis-aligned 1.0 x 0.6 x 0.4 box on an anisotropic 40^3 grid."""
    half = np.array([0.5, 0.3, 0.2])
    return build_sdf(box(2 * half), dim=40, padding=0.25), half


# ---------------------------------------------------------------------- kernel
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_point_triangle_distance_matches_dense_sampling(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b, c = rng.normal(size=(3, 3))
    if np.linalg.norm(np.cross(b - a, c - a)) < 1e-3:
        return
    p = rng.normal(size=(50, 3)) * 2.0
    d = point_triangle_distance(p, *(np.broadcast_to(x, (50, 3)) for x in (a, b, c)))
    uv = rng.uniform(size=(20000, 2))
    flip = uv.sum(axis=1) > 1
    uv[flip] = 1 - uv[flip]
    edge_t = np.linspace(0.0, 1.0, 2001)[:, None]
    samples = np.concatenate(
        [a + uv[:, :1] * (b - a) + uv[:, 1:] * (c - a), a + edge_t * (b - a), b + edge_t * (c - b), c + edge_t * (a - c)]
    )
    sampled = np.linalg.norm(p[:, None] - samples[None], axis=-1).min(axis=1)
    assert (d <= sampled + 1e-9).all()  # exact distance is a lower bound of any sample
    assert np.allclose(d, sampled, atol=0.05)


# ---------------------------------------------------------------------- distances
def test_box_grid_is_exact_at_nodes(box_grid) -> None:
    sdf, half = box_grid
    assert sdf.grid.shape == (40, 40, 40) and sdf.grid.dtype == np.float32
    assert not np.allclose(sdf.spacing, sdf.spacing[0])  # anisotropic on purpose
    nodes = np.stack(np.meshgrid(*[sdf.node_positions(i) for i in range(3)], indexing="ij"), axis=-1)
    ref = box_sdf(nodes, half)
    np.testing.assert_allclose(sdf.grid, ref, atol=2e-6)
    assert sdf.info["far_error_bound_m"] == pytest.approx(np.sqrt(3) * sdf.spacing.max())


@settings(max_examples=12, deadline=None)
@given(
    extents=st.tuples(*[st.floats(0.2, 1.2) for _ in range(3)]),
    seed=st.integers(0, 10_000),
)
def test_rotated_box_sdf_within_grid_error(extents, seed: int) -> None:
    """Random rotated boxes: trilinear lookup vs the analytic SDF within the grid error."""
    half = np.asarray(extents) / 2
    pose = random_pose(seed)
    sdf = build_sdf(box(2 * half, pose), dim=32, padding=0.2, normals=False)
    nodes = np.stack(np.meshgrid(*[sdf.node_positions(i) for i in range(3)], indexing="ij"), axis=-1)
    ref_nodes = box_sdf(nodes.reshape(-1, 3), half, pose).reshape(sdf.grid.shape)
    node_err = np.abs(sdf.grid - ref_nodes)
    assert node_err.max() <= sdf.info["far_error_bound_m"]
    assert np.percentile(node_err, 99) < 1e-5  # exact in the band, near exact beyond
    rng = np.random.default_rng(seed)
    pts = rng.uniform(sdf.min, sdf.max, size=(2000, 3))
    values, _ = sdf.query_numpy(pts)
    # trilinear interpolation of a 1-Lipschitz function: error <= half the cell diagonal
    bound = 0.5 * np.linalg.norm(sdf.spacing) + node_err.max() + 1e-6
    assert np.abs(values - box_sdf(pts, half, pose)).max() <= bound


def test_far_field_matches_brute_force_in_a_room() -> None:
    scene = make_room(2, size=(3.0, 2.5), furniture=("sofa", "chair"))
    sdf = build_sdf(scene.mesh, dim=36, normals=False)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, sdf.dim, size=(1500, 3))
    pts = sdf.min + idx * sdf.spacing
    exact = brute_distance(pts, scene.mesh)
    got = np.abs(sdf.grid[idx[:, 0], idx[:, 1], idx[:, 2]])
    err = got - exact
    assert err.min() > -1e-5  # never below the true distance (float32 rounding aside)
    assert err.max() <= sdf.info["far_error_bound_m"]
    assert np.mean(err > 1e-3) < 0.01


# ---------------------------------------------------------------------- signs
@settings(max_examples=12, deadline=None)
@given(extents=st.tuples(*[st.floats(0.3, 1.0) for _ in range(3)]), seed=st.integers(0, 10_000))
def test_sign_is_correct_well_inside_and_outside(extents, seed: int) -> None:
    half = np.asarray(extents) / 2
    pose = random_pose(seed)
    mesh = box(2 * half, pose)
    for method in ("winding", "parity"):
        sdf = build_sdf(mesh, dim=28, padding=0.3, sign_method=method, normals=False)
        nodes = np.stack(np.meshgrid(*[sdf.node_positions(i) for i in range(3)], indexing="ij"), axis=-1)
        ref = box_sdf(nodes.reshape(-1, 3), half, pose).reshape(sdf.grid.shape)
        clear = np.abs(ref) > 1e-3
        np.testing.assert_array_equal(sdf.grid[clear] < 0, ref[clear] < 0)


def test_open_box_with_a_missing_face() -> None:
    tm = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    keep = tm.face_normals[:, 2] < 0.5  # drop the top face: an open box
    mesh = SceneMesh(tm.vertices, tm.faces[keep], np.zeros(int(keep.sum())), ("open box",))
    assert not mesh.to_trimesh().is_watertight
    for method in ("winding", "parity"):
        sdf = build_sdf(mesh, dim=32, padding=0.3, sign_method=method)
        inside = np.array([[0.0, 0.0, 0.0], [0.3, -0.3, 0.35], [-0.2, 0.1, -0.4]])
        outside = np.array([[0.0, 0.0, 0.8], [0.9, 0.0, 0.0], [0.0, 0.0, -0.7]])
        d_in, _ = sdf.query_numpy(inside)
        d_out, _ = sdf.query_numpy(outside)
        assert (d_in < 0).all(), (method, d_in)
        assert (d_out > 0).all(), (method, d_out)


def test_open_bottom_sofa_and_overlapping_parts() -> None:
    """A primitive sofa without its bottom faces, overlapping a box: still inside."""
    scene = make_room(7, furniture=("sofa",), walls=False)
    sofa = scene.mesh.select(["sofa_0"])
    obj = scene.object("sofa_0")
    tri = sofa.triangles
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    bottom = (normals[:, 2] < 0) & (np.abs(tri[:, :, 2]).max(axis=1) < 1e-9)
    assert bottom.any()
    open_sofa = SceneMesh(sofa.vertices, sofa.faces[~bottom], sofa.face_labels[~bottom], sofa.labels)
    centre = (obj.bbox_min + obj.bbox_max) / 2
    cushion_tf = np.eye(4)
    cushion_tf[:3, 3] = [*obj.seat.center, obj.seat.height]
    cushion = box([0.6, 0.3, 0.2], cushion_tf, "cushion")  # half sunk into the seat
    mesh = concatenate([open_sofa, cushion])
    seat_inside = np.array([[*obj.seat.center, obj.seat.height - 0.05]])  # in sofa and cushion
    seat_base = np.array([[*obj.seat.center, 0.1]])
    above = np.array([[*obj.seat.center, obj.seat.height + 0.2]])
    beside = centre + np.array([0.0, 0.0, 2.0])
    winding = build_sdf(mesh, dim=40, sign_method="winding")
    d, _ = winding.query_numpy(np.concatenate([seat_inside, seat_base, above, beside[None]]))
    assert d[0] < 0 and d[1] < 0 and d[2] > 0 and d[3] > 0
    parity = build_sdf(mesh, dim=40, sign_method="parity")
    assert parity.query_numpy(seat_inside)[0][0] > 0  # parity fails inside overlapping parts


# ---------------------------------------------------------------------- lookup
def test_torch_query_equals_grid_at_nodes(box_grid) -> None:
    sdf, _ = box_grid
    rng = np.random.default_rng(1)
    idx = rng.integers(0, sdf.dim, size=(500, 3))
    pts = sdf.min + idx * sdf.spacing
    for dtype in (torch.float32, torch.float64):
        values, normals = sdf.query(torch.tensor(pts, dtype=dtype))
        assert values.dtype == dtype and values.shape == (500,) and normals.shape == (500, 3)
        np.testing.assert_allclose(values.numpy(), sdf.grid[idx[:, 0], idx[:, 1], idx[:, 2]], atol=1e-5)
        expected_n = sdf.normals[idx[:, 0], idx[:, 1], idx[:, 2]]
        ok = np.linalg.norm(expected_n, axis=1) > 0.5
        np.testing.assert_allclose(normals.numpy()[ok], expected_n[ok], atol=1e-4)


def test_torch_and_numpy_queries_agree_and_keep_shape(box_grid) -> None:
    sdf, _ = box_grid
    rng = np.random.default_rng(2)
    pts = rng.uniform(sdf.min - 0.3, sdf.max + 0.3, size=(4, 25, 3))
    values, normals = sdf.query(torch.tensor(pts))
    assert values.shape == (4, 25) and normals.shape == (4, 25, 3)
    np_values, np_normals = sdf.query_numpy(pts)
    np.testing.assert_allclose(values.numpy(), np_values, atol=1e-9)
    np.testing.assert_allclose(normals.numpy(), np_normals, atol=1e-9)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        sdf.query(torch.zeros(5, 2))
    # the distance-only query is the first output of query, gradients included
    p = torch.tensor(pts, requires_grad=True)
    d = sdf.distance(p)
    assert d.shape == (4, 25) and torch.equal(d.detach(), values)
    d.sum().backward()
    q = torch.tensor(pts, requires_grad=True)
    sdf.query(q)[0].sum().backward()
    assert torch.equal(p.grad, q.grad)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        sdf.distance(torch.zeros(5, 2))


def test_outside_points_continue_with_distance_to_the_box(box_grid) -> None:
    sdf, half = box_grid
    corner_node = sdf.max.copy()
    outside = corner_node + np.array([0.3, 0.0, 0.4])
    pts = torch.tensor(np.stack([corner_node, outside]), requires_grad=True)
    values, _ = sdf.query(pts)
    assert values[1].item() == pytest.approx(values[0].item() + 0.5, abs=1e-6)
    values[1].backward()
    grad = pts.grad[1].numpy()
    assert np.linalg.norm(grad) > 0.5 and grad @ np.array([0.6, 0.0, 0.8]) > 0.5


@settings(max_examples=25, deadline=None)
@given(
    face=st.sampled_from([0, 1, 2]),
    side=st.sampled_from([-1.0, 1.0]),
    dist=st.floats(0.05, 0.2),
    u=st.floats(-0.6, 0.6),
    v=st.floats(-0.6, 0.6),
)
def test_query_gradient_has_unit_norm_away_from_the_medial_axis(box_grid, face, side, dist, u, v) -> None:
    """Outside a face (not near edges), the SDF is planar: autograd gradient = face normal."""
    sdf, half = box_grid
    others = [k for k in range(3) if k != face]
    p = np.zeros(3)
    p[face] = side * (half[face] + dist)
    p[others[0]] = u * half[others[0]]
    p[others[1]] = v * half[others[1]]
    pts = torch.tensor(p[None], requires_grad=True)
    values, normals = sdf.query(pts)
    (grad,) = torch.autograd.grad(values.sum(), pts)
    expected = np.zeros(3)
    expected[face] = side
    assert values.item() == pytest.approx(dist, abs=1e-4)
    np.testing.assert_allclose(grad.numpy()[0], expected, atol=1e-3)
    assert np.linalg.norm(grad.numpy()) == pytest.approx(1.0, abs=1e-3)
    np.testing.assert_allclose(normals.detach().numpy()[0], expected, atol=1e-3)


# ---------------------------------------------------------------------- PROX files
def test_prox_roundtrip_and_flat_files(tmp_path: Path, box_grid) -> None:
    sdf, _ = box_grid
    meta = sdf.save_prox(tmp_path, "Box")
    data = json.loads(meta.read_text())
    assert data["dim"] == 40 and len(data["min"]) == 3 and len(data["max"]) == 3
    back = load_prox(tmp_path, "Box")
    np.testing.assert_array_equal(back.grid, sdf.grid)
    np.testing.assert_array_equal(back.normals, sdf.normals)
    np.testing.assert_allclose(back.min, sdf.min)
    # PROX ships the grid flat (dim^3,) and may omit normals
    flat = tmp_path / "flat"
    flat.mkdir()
    np.save(flat / "Scene_sdf.npy", sdf.grid.reshape(-1))
    (flat / "Scene.json").write_text(json.dumps({"min": sdf.min.tolist(), "max": sdf.max.tolist(), "dim": 40}))
    prox = load_prox(flat, "Scene")
    np.testing.assert_array_equal(prox.grid, sdf.grid)
    assert prox.normals is None
    values, normals = prox.query(torch.tensor([[0.0, 0.0, 0.0]]))
    assert values.item() == pytest.approx(-0.2, abs=0.02) and normals.shape == (1, 3)


def test_prox_bad_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="Nope.json: no such SDF"):
        load_prox(tmp_path, "Nope")
    (tmp_path / "Bad.json").write_text("{not json")
    with pytest.raises(InputError, match="Bad.json"):
        load_prox(tmp_path, "Bad")
    (tmp_path / "Short.json").write_text(json.dumps({"min": [0, 0, 0], "max": [1, 1, 1], "dim": 8}))
    np.save(tmp_path / "Short_sdf.npy", np.zeros(100, np.float32))
    with pytest.raises(InputError, match="Short_sdf.npy: expected 512 values"):
        load_prox(tmp_path, "Short")
    (tmp_path / "Flip.json").write_text(json.dumps({"min": [0, 0, 0], "max": [1, -1, 1], "dim": 8}))
    with pytest.raises(InputError, match="Flip.json: invalid SDF box"):
        load_prox(tmp_path, "Flip")


def test_build_arguments_are_checked() -> None:
    mesh = box([1, 1, 1])
    with pytest.raises(InputError, match="dim"):
        build_sdf(mesh, dim=2)
    with pytest.raises(InputError, match="sign_method"):
        build_sdf(mesh, dim=8, sign_method="vote")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="padding"):
        build_sdf(mesh, dim=8, padding=-1.0)


# ---------------------------------------------------------------------- cache
def test_cached_sdf_second_build_is_a_hit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LEMO_PHYS_CACHE", str(tmp_path))
    mesh = make_room(11, size=(2.5, 2.0), furniture=("chair",)).mesh
    first = cached_sdf(mesh, dim=24)
    assert first.info["cache"] == "miss"
    files = sorted(p.name for p in (tmp_path / "sdf").iterdir())
    key = first.info["cache_key"]
    assert files == [f"{key}.json", f"{key}_normals.npy", f"{key}_sdf.npy"]
    second = cached_sdf(mesh, dim=24)
    assert second.info["cache"] == "hit" and second.info["cache_key"] == key
    np.testing.assert_array_equal(second.grid, first.grid)
    np.testing.assert_array_equal(second.normals, first.normals)
    other = cached_sdf(mesh, dim=20)
    assert other.info["cache"] == "miss" and other.info["cache_key"] != key
    # a corrupt entry is rebuilt
    (tmp_path / "sdf" / f"{key}_sdf.npy").write_bytes(b"garbage")
    again = cached_sdf(mesh, dim=24)
    assert again.info["cache"] == "miss"
    np.testing.assert_array_equal(again.grid, first.grid)
