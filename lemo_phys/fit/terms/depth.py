"""``depth`` (E_D): the person's point cloud."""

from __future__ import annotations

import torch

from lemo_phys.fit import energies as E
from lemo_phys.fit.terms.base import Term
from lemo_phys.fit.terms.context import EvalContext


class Depth(Term):
    """Both-direction robust distance between the person point cloud and the surface vertices
    the camera sees (:func:`energies.depth_energy`); mean over frames. Needs depth images."""

    name = "depth"
    symbol = "E_D"
    units = "m^2"

    def applies(self, ctx: EvalContext) -> bool:
        return ctx.problem.obs.has_depth

    def value(self, ctx: EvalContext) -> torch.Tensor:
        p, fr = ctx.problem, ctx.frames
        idx = p.points.surface[p.vis_idx[fr]]  # (T, M) positions in the evaluated subset
        verts = torch.gather(ctx.out.vertices, 1, idx[..., None].expand(-1, -1, 3))
        return E.depth_energy(verts, p.vis_valid[fr], p.points_world[fr], p.points_valid[fr], points_tree=p.points_tree(fr)).mean()
