"""LEMO Stages 2 and 3: the temporal fit over sliding windows (Alg. 1 and 2).

Stage 2 minimises E_J + E_prior + E_coll (E_contact removed; E_D by keypoint source,
:meth:`TemporalConfig.depth_weight`) + E_smooth (the frozen smoothness encoder) + E_fric per
window, shape fixed. Stage 3 adds E_infill (Eq. 8) from :mod:`lemo_phys.fit.stage3`, and E_D
leaves the vertices near the markers E_infill fills (``InfillTargets.depth_exclude``). Baselines swap E_smooth for an L2 velocity, L2 acceleration
or DCT term (``smooth=``), or drop E_fric (``friction=False``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from lemo_phys.body.model import BodyParams
from lemo_phys.errors import ConfigError
from lemo_phys.fit.energies import DCT_KEEP, dct_basis
from lemo_phys.fit.optim import minimise
from lemo_phys.fit.problem import FitProblem, InfillTargets, Weights
from lemo_phys.fit.windows import Window, anchor_weights, blend_into, make_windows
from lemo_phys.utils.progress import OptimProgress

log = logging.getLogger(__name__)

SmoothTerm = Literal["latent", "l2_velocity", "l2_acceleration", "dct", "none"]

#: weight of each baseline smoothness term (chosen so each smooths about as much as E_smooth)
SMOOTH_WEIGHTS: dict[str, float] = {"latent": 2e3, "l2_velocity": 200.0, "l2_acceleration": 2.0, "dct": 2e4, "none": 0.0}

#: with ``smooth="latent"``, the weight of an added L2 acceleration floor on the joints (see
#: docs/fit.md: our CPU-trained smoothness prior alone does not remove per-frame jitter)
LATENT_ACCELERATION_FLOOR = 4.0


#: weight of the DCT high-frequency floor added to the smoothness term (see docs/fit.md)
HIGH_FREQUENCY_FLOOR = 2e5

#: E_D's weight in Stages 2 and 3 for BlazePose keypoints (:attr:`TemporalConfig.blazepose_depth_weight`;
#: chosen on the tuning suite, docs/prepare.md round 7)
BLAZEPOSE_DEPTH_WEIGHT = 5e6


def _stage2_weights() -> Weights:
    return Weights(joints=1.0, pose=1.0, bend=10.0, collision=1000.0, fric_normal=2000.0, fric_tangent=2000.0, anchor=1e5, depth_anchor=3e5)


@dataclass(frozen=True)
class TemporalConfig:
    """Stage 2/3 settings.

    Attributes:
        window, stride: window length and stride, frames (LEMO: 100, 70).
        iterations: L-BFGS iterations per window.
        init_sigma_frames: Gaussian low-pass (frames) of the starting motion (see
            :func:`smooth_params`; 0 = start from the previous stage as is).
        smooth: which smoothness term (``latent`` = LEMO's learned prior).
        smooth_weight: its weight (None = :data:`SMOOTH_WEIGHTS` of the term).
        latent_acceleration: with ``smooth="latent"``, weight of the L2 acceleration floor
            (:data:`LATENT_ACCELERATION_FLOOR`; 0 = the learned prior alone, as LEMO).
        high_frequency_floor: with ``smooth="latent"``, weight of a DCT high-frequency floor
            (:func:`energies.dct_energy`, :data:`HIGH_FREQUENCY_FLOOR`); 0 = off. The baselines
            keep their single term, as in LEMO's Table 1.
        dct_preconditioning: solve for offsets from the window's start in the DCT basis over
            time, with the frequencies that :func:`energies.dct_energy` penalises scaled by this
            factor (1 = plain per-frame variables). It changes the conditioning, not the energy:
            a stiff high-frequency term otherwise leaves L-BFGS far from the minimum after
            ``iterations`` (see docs/fit.md).
        friction: include E_fric.
        friction_warmup_iterations: with E_fric, L-BFGS iterations of a first pass without it;
            E_fric's contact set (fixed per window) is then taken from that pass's result
            instead of from the starting motion, so a foot that Stage 1 put on the floor in the
            wrong place is not held there (0 = contacts from the start, then ``iterations``).
        weights: the other weights (the smoothness and friction entries are set from above).
        openpose_depth_weight, blazepose_depth_weight: the weight of E_D (the person's point
            cloud) where ``weights`` has none, for keypoints from OpenPose and from BlazePose
            (``lemo-phys prepare``; :data:`lemo_phys.io.body25.KEYPOINT_SOURCES`); 0 = none.
            OpenPose's default 0 is LEMO's; :class:`lemo_phys.fit.pipeline.FitConfig` sets it
            for Stage 2 (:data:`lemo_phys.fit.pipeline.STAGE2_OPENPOSE_DEPTH_WEIGHT`) and Stage 3
            (:data:`lemo_phys.fit.pipeline.STAGE3_OPENPOSE_DEPTH_WEIGHT`, away from the parts the infiller
            fills: ``Stage3InfillConfig.depth_exclude_radius_m``).
            BlazePose's 2D error is correlated over frames, so the temporal stages cannot
            average it out while the depth is measured (:data:`BLAZEPOSE_DEPTH_WEIGHT`, both
            stages). Choices: docs/fit.md (issue 20, seventh round), docs/prepare.md (round 7).
    """

    window: int = 100
    stride: int = 70
    iterations: int = 30
    init_sigma_frames: float = 1.5
    smooth: SmoothTerm = "latent"
    smooth_weight: float | None = None
    latent_acceleration: float = LATENT_ACCELERATION_FLOOR
    high_frequency_floor: float = HIGH_FREQUENCY_FLOOR
    dct_preconditioning: float = 0.1
    friction: bool = True
    friction_warmup_iterations: int = 15
    weights: Weights = field(default_factory=_stage2_weights)
    openpose_depth_weight: float = 0.0
    blazepose_depth_weight: float = BLAZEPOSE_DEPTH_WEIGHT

    def __post_init__(self) -> None:
        for name in ("openpose_depth_weight", "blazepose_depth_weight"):
            w = getattr(self, name)
            if not (isinstance(w, (int, float)) and not isinstance(w, bool) and math.isfinite(w) and w >= 0.0):
                raise ConfigError(f"{name} must be a finite number >= 0, got {w!r}")

    def depth_weight(self, keypoints_source: str) -> float:
        """E_D's weight where ``weights`` has none, for keypoints from ``keypoints_source``
        (one of :data:`lemo_phys.io.body25.KEYPOINT_SOURCES`)."""
        if keypoints_source == "openpose":
            return float(self.openpose_depth_weight)
        if keypoints_source == "blazepose":
            return float(self.blazepose_depth_weight)
        raise ValueError(f"no E_D weight for keypoint source {keypoints_source!r}")

    def resolved_weights(self) -> Weights:
        ws = self.smooth_weight if self.smooth_weight is not None else SMOOTH_WEIGHTS[self.smooth]
        w = self.weights.scaled(smooth=0.0, l2_velocity=0.0, l2_acceleration=0.0, dct=0.0)
        if self.smooth == "latent":
            w = w.scaled(smooth=ws, l2_acceleration=self.latent_acceleration, dct=self.high_frequency_floor)
        elif self.smooth != "none":
            w = w.scaled(**{self.smooth: ws})
        if not self.friction:
            w = w.scaled(fric_normal=0.0, fric_tangent=0.0)
        return w


def smooth_params(params: BodyParams, sigma_frames: float) -> BodyParams:
    """Gaussian low-pass over time of ``params`` (rotations as sign-continuous unit
    quaternions, renormalised; translations linearly): the temporal stages' starting point.

    Stage 1 fits frames independently, so its jitter is far from the smooth optimum; starting
    the windowed optimisation from a low-passed copy lets a few L-BFGS iterations reach it.
    ``sigma_frames <= 0`` returns a copy.
    """
    from scipy.ndimage import gaussian_filter1d

    from lemo_phys.body.rotations import axis_angle_to_quat_wxyz, quat_wxyz_to_axis_angle

    if sigma_frames <= 0 or params.num_frames < 3:
        return BodyParams(params.global_orient.clone(), params.transl.clone(), params.body_pose.clone(), params.betas.clone())

    def rot(aa: torch.Tensor) -> torch.Tensor:
        q = axis_angle_to_quat_wxyz(aa.double()).numpy()  # (T, ..., 4)
        flip = np.cumprod(np.where((q[1:] * q[:-1]).sum(-1) < 0, -1.0, 1.0), axis=0)
        q[1:] *= flip[..., None]
        q = gaussian_filter1d(q, sigma_frames, axis=0, mode="nearest")
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        return quat_wxyz_to_axis_angle(torch.as_tensor(q)).to(aa.dtype)

    tr = torch.as_tensor(gaussian_filter1d(params.transl.double().numpy(), sigma_frames, axis=0, mode="nearest"), dtype=params.transl.dtype)
    return BodyParams(rot(params.global_orient), tr, rot(params.body_pose), params.betas.clone())


def window_variables(
    go: torch.Tensor, tr: torch.Tensor, bp: torch.Tensor, betas: torch.Tensor, precondition: float
) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], Callable[[], BodyParams]]:
    """The optimisation variables of one window and the function that maps them to body
    parameters.

    With ``precondition == 1`` the variables are ``go (n, 3)``, ``tr (n, 3)``, ``bp (n, J, 3)``
    themselves. Otherwise they are offsets from those starting values in the orthonormal DCT
    basis over the window's ``n`` frames, ``x = x0 + B^T S z``, where ``S`` scales the
    frequencies :func:`energies.dct_energy` penalises by ``precondition``. This is a linear
    change of variables: the energy and its minimum are unchanged, and the stiff high
    frequencies get smaller steps.
    """
    n = go.shape[0]
    if precondition == 1.0 or n < 4:
        return (go, tr, bp), lambda: BodyParams(go, tr, bp, betas)
    go0, tr0, bp0 = go.detach(), tr.detach(), bp.detach()
    scale = torch.ones(n, dtype=go0.dtype)
    scale[max(1, int(round(DCT_KEEP * n))) :] = precondition
    synth = dct_basis(n, go0.dtype).T * scale  # (n frames, n frequencies)
    z = (torch.zeros_like(go0), torch.zeros_like(tr0), torch.zeros_like(bp0))

    def offset(x0: torch.Tensor, zi: torch.Tensor) -> torch.Tensor:
        return x0 + (synth @ zi.reshape(n, -1)).reshape(x0.shape)

    return z, lambda: BodyParams(offset(go0, z[0]), offset(tr0, z[1]), offset(bp0, z[2]), betas)


def fill_frames(params: BodyParams, frames: np.ndarray) -> BodyParams:
    """A copy of ``params`` whose ``frames`` (indices, or a ``(T,)`` bool mask) take their root
    orientation and body pose from the nearest other frames: interpolated (normalised linear
    blend of sign-aligned unit quaternions, by frame distance) between the previous and the
    next frame not in ``frames``, or copied from the one there is at an end. Translations and
    the shape are kept. With every frame in ``frames`` (nothing to take from) or none, a copy.

    The temporal stages start from this where Stage 1 left a frame facing away from its
    neighbours (:func:`lemo_phys.fit.flips.flip_suspects`): the starting motion's low-pass and
    E_smooth would otherwise spread the flipped frame into its neighbours.
    """
    from lemo_phys.body.rotations import axis_angle_to_quat_wxyz, quat_wxyz_to_axis_angle

    T = params.num_frames
    mask = np.zeros(T, bool)
    mask[np.asarray(frames)] = True
    out = BodyParams(params.global_orient.clone(), params.transl.clone(), params.body_pose.clone(), params.betas.clone())
    if not mask.any() or mask.all():
        return out
    good = np.flatnonzero(~mask)
    bad = np.flatnonzero(mask)
    pos = np.searchsorted(good, bad)
    prev = good[np.clip(pos - 1, 0, len(good) - 1)]
    nxt = good[np.clip(pos, 0, len(good) - 1)]
    span = np.where(nxt != prev, nxt - prev, 1)
    a = torch.as_tensor(np.where(nxt != prev, (bad - prev) / span, 0.0), dtype=torch.float64)
    for name in ("global_orient", "body_pose"):
        x = getattr(params, name)
        q0 = axis_angle_to_quat_wxyz(x[torch.as_tensor(prev)].double())
        q1 = axis_angle_to_quat_wxyz(x[torch.as_tensor(nxt)].double())
        q1 = torch.where(((q0 * q1).sum(-1, keepdim=True) < 0), -q1, q1)
        w = a.reshape(-1, *([1] * (q0.ndim - 1)))
        q = (1 - w) * q0 + w * q1
        q = q / q.norm(dim=-1, keepdim=True)
        getattr(out, name)[torch.as_tensor(bad)] = quat_wxyz_to_axis_angle(q).to(x.dtype)
    return out


WindowStore = Callable[[Window, BodyParams | None], BodyParams | None]
"""``store(window, None)`` returns a saved result or None; ``store(window, params)`` saves one."""


def fit_temporal(
    problem: FitProblem,
    init: BodyParams,
    config: TemporalConfig,
    what: str,
    infill: Callable[[Window, BodyParams], InfillTargets] | None = None,
    store: WindowStore | None = None,
    exclude_frames: np.ndarray | None = None,
) -> BodyParams:
    """Fit all windows in order; returns the blended sequence (detached).

    Args:
        problem: the recording's energy terms.
        init: ``(T frames)`` starting parameters (Stage 1, or Stage 2 for Stage 3).
        config: settings.
        what: stage name for progress and messages.
        infill: Stage 3 only: the window's infill targets given its starting parameters.
        store: optional per-window persistence (resume).
        exclude_frames: frames (indices or ``(T,)`` bool) whose starting orientation and pose
            are taken from their neighbours (:func:`fill_frames`) before the low-pass; None = none.
    """
    weights = config.resolved_weights()
    # E_D where the stage's own weights have none, by the keypoints' source
    extra_depth = config.depth_weight(problem.obs.keypoints_source)
    if extra_depth and not weights.depth:
        weights = weights.scaled(depth=extra_depth)
    if exclude_frames is not None:
        init = fill_frames(init, exclude_frames)
    init = smooth_params(init, config.init_sigma_frames)
    problem.set_depth_reference(init)
    T = init.num_frames
    windows = make_windows(T, config.window, config.stride)
    result = BodyParams(init.global_orient.clone(), init.transl.clone(), init.body_pose.clone(), init.betas.clone())
    betas = init.betas.reshape(1, -1).clone()
    friction = bool(weights.fric_normal or weights.fric_tangent)
    warmup = config.friction_warmup_iterations if friction and config.friction_warmup_iterations > 0 else 0
    per_window = warmup + config.iterations
    progress = OptimProgress(f"{problem.obs.name} {what} ({len(windows)} windows of {config.window} frames)", len(windows) * per_window)
    try:
        _fit_windows(problem, init, config, weights, windows, result, betas, infill, store, progress, what, warmup)
    finally:
        progress.close()
    if progress.rows:
        log.info("%s", progress.table())
    return BodyParams(result.global_orient, result.transl, result.body_pose, betas)


def _fit_windows(problem, init, config, weights, windows, result, betas, infill, store, progress: OptimProgress, what: str, warmup: int) -> None:
    """The window loop of :func:`fit_temporal` (results blended into ``result`` in place)."""
    for w in windows:
        saved = store(w, None) if store is not None else None
        if saved is not None:
            blend_into(result, saved, w)
            progress.skip(warmup + config.iterations)
            continue
        sl = slice(w.start, w.stop)
        go = init.global_orient[sl].clone()
        tr = init.transl[sl].clone()
        bp = init.body_pose[sl].clone()
        anchor = None
        if w.overlap:
            n = w.overlap
            go[:n], tr[:n], bp[:n] = result.global_orient[w.start : w.start + n], result.transl[w.start : w.start + n], result.body_pose[w.start : w.start + n]
            with torch.no_grad():
                ref = problem.model(BodyParams(go, tr, bp, betas), return_vertices=False).joints
            anchor = (ref, anchor_weights(w))

        (go, tr, bp), current = window_variables(go, tr, bp, betas, config.dct_preconditioning)

        targets = infill(w, current().detach()) if infill is not None else None
        if weights.depth or weights.contact:
            problem.refresh_visibility(current().detach(), sl)
            if targets is not None and targets.depth_exclude is not None:
                problem.drop_visible(targets.depth_exclude, sl)
        label = f"{problem.obs.name} {what} window {w.index}"
        phase = f"window {w.index} ({w.start}-{w.stop - 1})"
        if weights.fric_normal or weights.fric_tangent:
            if config.friction_warmup_iterations > 0:
                no_fric = weights.scaled(fric_normal=0.0, fric_tangent=0.0)
                minimise([go, tr, bp], lambda: problem.energy(current(), no_fric, frames=sl, infill=targets, anchor=anchor), config.friction_warmup_iterations, f"{label} (before friction)",
                         progress=progress, phase=f"{phase} no friction")  # fmt: skip
            hold = targets is not None and targets.hold_distance_m is not None
            problem.set_friction_contacts(current().detach(), sl, held=(targets.contacts, targets.hold_distance_m) if hold else None)
        terms = minimise([go, tr, bp], lambda: problem.energy(current(), weights, frames=sl, infill=targets, anchor=anchor), config.iterations, label,
                         progress=progress, phase=phase)  # fmt: skip
        log.debug("%s %s window %d (frames %d-%d): %s", problem.obs.name, what, w.index, w.start, w.stop - 1, {a: f"{b:.4g}" for a, b in terms.items()})
        params = current().detach()
        if store is not None:
            store(w, params)
        blend_into(result, params, w)
