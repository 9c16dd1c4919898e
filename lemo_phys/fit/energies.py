"""The terms of LEMO's fitting energies, each a small differentiable torch function.

All terms take frames on the first axis and return a per-frame ``(T,)`` or scalar tensor;
weights are applied by the stages. Units: pixels for 2D terms, metres for 3D terms,
seconds via ``fps``. World frame z-up.
"""

from __future__ import annotations

import math

import torch

from lemo_phys.fit.nearest import FrameTree


def gmof(squared: torch.Tensor, rho: float) -> torch.Tensor:
    """Geman-McClure of a squared residual: ``rho^2 r^2 / (r^2 + rho^2)`` (same units as ``rho^2``)."""
    r2 = rho * rho
    return r2 * squared / (squared + r2)


def keypoint_energy(uv_pred: torch.Tensor, keypoints: torch.Tensor, weights: torch.Tensor, rho: float = 100.0) -> torch.Tensor:
    """E_J: robust 2D reprojection error per frame.

    Args:
        uv_pred: ``(T, K, 2)`` projected body keypoints, pixels.
        keypoints: ``(T, K, 3)`` detections (u, v, confidence).
        weights: ``(K,)`` per-keypoint weights.
        rho: Geman-McClure scale, pixels (PROX: 100).

    Returns:
        ``(T,)`` sum over keypoints of ``(w c)^2 gmof(|r|^2)``, pixels^2.
    """
    conf = keypoints[..., 2] * weights
    r2 = (uv_pred - keypoints[..., :2]).square().sum(-1)
    return (conf.square() * gmof(r2, rho)).sum(-1)


def depth_energy(
    verts: torch.Tensor,
    visible: torch.Tensor,
    points: torch.Tensor,
    points_valid: torch.Tensor,
    rho_s2m: float = 0.2,
    rho_m2s: float = 0.5,
    points_tree: FrameTree | None = None,
) -> torch.Tensor:
    """E_D: both-direction robust distance between the person point cloud and the visible body.

    Nearest neighbours within each frame are found without gradients by a k-d tree
    (:class:`lemo_phys.fit.nearest.FrameTree`); the gradient flows through the matched pairs'
    distances (the usual ICP-style linearisation).

    Args:
        verts: ``(T, V, 3)`` body vertices (a subset), same frame as ``points``, metres.
        visible: ``(T, V)`` bool, vertices facing the camera and not hidden.
        points: ``(T, N, 3)`` point cloud, metres.
        points_valid: ``(T, N)`` bool.
        rho_s2m, rho_m2s: Geman-McClure scales, metres (PROX: 0.2, 0.5).
        points_tree: the tree of ``points`` where ``points_valid`` (built here when None; the
            points do not move, so a caller evaluating many times builds it once).

    Returns:
        ``(T,)`` mean s2m + mean m2s robust squared distance, m^2 (0 for frames without points).
    """
    with torch.no_grad():
        nn_v = FrameTree(verts, visible).nearest(points, points_valid)  # (T, N) nearest visible vertex
        tree = points_tree if points_tree is not None else FrameTree(points, points_valid)
        nn_p = tree.nearest(verts, visible)  # (T, V) nearest point
    ok_s = (points_valid & visible.any(1, keepdim=True)).to(verts.dtype)
    ok_m = (visible & points_valid.any(1, keepdim=True)).to(verts.dtype)
    matched_v = torch.gather(verts, 1, nn_v[..., None].expand(-1, -1, 3))
    matched_p = torch.gather(points, 1, nn_p[..., None].expand(-1, -1, 3))
    s2m = gmof((points - matched_v).square().sum(-1), rho_s2m)
    m2s = gmof((verts - matched_p).square().sum(-1), rho_m2s)
    return (s2m * ok_s).sum(1) / ok_s.sum(1).clamp_min(1) + (m2s * ok_m).sum(1) / ok_m.sum(1).clamp_min(1)


def penetration_energy(sdf: torch.Tensor) -> torch.Tensor:
    """E_coll: ``(T,)`` sum over vertices of the penetration depth ``|sdf|`` where ``sdf < 0`` (metres)."""
    return torch.relu(-sdf).sum(-1)


def contact_energy(sdf: torch.Tensor, active: torch.Tensor, rho: float = 0.05) -> torch.Tensor:
    """E_contact: ``(T,)`` robust pull of active contact vertices onto the scene surface.

    Args:
        sdf: ``(T, C)`` signed distance of the contact vertices, metres.
        active: ``(T, C)`` bool, vertices near the scene with a compatible normal.
        rho: Geman-McClure scale (PROX: 0.05 m).
    """
    return (gmof(sdf.square(), rho) * active).sum(-1)


def friction_energy(
    positions: torch.Tensor,
    in_contact: torch.Tensor,
    normals: torch.Tensor | None,
    fps: float,
    sigma_m_per_s: float = 0.003,
) -> tuple[torch.Tensor, torch.Tensor]:
    """E_fric (LEMO Eq. 5): contact vertices may not sink into or slide along the scene.

    For vertices in contact at frame ``t`` (SDF < 0.01 m), with velocity
    ``v_t = (x_{t+1} - x_t) fps`` and scene normal ``n``:

    * normal term: mean of ``|v . n|`` where ``v . n < 0`` (moving into the surface);
    * tangential term: mean of the tangential speed above ``sigma_m_per_s``.

    Args:
        positions: ``(T, C, 3)`` contact-vertex positions, metres.
        in_contact: ``(T, C)`` bool contact flags (frame ``t`` uses ``in_contact[t]``).
        normals: ``(T, C, 3)`` unit scene normals, or None for +z (LEMO's choice).
        fps: frames per second.
        sigma_m_per_s: tolerated tangential speed, m/s.

    Returns:
        ``(normal, tangential)`` scalars, m/s.
    """
    if positions.shape[0] < 2:
        zero = positions.sum() * 0
        return zero, zero
    v = (positions[1:] - positions[:-1]) * fps  # (T-1, C, 3)
    n = normals[:-1] if normals is not None else torch.tensor([0.0, 0.0, 1.0], dtype=v.dtype).expand_as(v)
    c = in_contact[:-1].to(v.dtype)
    denom = c.sum().clamp_min(1.0)
    vn = (v * n).sum(-1)
    normal = (torch.relu(-vn) * c).sum() / denom
    vt = v - vn[..., None] * n
    speed = torch.sqrt(vt.square().sum(-1) + 1e-12)
    tangential = (torch.relu(speed - sigma_m_per_s) * c).sum() / denom
    return normal, tangential


def velocity_energy(x: torch.Tensor, fps: float) -> torch.Tensor:
    """L2-V baseline: mean squared velocity of ``x (T, ..., 3)`` (m^2/s^2)."""
    return ((x[1:] - x[:-1]) * fps).square().sum(-1).mean() if x.shape[0] > 1 else x.sum() * 0


def acceleration_energy(x: torch.Tensor, fps: float) -> torch.Tensor:
    """L2-A baseline: mean squared acceleration of ``x (T, ..., 3)`` (m^2/s^4)."""
    if x.shape[0] < 3:
        return x.sum() * 0
    return ((x[2:] - 2 * x[1:-1] + x[:-2]) * fps * fps).square().sum(-1).mean()


def dct_basis(n: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``(n, n)`` orthonormal DCT-II basis, rows = frequencies."""
    k = torch.arange(n, dtype=dtype)[:, None]
    t = torch.arange(n, dtype=dtype)[None, :]
    basis = torch.cos(math.pi / n * (t + 0.5) * k) * math.sqrt(2.0 / n)
    basis[0] /= math.sqrt(2.0)
    return basis


#: fraction of the DCT frequencies of a window that :func:`dct_energy` leaves free (0.25 of
#: a window's DCT-II frequencies = below fps / 8, 3.75 Hz at 30 fps)
DCT_KEEP = 0.25


def dct_energy(x: torch.Tensor, keep: float = DCT_KEEP) -> torch.Tensor:
    """DCT baseline: mean squared high-frequency DCT coefficient of ``x (T, ...)`` over time.

    Coefficients above the lowest ``keep`` fraction of frequencies are penalised
    (a low-pass prior on trajectories, as in the DCT baselines LEMO compares with).
    """
    T = x.shape[0]
    if T < 4:
        return x.sum() * 0
    coeffs = dct_basis(T, x.dtype) @ x.reshape(T, -1)
    k0 = max(1, int(round(keep * T)))
    return coeffs[k0:].square().mean() * T
