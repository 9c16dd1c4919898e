"""``collision`` (E_coll): penetration of the scene."""

from __future__ import annotations

import torch

from lemo_phys.fit import energies as E
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class Collision(Term):
    """Per frame, the penetration depth ``relu(-sdf)`` summed over the surface and contact
    vertices (:func:`energies.penetration_energy`); mean over frames."""

    name = "collision"
    symbol = "E_coll"
    units = "m"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        surface = ctx.problem.scene.penetration(ctx.out.vertices[:, ctx.problem.points.surface])
        sdf_c, _ = ctx.contact_sdf  # shared with E_contact and E_fric
        return (surface + E.penetration_energy(sdf_c)).mean()
