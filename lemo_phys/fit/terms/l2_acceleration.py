"""``l2_acceleration``: the L2-A smoothness baseline, and the floor under E_smooth."""

from __future__ import annotations

import torch

from lemo_phys.fit import energies as E
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class L2Acceleration(Term):
    """Mean squared acceleration of the 22 joints (:func:`energies.acceleration_energy`)."""

    name = "l2_acceleration"
    symbol = "E_L2-A"
    units = "m^2/s^4"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        return E.acceleration_energy(ctx.out.joints, ctx.fps)
