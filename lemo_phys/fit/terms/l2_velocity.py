"""``l2_velocity``: the L2-V smoothness baseline."""

from __future__ import annotations

import torch

from lemo_phys.fit import energies as E
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class L2Velocity(Term):
    """Mean squared velocity of the 22 joints (:func:`energies.velocity_energy`)."""

    name = "l2_velocity"
    symbol = "E_L2-V"
    units = "m^2/s^2"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        return E.velocity_energy(ctx.out.joints, ctx.fps)
