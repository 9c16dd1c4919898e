"""``smooth`` (E_smooth): LEMO's learned latent smoothness prior."""

from __future__ import annotations

import torch

from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext

#: the latent smoothness prior needs windows of at least this many frames (shorter: term off)
MIN_SMOOTH_FRAMES = 10


class Smooth(Term):
    """Smoothness of the 81 markers' latent sequence under the frozen smoothness encoder
    (:meth:`SmoothnessPrior.energy`, LEMO Eq. 3); windows of at least
    :data:`MIN_SMOOTH_FRAMES` frames."""

    name = "smooth"
    symbol = "E_smooth"
    units = "latent^2"

    def applies(self, ctx: EvalContext) -> bool:
        return ctx.num_frames >= MIN_SMOOTH_FRAMES

    def value(self, ctx: EvalContext) -> torch.Tensor:
        markers = ctx.out.vertices[:, ctx.problem.points.markers]
        return ctx.problem.priors.smooth.energy(markers[None])
