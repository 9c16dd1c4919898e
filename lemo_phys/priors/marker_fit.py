"""Fit the body model to marker trajectories (for evaluating the infiller, LEMO Table 3).

A short, batched L-BFGS fit of ``global_orient``, ``transl`` and ``body_pose`` (axis-angle,
radians; no quaternions are used) with the shape ``betas`` fixed, against target markers
``(T, M, 3)`` (world z-up metres, 30 fps). Terms:

* ``mean |marker(params) - target|^2`` (m^2) over all frames and markers;
* ``w_smooth * mean |second difference|^2`` of transl (m) and body_pose / global_orient (rad);
* ``w_pose * mean |body_pose|^2`` (rad^2; fixes twists the markers do not determine);
* with ``contacts (T, 4)`` [LHEE, RHEE, LTOE, RTOE]: ``w_contact * mean`` over contact
  entries of (frame-to-frame displacement^2 + height above the floor^2) of those markers --
  LEMO's contact term (feet in contact do not slide and touch the floor).

Initialisation: the root from a closed-form Kabsch fit of the rest-pose markers to the
targets in every frame (torso markers), zero joint rotations (the mean pose).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from lemo_phys.body.markers import FOOT_CONTACT_MARKERS
from lemo_phys.body.model import BodyModel, BodyParams
from lemo_phys.body.rotations import matrix_to_axis_angle

_TORSO = ("C7", "CLAV", "STRN", "T8", "T10", "LFWT", "RFWT", "LBWT", "RBWT", "LSHO", "RSHO", "LBAK", "RBAK")


@dataclass(frozen=True)
class MarkerFitConfig:
    """Settings of :func:`fit_body_to_markers`."""

    iterations: int = 150  #: L-BFGS function evaluations (ground-truth markers: ~1.4 cm joint error at 200)
    w_smooth: float = 0.1  #: weight of squared second differences (per frame^2)
    w_pose: float = 1e-4  #: weight of squared joint rotations (rad^2)
    w_contact: float = 1.0  #: weight of the contact term (m^2)
    floor_z: float = 0.0  #: floor height (m)


def _kabsch(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """Rotations ``(T, 3, 3)`` aligning centred ``src (K, 3)`` to centred ``dst (T, K, 3)``."""
    s = src - src.mean(0)
    d = dst - dst.mean(1, keepdim=True)
    H = torch.einsum("ki,tkj->tij", s, d)
    U, _, Vh = torch.linalg.svd(H)
    det = torch.sign(torch.linalg.det(Vh.transpose(1, 2) @ U.transpose(1, 2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(det), torch.ones_like(det), det], -1))
    return Vh.transpose(1, 2) @ D @ U.transpose(1, 2)


def fit_body_to_markers(
    model: BodyModel,
    targets: np.ndarray,
    marker_names: Sequence[str],
    betas: np.ndarray | torch.Tensor,
    contacts: np.ndarray | None = None,
    config: MarkerFitConfig = MarkerFitConfig(),
) -> BodyParams:
    """Fit ``model`` with fixed ``betas (S,)`` or ``(1, S)`` to ``targets (T, M, 3)`` metres
    (markers ``marker_names``, world z-up). ``contacts (T, 4)`` bool (order
    :data:`~lemo_phys.body.markers.FOOT_CONTACT_MARKERS`) adds the contact term; the foot
    markers must be among ``marker_names`` then. Returns the fitted :class:`BodyParams`."""
    tgt = torch.as_tensor(np.asarray(targets), dtype=torch.float32)
    if tgt.ndim != 3 or tgt.shape[1] != len(marker_names) or tgt.shape[2] != 3:
        raise ValueError(f"targets must be (T, {len(marker_names)}, 3), got {tuple(tgt.shape)}")
    if not torch.isfinite(tgt).all():
        raise ValueError("targets contain NaN or infinite values; infill them first")
    T = tgt.shape[0]
    betas_t = torch.as_tensor(np.asarray(betas), dtype=torch.float32).reshape(1, -1)
    names = list(marker_names)
    rest = model(BodyParams.zeros(1, model.num_joints, betas_t), return_vertices=False, markers=names)
    rest_m, j_root = rest.markers[0], rest.joints[0, 0]
    torso = [k for k, n in enumerate(names) if n in _TORSO]
    torso = torso if len(torso) >= 3 else list(range(len(names)))
    R = _kabsch(rest_m[torso], tgt[:, torso])
    c_src, c_dst = rest_m[torso].mean(0), tgt[:, torso].mean(1)
    go = matrix_to_axis_angle(R).clone().requires_grad_(True)
    tr = (c_dst - torch.einsum("tij,j->ti", R, c_src - j_root) - j_root).clone().requires_grad_(True)
    bp = torch.zeros(T, model.num_joints, 3, requires_grad=True)
    foot_idx = None
    if contacts is not None:
        c = torch.as_tensor(np.asarray(contacts, dtype=bool))
        if c.shape != (T, 4):
            raise ValueError(f"contacts must be (T, 4) = ({T}, 4), got {tuple(c.shape)}")
        missing = [n for n in FOOT_CONTACT_MARKERS if n not in names]
        if missing:
            raise ValueError(f"contact term needs the foot markers {missing} among marker_names")
        foot_idx = [names.index(n) for n in FOOT_CONTACT_MARKERS]
        c_pair = (c[1:] & c[:-1]).float()
        c_now = c.float()

    def acc(x: torch.Tensor) -> torch.Tensor:
        return (x[2:] - 2 * x[1:-1] + x[:-2]).pow(2).mean() if T >= 3 else x.sum() * 0

    opt = torch.optim.LBFGS([go, tr, bp], lr=1.0, max_iter=config.iterations, max_eval=config.iterations,
                            history_size=20, tolerance_grad=1e-9, tolerance_change=1e-12, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad(set_to_none=True)
        out = model(BodyParams(go, tr, bp, betas_t), return_vertices=False, markers=names)
        m = out.markers
        loss = (m - tgt).pow(2).sum(-1).mean()
        loss = loss + config.w_smooth * (acc(tr) + acc(go) + acc(bp)) + config.w_pose * bp.pow(2).mean()
        if foot_idx is not None:
            f = m[:, foot_idx]
            slide = (f[1:] - f[:-1]).pow(2).sum(-1)
            height = (f[..., 2] - config.floor_z).pow(2)
            loss = loss + config.w_contact * ((slide * c_pair).sum() / c_pair.sum().clamp_min(1)
                                              + (height * c_now).sum() / c_now.sum().clamp_min(1))
        loss.backward()
        return loss

    opt.step(closure)
    return BodyParams(go.detach(), tr.detach(), bp.detach(), betas_t)
