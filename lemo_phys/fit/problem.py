"""One fitting problem: body model + observations + scene, and the energy on it.

:class:`FitProblem` evaluates the body once per energy call over the fit's vertex subset
(:mod:`lemo_phys.fit.body_points`) and sums the terms of :data:`lemo_phys.fit.terms.TERMS`
whose weight is > 0, returning each term separately, so the stages only choose weights.
Visibility of the depth-term vertices is refreshed without gradients by
:meth:`FitProblem.refresh_visibility`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING

import numpy as np
import torch

from lemo_phys.body.model import BodyModel, BodyOutput, BodyParams
from lemo_phys.errors import ConfigError
from lemo_phys.fit.body_points import (
    CameraProjector,
    FitPoints,
    depth_hidden,
    make_fit_points,
    normal_stencil,
    stencil_vertices_normals,
)
from lemo_phys.fit.nearest import FrameTree
from lemo_phys.fit.observations import Observations
from lemo_phys.fit.scene_field import SceneField
from lemo_phys.fit.terms import MIN_SMOOTH_FRAMES, TERMS, EvalContext

if TYPE_CHECKING:
    from lemo_phys.priors.pose_prior import PosePrior
    from lemo_phys.priors.smoothness import SmoothnessPrior

log = logging.getLogger(__name__)

__all__ = ["MIN_SMOOTH_FRAMES", "FitProblem", "InfillTargets", "Priors", "Weights"]


@dataclass
class Weights:
    """One weight (>= 0; 0 switches the term off) per term of :data:`lemo_phys.fit.terms.TERMS`,
    named as the term; what each term measures and its units are in the table of
    :mod:`lemo_phys.fit.terms`."""

    joints: float = 1.0
    depth: float = 0.0
    pose: float = 0.0
    bend: float = 0.0
    shape: float = 0.0
    contact: float = 0.0
    collision: float = 0.0
    smooth: float = 0.0
    l2_velocity: float = 0.0
    l2_acceleration: float = 0.0
    dct: float = 0.0
    fric_normal: float = 0.0
    fric_tangent: float = 0.0
    infill: float = 0.0
    infill_contact: float = 0.0
    clearance: float = 0.0
    anchor: float = 0.0
    depth_anchor: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"weight {f.name} must be a finite number >= 0, got {v}")

    def scaled(self, **factors: float) -> "Weights":
        """A copy with the named weights replaced."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(factors)
        return Weights(**values)


@dataclass
class InfillTargets:
    """Stage 3's targets: infilled markers where the recording hides them, and contacts.

    Attributes:
        markers67: ``(T, 67, 3)`` infilled world markers, metres.
        occluded: ``(T, 67)`` bool, markers the scene hides from the camera.
        contacts: ``(T, 4)`` predicted foot contacts [L heel, R heel, L toe, R toe].
        speed_m_per_s: foot speed tolerated in frames with contact (LEMO: 0.1 m/s).
        keypoint_scale: optional ``(T, 25)`` factors on the BODY_25 confidences in E_J (Stage 3
            lowers those of keypoints the scene hides, whose detections are guesses; None = 1).
        hold_distance_m: if set, the sole vertices of a foot in predicted contact that are
            within this distance (m) of the scene join E_fric's contact set whatever their speed
            (see :meth:`FitProblem.set_friction_contacts`); None = E_fric's own rule only.
        marker_weight: factor on E_infill's L1 term in this window (Stage 3 lowers it where the
            infiller re-predicts the window's visible markers badly,
            :func:`lemo_phys.fit.stage3.infill_reliability`; 1 = LEMO).
        swing: optional ``(T, 2)`` bool [left, right foot]: frames where the foot is not in
            predicted contact and moves along the floor in the window's starting motion (the
            ``clearance`` term holds its clearance there; None = no such term).
        clearance_m: the foot joint's clearance from the scene held in ``swing`` frames (m).
        entry_weight: optional ``(T, 67)`` factors on E_infill's L1 per (frame, marker) entry; the
            mean is still over all ``occluded`` entries (Stage 3's per-foot gate sets those of a
            walking foot's leg to ``Stage3InfillConfig.foot_gate_weight``; None = 1).
        depth_exclude: optional ``(T, S)`` bool over the surface vertices (``FitPoints.surface``):
            vertices left out of E_D's visible set in this window (Stage 3 drops those near the
            markers E_infill fills, ``Stage3InfillConfig.depth_exclude_radius_m``; None = none).
    """

    markers67: torch.Tensor
    occluded: torch.Tensor
    contacts: torch.Tensor
    speed_m_per_s: float = 0.1
    keypoint_scale: torch.Tensor | None = None
    hold_distance_m: float | None = None
    marker_weight: float = 1.0
    swing: torch.Tensor | None = None
    clearance_m: float | None = None
    entry_weight: torch.Tensor | None = None
    depth_exclude: torch.Tensor | None = None


@dataclass
class Priors:
    """The learned priors the energy uses (loaded once)."""

    pose: PosePrior | None = None
    smooth: SmoothnessPrior | None = None


@dataclass
class FitProblem:
    """Energy terms of one recording.

    Args:
        model: the body model.
        obs: the recording's observations.
        scene: SDF or ground plane.
        priors: learned priors.
        contact_distance_m: E_contact acts on contact vertices within this distance of the scene (m).
        contact_normal_cos: ... whose vertex normal opposes the scene normal by at least this cosine (45 deg).
        friction_distance_m: E_fric contact threshold (LEMO: 0.01 m).
        friction_speed_m_per_s: E_fric's contact set also needs the vertex to move slower than
            this (m/s, the forward difference E_fric uses) in the motion the set is taken from:
            a foot that is lifting or swinging near the floor is not held (LEMO's rule is
            distance only; with a contact set fixed per window, distance alone freezes swinging
            feet; inf = off).
    """

    model: BodyModel
    obs: Observations
    scene: SceneField
    priors: Priors
    contact_distance_m: float = 0.05
    contact_normal_cos: float = 0.7071
    friction_distance_m: float = 0.01
    friction_speed_m_per_s: float = 0.1
    points: FitPoints = field(init=False)
    projector: CameraProjector = field(init=False)

    def __post_init__(self) -> None:
        # BlazePose keypoints (obs.keypoints_source) are fitted to the OpenPose points too: fitting them to
        # BlazePose's own points (make_fit_points(..., keypoints_source=...)) lowered the 2D mismatch but
        # raised the 3D error on held-out recordings (docs/prepare.md, "BlazePose's body points")
        self.points = make_fit_points(self.model)
        self.projector = CameraProjector(self.obs.calibration.color, self.obs.T_world_camera)
        self.keypoints = torch.as_tensor(self.obs.keypoints, dtype=torch.float32)
        valid = torch.as_tensor(self.obs.valid)
        self.keypoints[~valid, :, 2] = 0.0
        self.points_world = torch.as_tensor(self.obs.points_in_world(), dtype=torch.float32)
        self.points_valid = torch.as_tensor(self.obs.points_valid)
        self._points_trees: dict[tuple[int, int], FrameTree] = {}
        T, S = self.obs.num_frames, len(self.points.surface)
        self.visible = torch.zeros(T, S, dtype=torch.bool)
        self._compact_visible()
        self.contact_normals = torch.zeros(T, len(self.points.contact), 3)
        self.faces = np.asarray(self.model.faces, dtype=np.int64)
        ids = self.points.ids.numpy()
        #: the surface then the contact vertices (ids), whose positions and normals
        #: :meth:`refresh_visibility` needs, and the mesh around them
        self._refresh_ids = np.concatenate([ids[self.points.surface.numpy()], ids[self.points.contact.numpy()]])
        self._stencil = normal_stencil(self.faces, self._refresh_ids)
        #: ``(T,)`` reference pelvis camera depth (m) for the ``depth_anchor`` term
        self.depth_reference: torch.Tensor | None = None
        #: ``(T, C)`` contact flags of E_fric, fixed per window (None: from the current iterate)
        self.friction_contacts: torch.Tensor | None = None

    def set_friction_contacts(self, params: BodyParams, frames: slice = slice(None), held: tuple[torch.Tensor, float] | None = None) -> None:
        """Fix E_fric's contact flags at ``params``: SDF < ``friction_distance_m`` and speed <
        ``friction_speed_m_per_s``. A mask that moves with the iterate makes the energy
        discontinuous, which stalls L-BFGS's line search.

        Args:
            params: the motion of ``frames`` the flags are taken from.
            frames: which frames of the recording.
            held: optional ``(contacts, distance_m)``: ``(n, 4)`` foot contacts [L heel, R heel,
                L toe, R toe] (Stage 3's predicted contacts) and a distance in metres. A sole
                vertex within that distance of the scene whose nearest of those four markers is
                in contact is flagged even when it moves faster than ``friction_speed_m_per_s`` or
                hovers above ``friction_distance_m``. A planted foot whose 2D evidence is hidden
                and drifts jitters above the speed gate and off the floor, which would otherwise
                leave it free to slide.
        """
        if self.friction_contacts is None:
            self.friction_contacts = torch.zeros(self.obs.num_frames, len(self.points.contact), dtype=torch.bool)
        with torch.no_grad():
            out = self.forward(params)
            cont = out.vertices[:, self.points.contact]
            sdf, _ = self.scene.query(cont)
            flags = sdf < self.friction_distance_m
            if np.isfinite(self.friction_speed_m_per_s) and cont.shape[0] > 1:
                speed = (cont[1:] - cont[:-1]).norm(dim=-1) * self.obs.fps
                speed = torch.cat([speed, speed[-1:]])  # frame t: x_{t+1} - x_t, as E_fric; the last repeats
                flags &= speed < self.friction_speed_m_per_s
            if held is not None:
                contacts, distance_m = held
                flags |= self.foot_contact_flags(out, contacts) & (sdf < distance_m)
            self.friction_contacts[frames] = flags

    def foot_contact_flags(self, out: BodyOutput, contacts: torch.Tensor) -> torch.Tensor:
        """``(n, C)`` bool: per contact vertex, whether ``contacts (n, 4)`` [L heel, R heel,
        L toe, R toe] (bool, or probabilities: in contact above 0.5) has the nearest of those
        four markers (in the first frame of ``out``, vertices of :meth:`forward`) in contact;
        gluteus vertices are never flagged."""
        from lemo_phys.body.markers import FOOT_CONTACT_MARKERS, SSM2_81

        foot_markers = self.points.markers[[SSM2_81.index(n) for n in FOOT_CONTACT_MARKERS]]
        p_contact = out.vertices[0, self.points.contact]  # (C, 3)
        p_marker = out.vertices[0, foot_markers]  # (4, 3)
        channel = torch.cdist(p_contact, p_marker).argmin(dim=1)  # (C,)
        in_contact = contacts if contacts.dtype == torch.bool else contacts > 0.5
        return in_contact[:, channel] & self.points.contact_is_foot[None, :]

    def set_depth_reference(self, params: BodyParams, frames: slice = slice(None)) -> None:
        """Use the pelvis camera depth of ``params`` (frames ``frames``) as the depth anchor."""
        if self.depth_reference is None:
            self.depth_reference = torch.zeros(self.obs.num_frames)
        with torch.no_grad():
            pelvis = self.model(params, return_vertices=False).joints[:, 0]
            self.depth_reference[frames] = self.projector.to_camera(pelvis)[:, 2]

    def _compact_visible(self, frames: slice = slice(None)) -> None:
        """Per-frame indices of the visible surface vertices, padded to the most visible frame:
        ``vis_idx (T, M)`` (visible ones first, in vertex order) and ``vis_valid (T, M)``.

        Only the rows of ``frames`` are sorted again while ``M`` stays the same (a window's
        refresh costs O(window), not O(T)); all rows are redone when ``M`` changes.
        """
        counts_fr = self.visible[frames].sum(1)
        if frames == slice(None):  # the first call (__post_init__) comes here
            self._vis_counts = counts_fr
        else:
            self._vis_counts[frames] = counts_fr
        m = max(1, int(self._vis_counts.max()))
        if frames == slice(None) or self.vis_idx.shape[1] != m:
            self.vis_idx = torch.argsort((~self.visible).to(torch.int8), dim=1, stable=True)[:, :m]
            self.vis_valid = torch.arange(m)[None, :] < self._vis_counts[:, None]
            return
        self.vis_idx[frames] = torch.argsort((~self.visible[frames]).to(torch.int8), dim=1, stable=True)[:, :m]
        self.vis_valid[frames] = torch.arange(m)[None, :] < counts_fr[:, None]

    def drop_visible(self, drop: torch.Tensor, frames: slice = slice(None)) -> None:
        """Leave the surface vertices ``drop (n, S)`` (bool, the rows of ``frames``) out of E_D's
        visible set until the next :meth:`refresh_visibility`."""
        self.visible[frames] &= ~torch.as_tensor(drop, dtype=torch.bool)
        self._compact_visible(frames)

    def points_tree(self, frames: slice = slice(None)) -> FrameTree:
        """The k-d tree of the person point clouds of ``frames`` (E_D's point side; the points
        never move, so it is built once per frame range)."""
        key = frames.indices(self.obs.num_frames)[:2]
        tree = self._points_trees.get(key)
        if tree is None:
            tree = self._points_trees[key] = FrameTree(self.points_world[frames], self.points_valid[frames])
        return tree

    # ------------------------------------------------------------------ evaluation
    def forward(self, params: BodyParams) -> BodyOutput:
        return self.model(params, vertex_ids=self.points.ids)

    def refresh_visibility(self, params: BodyParams, frames: slice = slice(None)) -> None:
        """Recompute (no gradients) which surface vertices the camera sees and the contact
        vertices' normals (area-weighted over their faces) at ``params`` (frames ``frames`` of the problem)."""
        verts, normals = stencil_vertices_normals(self.model, params, self._stencil)
        n_surf = len(self.points.surface)
        v_s, n_s = verts[:, :n_surf], normals[:, :n_surf]
        to_cam = self.projector.p_camera_in_world.numpy()[None, None] - v_s
        facing = (n_s * to_cam).sum(-1) > 0
        if self.obs.depth is not None:
            hidden, measured = depth_hidden(v_s, self.obs.depth[frames], self.obs.calibration, self.obs.T_world_camera)
            vis = facing & measured & ~hidden
        else:
            vis = facing
        self.visible[frames] = torch.as_tensor(vis)
        self._compact_visible(frames)
        self.contact_normals[frames] = torch.as_tensor(normals[:, n_surf:])

    def energy(
        self,
        params: BodyParams,
        w: Weights,
        frames: slice = slice(None),
        infill: InfillTargets | None = None,
        anchor: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Weighted total and each unweighted term (floats) for frames ``frames`` of the problem:
        the terms of :data:`lemo_phys.fit.terms.TERMS` with weight > 0 that apply.

        ``params`` holds exactly those frames. ``infill``: Stage 3's targets. ``anchor =
        (reference joints (T, 22, 3), frame weights (T,))`` keeps joints near a reference
        (window overlaps).
        """
        ctx = EvalContext(self, params, frames, infill, anchor)
        total = ctx.out.joints.new_zeros(())
        terms: dict[str, float] = {}
        for term in TERMS:
            weight = getattr(w, term.name)
            if weight > 0 and term.applies(ctx):
                value = term.value(ctx)
                total = total + weight * value
                terms[term.name] = float(value.detach())
        terms["total"] = float(total.detach())
        return total, terms
