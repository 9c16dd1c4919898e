"""E_D's per-frame nearest neighbours (k-d tree) and the normals of a vertex subset."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lemo_phys.fit import energies as E
from lemo_phys.fit.body_points import normal_stencil, vertex_normals
from lemo_phys.fit.nearest import FrameTree


def _brute_nearest(queries: torch.Tensor, refs: torch.Tensor, refs_ok: torch.Tensor) -> torch.Tensor:
    d2 = (queries[:, :, None] - refs[:, None]).double().square().sum(-1)
    d2.masked_fill_(~refs_ok[:, None, :], float("inf"))
    return d2.argmin(2)


def _dense_depth_energy(verts, visible, points, points_valid, rho_s2m=0.2, rho_m2s=0.5):
    """The dense (T, N, V) formulation E_D had before the k-d tree, as a reference."""
    nn_v = _brute_nearest(points, verts.detach(), visible)
    nn_p = _brute_nearest(verts.detach(), points, points_valid)
    ok_s = (points_valid & visible.any(1, keepdim=True)).to(verts.dtype)
    ok_m = (visible & points_valid.any(1, keepdim=True)).to(verts.dtype)
    mv = torch.gather(verts, 1, nn_v[..., None].expand(-1, -1, 3))
    mp = torch.gather(points, 1, nn_p[..., None].expand(-1, -1, 3))
    s2m = E.gmof((points - mv).square().sum(-1), rho_s2m)
    m2s = E.gmof((verts - mp).square().sum(-1), rho_m2s)
    return (s2m * ok_s).sum(1) / ok_s.sum(1).clamp_min(1) + (m2s * ok_m).sum(1) / ok_m.sum(1).clamp_min(1)


def _scene(seed: int, T: int = 6, N: int = 40, V: int = 70):
    g = torch.Generator().manual_seed(seed)
    # all frames overlap in space (same region): a match across frames would be found if allowed
    verts = torch.rand(T, V, 3, generator=g) * 2.0
    points = torch.rand(T, N, 3, generator=g) * 2.0
    visible = torch.rand(T, V, generator=g) > 0.4
    valid = torch.rand(T, N, generator=g) > 0.2
    visible[2] = False  # a frame that sees no vertex
    valid[4] = False  # a frame without points
    return verts, visible, points, valid


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frame_tree_matches_brute_force_within_each_frame(seed):
    verts, visible, points, valid = _scene(seed)
    got = FrameTree(verts, visible).nearest(points, valid)
    want = _brute_nearest(points, verts, visible)
    ask = valid & visible.any(1, keepdim=True)
    assert ask.sum() > 50
    assert torch.equal(got[ask], want[ask])
    assert (got[~ask] == 0).all()
    # the chosen vertex is always a visible one of the same frame
    t = torch.arange(verts.shape[0])[:, None].expand_as(got)
    assert visible[t[ask], got[ask]].all()


def test_frame_tree_never_matches_another_frame():
    refs = torch.tensor([[[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]], [[1.0, 1.0, 1.0], [9.0, 9.0, 9.0]]])
    ok = torch.tensor([[False, True], [True, True]])
    q = torch.tensor([[[0.0, 0.0, 0.1]], [[5.0, 5.0, 5.0]]])
    got = FrameTree(refs, ok).nearest(q)
    # frame 0's query lies on its hidden vertex and on nothing of frame 1: it gets vertex 1
    assert got.tolist() == [[1], [0]]


def test_frame_tree_rejects_another_frame_count():
    tree = FrameTree(torch.zeros(3, 4, 3), torch.ones(3, 4, dtype=torch.bool))
    with pytest.raises(ValueError):
        tree.nearest(torch.zeros(2, 4, 3))


@pytest.mark.parametrize("seed", [0, 3])
def test_depth_energy_equals_dense_reference_value_and_gradient(seed):
    verts, visible, points, valid = _scene(seed)
    v1 = verts.clone().requires_grad_(True)
    v2 = verts.clone().requires_grad_(True)
    e_tree = E.depth_energy(v1, visible, points, valid)
    e_tree_cached = E.depth_energy(verts, visible, points, valid, points_tree=FrameTree(points, valid))
    e_dense = _dense_depth_energy(v2, visible, points, valid)
    assert torch.allclose(e_tree, e_dense, rtol=1e-6, atol=1e-9)
    assert torch.equal(e_tree.detach(), e_tree_cached)
    assert float(e_dense[2].detach()) == 0.0 and float(e_dense[4].detach()) == 0.0  # no visible vertex / no point
    (g1,) = torch.autograd.grad(e_tree.sum(), v1)
    (g2,) = torch.autograd.grad(e_dense.sum(), v2)
    assert torch.allclose(g1, g2, rtol=1e-5, atol=1e-8)
    assert float(g1.abs().sum()) > 0


def _grid_mesh(n: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy n x n vertex sheet, two triangles per cell."""
    x, y = np.meshgrid(np.arange(n, dtype=np.float32), np.arange(n, dtype=np.float32))
    z = 0.3 * np.sin(x) * np.cos(0.7 * y)
    verts = np.stack([x, y, z], -1).reshape(-1, 3)
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            faces += [[a, b, d], [a, d, c]]
    return verts, np.asarray(faces, np.int64)


def test_normal_stencil_gives_the_whole_mesh_normals_of_its_vertices():
    verts, faces = _grid_mesh()
    rng = np.random.default_rng(0)
    frames = verts[None] + rng.normal(scale=0.05, size=(3, *verts.shape)).astype(np.float32)
    ids = np.array([0, 8, 8, 24, 48, 17])  # a corner, an inner vertex twice, ...
    st = normal_stencil(faces, ids)
    assert len(st.faces) < len(faces) and len(st.pose_ids) < len(verts)
    assert np.array_equal(st.pose_ids[st.rows], ids)
    full = vertex_normals(frames, faces)[:, ids]
    local = vertex_normals(frames[:, st.pose_ids], st.faces)[:, st.rows]
    assert np.array_equal(full, local)
    # ... and they are unit normals that differ between vertices (the test is not vacuous)
    assert np.allclose(np.linalg.norm(local, axis=-1), 1.0, atol=1e-5)
    assert np.abs(local[:, 0] - local[:, 2]).max() > 1e-3


def test_frame_tree_lattice_many_frames_matches_brute_force():
    """More frames than one lattice side (130 frames: a 6 x 6 x 6 lattice) and coordinates of a
    room (metres, negative too): the tree's matches are exactly the brute-force ones."""
    g = torch.Generator().manual_seed(7)
    T, N, V = 130, 30, 50
    refs = (torch.rand(T, V, 3, generator=g) - 0.5) * 8.0
    queries = (torch.rand(T, N, 3, generator=g) - 0.5) * 8.0
    ok = torch.rand(T, V, generator=g) > 0.3
    got = FrameTree(refs, ok).nearest(queries)
    want = _brute_nearest(queries, refs, ok)
    assert torch.equal(got, want)
