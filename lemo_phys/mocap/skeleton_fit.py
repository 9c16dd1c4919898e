"""Fit a body model to 3D joint trajectories (used to turn mocap skeletons into body motion).

Two phases, both batched over frames (no Python loop over frames):

1. **Shape**: on up to ``shape_frames`` frames spread over the clip, optimise the shape
   ``betas`` jointly with those frames' poses so the body's joints follow the targets.
2. **Pose**: with the shape fixed, optimise every frame's ``global_orient``, ``transl`` and
   ``body_pose`` against the targets, plus a temporal smoothness term on the pose
   parameters (second differences: steady turning is not penalised) and a small pose-magnitude term (it fixes the twist about bone axes,
   which joint positions do not determine).

Both start from a closed-form root initialisation (Kabsch on the torso joints) and use
L-BFGS by default. The pose phase runs coarse-to-fine in time: every third frame first,
then all frames from the interpolated coarse solution.

Loosely matching joints (mapping weight < 1, e.g. a mocap "Spine" joint that is not
where the body model's spine1 is) get a constant per-clip offset, fixed to the body
part the joint sits on and estimated in the shape phase (at most ``max_offset_m``).
The reported errors are after these offsets: how well the body follows the skeleton.
Errors are reported per joint in metres; a clip whose mean or max error exceeds the
thresholds in :class:`SkeletonFitConfig` is reported as rejected.

**Lead-in.** Many mocap files (CMU's BVH releases among them) start with a reference pose
that blends into the motion over the first frames; the body cannot follow that jump under
the smoothness term, so those frames fit badly (0.2 m) and would reject the whole clip. A
leading run of at most ``max_lead_in_frames`` frames whose worst joint error exceeds
``reject_max_m`` is dropped instead and the rest of the clip is fitted again
(:attr:`SkeletonFitResult.lead_in_frames` says how many were dropped). A bad frame later in
the clip still rejects it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import torch

from lemo_phys.body.model import CANONICAL_JOINTS, BodyModel, BodyParams
from lemo_phys.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle

log = logging.getLogger(__name__)

_TORSO = ("pelvis", "left_hip", "right_hip", "spine1", "spine2", "spine3", "neck", "left_shoulder", "right_shoulder")


@dataclass(frozen=True)
class SkeletonFitConfig:
    """Settings of :func:`fit_body_to_joints` (defaults used by ``lemo-phys ingest``)."""

    shape_frames: int = 48  #: frames used to fit the shape
    shape_iterations: int = 60  #: optimiser steps (L-BFGS: function evaluations) of the shape phase
    pose_iterations: int = 80  #: steps of the pose phase (on the coarse frames)
    coarse_stride: int = 3  #: the pose phase first fits every k-th frame ...
    refine_iterations: int = 25  #: ... then this many steps on all frames
    lr: float = 0.04  #: Adam learning rate (radians / metres per step scale)
    #: "lbfgs" (default; strong-Wolfe line search, ~3x faster than Adam here at equal
    #: accuracy) or "adam" (then ``lr`` applies and iterations are Adam steps)
    optimizer: str = "lbfgs"
    w_smooth: float = 5.0  #: weight of the squared frame-to-frame acceleration of rotations (matrices) and translation
    w_pose: float = 2e-3  #: weight of the squared joint rotation magnitude (rad^2)
    w_shape: float = 1e-2  #: weight pulling phenotype betas towards the average (0.5)
    fit_shape: bool = True  #: fit betas (else keep the model's default shape)
    max_offset_m: float = 0.15  #: bound on the per-clip offset of loosely matching joints (m)
    w_offset: float = 1.0  #: weight of the squared offsets (m^2), keeps them as small as they can be
    reject_mean_m: float = 0.04  #: reject a clip whose mean joint error exceeds this (m)
    reject_max_m: float = 0.15  #: reject a clip whose max joint error exceeds this (m)
    #: a leading run of at most this many frames (0.5 s at ingest's 30 fps) whose worst joint
    #: error exceeds ``reject_max_m`` is a lead-in: dropped, and the rest refitted (0 = off)
    max_lead_in_frames: int = 15


@dataclass
class SkeletonFitResult:
    """Fitted parameters and their joint errors against the targets."""

    params: BodyParams
    joint_names: tuple[str, ...]  #: the target joints, canonical names
    offsets_m: np.ndarray  #: (K, 3) per-joint offsets in the joint's body-part frame (0 for exact matches)
    errors_m: np.ndarray  #: (T, K) per-frame per-joint position error, metres
    accepted: bool
    reason: str = ""
    #: leading frames of the targets dropped as a lead-in (``params`` and ``errors_m`` start after them)
    lead_in_frames: int = 0
    #: worst joint error (m) among the dropped lead-in frames, in the first fit
    lead_in_max_error_m: float = 0.0

    @property
    def lead_in_note(self) -> str:
        """What was dropped, for logs and manifests ('' when nothing was)."""
        if not self.lead_in_frames:
            return ""
        return (
            f"dropped lead-in frames 0-{self.lead_in_frames - 1} of the targets (worst joint error there "
            f"{self.lead_in_max_error_m:.3f} m > the reject threshold)"
        )

    @property
    def mean_error_m(self) -> float:
        return float(self.errors_m.mean())

    @property
    def max_error_m(self) -> float:
        return float(self.errors_m.max())


def _kabsch_rotations(src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Rotations ``R (T, 3, 3)`` minimising ``sum_k w_k |R (src_k - c_s) - (dst_tk - c_d)|^2``.

    ``src (K, 3)`` rest points, ``dst (T, K, 3)`` targets, ``w (K,)`` weights.
    """
    w = w / w.sum()
    c_src = (w[:, None] * src).sum(0)
    c_dst = (w[None, :, None] * dst).sum(1, keepdim=True)
    H = torch.einsum("k,ki,tkj->tij", w, src - c_src, dst - c_dst)
    U, _, Vh = torch.linalg.svd(H)
    d = torch.sign(torch.linalg.det(Vh.transpose(1, 2) @ U.transpose(1, 2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=-1))
    return Vh.transpose(1, 2) @ D @ U.transpose(1, 2)


def _init_root(model: BodyModel, betas: torch.Tensor, targets: torch.Tensor, idx: torch.Tensor, w: torch.Tensor, names: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
    """Closed-form ``global_orient (T, 3)`` and ``transl (T, 3)`` from the torso joints."""
    T = targets.shape[0]
    rest = model(BodyParams.zeros(1, model.num_joints, betas), return_vertices=False).joints[0]  # (22, 3)
    torso = [k for k, n in enumerate(names) if n in _TORSO]
    if len(torso) < 3:
        torso = list(range(len(names)))
    torso_t = torch.tensor(torso)
    src = rest[idx[torso_t]]
    dst = targets[:, torso_t]
    R = _kabsch_rotations(src, dst, w[torso_t])
    ww = (w[torso_t] / w[torso_t].sum())
    c_src = (ww[:, None] * src).sum(0)
    c_dst = (ww[None, :, None] * dst).sum(1)
    j_root = rest[0]
    # world(x) = R (x - j_root) + j_root + transl; match the weighted centroids
    transl = c_dst - torch.einsum("tij,j->ti", R, c_src - j_root) - j_root
    return matrix_to_axis_angle(R), transl.reshape(T, 3)


def _interpolate(frames: torch.Tensor, go: torch.Tensor, tr: torch.Tensor, bp: torch.Tensor, T: int):
    """Parameters at every frame ``0..T-1`` from values at ``frames`` (sorted, first 0, last T-1).

    Translation and joint axis-angles are interpolated linearly; the root orientation by
    normalised quaternion interpolation (hemisphere-aligned), which is wrap-free.
    """
    from lemo_phys.body.rotations import axis_angle_to_quat_wxyz, quat_wxyz_to_axis_angle

    t = torch.arange(T, dtype=go.dtype)
    hi = torch.searchsorted(frames, torch.arange(T), right=False).clamp(1, len(frames) - 1)
    lo = hi - 1
    a = ((t - frames[lo]) / (frames[hi] - frames[lo]).to(go.dtype))
    lerp = lambda x: x[lo] + (x[hi] - x[lo]) * a.reshape(-1, *([1] * (x.dim() - 1)))  # noqa: E731
    q = axis_angle_to_quat_wxyz(go)
    q_lo, q_hi = q[lo], q[hi]
    q_hi = torch.where((q_lo * q_hi).sum(-1, keepdim=True) < 0, -q_hi, q_hi)
    q_t = q_lo + (q_hi - q_lo) * a[:, None]
    return quat_wxyz_to_axis_angle(q_t), lerp(tr), lerp(bp)


def _lbfgs(params: list[torch.Tensor], closure, iterations: int) -> float:
    """L-BFGS with a strong-Wolfe line search; ``iterations`` bounds the function evaluations."""
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=iterations, max_eval=iterations, history_size=20,
                            tolerance_grad=1e-9, tolerance_change=1e-12, line_search_fn="strong_wolfe")

    def full_closure() -> torch.Tensor:
        opt.zero_grad(set_to_none=True)
        loss = closure()
        loss.backward()
        return loss

    return float(opt.step(full_closure).detach())


def _adam(params: list[torch.Tensor], closure, iterations: int, lr: float) -> float:
    opt = torch.optim.Adam(params, lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(iterations, 1), eta_min=lr * 0.05)
    loss = torch.tensor(0.0)
    for _ in range(iterations):
        opt.zero_grad(set_to_none=True)
        loss = closure()
        loss.backward()
        opt.step()
        sched.step()
    return float(loss.detach())


def lead_in_length(errors_m: np.ndarray, threshold_m: float, max_frames: int) -> int:
    """Frames of the lead-in of a fit with per-frame errors ``errors_m (T, K)``: one past the
    last frame among the first ``max_frames`` whose worst joint error exceeds ``threshold_m``
    (0 when none does). Frames after the lead-in window are not looked at."""
    if max_frames <= 0 or errors_m.size == 0:
        return 0
    bad = np.flatnonzero(errors_m[:max_frames].max(axis=1) > threshold_m)
    return int(bad[-1]) + 1 if bad.size else 0


def fit_body_to_joints(
    model: BodyModel,
    targets: np.ndarray,
    joint_names: Sequence[str],
    weights: np.ndarray | None = None,
    config: SkeletonFitConfig = SkeletonFitConfig(),
    betas: torch.Tensor | None = None,
) -> SkeletonFitResult:
    """Fit ``model`` so its canonical joints follow ``targets``; a bad lead-in is dropped
    (see the module doc).

    Args:
        model: the body model.
        targets: ``(T, K, 3)`` metres, world frame, target positions of canonical joints.
        joint_names: ``K`` canonical joint names (see :data:`CANONICAL_JOINTS`).
        weights: ``(K,)`` per-joint weights (default 1).
        config: optimisation settings and rejection thresholds.
        betas: ``(1, S)`` fixed shape; when given the shape phase is skipped.
    """
    first = _fit(model, targets, joint_names, weights, config, betas)
    n = lead_in_length(first.errors_m, config.reject_max_m, config.max_lead_in_frames)
    if n == 0:
        return first
    worst = float(first.errors_m[:n].max())
    T = first.errors_m.shape[0]
    if T - n < 2:
        first.accepted, first.reason = False, f"{first.reason or 'bad fit'}; nothing left after dropping a {n}-frame lead-in"
        return first
    log.info("dropping a %d-frame lead-in (worst joint error %.3f m) and fitting the remaining %d frames again", n, worst, T - n)
    again = _fit(model, np.asarray(targets)[n:], joint_names, weights, replace(config, max_lead_in_frames=0), betas)
    again.lead_in_frames, again.lead_in_max_error_m = n, worst
    return again


def _fit(
    model: BodyModel,
    targets: np.ndarray,
    joint_names: Sequence[str],
    weights: np.ndarray | None,
    config: SkeletonFitConfig,
    betas: torch.Tensor | None,
) -> SkeletonFitResult:
    """One fit of all frames (see the module doc)."""
    targets_np = np.asarray(targets, dtype=np.float64)
    if targets_np.ndim != 3 or targets_np.shape[2] != 3 or targets_np.shape[0] < 1:
        raise ValueError(f"targets must have shape (T, K, 3) with T >= 1, got {targets_np.shape}")
    if not np.isfinite(targets_np).all():
        raise ValueError("targets contain NaN or infinite values")
    unknown = [n for n in joint_names if n not in CANONICAL_JOINTS]
    if unknown:
        raise ValueError(f"unknown canonical joint names {unknown}; expected names from {CANONICAL_JOINTS}")
    if len(joint_names) != targets_np.shape[1]:
        raise ValueError(f"{len(joint_names)} joint names for {targets_np.shape[1]} target joints")
    dtype = torch.float32
    tgt = torch.as_tensor(targets_np, dtype=dtype)
    T, K, _ = tgt.shape
    idx = torch.tensor([CANONICAL_JOINTS.index(n) for n in joint_names])
    w = torch.ones(K, dtype=dtype) if weights is None else torch.as_tensor(np.asarray(weights), dtype=dtype)
    J = model.num_joints

    loose = (w < 1.0).to(dtype)[:, None]  # joints that get a per-clip offset

    def offset_joints(p: BodyParams, offsets: torch.Tensor) -> torch.Tensor:
        """(T, K, 3) canonical joints plus their offsets rotated with their body parts."""
        out = model(p, return_vertices=False)
        o = config.max_offset_m * torch.tanh(offsets / config.max_offset_m) * loose
        return out.joints[:, idx] + torch.einsum("tkij,kj->tki", out.joint_rotations[:, idx], o)

    def joint_loss(p: BodyParams, target: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        joints = offset_joints(p, offsets)
        return (w[None, :, None] * (joints - target) ** 2).sum(-1).mean() * 100.0

    def accel(x: torch.Tensor) -> torch.Tensor:
        """Mean squared second difference over frames (0 for steady motion, wrap-free on matrices)."""
        if x.shape[0] < 3:
            return x.sum() * 0.0
        d2 = x[2:] - 2 * x[1:-1] + x[:-2]
        return (d2 ** 2).reshape(d2.shape[0], -1).sum(-1).mean()


    # ---- phase 1: shape on a subset of frames
    fixed_betas = betas is not None or not config.fit_shape
    betas0 = (betas if betas is not None else model.default_betas()).to(dtype)
    if not fixed_betas:
        sub = torch.linspace(0, T - 1, min(config.shape_frames, T)).round().long().unique()
        go, tr = _init_root(model, betas0, tgt[sub], idx, w, joint_names)
        u = torch.zeros_like(betas0, requires_grad=True)  # betas = sigmoid(u) in (0, 1), 0.5 at u=0
        go = go.clone().requires_grad_(True)
        tr = tr.clone().requires_grad_(True)
        bp = torch.zeros(len(sub), J, 3, dtype=dtype, requires_grad=True)
        off = torch.zeros(K, 3, dtype=dtype, requires_grad=True)

        def closure_shape() -> torch.Tensor:
            b = torch.sigmoid(u)
            p = BodyParams(go, tr, bp, b)
            return (
                joint_loss(p, tgt[sub], off)
                + config.w_pose * (bp ** 2).sum(-1).mean()
                + config.w_shape * ((b - 0.5) ** 2).sum()
                + config.w_offset * (off ** 2).sum(-1).mean()
            )

        if config.optimizer == "lbfgs":
            _lbfgs([u, go, tr, bp, off], closure_shape, config.shape_iterations)
        else:
            _adam([u, go, tr, bp, off], closure_shape, config.shape_iterations, config.lr)
        betas0 = torch.sigmoid(u).detach()
        offsets = off.detach()
    else:
        offsets = torch.zeros(K, 3, dtype=dtype)

    # ---- phase 2: every frame, shape fixed; coarse-to-fine in time (every k-th frame
    # first, then all frames from the interpolated coarse solution)
    def fit_frames(frames: torch.Tensor, init: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None, iterations: int, stride: int = 1):
        if init is None:
            go0, tr0 = _init_root(model, betas0, tgt[frames], idx, w, joint_names)
            bp0 = torch.zeros(len(frames), J, 3, dtype=dtype)
        else:
            go0, tr0, bp0 = init
        go = go0.clone().requires_grad_(True)
        tr = tr0.clone().requires_grad_(True)
        bp = bp0.clone().requires_grad_(True)
        target = tgt[frames]

        def closure_pose() -> torch.Tensor:
            p = BodyParams(go, tr, bp, betas0)
            return (
                joint_loss(p, target, offsets)
                + config.w_pose * (bp ** 2).sum(-1).mean()
                # squared second differences grow as stride^4 for the same motion
                + config.w_smooth / stride**4 * (accel(axis_angle_to_matrix(bp)) + accel(axis_angle_to_matrix(go)) + 10.0 * accel(tr))
            )

        if config.optimizer == "lbfgs":
            _lbfgs([go, tr, bp], closure_pose, iterations)
        else:
            _adam([go, tr, bp], closure_pose, iterations, config.lr)
        return go.detach(), tr.detach(), bp.detach()

    # global_orient is optimised as axis-angle from the closed-form start; its smoothness
    # is measured on rotation matrices, so the 2*pi wrap of axis-angle costs nothing.
    k = config.coarse_stride
    if k > 1 and T >= 4 * k:
        coarse = torch.arange(0, T, k)
        if coarse[-1] != T - 1:
            coarse = torch.cat([coarse, torch.tensor([T - 1])])
        go_c, tr_c, bp_c = fit_frames(coarse, None, config.pose_iterations, stride=k)
        init = _interpolate(coarse, go_c, tr_c, bp_c, T)
        go, tr, bp = fit_frames(torch.arange(T), init, config.refine_iterations)
    else:
        go, tr, bp = fit_frames(torch.arange(T), None, config.pose_iterations)
    params = BodyParams(go.detach(), tr.detach(), bp.detach(), betas0)
    with torch.no_grad():
        errors = (offset_joints(params, offsets) - tgt).norm(dim=-1).numpy()
        offsets_m = (config.max_offset_m * torch.tanh(offsets / config.max_offset_m) * loose).numpy()
    accepted, reason = True, ""
    if errors.mean() > config.reject_mean_m:
        accepted, reason = False, f"mean joint error {errors.mean():.3f} m > {config.reject_mean_m} m"
    elif errors.max() > config.reject_max_m:
        accepted, reason = False, f"max joint error {errors.max():.3f} m > {config.reject_max_m} m"
    return SkeletonFitResult(params, tuple(joint_names), offsets_m, errors, accepted, reason)
