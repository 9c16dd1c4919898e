"""Body-model motions posed for the viewer: joints and skeleton every frame, meshes every Nth.

A motion file is read with :func:`lemo_phys.io.amass.read_amass` and posed with its own body
model (``body_model`` key) through :func:`lemo_phys.body.model.pose_motion`: batched over
frames, in chunks, without gradients. Joints are cheap and posed for every frame; full
meshes (Anny: 13 718 vertices, 165 kB a frame as float32) only for the frames ``mesh_frames``
names, so a long capture stays a file one can share (:func:`mesh_stride` picks the stride
from a byte budget). When the body model cannot be loaded (SMPL-X without its model files)
the file's own ``joints`` are shown and the mesh is left out.

Positions are metres in the world frame (z up), float32.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from lemo_phys.errors import InputError, InputFileError, MissingModelFilesError

log = logging.getLogger(__name__)

#: default budget of all per-frame mesh vertex data in one recording (bytes)
MESH_BUDGET_BYTES = 96_000_000


@dataclass
class PosedBody:
    """One motion, posed. ``frames`` are the motion's frame indices ``0..T-1``."""

    name: str
    fps: float
    joints: np.ndarray  # (T, J, 3) float32
    parents: tuple[int, ...]  # parent joint index of each joint (-1 for the root)
    mesh_frames: np.ndarray  # (N,) int64, indices into the motion's frames
    vertices: np.ndarray | None  # (N, V, 3) float32
    faces: np.ndarray | None  # (F, 3) uint32
    contact_names: tuple[str, ...] = ()
    contacts: np.ndarray | None = None  # (T, C) bool
    contact_points: np.ndarray | None = None  # (T, C, 3) float32: the contact markers

    @property
    def n_frames(self) -> int:
        return int(self.joints.shape[0])


def mesh_stride(frames_per_motion: list[int], vertices: int, budget_bytes: int = MESH_BUDGET_BYTES) -> int:
    """The smallest stride N >= 1 so that meshes every Nth frame of every motion fit the budget."""
    total = sum(frames_per_motion)
    if total == 0 or vertices <= 0:
        return 1
    per_frame = vertices * 3 * 4
    return max(1, math.ceil(total * per_frame / max(budget_bytes, 1)))


def mesh_frame_indices(n_frames: int, stride: int) -> np.ndarray:
    """Every ``stride``-th frame, always including the last (0 = no meshes)."""
    if stride <= 0 or n_frames == 0:
        return np.zeros(0, dtype=np.int64)
    idx = np.arange(0, n_frames, stride, dtype=np.int64)
    if idx[-1] != n_frames - 1:
        idx = np.append(idx, n_frames - 1)
    return idx


def _contacts(motion) -> tuple[tuple[str, ...], np.ndarray | None, np.ndarray | None]:
    if motion.contacts is None or motion.markers is None or motion.marker_names is None:
        return (), None, None
    names = tuple(motion.contact_names)
    if not all(n in motion.marker_names for n in names):
        return (), None, None
    idx = [motion.marker_names.index(n) for n in names]
    return names, np.asarray(motion.contacts, dtype=bool), np.asarray(motion.markers[:, idx], dtype=np.float32)


def pose_body(name: str, motion, model, mesh_frames: np.ndarray, chunk: int = 32) -> PosedBody:
    """Pose ``motion`` (an :class:`~lemo_phys.io.amass.AmassMotion`) with ``model``.

    ``model`` None: the file's ``joints`` (``joint_positions_names`` in the canonical order),
    no mesh.
    """
    from lemo_phys.body.model import CANONICAL_JOINTS, CANONICAL_PARENTS

    cnames, contacts, cpoints = _contacts(motion)
    if model is None:
        if motion.joints is None:
            raise InputFileError(f"{motion.source}: its body model {motion.body_model!r} cannot be loaded and the file has no 'joints' to show")
        names = tuple(motion.joint_positions_names)
        if names[: len(CANONICAL_JOINTS)] == CANONICAL_JOINTS:
            parents = CANONICAL_PARENTS
            joints = motion.joints[:, : len(CANONICAL_JOINTS)]
        else:
            parents, joints = tuple([-1] * len(names)), motion.joints
        return PosedBody(name, motion.fps, np.asarray(joints, np.float32), parents, np.zeros(0, np.int64), None, None, cnames, contacts, cpoints)
    import torch

    from lemo_phys.body.model import BodyParams
    from lemo_phys.io.motion import motion_params
    from lemo_phys.body.model import pose_motion

    params = motion_params(motion, model)
    joints, _, _ = pose_motion(model, params)
    verts = None
    faces = None
    if len(mesh_frames):
        idx = torch.as_tensor(mesh_frames)
        betas = params.betas if params.betas.shape[0] == 1 else params.betas[idx]
        sub = BodyParams(params.global_orient[idx], params.transl[idx], params.body_pose[idx], betas)
        verts = pose_motion(model, sub, all_vertices=True, chunk=chunk, dtype=np.float32)[1]
        faces = np.asarray(model.faces, dtype=np.uint32)
    return PosedBody(name, motion.fps, joints.astype(np.float32), CANONICAL_PARENTS, np.asarray(mesh_frames, np.int64), verts, faces, cnames, contacts, cpoints)


def load_models(motions, model_path=None) -> dict[str, object | None]:
    """Body model per ``body_model`` name of ``motions`` (None where it cannot be loaded: a warning)."""
    from lemo_phys.body import load_body_model

    models: dict[str, object | None] = {}
    for m in motions:
        key = m.body_model
        if key in models:
            continue
        try:
            models[key] = load_body_model(key, model_path=model_path) if key == "smplx" else load_body_model(key)
        except (MissingModelFilesError, InputError) as exc:
            log.warning("%s: showing the file's joints only, no mesh (%s)", m.source, exc)
            models[key] = None
    return models


def skeleton_segments(joints: np.ndarray, parents: tuple[int, ...]) -> np.ndarray:
    """``(T, S, 2, 3)`` parent -> child segments of every frame (``S`` = joints with a parent)."""
    pairs = [(p, c) for c, p in enumerate(parents) if p >= 0]
    if not pairs:
        return np.zeros((joints.shape[0], 0, 2, 3), dtype=np.float32)
    p_idx = np.array([p for p, _ in pairs])
    c_idx = np.array([c for _, c in pairs])
    return np.stack([joints[:, p_idx], joints[:, c_idx]], axis=2).astype(np.float32)
