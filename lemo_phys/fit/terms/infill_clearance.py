"""``clearance`` (not in LEMO): a swinging foot clears the scene by ``clearance_m``."""

from __future__ import annotations

import torch

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext

#: the canonical foot joints [left, right] whose clearance is held
FOOT_JOINTS = (CANONICAL_JOINTS.index("left_foot"), CANONICAL_JOINTS.index("right_foot"))


class InfillClearance(Term):
    """Mean over the (frame, foot) pairs of ``InfillTargets.swing`` (the foot is not in the
    infiller's predicted contact and moves along the floor in the window's starting motion) of
    ``relu(clearance_m - sdf)^2``, ``sdf`` the scene distance of the foot joint (left_foot /
    right_foot). Stage 3 only, when the targets carry a swing set."""

    name = "clearance"
    symbol = "E_clear"
    units = "m^2"

    def applies(self, ctx: EvalContext) -> bool:
        return ctx.infill is not None and ctx.infill.swing is not None and ctx.infill.clearance_m is not None

    def value(self, ctx: EvalContext) -> torch.Tensor:
        feet = ctx.out.joints[:, list(FOOT_JOINTS)]  # (T, 2, 3)
        sdf = ctx.problem.scene.distance(feet)
        swing = ctx.infill.swing.to(sdf.dtype)
        gap = torch.relu(ctx.infill.clearance_m - sdf)
        return (gap**2 * swing).sum() / swing.sum().clamp_min(1.0)
