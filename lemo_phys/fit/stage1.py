"""LEMO Stage 1: per-frame PROX fitting, batched over the frames of a window.

E_PROX = E_J + lambda_D E_D + E_prior (pose, bending, shape) + lambda_contact E_contact
+ lambda_coll E_coll. Frames are independent except for the shape (one ``betas`` for the
recording). Schedule (PROX-like): a root-only phase on torso keypoints and depth, then
weight stages with decreasing prior weights; visibility refreshed before each stage.
Windows of ``window`` frames are fitted in turn, each warm-started from the previous
window's last frame (poses) and its own torso initialisation (root).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field

import torch

from lemo_phys.body.model import BodyParams
from lemo_phys.errors import ConfigError
from lemo_phys.fit.init import InitConfig, choose_start_poses, initialise_root
from lemo_phys.fit.optim import minimise
from lemo_phys.fit.problem import FitProblem, Weights
from lemo_phys.utils.progress import OptimProgress

log = logging.getLogger(__name__)


def _stage1_schedule() -> tuple[Weights, ...]:
    base = Weights(joints=1.0, depth=2e5, contact=0.0, collision=0.0)
    return (
        base.scaled(pose=20.0, bend=50.0, shape=100.0),
        base.scaled(pose=5.0, bend=20.0, shape=30.0, collision=200.0, contact=1e3),
        base.scaled(pose=1.0, bend=10.0, shape=10.0, collision=1000.0, contact=1e4),
    )


@dataclass(frozen=True)
class Stage1Config:
    """Stage-1 settings.

    Attributes:
        root_iterations: L-BFGS iterations of the root-only phase.
        iterations: L-BFGS iterations per weight stage.
        final_iterations: L-BFGS iterations of the last weight stage (None = ``iterations``;
            what a cap saves and costs: docs/fit.md, Speed).
        schedule: weights of each stage (PROX anneals the priors down and the scene terms up).
        root_weights: weights of the root-only phase (torso keypoints and depth).
        init: initialisation settings.
        start_poses: after the root-only phase, start each frame from the best of its warm
            start and the shipped start-pose bank (:func:`lemo_phys.fit.init.choose_start_poses`);
            without it Stage 1 does not reach sitting poses.
    """

    root_iterations: int = 20
    iterations: int = 40
    final_iterations: int | None = None
    schedule: tuple[Weights, ...] = field(default_factory=_stage1_schedule)
    root_weights: Weights = field(default_factory=lambda: Weights(joints=1.0, depth=2e5))
    init: InitConfig = field(default_factory=InitConfig)
    start_poses: bool = True

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.root_iterations < 0 or (self.final_iterations is not None and self.final_iterations < 1):
            raise ConfigError(f"stage-1 iterations must be >= 1 (root >= 0), got {self.root_iterations}, {self.iterations}, {self.final_iterations}")

    def stage_iterations(self, k: int) -> int:
        """L-BFGS iterations of weight stage ``k`` of ``schedule``."""
        last = k == len(self.schedule) - 1
        return self.final_iterations if last and self.final_iterations is not None else self.iterations


@functools.lru_cache(maxsize=4)
def _start_poses(body_model: str):
    from lemo_phys.priors.start_poses import load_start_poses_for

    bank = load_start_poses_for(body_model)
    if bank is None:
        log.warning("the start-pose bank is not for the %r body model: Stage 1 starts from its warm start only", body_model)
    return bank


def fit_stage1(
    problem: FitProblem,
    config: Stage1Config = Stage1Config(),
    betas: torch.Tensor | None = None,
    pose_init: torch.Tensor | None = None,
) -> BodyParams:
    """Stage 1 over all frames of ``problem``; returns detached parameters (shared betas).

    Args:
        betas: starting shape (default: the model's average).
        pose_init: ``(21, 3)`` starting body pose of every frame (warm start from the previous
            window's last frame; default: rest pose).
    """
    model = problem.model
    betas0 = (model.default_betas() if betas is None else betas).reshape(1, -1).float().clone()
    params = initialise_root(model, problem.obs, betas0, config.init)
    if pose_init is not None:
        params.body_pose = pose_init.reshape(1, -1, 3).expand_as(params.body_pose).clone().float()
    go, tr, bp, be = params.global_orient.clone(), params.transl.clone(), params.body_pose.clone(), betas0
    name = problem.obs.name

    def current() -> BodyParams:
        return BodyParams(go, tr, bp, be)

    problem.refresh_visibility(current().detach())
    torso = torch.zeros_like(problem.points.weights)
    from lemo_phys.fit.init import TORSO_KEYPOINTS
    from lemo_phys.io.keypoints import BODY25_NAMES

    for n in TORSO_KEYPOINTS:
        torso[BODY25_NAMES.index(n)] = 1.0
    saved = problem.points.weights
    frames = problem.obs.num_frames
    progress = OptimProgress(f"{name} stage 1 ({frames} frames)", config.root_iterations + sum(config.stage_iterations(k) for k in range(len(config.schedule))))
    terms: dict[str, float] = {}
    try:
        problem.points.weights = torso
        try:
            minimise([go, tr], lambda: problem.energy(current(), config.root_weights), config.root_iterations, f"{name} stage 1 root", progress=progress, phase="root")
        finally:
            problem.points.weights = saved
        if config.start_poses:
            bank = _start_poses(model.name)
            if bank is not None:
                with torch.no_grad():
                    chosen, idx = choose_start_poses(problem, current().detach(), bank)
                    bp.copy_(chosen)
                log.info("%s stage 1: start poses from the bank in %d of %d frames", name, int((idx > 0).sum()), len(idx))
        for k, w in enumerate(config.schedule):
            problem.refresh_visibility(current().detach())
            terms = minimise([go, tr, bp, be], lambda: problem.energy(current(), w), config.stage_iterations(k), f"{name} stage 1.{k}", progress=progress, phase=f"1.{k}")
            log.debug("%s stage 1.%d: %s", name, k, {a: f"{b:.4g}" for a, b in terms.items()})
    finally:
        progress.close()
    log.info("%s\n  final terms: %s", progress.table(), ", ".join(f"{a} {b:.4g}" for a, b in terms.items()))
    return current().detach()
