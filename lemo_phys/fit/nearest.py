"""Nearest neighbours within each frame, with a k-d tree (E_D's correspondences).

E_D matches every person point to its nearest visible body vertex of the same frame and back.
A dense ``(T, N, M)`` distance table costs O(T N M) memory traffic per evaluation; here one
:class:`scipy.spatial.cKDTree` holds the reference points of all frames, each frame's points
lifted along a fourth axis by ``frame * FRAME_SEPARATION_M``, so a query never finds a point
of another frame while its own frame has one (the spatial distances are the same as in 3D).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

#: distance (m) between consecutive frames along the tree's fourth axis: larger than any
#: distance within a scene, so a frame's queries only meet that frame's points
FRAME_SEPARATION_M = 1.0e4


def _lifted(p: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """``(n, 4)`` float64: points ``(n, 3)`` with their frame index times the separation."""
    return np.column_stack([p.astype(np.float64, copy=False), frame.astype(np.float64) * FRAME_SEPARATION_M])


class FrameTree:
    """A k-d tree over ``refs (T, M, 3)`` (metres) where ``refs_ok (T, M)``, queried per frame.

    Args:
        refs: reference points, any float dtype (no gradients are kept).
        refs_ok: which of them may be matched.
    """

    def __init__(self, refs: torch.Tensor, refs_ok: torch.Tensor):
        ok = refs_ok.detach().numpy().astype(bool, copy=False)
        self.num_frames, self.num_refs = ok.shape
        frame, local = np.nonzero(ok)
        self._local = local.astype(np.int64)
        self._frame_has = ok.any(1)
        pts = refs.detach().numpy()[frame, local]
        self._tree = cKDTree(_lifted(pts, frame), leafsize=32, balanced_tree=False) if len(pts) else None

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
            _, hit = self._tree.query(_lifted(q[frame, col], frame), k=1)
            out[frame, col] = self._local[hit]
        return torch.from_numpy(out)
