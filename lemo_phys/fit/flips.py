"""Front/back flips of Stage 1's per-frame solutions: found and re-fitted before Stage 2.

Stage 1 fits every frame on its own. Where the torso keypoints cannot tell front from back (a
side view, keypoints with left and right swapped), a frame or a stretch of frames can settle
facing 140-180° away from its neighbours; the temporal stages then smooth such a stretch into a
segment instead of removing it. This pass runs between Stage 1 and Stage 2 and needs no ground
truth:

1. **Facing** of every frame: the horizontal direction the torso faces
   (:func:`lemo_phys.fit.metrics.facing_direction` of the posed joints).
2. **Reference direction:** the facing *axis* is the average of the doubled facing angles
   over ``half_window_frames`` either side (a 180° flip leaves a doubled angle unchanged, so
   flipped frames do not pull it), unwrapped to be continuous in time. Its sign is the one the
   body walks forward along: every frame whose pelvis moves faster than
   ``walking_speed_m_per_s`` votes for the sign pointing the way it moves; without such frames
   (idling) the sign most frames face along wins. Frames facing more than ``suspect_deg`` from
   that direction are the suspects.
3. **Re-fit:** each run of suspect frames is fitted again with the last ``weight_stages`` of
   Stage 1's weight schedule (``iterations`` L-BFGS iterations each, visibility refreshed first;
   Stage 1's frames are independent once the shape is fixed, so all suspects are re-fitted
   together, ``batch_frames`` at a time),
   starting from the root orientation and body pose of the nearest kept frame (its own
   translation, the shared shape fixed). A frame takes the re-fit when the re-fit faces the kept
   way and its Stage-1 energy (the last schedule weights) is at most ``1 + energy_tolerance``
   times the flipped solution's; otherwise the flipped solution stays (the data prefer it).
4. **Temporal start:** :func:`start_suspects` flags the frames of a temporal stage's starting
   motion (Stage 1 after the repair, Stage 2 for Stage 3) that still face away; the stage starts
   them from their neighbours (:func:`lemo_phys.fit.temporal.fill_frames`), so its low-pass and
   E_smooth do not spread a kept flip into a segment (``fill_temporal_start``).

Conventions: world z up, metres, seconds; parameters as :class:`lemo_phys.body.model.BodyParams`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from lemo_phys.body.model import BodyParams
from lemo_phys.fit.metrics import facing_direction
from lemo_phys.fit.optim import minimise
from lemo_phys.fit.problem import FitProblem, Weights

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FlipConfig:
    """Settings of :func:`repair_flips` (``sign_by`` chosen on the tuning suite, docs/fit.md; the others chosen before measuring).

    Attributes:
        enabled: run the pass (default True).
        half_window_frames: the facing axis is averaged over this many frames either side
            (default 5).
        suspect_deg: a frame facing more than this from the reference direction is a suspect
            (default 60°, the "facing wrong" threshold of ``lemo-phys eval``).
        sign_by: what decides the reference direction's sign: ``"frame count"`` (default: the
            sign most frames face along) or ``"walking direction"`` (moving frames vote by their
            direction of travel; wrong on a backward walk).
        walking_speed_m_per_s: with ``sign_by="walking direction"``, frames whose pelvis moves
            faster than this horizontally (over ``half_window_frames`` either side) vote by their
            direction of travel (default 0.3 m/s).
        iterations: L-BFGS iterations per Stage-1 weight stage of the re-fit (default 20).
        weight_stages: the re-fit runs the last this many weight stages of Stage 1's schedule
            (default 1: the re-fit starts from a neighbour's converged pose, so the annealing
            of the first stages is not needed).
        energy_tolerance: the re-fit replaces a flipped frame when its energy is at most
            ``1 + energy_tolerance`` times the flipped one's (default 0.25: temporal coherence
            wins near-ties, the data win clear cases).
        max_run_frames: runs of suspects longer than this are left alone (default 60 frames: a
            long stretch is more likely a real turn the reference misread than a flip).
        batch_frames: suspects re-fitted together at most (default 32; bounds memory).
        fill_temporal_start: Stages 2 and 3 start with the frames that are still suspects in
            their starting motion (a flip whose re-fit the data did not take, or one a stage
            left) filled from their neighbours (:func:`lemo_phys.fit.temporal.fill_frames`), so
            the low-pass and E_smooth do not spread them into a segment (default True).
    """

    enabled: bool = True
    half_window_frames: int = 5
    suspect_deg: float = 60.0
    sign_by: Literal["frame count", "walking direction"] = "frame count"
    walking_speed_m_per_s: float = 0.3
    iterations: int = 20
    weight_stages: int = 1
    energy_tolerance: float = 0.25
    max_run_frames: int = 60
    batch_frames: int = 32
    fill_temporal_start: bool = True

    def __post_init__(self) -> None:
        if not 30.0 <= self.suspect_deg < 180.0:
            raise ValueError(f"FlipConfig.suspect_deg must be in [30, 180), got {self.suspect_deg}")
        if min(self.iterations, self.max_run_frames, self.half_window_frames, self.weight_stages, self.batch_frames) < 1:
            raise ValueError("FlipConfig.iterations, weight_stages, max_run_frames, half_window_frames and batch_frames must be >= 1")
        if self.sign_by not in ("frame count", "walking direction"):
            raise ValueError(f"FlipConfig.sign_by must be 'frame count' or 'walking direction', got {self.sign_by!r}")
        if self.energy_tolerance < 0 or self.walking_speed_m_per_s < 0:
            raise ValueError("FlipConfig.energy_tolerance and walking_speed_m_per_s must be >= 0")


def default_config() -> FlipConfig:
    """The defaults of :class:`FlipConfig`."""
    return FlipConfig()


@dataclass
class FlipReport:
    """What :func:`repair_flips` found and changed (frame indices of the recording).

    Attributes:
        suspects: frames facing more than ``suspect_deg`` from the reference direction.
        repaired: suspects whose re-fit was taken.
        kept: suspects whose flipped solution stayed (the re-fit was worse or faced wrong).
        skipped_runs: ``(start, stop)`` suspect runs longer than ``max_run_frames``, not re-fitted.
        direction_sign_by: what chose the reference direction's sign: "walking direction" or
            "frame count".
    """

    suspects: list[int] = field(default_factory=list)
    repaired: list[int] = field(default_factory=list)
    kept: list[int] = field(default_factory=list)
    skipped_runs: list[tuple[int, int]] = field(default_factory=list)
    direction_sign_by: str = "frame count"

    def to_json(self) -> dict[str, object]:
        return {"suspects": self.suspects, "repaired": self.repaired, "kept": self.kept,
                "skipped_runs": [list(r) for r in self.skipped_runs], "direction_sign_by": self.direction_sign_by}


def _yaw_rad(forward_xy: np.ndarray) -> np.ndarray:
    return np.arctan2(forward_xy[:, 1], forward_xy[:, 0])


def flip_suspects(joints: np.ndarray, fps: float, config: FlipConfig | None = None) -> tuple[np.ndarray, str]:
    """``(T,)`` bool suspects (frames facing more than ``suspect_deg`` from the reference
    direction) and how the reference's sign was chosen, from the canonical joints ``(T, 22, 3)``
    of Stage 1 (see the module docstring)."""
    cfg = config or FlipConfig()
    fwd = facing_direction(joints)
    T = len(fwd)
    ok = np.isfinite(fwd).all(axis=1)
    if ok.sum() < 2:
        return np.zeros(T, dtype=bool), "frame count"
    yaw = np.where(ok, _yaw_rad(np.nan_to_num(fwd)), 0.0)
    # the facing *axis*: doubled angles, blind to 180° flips, averaged over +-half_window frames
    z = np.where(ok, np.exp(2j * yaw), 0.0)
    k = np.ones(2 * cfg.half_window_frames + 1)
    zs = np.convolve(z, k, mode="same")
    axis = np.unwrap(np.angle(zs)) / 2.0  # continuous in time
    ref = np.stack([np.cos(axis), np.sin(axis)], axis=1)
    agrees = (fwd * ref).sum(axis=1) > 0  # the frame faces along +axis
    n_plus = int(np.sum(agrees & ok))
    sign, by = (1.0 if n_plus >= int(ok.sum()) - n_plus else -1.0), "frame count"
    if cfg.sign_by == "walking direction":
        pelvis = np.asarray(joints, dtype=np.float64)[:, 0, :2]
        h = min(cfg.half_window_frames, T - 1)
        ahead, behind = np.minimum(np.arange(T) + h, T - 1), np.maximum(np.arange(T) - h, 0)
        vel = (pelvis[ahead] - pelvis[behind]) * fps / np.maximum(ahead - behind, 1)[:, None]
        moving = (np.linalg.norm(vel, axis=1) > cfg.walking_speed_m_per_s) & ok
        plus_forward = (ref * vel).sum(axis=1) > 0  # +axis points the way the pelvis moves
        votes = int(np.sum(plus_forward[moving])) - int(np.sum(~plus_forward[moving]))
        if moving.any() and votes != 0:
            sign, by = (1.0 if votes > 0 else -1.0), "walking direction"
    cos = np.clip(sign * (fwd * ref).sum(axis=1), -1.0, 1.0)
    off = np.degrees(np.arccos(np.where(ok, cos, 1.0)))
    return off > cfg.suspect_deg, by


def start_suspects(problem: FitProblem, params: BodyParams, config: FlipConfig | None = None) -> np.ndarray | None:
    """Frames of ``params`` (all frames of ``problem``) a temporal stage should not start from:
    the :func:`flip_suspects` of its posed joints, in runs of at most ``max_run_frames``
    (longer runs are more likely a turn the reference misread); None when the pass or
    ``fill_temporal_start`` is off or nothing is suspect."""
    cfg = config or FlipConfig()
    if not (cfg.enabled and cfg.fill_temporal_start) or params.num_frames < 3:
        return None
    suspects, _ = flip_suspects(_joints(problem, params), problem.obs.fps, cfg)
    for a, b in _runs(suspects):
        if b - a > cfg.max_run_frames:
            suspects[a:b] = False
    return np.flatnonzero(suspects) if suspects.any() else None


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _per_frame_energy(problem: FitProblem, params: BodyParams, w: Weights) -> np.ndarray:
    """``(T,)`` Stage-1 energy of each frame of ``problem`` at ``params`` (visibility refreshed)."""
    problem.refresh_visibility(params)
    out = np.empty(params.num_frames)
    with torch.no_grad():
        for t in range(params.num_frames):
            total, _ = problem.energy(params.slice(t, t + 1), w, frames=slice(t, t + 1))
            out[t] = float(total)
    return out


def _joints(problem: FitProblem, params: BodyParams) -> np.ndarray:
    with torch.no_grad():
        return problem.model(params, return_vertices=False).joints.double().numpy()


def repair_flips(
    problem: FitProblem, params: BodyParams, schedule: tuple[Weights, ...], config: FlipConfig | None = None
) -> tuple[BodyParams, FlipReport]:
    """Find and re-fit the front/back flips of Stage 1's ``params`` (all frames of ``problem``).

    Args:
        problem: the recording's fit problem (its observations, scene and priors).
        params: Stage 1's parameters of every frame (one shared ``betas``).
        schedule: Stage 1's weight stages (:attr:`lemo_phys.fit.stage1.Stage1Config.schedule`);
            the last one scores the hypotheses.
        config: :class:`FlipConfig`.

    Returns:
        The parameters with the repaired frames replaced (a new object; ``params`` is unchanged)
        and a :class:`FlipReport`.
    """
    cfg = config or FlipConfig()
    report = FlipReport()
    T = params.num_frames
    if not cfg.enabled or T < 3:
        return params, report
    joints = _joints(problem, params)
    suspects, report.direction_sign_by = flip_suspects(joints, problem.obs.fps, cfg)
    report.suspects = np.flatnonzero(suspects).tolist()
    if not suspects.any():
        return params, report
    kept_fwd = facing_direction(joints)
    out = BodyParams(params.global_orient.clone(), params.transl.clone(), params.body_pose.clone(), params.betas.clone())
    good = np.flatnonzero(~suspects)
    todo: list[int] = []
    for a, b in _runs(suspects):
        if b - a > cfg.max_run_frames or len(good) == 0:
            report.skipped_runs.append((a, b))
            report.kept.extend(range(a, b))
        else:
            todo.extend(range(a, b))
    # the frames of Stage 1 are independent (the shape is fixed here), so the suspects are
    # re-fitted together, in batches of at most batch_frames
    for s0 in range(0, len(todo), cfg.batch_frames):
        frames = np.asarray(todo[s0 : s0 + cfg.batch_frames])
        nearest = good[np.abs(frames[:, None] - good[None]).argmin(axis=1)]
        sub = FitProblem(problem.model, problem.obs.take(frames), problem.scene, problem.priors)
        sel = torch.as_tensor(frames)
        flipped = BodyParams(params.global_orient[sel], params.transl[sel], params.body_pose[sel], params.betas).detach()
        e_flipped = _per_frame_energy(sub, flipped, schedule[-1])
        go = params.global_orient[torch.as_tensor(nearest)].detach().clone()
        tr = params.transl[sel].detach().clone()
        bp = params.body_pose[torch.as_tensor(nearest)].detach().clone()
        be = params.betas.detach()

        def current() -> BodyParams:
            return BodyParams(go, tr, bp, be)

        for k, w in enumerate(schedule[-cfg.weight_stages:]):
            sub.refresh_visibility(current().detach())
            minimise([go, tr, bp], lambda w=w: sub.energy(current(), w), cfg.iterations, f"{problem.obs.name} flip re-fit {k}")
        refit = current().detach()
        e_refit = _per_frame_energy(sub, refit, schedule[-1])
        refit_fwd = facing_direction(_joints(sub, refit))
        # the re-fit must face like the kept neighbour (within 90°)
        agrees = (refit_fwd * kept_fwd[nearest]).sum(axis=1) > 0
        take = agrees & (e_refit <= (1.0 + cfg.energy_tolerance) * e_flipped)
        for i, t in enumerate(frames.tolist()):
            if take[i]:
                out.global_orient[t] = refit.global_orient[i]
                out.transl[t] = refit.transl[i]
                out.body_pose[t] = refit.body_pose[i]
                report.repaired.append(t)
            else:
                report.kept.append(t)
        log.info("%s: flip re-fit of %d frames (%s): %d taken (energy re-fit/flipped median %.2f)", problem.obs.name, len(frames),
                 ", ".join(map(str, frames[:8].tolist())) + (" ..." if len(frames) > 8 else ""), int(take.sum()),
                 float(np.median(e_refit / np.maximum(e_flipped, 1e-12))))
    report.repaired.sort()
    report.kept.sort()
    return out, report


__all__ = ["FlipConfig", "FlipReport", "default_config", "flip_suspects", "repair_flips", "start_suspects"]
