"""``dct``: the DCT smoothness baseline, and the high-frequency floor under E_smooth."""

from __future__ import annotations

import torch

from lemo_phys.fit import energies as E
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class Dct(Term):
    """Squared DCT-II coefficients over time of the 22 joints above the lowest
    :data:`energies.DCT_KEEP` of the window's frequencies, mean times frames
    (:func:`energies.dct_energy`)."""

    name = "dct"
    symbol = "E_DCT"
    units = "m^2"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        return E.dct_energy(ctx.out.joints)
