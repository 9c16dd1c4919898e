"""Tests for the convex scene (lemo_phys.physics.scene) and the world builder (world.py).

World z-up, metres.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest
import trimesh

from lemo_phys.errors import InputError
from lemo_phys.physics import scene as pscene
from lemo_phys.physics.scene import FLOOR_GEOM, ConvexScene, add_scene, decompose_scene
from lemo_phys.physics.world import build_world
from lemo_phys.scene import DEMO_SCENE_PLY, load_scene
from lemo_phys.scene.mesh import SceneMesh, concatenate


@pytest.fixture()
def tmp_cache(tmp_path, monkeypatch):
    """Point the convex-decomposition cache (only) at a fresh folder."""
    folder = tmp_path / "convex"
    folder.mkdir()
    monkeypatch.setattr(pscene, "cache_dir", lambda *parts, create=True: folder)
    return folder


def _box(lo, hi, label: str) -> SceneMesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    tm = trimesh.creation.box(extents=hi - lo)
    tm.apply_translation((lo + hi) / 2)
    return SceneMesh(tm.vertices, tm.faces, np.zeros(len(tm.faces)), (label,))


def _l_shape() -> SceneMesh:
    """A watertight L-shaped block (non-convex), 1 x 1 x 0.4 m with a 0.6 x 0.6 notch."""
    a = trimesh.creation.box(extents=[1.0, 0.4, 0.4])
    a.apply_translation([0.5, 0.2, 0.2])
    b = trimesh.creation.box(extents=[0.4, 1.0, 0.4])
    b.apply_translation([0.2, 0.5, 0.2])
    u = trimesh.boolean.union([a, b], engine="manifold")
    return SceneMesh(u.vertices, u.faces, np.zeros(len(u.faces)), ("ell",))


def test_convex_parts_stay_whole_and_nonconvex_parts_are_decomposed(tmp_cache):
    mesh = concatenate([_box([2, 2, 0], [2.5, 2.4, 0.7], "cabinet"), _l_shape()])
    cs = decompose_scene(mesh, threshold=0.05)
    assert isinstance(cs, ConvexScene)
    assert cs.labels.count("cabinet") == 1
    assert cs.labels.count("ell") >= 2  # the L cannot be one convex hull
    assert cs.stats["hulls"] == len(cs.hulls) and cs.stats["decomposed"] == 1
    assert 0.95 < cs.stats["coverage"] < 1.3
    # every hull is convex and closed
    for v, f in cs.hulls:
        hull = trimesh.Trimesh(v, f)
        assert hull.is_watertight and hull.volume == pytest.approx(hull.convex_hull.volume, rel=1e-6)
    # cached: fast, identical
    t0 = time.perf_counter()
    again = decompose_scene(mesh, threshold=0.05)
    assert time.perf_counter() - t0 < 1.0 and again.stats["cached"] and not cs.stats["cached"]
    assert len(again.hulls) == len(cs.hulls) and all(np.allclose(a[0], b[0]) for a, b in zip(again.hulls, cs.hulls))
    assert again.content_hash == cs.content_hash
    # other parameters -> other cache entry
    assert decompose_scene(mesh, threshold=0.2).content_hash != cs.content_hash
    assert len(list(tmp_cache.glob("*.npz"))) == 2
    capped = decompose_scene(mesh, threshold=0.05, max_hulls=1)
    assert capped.labels.count("ell") == 1
    with pytest.raises(InputError, match="max_hulls"):
        decompose_scene(mesh, max_hulls=0)


def test_open_and_flat_meshes_are_repaired(tmp_cache):
    # an open box (no lid, no -x wall: a hole trimesh cannot fill) and a zero-thickness quad
    tm = trimesh.creation.box(extents=[0.6, 0.6, 0.6])
    keep = (tm.face_normals[:, 2] < 0.9) & (tm.face_normals[:, 0] > -0.9)
    open_box = SceneMesh(tm.vertices, tm.faces[keep], np.zeros(int(keep.sum())), ("bin",))
    quad = SceneMesh([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], [[0, 1, 2], [0, 2, 3]], [0, 0], ("sheet",))
    cs = decompose_scene(concatenate([open_box, quad]))
    assert "sheet" in cs.labels and cs.labels.count("bin") == 4  # one thin hull per remaining side
    for v, _ in cs.hulls:
        assert np.ptp(v, axis=0).min() >= pscene.FLAT_THICKNESS_M * 0.99


def test_bad_mesh_raises_input_error(tmp_cache, tmp_path):
    degenerate = SceneMesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], [0], ("line",))
    with pytest.raises(InputError, match="no solid geometry"):
        decompose_scene(degenerate)
    with pytest.raises(InputError, match="not found"):
        decompose_scene(tmp_path / "missing.ply")
    bad = tmp_path / "garbage.ply"
    bad.write_bytes(b"this is not a ply file")
    with pytest.raises(InputError):
        decompose_scene(bad)
    with pytest.raises(InputError, match="threshold"):
        decompose_scene(_l_shape(), threshold=0.0)


def test_world_scene_classes_and_names(tmp_cache):
    demo = load_scene(DEMO_SCENE_PLY)
    chair = demo.mesh.select(["ChairD_01_001"])
    cs = decompose_scene(chair)
    spec = build_world(None, cs, visual_mesh=chair, floor_z=0.0)
    model = spec.compile()
    names = [model.geom(g).name for g in range(model.ngeom)]
    assert FLOOR_GEOM in names and model.geom(FLOOR_GEOM).type == mujoco.mjtGeom.mjGEOM_PLANE
    assert all(n.startswith("scene/") for n in names if n != FLOOR_GEOM)
    hulls = [g for g, n in enumerate(names) if n.startswith("scene/hull_")]
    assert len(hulls) == len(cs.hulls) >= 3
    assert all(model.geom_contype[g] == 1 and model.geom_conaffinity[g] == 1 and model.geom_group[g] == 3 for g in hulls)
    vis = model.geom("scene/visual").id
    assert model.geom_contype[vis] == 0 and model.geom_conaffinity[vis] == 0 and model.geom_group[vis] == 1
    assert spec.find_default("scene_collision") is not None and spec.find_default("scene_visual") is not None
    # a ball dropped on the chair seat rests on the hulls, not on the floor
    seat = demo.object("ChairD_01_001").seat
    spec2 = build_world(None, cs, floor_z=0.0)
    ball = spec2.worldbody.add_body(name="ball", pos=[seat.center[0], seat.center[1], seat.height + 0.3])
    ball.add_freejoint()
    ball.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0], density=500)
    m2 = spec2.compile()
    d2 = mujoco.MjData(m2)
    mujoco.mj_step(m2, d2, nstep=int(1.0 / m2.opt.timestep))
    assert d2.qpos[2] == pytest.approx(seat.height + 0.05, abs=0.03)
    with pytest.raises(ValueError, match="already"):
        add_scene(spec, cs)
