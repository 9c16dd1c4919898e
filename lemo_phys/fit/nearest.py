"""Nearest neighbours within each frame, with a k-d tree (E_D's correspondences).

E_D matches every person point to its nearest visible body vertex of the same frame and back.
A dense ``(T, N, M)`` distance table costs O(T N M) memory traffic per evaluation; here one
:class:`scipy.spatial.cKDTree` holds the reference points of all frames, each frame moved to
its own cell of a 3D lattice (frame ``t`` at cell ``(t mod n, (t div n) mod n, t div n^2)``,
``n`` the lattice side, cells ``FRAME_SEPARATION_M`` apart), so a query never finds a point of
another frame while its own frame has one. The offsets are multiples of a power of two added in
float64 to float32 coordinates, so the moved points hold the same differences, and the tree
the same distances, as the points themselves (exactly, for coordinates above ~10 um in
magnitude). A 3D tree answers these queries ~15 % faster than lifting the frames along a fourth
axis (docs/fit.md, Speed).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

#: distance (m) between the lattice cells of two frames: larger than any distance within a
#: scene, so a frame's queries only meet that frame's points (a power of two: exact offsets)
FRAME_SEPARATION_M = 1024.0


def _lattice_side(num_frames: int) -> int:
    """Cells per side of the smallest cubic lattice that holds ``num_frames`` frames."""
    n = max(1, round(num_frames ** (1.0 / 3.0)))
    while n**3 < num_frames:
        n += 1
    return n


def _lifted(p: np.ndarray, frame: np.ndarray, side: int) -> np.ndarray:
    """``(n, 3)`` float64: points ``(n, 3)`` moved to their frame's lattice cell."""
    f = frame.astype(np.int64, copy=False)
    cell = np.stack([f % side, (f // side) % side, f // (side * side)], axis=1)
    return p.astype(np.float64) + cell * FRAME_SEPARATION_M


class FrameTree:
    """A k-d tree over ``refs (T, M, 3)`` (metres) where ``refs_ok (T, M)``, queried per frame.

    Args:
        refs: reference points, any float dtype (no gradients are kept).
        refs_ok: which of them may be matched.
    """

    def __init__(self, refs: torch.Tensor, refs_ok: torch.Tensor):
        ok = refs_ok.detach().numpy().astype(bool, copy=False)
        self.num_frames, self.num_refs = ok.shape
        self._side = _lattice_side(self.num_frames)
        frame, local = np.nonzero(ok)
        self._local = local.astype(np.int64)
        self._frame_has = ok.any(1)
        pts = refs.detach().numpy()[frame, local]
        self._tree = cKDTree(_lifted(pts, frame, self._side), leafsize=32, balanced_tree=False) if len(pts) else None

    def nearest(self, queries: torch.Tensor, queries_ok: torch.Tensor | None = None) -> torch.Tensor:
        """``(T, N)`` long: per query point ``(T, N, 3)``, the index in ``M`` of the nearest
        reference of its frame (0 where the frame has none or the query is not ``queries_ok``)."""
        q = queries.detach().numpy()
        T, N = q.shape[:2]
        if T != self.num_frames:
            raise ValueError(f"queries have {T} frames, the tree {self.num_frames}")
        ask = np.broadcast_to(self._frame_has[:, None], (T, N)).copy()
        if queries_ok is not None:
            ask &= queries_ok.detach().numpy().astype(bool, copy=False)
        out = np.zeros((T, N), np.int64)
        if self._tree is not None and ask.any():
            frame, col = np.nonzero(ask)
            _, hit = self._tree.query(_lifted(q[frame, col], frame, self._side), k=1)
            out[frame, col] = self._local[hit]
        return torch.from_numpy(out)
