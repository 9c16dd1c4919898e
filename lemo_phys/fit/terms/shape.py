"""``shape``: the shape prior."""

from __future__ import annotations

import torch

from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class Shape(Term):
    """Squared distance of the betas from the average body, in units of their spread, plus a
    box penalty outside [0, 1] (:func:`lemo_phys.priors.pose_prior.shape_prior`)."""

    name = "shape"
    symbol = "E_shape"
    units = "1"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        return ctx.problem.priors.pose.shape_prior(ctx.params.betas).mean()
