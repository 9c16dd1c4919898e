"""The body-model interface every stage of lemo-phys uses.

Pose parameterisation (all backends)
------------------------------------
* ``global_orient`` ``(T, 3)``: axis-angle (radians) of the root, in world axes.
* ``transl`` ``(T, 3)`` metres: world translation. A vertex ``x`` of the posed body in
  the model's own frame goes to ``R(global_orient) @ (x - j_root_rest) + j_root_rest + transl``,
  so ``transl + j_root_rest(betas)`` is the root joint's world position — the SMPL/SMPL-X
  convention, kept identical for Anny.
* ``body_pose`` ``(T, J, 3)``: axis-angle of each optimised joint relative to its parent,
  expressed in world-aligned axes of the rest pose (SMPL's convention; Anny's
  ``local-ref``). ``J = len(model.joint_names)``; the order is ``model.joint_names``.
* ``betas`` ``(1, S)`` or ``(T, S)``: shape parameters (Anny: phenotype values in [0, 1];
  SMPL-X: PCA shape coefficients).

Outputs are in metres, world frame (z-up when the parameters were fitted in it).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field, fields
from typing import Iterator, Sequence, TypedDict, Unpack

import numpy as np
import torch


#: The 22 body joints every backend exposes as ``joints`` (SMPL/SMPL-X body joint order).
CANONICAL_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
#: Parent index of each canonical joint (-1 for the pelvis).
CANONICAL_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
)


@dataclass
class BodyParams:
    """Body-model parameters of a sequence of ``T`` frames (see the module docstring)."""

    global_orient: torch.Tensor  # (T, 3) axis-angle, radians
    transl: torch.Tensor  # (T, 3) metres
    body_pose: torch.Tensor  # (T, J, 3) axis-angle, radians
    betas: torch.Tensor  # (1, S) or (T, S)

    @property
    def num_frames(self) -> int:
        return int(self.global_orient.shape[0])

    def validate(self, num_joints: int, num_betas: int) -> None:
        """Raise :class:`ValueError` on wrong shapes or non-finite values (a programming error)."""
        T = self.num_frames
        expected = {
            "global_orient": (T, 3),
            "transl": (T, 3),
            "body_pose": (T, num_joints, 3),
        }
        for name, shape in expected.items():
            value = getattr(self, name)
            if tuple(value.shape) != shape:
                raise ValueError(f"{name} has shape {tuple(value.shape)}, expected {shape}")
        if self.betas.ndim != 2 or self.betas.shape[1] != num_betas or self.betas.shape[0] not in (1, T):
            raise ValueError(f"betas has shape {tuple(self.betas.shape)}, expected (1, {num_betas}) or ({T}, {num_betas})")
        for f in fields(self):
            value = getattr(self, f.name)
            if not torch.isfinite(value).all():
                bad = torch.nonzero(~torch.isfinite(value.reshape(value.shape[0], -1)).all(dim=1))
                raise ValueError(f"{f.name} has non-finite values (first bad frame {int(bad[0])})")

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> "BodyParams":
        return BodyParams(*(getattr(self, f.name).to(dtype=dtype, device=device) for f in fields(self)))

    def detach(self) -> "BodyParams":
        return BodyParams(*(getattr(self, f.name).detach() for f in fields(self)))

    def slice(self, start: int, stop: int) -> "BodyParams":
        """Frames ``start:stop`` (betas kept whole when shared across frames)."""
        betas = self.betas if self.betas.shape[0] == 1 else self.betas[start:stop]
        return BodyParams(self.global_orient[start:stop], self.transl[start:stop], self.body_pose[start:stop], betas)

    def numpy(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name).detach().cpu().numpy() for f in fields(self)}

    @staticmethod
    def zeros(num_frames: int, num_joints: int, betas: torch.Tensor, dtype: torch.dtype = torch.float32) -> "BodyParams":
        """Rest pose at the origin for ``num_frames`` frames with the given ``betas`` (1, S)."""
        return BodyParams(
            torch.zeros(num_frames, 3, dtype=dtype),
            torch.zeros(num_frames, 3, dtype=dtype),
            torch.zeros(num_frames, num_joints, 3, dtype=dtype),
            betas.to(dtype),
        )


@dataclass
class BodyOutput:
    """Result of a forward pass. Positions are metres in the parameters' world frame."""

    joints: torch.Tensor  # (T, 22, 3) CANONICAL_JOINTS
    vertices: torch.Tensor | None = None  # (T, N, 3): all vertices or the requested subset
    vertex_ids: torch.Tensor | None = None  # (N,) ids of ``vertices`` (None = all)
    markers: torch.Tensor | None = None  # (T, M, 3) if markers were requested
    #: (T, 22, 3, 3) world orientation of the body part each canonical joint sits at the
    #: head of (relative to the rest pose), for points fixed to that part
    joint_rotations: torch.Tensor | None = None
    extras: dict[str, torch.Tensor] = field(default_factory=dict)


class BodyModel(abc.ABC, torch.nn.Module):
    """A batched, differentiable parametric body model (see the module docstring)."""

    #: backend name ("anny", "smplx")
    name: str
    #: names of the optimised joints, the order of ``body_pose``
    joint_names: tuple[str, ...]
    #: parent of each optimised joint in ``("root",) + joint_names`` indexing, 0 = root
    joint_parents: tuple[int, ...]
    #: names of the shape parameters
    beta_names: tuple[str, ...]
    #: marker names available to ``forward(markers=...)`` (see :mod:`lemo_phys.body.markers`)
    marker_names: tuple[str, ...]

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_betas(self) -> int:
        return len(self.beta_names)

    @property
    @abc.abstractmethod
    def num_vertices(self) -> int: ...

    #: ``(F, 3)`` int triangle indices, set by the backend
    _faces: np.ndarray

    @property
    def faces(self) -> np.ndarray:
        """``(F, 3)`` int triangle indices."""
        return self._faces

    @abc.abstractmethod
    def default_betas(self) -> torch.Tensor:
        """``(1, S)`` the average body shape."""

    @abc.abstractmethod
    def rest_vertices(self, betas: torch.Tensor) -> torch.Tensor:
        """``(B, V, 3)`` metres: unposed vertices (the model's rest pose) for ``betas``."""

    @abc.abstractmethod
    def skinning_weights(self) -> torch.Tensor:
        """``(V, 1 + J)`` dense skinning weights aggregated per optimised joint (col 0 = root)."""

    @abc.abstractmethod
    def marker_vertex_ids(self, names: Sequence[str] | None = None) -> np.ndarray:
        """Vertex id of each named marker (all of ``marker_names`` when ``names`` is None)."""

    def forward(
        self,
        params: BodyParams,
        vertex_ids: torch.Tensor | np.ndarray | None = None,
        return_vertices: bool = True,
        markers: Sequence[str] | None = None,
    ) -> BodyOutput:
        """Pose the body (differentiable in all parameters).

        Args:
            params: ``T`` frames of parameters.
            vertex_ids: ``(N,)`` evaluate only these vertices (cheap when ``N`` is small);
                ``None`` evaluates all ``V`` when ``return_vertices``.
            return_vertices: skip skinning entirely when False (joints only).
            markers: names of markers to return as ``markers (T, M, 3)``.
        """
        params.validate(self.num_joints, self.num_betas)
        ids = check_vertex_ids(vertex_ids, self.num_vertices)
        marker_ids = torch.as_tensor(self.marker_vertex_ids(markers)) if markers is not None else None
        return self._pose(params, ids, return_vertices, marker_ids)

    @abc.abstractmethod
    def _pose(self, params: BodyParams, vertex_ids: torch.Tensor | None, return_vertices: bool, marker_ids: torch.Tensor | None) -> BodyOutput:
        """:meth:`forward` after validation: ``vertex_ids`` checked long ids (or None = all),
        ``marker_ids`` the vertex ids of the requested markers (or None)."""

    def _attach_vertices(
        self,
        out: BodyOutput,
        verts: torch.Tensor,
        ids: torch.Tensor | None,
        marker_ids: torch.Tensor | None,
        all_ids: torch.Tensor | None,
        return_vertices: bool,
    ) -> BodyOutput:
        """Put skinned ``verts (T, N, 3)`` into ``out``: the vertices asked for first (all, or
        ``ids``), then the markers (``all_ids`` None: ``verts`` holds every vertex and the
        markers are picked by ``marker_ids``; else they follow the vertex subset)."""
        n_v = 0
        if return_vertices:
            n_v = self.num_vertices if ids is None else len(ids)
            out.vertices = verts[:, :n_v]
            out.vertex_ids = ids
        if marker_ids is not None:
            out.markers = verts[:, marker_ids] if all_ids is None else verts[:, n_v:]
        return out

    def empty_params(self, num_frames: int, dtype: torch.dtype = torch.float32) -> BodyParams:
        return BodyParams.zeros(num_frames, self.num_joints, self.default_betas(), dtype)


def check_vertex_ids(vertex_ids: torch.Tensor | np.ndarray | None, num_vertices: int) -> torch.Tensor | None:
    """Validate and convert a vertex-id subset to a long tensor."""
    if vertex_ids is None:
        return None
    ids = torch.as_tensor(np.asarray(vertex_ids), dtype=torch.long).reshape(-1)
    if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= num_vertices):
        raise ValueError(f"vertex ids out of range [0, {num_vertices})")
    return ids


#: Frames posed per forward pass by :func:`pose_motion` unless a caller asks otherwise: large
#: enough that the per-call overhead is small (joints of 256 frames pose as fast as 512),
#: small enough that all vertices of a chunk stay within a few hundred MB (Anny: 256 frames x
#: 13718 vertices). It changes the result by float32 rounding at most (~1e-7 m; none at all
#: for the chunk sizes 16-512 measured on Anny).
POSE_CHUNK_FRAMES = 256


class PoseOptions(TypedDict, total=False):
    """Keyword options of :func:`pose_motion` (defaults in :func:`pose_chunks`)."""

    vertex_ids: np.ndarray | None
    all_vertices: bool
    markers: Sequence[str] | None
    chunk: int
    dtype: type[np.floating] | np.dtype


def pose_motion(model: BodyModel, params: BodyParams, **options: Unpack[PoseOptions]) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Pose ``params`` without gradients, ``chunk`` frames at a time (bounded memory on long motions).

    The one chunked body-model evaluator of lemo-phys: every stage that needs the posed body of
    a whole motion (not its gradients) calls this. Returns ``joints (T, 22, 3)``, vertices
    ``(T, N, 3)`` (all with ``all_vertices``, the ``vertex_ids`` subset, or None) and
    ``markers (T, M, 3)`` (or None), metres, as ``dtype`` arrays (float64 by default; float32
    gives the model's own float32 output unchanged and half the memory).
    """
    joints, verts, marks = [], [], []
    for _, j, v, m in pose_chunks(model, params, **options):
        joints.append(j)
        verts.append(v)
        marks.append(m)
    return (
        np.concatenate(joints),
        np.concatenate(verts) if verts[0] is not None else None,
        np.concatenate(marks) if marks[0] is not None else None,
    )


def pose_chunks(
    model: BodyModel,
    params: BodyParams,
    vertex_ids: np.ndarray | None = None,
    all_vertices: bool = False,
    markers: Sequence[str] | None = None,
    chunk: int = POSE_CHUNK_FRAMES,
    dtype: type[np.floating] | np.dtype = np.float64,
) -> Iterator[tuple[int, np.ndarray, np.ndarray | None, np.ndarray | None]]:
    """:func:`pose_motion` one chunk at a time, for consumers that stream (all vertices of a
    long motion need not be held at once): yields ``(start frame, joints, vertices, markers)``."""
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    if params.num_frames < 1:
        raise ValueError("pose_motion needs at least one frame")
    out_dtype = torch.from_numpy(np.zeros(0, dtype=dtype)).dtype
    want_v = all_vertices or vertex_ids is not None

    def arr(x: torch.Tensor) -> np.ndarray:
        return x.detach().cpu().to(out_dtype).numpy()

    for s in range(0, params.num_frames, chunk):
        with torch.no_grad():
            out = model(params.slice(s, s + chunk), vertex_ids=None if all_vertices else vertex_ids, return_vertices=want_v, markers=markers)
        yield s, arr(out.joints), arr(out.vertices) if want_v else None, arr(out.markers) if markers is not None else None
