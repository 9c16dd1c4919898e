"""``depth_anchor``: the pelvis' distance from the camera near a reference."""

from __future__ import annotations

import torch

from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class DepthAnchor(Term):
    """Mean squared difference of the pelvis' camera depth from ``FitProblem.depth_reference``
    (:meth:`FitProblem.set_depth_reference`). Stages 2 and 3 have no depth term by their own
    weights (they get one by keypoint source: :meth:`lemo_phys.fit.temporal.TemporalConfig.depth_weight`),
    and 2D keypoints alone let the body drift along the camera rays."""

    name = "depth_anchor"
    symbol = "E_z"
    units = "m^2"

    def applies(self, ctx: EvalContext) -> bool:
        return ctx.problem.depth_reference is not None

    def value(self, ctx: EvalContext) -> torch.Tensor:
        z = ctx.problem.projector.to_camera(ctx.out.joints[:, 0])[:, 2]
        return (z - ctx.problem.depth_reference[ctx.frames]).square().mean()
