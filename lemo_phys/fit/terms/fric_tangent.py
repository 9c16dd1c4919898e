"""``fric_tangent`` (E_fric, tangential part): contact vertices sliding along the scene."""

from __future__ import annotations

import torch

from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class FrictionTangent(Term):
    """Mean over contact vertices in contact of their tangential speed above
    ``sigma_m_per_s`` (:func:`energies.friction_energy`, LEMO Eq. 5)."""

    name = "fric_tangent"
    symbol = "E_fric,t"
    units = "m/s"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        return ctx.friction[1]
