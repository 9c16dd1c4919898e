"""First-hit ray casting against a static triangle mesh (Embree through ``embreex``, or
trimesh's ray tracer as a slow fallback).

Used by the synthetic renderer (``lemo_phys.synth.render``) and by ``lemo_phys.prepare``
(the scene's depth seen by a real camera).
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)


class MeshRaycaster:
    """First-hit ray casting against a static triangle mesh.

    Uses Embree (``embreex``) when installed, else trimesh's built-in ray tracer (slow:
    fine for small test images, minutes for a full Kinect frame).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        if faces.size == 0:
            raise ValueError("cannot ray cast an empty mesh (no triangles)")
        self.vertices, self.faces = vertices, faces
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError:  # pragma: no cover - embreex is installed in the project venv
            import trimesh

            log.warning("embreex is not installed: using trimesh's slow ray tracer (pip install embreex)")
            self._embree = None
            self._mesh = trimesh.Trimesh(vertices, faces, process=False)
            self._intersector = trimesh.ray.ray_triangle.RayMeshIntersector(self._mesh)
            return
        self._embree = rtcore_scene.EmbreeScene()
        TriangleMesh(self._embree, vertices.astype(np.float32), faces.astype(np.int32))

    @property
    def backend(self) -> str:
        return "embree" if self._embree is not None else "trimesh"

    def first_hit(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit along each ray ``origins + t * directions`` (``t > 0``).

        Args:
            origins: ``(N, 3)`` or ``(3,)`` (shared) ray origins, metres.
            directions: ``(N, 3)`` directions (need not be unit; ``t`` is in their units).

        Returns:
            ``t (N,)`` float64 (``inf`` on a miss), ``face (N,)`` int64 (-1 on a miss) and
            ``uv (N, 2)`` barycentric coordinates (hit = (1-u-v) v0 + u v1 + v v2).
        """
        directions = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
        n = directions.shape[0]
        origins = np.asarray(origins, dtype=np.float32)
        if origins.ndim == 1:
            origins = np.broadcast_to(origins, (n, 3))
        origins = np.ascontiguousarray(origins)
        t = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        uv = np.zeros((n, 2))
        if n == 0:
            return t, face, uv
        if self._embree is not None:
            res = self._embree.run(origins, directions, output=1)
            hit = res["primID"] >= 0
            t[hit] = res["tfar"][hit]
            face[hit] = res["primID"][hit]
            uv[hit, 0], uv[hit, 1] = res["u"][hit], res["v"][hit]
            return t, face, uv
        norm = np.linalg.norm(directions, axis=1)
        ok = norm > 0
        unit = np.zeros_like(directions, dtype=np.float64)
        unit[ok] = directions[ok] / norm[ok, None]
        loc, ray_idx, tri_idx = self._intersector.intersects_location(origins.astype(np.float64), unit, multiple_hits=True)
        if len(ray_idx):
            dist = np.einsum("ij,ij->i", loc - origins[ray_idx], unit[ray_idx]) / norm[ray_idx]
            order = np.lexsort((dist, ray_idx))
            ray_sorted = ray_idx[order]
            first = order[np.r_[True, ray_sorted[1:] != ray_sorted[:-1]]]
            t[ray_idx[first]] = dist[first]
            face[ray_idx[first]] = tri_idx[first]
            tri = self.vertices[self.faces[tri_idx[first]]]
            uv[ray_idx[first]] = _barycentric_uv(tri, loc[first])
        return t, face, uv


def _barycentric_uv(tri: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``(N, 2)`` (u, v) of points ``p (N, 3)`` in triangles ``tri (N, 3, 3)``."""
    e1, e2, d = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], p - tri[:, 0]
    d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    d1, d2 = (d * e1).sum(1), (d * e2).sum(1)
    den = np.where(np.abs(d11 * d22 - d12 * d12) > 1e-20, d11 * d22 - d12 * d12, 1.0)
    return np.stack([(d22 * d1 - d12 * d2) / den, (d11 * d2 - d12 * d1) / den], axis=1)


__all__ = ["MeshRaycaster"]
