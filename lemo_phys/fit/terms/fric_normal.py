"""``fric_normal`` (E_fric, normal part): contact vertices moving into the scene."""

from __future__ import annotations

import torch

from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class FrictionNormal(Term):
    """Mean over contact vertices in contact of their speed into the surface, ``relu(-v . n)``
    (:func:`energies.friction_energy`, LEMO Eq. 5)."""

    name = "fric_normal"
    symbol = "E_fric,n"
    units = "m/s"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        return ctx.friction[0]
