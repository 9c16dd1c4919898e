"""Front/back flips of Stage 1's per-frame solutions: found and re-fitted before Stage 2.

Stage 1 fits every frame on its own. Where the torso keypoints cannot tell front from back (a
side view, keypoints with left and right swapped), a frame or a stretch of frames can settle
facing 140-180° away from its neighbours; the temporal stages then smooth such a stretch into a
segment instead of removing it. This pass runs between Stage 1 and Stage 2 and needs no ground
truth:

1. **Facing** of every frame: the horizontal direction the torso faces
   (:func:`lemo_phys.fit.metrics.facing_direction` of the posed joints).
2. **Parity:** consecutive frames whose facing differs by more than ``jump_deg`` start a flipped
   stretch (each such jump toggles a parity bit; real turns are far slower: 180° in half a
   second is 12° per frame at 30 fps). Of the two parities the one kept is the one the body
   walks forward in: every frame whose pelvis moves faster than ``walking_speed_m_per_s``
   votes for the parity that faces the way it moves; without such frames (idling), the parity
   with more frames is kept. The frames of the other parity that face more than ``jump_deg``
   away from their nearest kept frame are the suspects.
3. **Re-fit:** each run of suspect frames is fitted again with Stage 1's weight schedule
   (``iterations`` L-BFGS iterations per weight stage, visibility refreshed before each),
   starting from the root orientation and body pose of the nearest kept frame (its own
   translation, the shared shape fixed). A frame takes the re-fit when the re-fit faces the kept
   way and its Stage-1 energy (the last schedule weights) is at most ``1 + energy_tolerance``
   times the flipped solution's; otherwise the flipped solution stays (the data prefer it).

Conventions: world z up, metres, seconds; parameters as :class:`lemo_phys.body.model.BodyParams`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import torch

from lemo_phys.body.model import BodyParams
from lemo_phys.fit.metrics import facing_direction
from lemo_phys.fit.optim import minimise
from lemo_phys.fit.problem import FitProblem, Weights

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FlipConfig:
    """Settings of :func:`repair_flips` (chosen before measuring; not tuned on any benchmark).

    Attributes:
        enabled: run the pass (default True).
        jump_deg: a change of facing between consecutive frames above this toggles the parity
            (default 90°: 2700°/s at 30 fps, no real turn), and a suspect must face more than
            this away from its nearest kept frame.
        walking_speed_m_per_s: frames whose pelvis moves faster than this horizontally vote by
            their direction of travel (default 0.3 m/s).
        iterations: L-BFGS iterations per Stage-1 weight stage of the re-fit (default 20).
        energy_tolerance: the re-fit replaces a flipped frame when its energy is at most
            ``1 + energy_tolerance`` times the flipped one's (default 0.25: temporal coherence
            wins near-ties, the data win clear cases).
        max_run_frames: runs of suspects longer than this are left alone (default 60 frames: a
            long stretch is more likely a real turn the parity misread than a flip).
    """

    enabled: bool = True
    jump_deg: float = 90.0
    walking_speed_m_per_s: float = 0.3
    iterations: int = 20
    energy_tolerance: float = 0.25
    max_run_frames: int = 60

    def __post_init__(self) -> None:
        if not 90.0 <= self.jump_deg < 180.0:
            raise ValueError(f"FlipConfig.jump_deg must be in [90, 180), got {self.jump_deg}")
        if self.iterations < 1 or self.max_run_frames < 1:
            raise ValueError("FlipConfig.iterations and max_run_frames must be >= 1")
        if self.energy_tolerance < 0 or self.walking_speed_m_per_s < 0:
            raise ValueError("FlipConfig.energy_tolerance and walking_speed_m_per_s must be >= 0")


def default_config() -> FlipConfig:
    """The defaults of :class:`FlipConfig`."""
    return FlipConfig()


@dataclass
class FlipReport:
    """What :func:`repair_flips` found and changed (frame indices of the recording).

    Attributes:
        suspects: frames of the minority facing parity.
        repaired: suspects whose re-fit was taken.
        kept: suspects whose flipped solution stayed (the re-fit was worse or faced wrong).
        skipped_runs: ``(start, stop)`` suspect runs longer than ``max_run_frames``, not re-fitted.
        kept_parity_by: "walking direction" or "frame count".
    """

    suspects: list[int] = field(default_factory=list)
    repaired: list[int] = field(default_factory=list)
    kept: list[int] = field(default_factory=list)
    skipped_runs: list[tuple[int, int]] = field(default_factory=list)
    kept_parity_by: str = "frame count"

    def to_json(self) -> dict[str, object]:
        return {"suspects": self.suspects, "repaired": self.repaired, "kept": self.kept,
                "skipped_runs": [list(r) for r in self.skipped_runs], "kept_parity_by": self.kept_parity_by}


def _yaw_rad(forward_xy: np.ndarray) -> np.ndarray:
    return np.arctan2(forward_xy[:, 1], forward_xy[:, 0])


def _wrapped(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def flip_suspects(joints: np.ndarray, fps: float, config: FlipConfig | None = None) -> tuple[np.ndarray, str]:
    """``(T,)`` bool suspects (frames of the facing parity not kept) and how the kept parity was
    chosen, from the canonical joints ``(T, 22, 3)`` of Stage 1 (see the module docstring)."""
    cfg = config or FlipConfig()
    fwd = facing_direction(joints)
    T = len(fwd)
    ok = np.isfinite(fwd).all(axis=1)
    if ok.sum() < 2:
        return np.zeros(T, dtype=bool), "frame count"
    # carry the last finite facing over undefined frames
    idx = np.maximum.accumulate(np.where(ok, np.arange(T), 0))
    first = int(np.argmax(ok))
    idx[:first] = first
    yaw = _yaw_rad(fwd[idx])
    jump = np.abs(_wrapped(np.diff(yaw))) > np.radians(cfg.jump_deg)
    parity = np.concatenate([[0], np.cumsum(jump) % 2]).astype(bool)
    pelvis = np.asarray(joints, dtype=np.float64)[:, 0, :2]
    vel = np.gradient(pelvis, axis=0) * fps if T >= 2 else np.zeros_like(pelvis)
    speed = np.linalg.norm(vel, axis=1)
    moving = (speed > cfg.walking_speed_m_per_s) & ok
    if moving.any():
        forward_way = (fwd[idx] * vel).sum(axis=1) > 0  # faces the way it moves
        votes_for_true = np.sum(forward_way[moving] == parity[moving])  # parity 1 faces forward
        votes_for_false = int(moving.sum()) - votes_for_true
        keep = votes_for_true > votes_for_false
        by = "walking direction"
        if votes_for_true == votes_for_false:
            keep, by = parity.sum() > T / 2, "frame count"
    else:
        keep, by = parity.sum() > T / 2, "frame count"
    other = parity != keep
    kept = np.flatnonzero(~other)
    if len(kept) == 0:
        return np.zeros(T, dtype=bool), by
    nearest = kept[np.abs(np.arange(T)[:, None] - kept[None]).argmin(axis=1)]
    away = np.abs(_wrapped(yaw - yaw[nearest])) > np.radians(cfg.jump_deg)
    return other & away, by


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
    suspects, report.kept_parity_by = flip_suspects(joints, problem.obs.fps, cfg)
    report.suspects = np.flatnonzero(suspects).tolist()
    if not suspects.any():
        return params, report
    kept_fwd = facing_direction(joints)
    out = BodyParams(params.global_orient.clone(), params.transl.clone(), params.body_pose.clone(), params.betas.clone())
    good = np.flatnonzero(~suspects)
    for a, b in _runs(suspects):
        frames = list(range(a, b))
        if b - a > cfg.max_run_frames or len(good) == 0:
            report.skipped_runs.append((a, b))
            report.kept.extend(frames)
            continue
        nearest = good[np.abs(np.arange(a, b)[:, None] - good[None]).argmin(axis=1)]
        sub = FitProblem(problem.model, problem.obs.slice(a, b), problem.scene, problem.priors)
        flipped = params.slice(a, b).detach()
        e_flipped = _per_frame_energy(sub, flipped, schedule[-1])
        go = params.global_orient[nearest].clone()
        tr = params.transl[a:b].clone()
        bp = params.body_pose[nearest].clone()
        be = params.betas.detach()

        def current() -> BodyParams:
            return BodyParams(go, tr, bp, be)

        for k, w in enumerate(schedule):
            sub.refresh_visibility(current().detach())
            minimise([go, tr, bp], lambda w=w: sub.energy(current(), w), cfg.iterations, f"{problem.obs.name} flip re-fit {a}-{b}.{k}")
        refit = current().detach()
        e_refit = _per_frame_energy(sub, refit, schedule[-1])
        refit_fwd = facing_direction(_joints(sub, refit))
        # the re-fit must face like the kept neighbour (within 90°)
        agrees = (refit_fwd * kept_fwd[nearest]).sum(axis=1) > 0
        take = agrees & (e_refit <= (1.0 + cfg.energy_tolerance) * e_flipped)
        for i, t in enumerate(frames):
            if take[i]:
                out.global_orient[t] = refit.global_orient[i]
                out.transl[t] = refit.transl[i]
                out.body_pose[t] = refit.body_pose[i]
                report.repaired.append(t)
            else:
                report.kept.append(t)
        log.info("%s: flip re-fit of frames %d-%d: %d of %d taken (energy re-fit/flipped median %.2f)",
                 problem.obs.name, a, b - 1, int(take.sum()), b - a, float(np.median(e_refit / np.maximum(e_flipped, 1e-12))))
    return out, report


__all__ = ["FlipConfig", "FlipReport", "default_config", "flip_suspects", "repair_flips"]
