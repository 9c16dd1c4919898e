"""Stance terms of the refinement against the simulation: a flat foot where the foot is still, the
centre of mass over its support where the body stands (``com_support``; not ``refine_motion``'s own
proxy ``balance`` term, which is off in the refinement against the simulation).

Both act in the kinematic fit of :func:`lemo_phys.physics.refine_sim.refine_against_simulation`
(``extra_terms`` of :func:`lemo_phys.physics.refine.refine_motion`):

==============  =================================================================================  =====
term            definition                                                                          scale
==============  =================================================================================  =====
``flat_foot``   at the frames ``flat (T, 4)`` (:func:`lemo_phys.physics.refine_contacts.flat_foot_contacts`: 1 cm
                a still foot with a patch enforced -> both its heel and toe), squared height of
                each such patch's lowest vertex above ``clearance_m``, summed / their count
``com_support`` at the frames ``frames (T,)`` (the balance check's quasi-static frames of the     2 cm
                previous round, with an enforced contact): squared distance beyond
                ``margin_m`` of the centre of mass's ground projection outside the convex hull of
                the enforced patches' centroids (zero inside), summed / the number of frames
``still_accel`` at the frames ``frames (T,)`` where the previous round's centre of mass is slow   1 m/s^2
                (the body stands): squared joint accelerations, mean over joints and those
                frames (``SimRefineConfig.w_still_accel``)
``still_anchor`` at the same frames: squared world displacement of the upper-body joints        1 cm
                (``SimRefineConfig.still_anchor_joints``) from the input's, mean over those joints
                and frames: where the body stands, the feet are brought to the surface by the legs
                and the pelvis, not by moving the whole body (``SimRefineConfig.w_still_anchor``)
==============  =================================================================================  =====

The centre of mass is the fit's vertex-mean proxy plus, per frame, the offset to MuJoCo's
mass-weighted centre of mass measured on the previous round's motion (the balance check's
``com_m``), so that at the fit's start the term sees the check's centre of mass.

Conventions: world z-up, metres; patches in LEMO order (L heel, R heel, L toe, R toe); the fit's
evaluated vertices are ``[sample (n_sample), patches (patch_sizes, in order), extra ...]``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import torch

from lemo_phys.physics.checks import support_distance

if TYPE_CHECKING:
    from lemo_phys.body.model import BodyOutput

Term = Callable[["BodyOutput", int, int], dict[str, tuple[float, torch.Tensor]]]

#: the joints of the ``still_anchor`` term: the head and the arms (the spine and the pelvis are left
#: free, so that a standing torso can straighten while the feet come down)
STILL_ANCHOR_JOINTS: tuple[str, ...] = ("neck", "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow",
                                        "right_elbow", "left_wrist", "right_wrist")  # fmt: skip


def patch_lows_centroids(vertices: torch.Tensor, n_sample: int, patch_sizes: list[int], dist: Callable[[torch.Tensor], torch.Tensor] | None) -> tuple[torch.Tensor | None, torch.Tensor]:
    """The fit's foot patches in ``vertices (T, N, 3)``: each patch's lowest distance to the surface
    ``(T, 4)`` (None without ``dist``) and centroid ``(T, 4, 3)``."""
    lows, cents, off = [], [], n_sample
    for n in patch_sizes:
        v = vertices[:, off : off + n]
        cents.append(v.mean(dim=1))
        if dist is not None:
            lows.append(dist(v).min(dim=1).values)
        off += n
    return (torch.stack(lows, 1) if dist is not None else None), torch.stack(cents, 1)


def flat_foot_term(flat: np.ndarray, weight: float, n_sample: int, patch_sizes: list[int], dist: Callable[[torch.Tensor], torch.Tensor],
                   clearance_m: float, scale_m: float = 0.01) -> Term:  # fmt: skip
    """The ``flat_foot`` term (module doc) at ``flat (T, 4)`` bool, whole-motion frame indices."""
    f = np.asarray(flat, bool)
    total = max(int(f.sum()), 1)

    def term(out: BodyOutput, s: int, e: int) -> dict[str, tuple[float, torch.Tensor]]:
        m = torch.as_tensor(f[s:e])
        if not bool(m.any()):
            return {"flat_foot": (weight, out.vertices.new_zeros(()))}
        low, _ = patch_lows_centroids(out.vertices, n_sample, patch_sizes, dist)
        return {"flat_foot": (weight, ((low[m] - clearance_m) ** 2).sum() / total / scale_m**2)}

    return term


def hull_distance(com_xy: torch.Tensor, points_xy: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
    """``(T,)`` distance of ``com_xy (T, 2)`` outside the convex hull of the ``active (T, K)``
    points of ``points_xy (T, K, 2)``, m (0 inside, differentiable; a frame without an active point
    gives 0). Outside a convex hull the distance to it is the smallest distance to a segment
    between two of its points (a point with itself: the distance to that point)."""
    T, K = active.shape
    a_np = active.detach().cpu().numpy().astype(bool)
    p_np = points_xy.detach().cpu().numpy()
    c_np = com_xy.detach().cpu().numpy()
    outside = np.array([bool(a_np[t].any()) and support_distance(c_np[t], p_np[t][a_np[t]]) > 0 for t in range(T)])
    ii, jj = np.triu_indices(K)
    a, b = points_xy[:, ii], points_xy[:, jj]  # (T, S, 2)
    ab = b - a
    p = com_xy[:, None, :]
    u = (((p - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)).clamp(0.0, 1.0)
    d = (a + u[..., None] * ab - p).norm(dim=-1)  # (T, S)
    ok = active[:, ii] & active[:, jj]
    d = torch.where(ok, d, torch.full_like(d, float("inf")))
    dmin = d.min(dim=1).values
    return torch.where(torch.as_tensor(outside), dmin, torch.zeros_like(dmin))


def balance_term(frames: np.ndarray, enforced: np.ndarray, com_offset_m: np.ndarray, weight: float, n_sample: int, patch_sizes: list[int],
                 margin_m: float, scale_m: float = 0.02) -> Term:  # fmt: skip
    """The ``com_support`` term (module doc): ``frames (T,)`` bool judged, ``enforced (T, 4)`` the
    support patches, ``com_offset_m (T, 3)`` MuJoCo's centre of mass minus the vertex-mean proxy on
    the previous round's motion; whole-motion frame indices."""
    fr = np.asarray(frames, bool) & np.asarray(enforced, bool).any(axis=1)
    total = max(int(fr.sum()), 1)
    en = np.asarray(enforced, bool)
    off = np.asarray(com_offset_m, np.float64)

    def term(out: BodyOutput, s: int, e: int) -> dict[str, tuple[float, torch.Tensor]]:
        m = fr[s:e]
        if not m.any():
            return {"com_support": (weight, out.vertices.new_zeros(()))}
        v = out.vertices
        com = v[:, :n_sample].mean(dim=1)[:, :2] + torch.as_tensor(off[s:e, :2], dtype=v.dtype)
        _, cent = patch_lows_centroids(v, n_sample, patch_sizes, None)
        idx = torch.as_tensor(np.flatnonzero(m))
        d = hull_distance(com[idx], cent[idx, :, :2], torch.as_tensor(en[s:e][m]))
        return {"com_support": (weight, (torch.relu(d - margin_m) ** 2).sum() / total / scale_m**2)}

    return term


def still_accel_term(frames: np.ndarray, weight: float, fps: float, scale_m_per_s2: float = 1.0, reference_joints: np.ndarray | None = None) -> Term:
    """The ``still_accel`` term: squared joint accelerations (second differences, all joints) at the
    ``frames (T,)`` bool where the body stands (the previous round's centre of mass slow), mean over
    joints and those frames, / ``scale_m_per_s2``^2; whole-motion frame indices (an
    acceleration centred at frame ``t`` counts when ``t`` is one of them). With
    ``reference_joints (T, J, 3)`` (m) the accelerations of the difference to them: the update
    from the input is kept smooth, the input's own accelerations are not penalised."""
    fr = np.asarray(frames, bool)
    total = max(int(fr[1:-1].sum()), 1)
    ref = None if reference_joints is None else np.asarray(reference_joints, np.float64)

    def term(out: BodyOutput, s: int, e: int) -> dict[str, tuple[float, torch.Tensor]]:
        x = out.joints
        m = torch.as_tensor(fr[s + 1 : e - 1])
        if e - s < 3 or not bool(m.any()):
            return {"still_accel": (weight, x.new_zeros(()))}
        if ref is not None:
            x = x - torch.as_tensor(ref[s:e], dtype=x.dtype)
        acc = (x[2:] - 2 * x[1:-1] + x[:-2]) * fps**2  # (T-2, J, 3), centred at s+1..e-2
        return {"still_accel": (weight, (acc[m] ** 2).sum(-1).mean(-1).sum() / total / scale_m_per_s2**2)}

    return term


def still_anchor_term(frames: np.ndarray, weight: float, joint_ids: list[int], reference_joints: np.ndarray, scale_m: float = 0.01) -> Term:
    """The ``still_anchor`` term: squared world displacement of the joints ``joint_ids`` (indices
    into the body output's joints, 0 = pelvis) from ``reference_joints (T, J, 3)`` (m, the input's)
    at the ``frames (T,)`` bool where the body stands, mean over those joints and frames,
    / ``scale_m``^2; whole-motion frame indices."""
    fr = np.asarray(frames, bool)
    total = max(int(fr.sum()), 1)
    ref = np.asarray(reference_joints, np.float64)
    ids = list(joint_ids)
    if ref.ndim != 3 or ref.shape[0] != fr.shape[0]:
        raise ValueError(f"reference_joints {ref.shape} must be (T, J, 3) with T = {fr.shape[0]}")
    if not ids or min(ids) < 0 or max(ids) >= ref.shape[1]:
        raise ValueError(f"joint_ids {ids} must index the {ref.shape[1]} reference joints")

    def term(out: BodyOutput, s: int, e: int) -> dict[str, tuple[float, torch.Tensor]]:
        x = out.joints[:, ids]
        m = torch.as_tensor(fr[s:e])
        if not bool(m.any()):
            return {"still_anchor": (weight, x.new_zeros(()))}
        d = x - torch.as_tensor(ref[s:e][:, ids], dtype=x.dtype)
        return {"still_anchor": (weight, (d[m] ** 2).sum(-1).mean(-1).sum() / total / scale_m**2)}

    return term
