"""What every term reads: the posed body of one energy evaluation and the problem's observations.

:class:`EvalContext` runs the body model once and computes the intermediate quantities that
several terms share (scene distances of the contact vertices, E_fric's pair, the 67 markers)
on first use, so each is computed once per evaluation whichever terms are on.
"""

from __future__ import annotations

from functools import cached_property
from typing import TYPE_CHECKING

import torch

from lemo_phys.body.model import BodyOutput, BodyParams
from lemo_phys.fit import energies as E
from lemo_phys.fit.body_points import body25_points

if TYPE_CHECKING:
    from lemo_phys.fit.problem import FitProblem, InfillTargets


class EvalContext:
    """One evaluation of the energy of ``params``, frames ``frames`` of ``problem``.

    Attributes:
        problem: the recording's problem (observations, scene, priors, per-window state).
        params: the body parameters of exactly those frames.
        frames: which frames of the recording.
        infill: Stage 3's targets, or None.
        anchor: ``(reference joints (T, 22, 3) m, frame weights (T,))`` of a window overlap, or None.
        out: the posed body on the fit's vertex subset (:meth:`FitProblem.forward`).
        num_frames: frames in ``params``.
    """

    def __init__(
        self,
        problem: FitProblem,
        params: BodyParams,
        frames: slice,
        infill: InfillTargets | None,
        anchor: tuple[torch.Tensor, torch.Tensor] | None,
    ) -> None:
        self.problem = problem
        self.params = params
        self.frames = frames
        self.infill = infill
        self.anchor = anchor
        self.out: BodyOutput = problem.forward(params)
        self.num_frames = params.num_frames

    @cached_property
    def fps(self) -> float:
        return self.problem.obs.fps

    @cached_property
    def keypoints(self) -> torch.Tensor:
        """``(T, 25, 3)`` BODY_25 keypoints of the body, world metres."""
        return body25_points(self.out, self.problem.points)

    @cached_property
    def contact_vertices(self) -> torch.Tensor:
        """``(T, C, 3)`` the contact vertices, world metres."""
        return self.out.vertices[:, self.problem.points.contact]

    @cached_property
    def surface_sdf(self) -> torch.Tensor:
        """``(T, S)`` scene signed distance of the surface vertices, metres (positive outside)."""
        return self.problem.scene.distance(self.out.vertices[:, self.problem.points.surface])

    @cached_property
    def contact_sdf(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(sdf (T, C) m, scene normals (T, C, 3))`` at the contact vertices."""
        return self.problem.scene.query(self.contact_vertices)

    @cached_property
    def friction(self) -> tuple[torch.Tensor, torch.Tensor]:
        """E_fric's ``(normal, tangential)`` pair, m/s (:func:`energies.friction_energy`), on the
        contact set fixed per window (:meth:`FitProblem.set_friction_contacts`) or, without one,
        the contact vertices within ``friction_distance_m`` of the scene."""
        p = self.problem
        sdf, normals = self.contact_sdf
        in_contact = p.friction_contacts[self.frames] if p.friction_contacts is not None else sdf.detach() < p.friction_distance_m
        return E.friction_energy(self.contact_vertices, in_contact, normals.detach(), self.fps)

    @cached_property
    def markers67(self) -> torch.Tensor:
        """``(T, 67, 3)`` the infiller's markers on the body, world metres."""
        return self.out.vertices[:, self.problem.points.markers67]
