"""Marker-window representations for LEMO's two motion priors (torch, batched, differentiable).

Conventions: markers are ``(B, T, M, 3)`` metres, world z-up, floor at ``z = 0``, 30 fps.

Smoothness prior (81 markers, ``SSM2_81`` order)
    :func:`canonicalise` subtracts C7 of frame 0 and rotates about z so that +x is the
    horizontal right-hip minus left-hip direction of frame 0 (z up, ``y = z x x`` = forward).
    LEMO used its SMPL-X hip joints; we have markers only, so the "hips" are the pelvis
    markers: left = mean(LFWT, LBWT), right = mean(RFWT, RBWT) (the four waist markers sit
    on the rigid pelvis, unlike the thigh markers LTHI/RTHI which move with the femur).
    :func:`smooth_features` normalises (per-dim mean, one scalar std; :class:`NormStats`)
    and takes frame differences -> ``(B, 1, 3M, T-1)``, row ``3*m + axis``; the differences
    are further divided by one scalar velocity std (``NormStats.vel_std``, RMS of the train
    differences) so the map has unit scale -- a deviation from LEMO (whose map is ~0.005 in
    magnitude), made because the autoencoder did not learn within a CPU budget at LEMO's scale.

Infiller (67 markers, ``SSM2_67`` order)
    :func:`to_local` gives per frame: the pelvis (mean of the four waist markers) and the 67
    markers relative to the root (pelvis projected to the floor) with the heading removed,
    the root floor velocity (2, in the previous frame's heading frame) and the yaw rate (1),
    as in LEMO. Heading = horizontal ``across`` vector (RSHO - LSHO) + (RTHI - LTHI),
    Gaussian-smoothed over time (sigma 20 frames; a fixed 1-D convolution with replicate
    padding, so it is differentiable), facing = ``z x across``. Velocities are defined
    backwards (frame 0 has zero velocity) so :func:`to_global` inverts :func:`to_local`
    exactly given the anchor (root xy and yaw of frame 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from lemo_phys.body.markers import FOOT_CONTACT_MARKERS, SSM2_67, SSM2_81

FPS = 30.0
WINDOW = 120
HEADING_SIGMA = 20.0

_I81 = {n: i for i, n in enumerate(SSM2_81)}
_I67 = {n: i for i, n in enumerate(SSM2_67)}
C7 = _I81["C7"]
LEFT_HIP = (_I81["LFWT"], _I81["LBWT"])
RIGHT_HIP = (_I81["RFWT"], _I81["RBWT"])
PELVIS = (_I67["LFWT"], _I67["LBWT"], _I67["RFWT"], _I67["RBWT"])
FOOT_IDX_67 = tuple(_I67[n] for n in FOOT_CONTACT_MARKERS)
N_LOCAL_BODY = 3 * (len(SSM2_67) + 1)  # pelvis + 67 markers = 204
N_LOCAL_ROWS = N_LOCAL_BODY + 4  # + 4 contact rows = 208


def _check(markers: torch.Tensor, n: int) -> torch.Tensor:
    if markers.ndim == 3:
        markers = markers[None]
    if markers.ndim != 4 or markers.shape[-2:] != (n, 3):
        raise ValueError(f"markers must be (B, T, {n}, 3) or (T, {n}, 3), got {tuple(markers.shape)}")
    return markers


def _yaw_matrix(cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotation about z by the angle (cos, sin): ``(..., 3, 3)``, world-from-local."""
    z, o = torch.zeros_like(cos), torch.ones_like(cos)
    return torch.stack(
        [torch.stack([cos, -sin, z], -1), torch.stack([sin, cos, z], -1), torch.stack([z, z, o], -1)], -2
    )


# ------------------------------------------------------------------ smoothness prior


def canonical_frame(markers: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Origin ``(B, 3)`` (C7 of frame 0) and rotation ``(B, 3, 3)`` world-from-canonical."""
    m0 = markers[:, 0]
    across = m0[:, list(RIGHT_HIP)].mean(1) - m0[:, list(LEFT_HIP)].mean(1)
    ax, ay = across[:, 0], across[:, 1]
    norm = torch.sqrt(ax * ax + ay * ay + 1e-12)
    return m0[:, C7], _yaw_matrix(ax / norm, ay / norm)


def canonicalise(markers: torch.Tensor) -> torch.Tensor:
    """``(B, T, 81, 3)`` world -> canonical frame of frame 0 (see module doc)."""
    markers = _check(markers, len(SSM2_81))
    origin, rot = canonical_frame(markers)
    return torch.einsum("btmi,bij->btmj", markers - origin[:, None, None], rot)


@dataclass
class NormStats:
    """Per-dim mean ``(3M,)`` and one scalar std of canonical marker positions (train split),
    plus ``vel_std``: one scalar std of the frame differences of the normalised positions
    (1.0 reproduces LEMO's map; we divide by it so the map has unit scale -- see docs)."""

    mean: torch.Tensor
    std: float
    vel_std: float = 1.0

    def to_dict(self) -> dict:
        return {"mean": self.mean.detach().cpu().float(), "std": float(self.std), "vel_std": float(self.vel_std)}

    @classmethod
    def from_dict(cls, d: dict) -> "NormStats":
        return cls(torch.as_tensor(d["mean"], dtype=torch.float32), float(d["std"]), float(d.get("vel_std", 1.0)))

    @classmethod
    def identity(cls, dims: int) -> "NormStats":
        return cls(torch.zeros(dims), 1.0)


def compute_norm_stats(canonical_windows: list[torch.Tensor] | torch.Tensor) -> NormStats:
    """Stats of canonical windows ``(B, T, M, 3)`` (or a list of them)."""
    if isinstance(canonical_windows, torch.Tensor):
        canonical_windows = [canonical_windows]
    flat = torch.cat([w.reshape(-1, w.shape[-2] * 3).double() for w in canonical_windows])
    mean = flat.mean(0)
    std = (flat - mean).std().item()
    diffs = torch.cat([(w[:, 1:] - w[:, :-1]).reshape(-1).double() for w in canonical_windows]) / std
    vel_std = float(torch.sqrt((diffs**2).mean())) if diffs.numel() else 1.0
    return NormStats(mean.float(), float(std), vel_std if vel_std > 0 else 1.0)


def smooth_features(markers: torch.Tensor, stats: NormStats, canonical: bool = False) -> torch.Tensor:
    """World markers ``(B, T, 81, 3)`` -> normalised velocity map ``(B, 1, 243, T-1)``."""
    x = markers if canonical else canonicalise(markers)
    b, t, m, _ = x.shape
    x = (x.reshape(b, t, m * 3) - stats.mean.to(x)) / stats.std
    return ((x[:, 1:] - x[:, :-1]) / stats.vel_std).transpose(1, 2)[:, None]


# ------------------------------------------------------------------ infiller (local)


def gaussian_kernel(sigma: float = HEADING_SIGMA) -> torch.Tensor:
    radius = int(math.ceil(3 * sigma))
    t = torch.arange(-radius, radius + 1, dtype=torch.float64)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    return (k / k.sum()).float()


def gaussian_smooth_time(x: torch.Tensor, sigma: float = HEADING_SIGMA) -> torch.Tensor:
    """Smooth ``(B, T, C)`` along T with a fixed Gaussian conv (replicate padding)."""
    if sigma <= 0:
        return x
    k = gaussian_kernel(sigma).to(x)
    r = (k.numel() - 1) // 2
    b, t, c = x.shape
    y = x.transpose(1, 2).reshape(b * c, 1, t)
    y = F.pad(y, (r, r), mode="replicate")
    y = F.conv1d(y, k.view(1, 1, -1))
    return y.reshape(b, c, t).transpose(1, 2)


def heading(markers67: torch.Tensor, sigma: float = HEADING_SIGMA) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame (cos, sin) ``(B, T)`` of the smoothed across (local +x) direction."""
    i = _I67
    across = (markers67[..., i["RSHO"], :] - markers67[..., i["LSHO"], :]) + (
        markers67[..., i["RTHI"], :] - markers67[..., i["LTHI"], :]
    )
    across = gaussian_smooth_time(across[..., :2], sigma)
    norm = torch.sqrt((across**2).sum(-1) + 1e-12)
    return across[..., 0] / norm, across[..., 1] / norm


def pelvis(markers67: torch.Tensor) -> torch.Tensor:
    return markers67[..., list(PELVIS), :].mean(-2)


@dataclass
class LocalMotion:
    """Infiller representation. ``body (B, T, 204)`` (pelvis + 67 markers, local),
    ``contacts (B, T, 4)``, ``vel (B, T, 3)`` (root vx, vy in the previous heading frame,
    yaw rate; frame 0 is zero), ``anchor (B, 3)`` (root x, y and yaw of frame 0)."""

    body: torch.Tensor
    contacts: torch.Tensor
    vel: torch.Tensor
    anchor: torch.Tensor

    def rows(self) -> torch.Tensor:
        """Channel-0 map rows ``(B, T, 208)``: body then contacts."""
        return torch.cat([self.body, self.contacts], -1)


def to_local(markers67: torch.Tensor, contacts: torch.Tensor | None = None, sigma: float = HEADING_SIGMA) -> LocalMotion:
    """World markers ``(B, T, 67, 3)`` (+ contacts ``(B, T, 4)``) -> :class:`LocalMotion`."""
    markers67 = _check(markers67, len(SSM2_67))
    b, t = markers67.shape[:2]
    cos, sin = heading(markers67, sigma)
    yaw = torch.atan2(sin, cos)
    pel = pelvis(markers67)
    root = torch.cat([pel[..., :2], torch.zeros_like(pel[..., 2:])], -1)
    rot = _yaw_matrix(cos, sin)  # world-from-local (B, T, 3, 3)
    pts = torch.cat([pel[:, :, None], markers67], 2) - root[:, :, None]
    local = torch.einsum("btmi,btij->btmj", pts, rot)  # R^T p
    d = root[:, 1:] - root[:, :-1]
    dloc = torch.einsum("bti,btij->btj", d, rot[:, :-1])[..., :2]
    dyaw = torch.atan2(torch.sin(yaw[:, 1:] - yaw[:, :-1]), torch.cos(yaw[:, 1:] - yaw[:, :-1]))
    vel = torch.cat([dloc, dyaw[..., None]], -1)
    vel = torch.cat([torch.zeros_like(vel[:, :1]), vel], 1)
    if contacts is None:
        contacts = torch.zeros(b, t, 4, dtype=markers67.dtype, device=markers67.device)
    contacts = contacts.to(markers67.dtype)
    if contacts.ndim == 2:
        contacts = contacts[None]
    anchor = torch.stack([root[:, 0, 0], root[:, 0, 1], yaw[:, 0]], -1)
    return LocalMotion(local.reshape(b, t, -1), contacts, vel, anchor)


def to_global(body: torch.Tensor, vel: torch.Tensor, anchor: torch.Tensor) -> torch.Tensor:
    """Integrate the root back: ``body (B, T, 204)``, ``vel (B, T, 3)``, ``anchor (B, 3)``
    -> world markers ``(B, T, 68, 3)`` (index 0 is the pelvis, then the 67 markers)."""
    b, t = body.shape[:2]
    yaw = anchor[:, 2:3] + torch.cumsum(vel[..., 2], 1) - vel[:, :1, 2]
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    rot = _yaw_matrix(cos, sin)
    dloc = torch.cat([vel[..., :2], torch.zeros_like(vel[..., :1])], -1)
    # world displacement of step t uses the heading of frame t-1
    dworld = torch.einsum("btij,btj->bti", rot[:, :-1], dloc[:, 1:])
    start = torch.cat([anchor[:, :2], torch.zeros_like(anchor[:, :1])], -1)[:, None]
    root = torch.cat([start, start + torch.cumsum(dworld, 1)], 1)
    pts = body.reshape(b, t, -1, 3)
    return torch.einsum("btij,btmj->btmi", rot, pts) + root[:, :, None]
