"""``pose`` (E_prior): the learned pose prior."""

from __future__ import annotations

import torch

from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class Pose(Term):
    """The pose prior's energy of the body pose (:meth:`PosePrior.energy`, a max-mixture
    negative log-likelihood); mean over frames."""

    name = "pose"
    symbol = "E_prior"
    units = "nats"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        return ctx.problem.priors.pose.energy(ctx.params.body_pose).mean()
