"""``anchor``: the joints near a reference (window overlaps)."""

from __future__ import annotations

import torch

from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class Anchor(Term):
    """Per frame, the mean over the 22 joints of the squared distance to the reference joints;
    averaged with the anchor's frame weights (the overlap with the previous window)."""

    name = "anchor"
    symbol = "E_anchor"
    units = "m^2"

    def applies(self, ctx: EvalContext) -> bool:
        return ctx.anchor is not None

    def value(self, ctx: EvalContext) -> torch.Tensor:
        ref, fw = ctx.anchor
        return ((ctx.out.joints - ref).square().sum(-1).mean(-1) * fw).sum() / fw.sum().clamp_min(1.0)
