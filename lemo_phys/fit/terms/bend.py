"""``bend``: the elbow and knee bending prior."""

from __future__ import annotations

import torch

from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class Bend(Term):
    """Penalty on elbows and knees bending the wrong way (:meth:`PosePrior.bending_prior`,
    ``exp(-phi)^2`` summed over the four flexion angles, radians); mean over frames."""

    name = "bend"
    symbol = "E_bend"
    units = "1"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        return ctx.problem.priors.pose.bending_prior(ctx.params.body_pose).mean()
