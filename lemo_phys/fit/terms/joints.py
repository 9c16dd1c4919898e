"""``joints`` (E_J): the 2D keypoints."""

from __future__ import annotations

import torch

from lemo_phys.fit import energies as E
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class Joints(Term):
    """Robust reprojection error of the BODY_25 keypoints (:func:`energies.keypoint_energy`),
    confidences times Stage 3's ``keypoint_scale`` where given; mean over frames."""

    name = "joints"
    symbol = "E_J"
    units = "px^2"

    def value(self, ctx: EvalContext) -> torch.Tensor:
        p = ctx.problem
        uv = p.projector.project(ctx.keypoints)
        observed = p.keypoints[ctx.frames]
        if ctx.infill is not None and ctx.infill.keypoint_scale is not None:
            observed = torch.cat([observed[..., :2], observed[..., 2:] * ctx.infill.keypoint_scale[..., None]], -1)
        return E.keypoint_energy(uv, observed, p.points.weights).mean()
