"""``contact`` (E_contact): contact vertices onto nearby scene surfaces."""

from __future__ import annotations

import torch

from lemo_phys.fit import energies as E
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class Contact(Term):
    """Robust pull of the contact vertices within ``FitProblem.contact_distance_m`` of the
    scene whose vertex normal opposes the scene normal by at least ``contact_normal_cos``
    onto the surface (:func:`energies.contact_energy`); mean over frames. The vertex normals
    are those of the last :meth:`FitProblem.refresh_visibility`."""

    name = "contact"
    symbol = "E_contact"
    units = "m^2"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        p = ctx.problem
        sdf_c, n_c = ctx.contact_sdf
        compatible = (p.contact_normals[ctx.frames] * n_c.detach()).sum(-1) < -p.contact_normal_cos
        active = (sdf_c.detach().abs() < p.contact_distance_m) & compatible
        return E.contact_energy(sdf_c, active).mean()
