"""Cropping a labelled scene mesh to an axis-aligned box (world frame, metres).

Used by :meth:`lemo_phys.scene.mesh.SceneMesh.crop` to cut one room out of a whole
house. Each object label is split into connected parts (vertices merged by position);
parts fully inside the box are kept untouched, parts fully outside are dropped, and parts
crossing the box are cut:

* closed parts (watertight, consistently oriented, positive volume) are intersected with
  the box by manifold3d, so they stay closed and the SDF sign stays well defined;
* open parts are sliced by the box planes with trimesh (no caps; a warning names them).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from lemo_phys.errors import OptionError
from lemo_phys.scene.mesh import SceneMesh, concatenate

log = logging.getLogger(__name__)

#: Vertices closer than this (m) are the same vertex when finding connected parts.
MERGE_TOLERANCE_M = 1e-7


def crop_mesh(mesh: SceneMesh, box_min: np.ndarray, box_max: np.ndarray) -> SceneMesh:
    """Clip ``mesh`` to the box [box_min, box_max] (each (3,), metres; +-inf allowed)."""
    box_min = np.asarray(box_min, dtype=np.float64).reshape(3)
    box_max = np.asarray(box_max, dtype=np.float64).reshape(3)
    if np.isnan(box_min).any() or np.isnan(box_max).any() or (box_min >= box_max).any():
        raise OptionError(f"{mesh.source}: crop box must have min < max on every axis, got {box_min} .. {box_max}")
    parts: list[SceneMesh] = []
    for label_id, name in enumerate(mesh.labels):
        faces = mesh.faces[mesh.face_labels == label_id]
        if len(faces) == 0:
            continue
        merged, component = _merged_components(mesh.vertices, faces)
        n_cut = 0
        for c in range(int(component.max()) + 1):
            comp_faces = faces[component == c]
            corners = mesh.vertices[np.unique(comp_faces)]
            lo, hi = corners.min(axis=0), corners.max(axis=0)
            if (lo >= box_min).all() and (hi <= box_max).all():
                parts.append(_part(mesh, comp_faces, name))
            elif (hi < box_min).any() or (lo > box_max).any():
                continue
            else:
                n_cut += 1
                cut = _clip_part(mesh, merged, comp_faces, box_min, box_max, name)
                if cut is not None:
                    parts.append(cut)
        if n_cut:
            log.debug("%s: cut %d part(s) of %r at the crop box", mesh.source, n_cut, name)
    if not parts:
        raise OptionError(f"{mesh.source}: the crop box {box_min} .. {box_max} contains no geometry")
    out = concatenate(parts, source=mesh.source)
    order = [x for x in mesh.labels if x in out.labels]
    return out.select(order)


def _part(mesh: SceneMesh, faces: np.ndarray, name: str) -> SceneMesh:
    used, inverse = np.unique(faces, return_inverse=True)
    return SceneMesh(
        mesh.vertices[used],
        inverse.reshape(faces.shape),
        np.zeros(len(faces), np.int64),
        (name,),
        None if mesh.vertex_colors is None else mesh.vertex_colors[used],
        mesh.source,
    )


def _merged_components(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merged vertex id per original vertex (V,) and connected-part id per face (F,)."""
    keys = np.round(vertices / MERGE_TOLERANCE_M).astype(np.int64)
    _, merged = np.unique(keys, axis=0, return_inverse=True)
    merged = merged.reshape(-1)
    mf = merged[faces]
    n = int(merged.max()) + 1
    rows = np.concatenate([mf[:, 0], mf[:, 1]])
    cols = np.concatenate([mf[:, 1], mf[:, 2]])
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
    _, vertex_comp = connected_components(graph, directed=False)
    comp_of_face = vertex_comp[mf[:, 0]]
    _, comp_of_face = np.unique(comp_of_face, return_inverse=True)
    return merged, comp_of_face.reshape(-1)


def _clip_part(
    mesh: SceneMesh,
    merged: np.ndarray,
    faces: np.ndarray,
    box_min: np.ndarray,
    box_max: np.ndarray,
    name: str,
) -> SceneMesh | None:
    import trimesh

    mf = merged[faces]
    used, inverse = np.unique(mf, return_inverse=True)
    # position of each merged vertex: the first original vertex mapping to it
    first = np.full(int(merged.max()) + 1, -1, np.int64)
    first[merged[::-1]] = np.arange(len(merged))[::-1]
    verts = mesh.vertices[first[used]]
    tri = trimesh.Trimesh(verts, inverse.reshape(faces.shape), process=False)
    closed = tri.is_watertight and tri.is_winding_consistent and tri.volume > 0
    out = _clip_closed(tri, box_min, box_max) if closed else None
    if out is None:
        if closed:
            log.warning("%s: manifold3d rejected a closed part of %r; slicing it open instead", mesh.source, name)
        else:
            log.warning("%s: part of %r is not closed; it is sliced open at the crop box", mesh.source, name)
        out = _slice_open(tri, box_min, box_max)
    if out is None or len(out[1]) == 0:
        return None
    new_verts, new_faces = out
    colors = None
    if mesh.vertex_colors is not None:
        from scipy.spatial import cKDTree

        _, nearest = cKDTree(verts).query(new_verts)
        colors = mesh.vertex_colors[first[used]][nearest]
    return SceneMesh(new_verts, new_faces, np.zeros(len(new_faces), np.int64), (name,), colors, mesh.source)


def _finite_box(tri, box_min: np.ndarray, box_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = np.maximum(box_min, tri.bounds[0] - 1.0)
    hi = np.minimum(box_max, tri.bounds[1] + 1.0)
    return lo, hi


def _clip_closed(tri, box_min: np.ndarray, box_max: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    import manifold3d

    part = manifold3d.Manifold(
        manifold3d.Mesh64(
            vert_properties=np.ascontiguousarray(tri.vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(tri.faces, dtype=np.uint64),
        )
    )
    if part.status() != manifold3d.Error.NoError:
        return None
    lo, hi = _finite_box(tri, box_min, box_max)
    box = manifold3d.Manifold.cube(tuple(hi - lo)).translate(tuple(lo))
    result = (part ^ box).to_mesh64()
    verts = np.asarray(result.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(result.tri_verts, dtype=np.int64).reshape(-1, 3)
    return verts, faces


def _slice_open(tri, box_min: np.ndarray, box_max: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Clip an open triangle mesh against the box planes (no caps)."""
    soup = np.asarray(tri.vertices, dtype=np.float64)[np.asarray(tri.faces)]
    for axis in range(3):
        for bound, sign in ((box_min[axis], 1.0), (box_max[axis], -1.0)):
            if not np.isfinite(bound):
                continue
            normal = np.zeros(3)
            normal[axis] = sign
            soup = clip_triangles_halfspace(soup, normal, sign * bound)
            if len(soup) == 0:
                return None
    return _weld(soup)


def clip_triangles_halfspace(tri: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Keep the part of triangles (T, 3, 3) where ``normal . p >= offset``; returns (T', 3, 3).

    A triangle crossing the plane becomes one triangle (one corner inside) or two (two
    corners inside); orientation is preserved.
    """
    dist = tri @ normal - offset  # (T, 3)
    inside = dist >= 0
    n_in = inside.sum(axis=1)
    keep = [tri[n_in == 3]]
    for n_inside in (1, 2):
        sel = np.flatnonzero(n_in == n_inside)
        if len(sel) == 0:
            continue
        t, d, ins = tri[sel], dist[sel], inside[sel]
        # rotate corners so the odd one out (the lone inside / lone outside corner) is first
        lone = np.argmax(ins if n_inside == 1 else ~ins, axis=1)
        order = (lone[:, None] + np.arange(3)[None, :]) % 3
        rows = np.arange(len(sel))[:, None]
        t, d = t[rows, order], d[rows, order]
        p0, p1, p2 = t[:, 0], t[:, 1], t[:, 2]
        a01 = (d[:, 0] / (d[:, 0] - d[:, 1]))[:, None]
        a02 = (d[:, 0] / (d[:, 0] - d[:, 2]))[:, None]
        q01 = p0 + a01 * (p1 - p0)
        q02 = p0 + a02 * (p2 - p0)
        if n_inside == 1:
            keep.append(np.stack([p0, q01, q02], axis=1))
        else:
            keep.append(np.stack([q01, p1, p2], axis=1))
            keep.append(np.stack([q01, p2, q02], axis=1))
    return np.concatenate(keep) if keep else np.zeros((0, 3, 3))


def _weld(soup: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of a triangle soup with coincident corners merged."""
    flat = soup.reshape(-1, 3)
    keys = np.round(flat / MERGE_TOLERANCE_M).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return flat[first], inverse.reshape(-1, 3)
