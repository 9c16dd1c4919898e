"""``infill_contact`` (E_infill, contact part): feet still where the infiller predicts contact."""

from __future__ import annotations

import torch

from lemo_phys.body.markers import FOOT_CONTACT_MARKERS, SSM2_67
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext

_FOOT = [SSM2_67.index(n) for n in FOOT_CONTACT_MARKERS]


class InfillContact(Term):
    """Mean over the (frame, foot marker) pairs in predicted contact [L heel, R heel, L toe,
    R toe] of the marker's speed (forward difference) above ``InfillTargets.speed_m_per_s``
    (LEMO Eq. 8). Stage 3 only, at least 2 frames."""

    name = "infill_contact"
    symbol = "E_infill,c"
    units = "m/s"

    def applies(self, ctx: EvalContext) -> bool:
        return ctx.infill is not None and ctx.num_frames > 1

    def value(self, ctx: EvalContext) -> torch.Tensor:
        foot = ctx.markers67[:, _FOOT]
        speed = ((foot[1:] - foot[:-1]) * ctx.fps).norm(dim=-1)
        c = ctx.infill.contacts[:-1].to(speed.dtype)
        return (torch.relu(speed - ctx.infill.speed_m_per_s) * c).sum() / c.sum().clamp_min(1.0)
