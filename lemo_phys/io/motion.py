"""Turn fitted body parameters into a complete motion record (AMASS-style, with extras)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from lemo_phys.body.contacts import foot_contact_labels
from lemo_phys.body.markers import FOOT_CONTACT_MARKERS, SSM2_81
from lemo_phys.body.model import CANONICAL_JOINTS, BodyModel, BodyParams
from lemo_phys.io.amass import AmassMotion

CHUNK_FRAMES = 512


def params_motion(
    params: BodyParams, fps: float, body_model: str, joint_names: tuple[str, ...], gender: str = "neutral"
) -> AmassMotion:
    """The parameter-only AMASS-style record of ``params`` (no joints, markers or contacts):
    ``body_pose`` in ``joint_names`` order, the first row of ``params.betas``."""
    p = params.numpy()
    T = params.num_frames
    return AmassMotion(
        trans=p["transl"].astype(np.float64),
        root_orient=p["global_orient"].astype(np.float64),
        poses=p["body_pose"].reshape(T, -1).astype(np.float64),
        betas=p["betas"][0].astype(np.float64),
        fps=float(fps),
        gender=gender,
        body_model=body_model,
        joint_names=tuple(joint_names),
    )


def body_motion(model: BodyModel, params: BodyParams, fps: float, floor_z: float = 0.0, gender: str = "neutral") -> AmassMotion:
    """The AMASS-style record of ``params``: parameters plus joints ``(T, 22, 3)``, the 81
    LEMO markers ``(T, 81, 3)`` and LEMO's four foot-contact labels ``(T, 4)`` (rule in
    :mod:`lemo_phys.body.contacts`, floor at ``floor_z`` metres). Evaluated in chunks of
    :data:`CHUNK_FRAMES` frames so long clips use bounded memory.
    """
    markers, joints = [], []
    with torch.no_grad():
        for s in range(0, params.num_frames, CHUNK_FRAMES):
            out = model(params.slice(s, s + CHUNK_FRAMES), return_vertices=False, markers=SSM2_81)
            markers.append(out.markers.numpy())
            joints.append(out.joints.numpy())
    markers_np = np.concatenate(markers)
    foot = markers_np[:, [SSM2_81.index(n) for n in FOOT_CONTACT_MARKERS]]
    return replace(
        params_motion(params, fps, model.name, tuple(model.joint_names), gender),
        markers=markers_np.astype(np.float32),
        marker_names=tuple(SSM2_81),
        joints=np.concatenate(joints).astype(np.float32),
        joint_positions_names=tuple(CANONICAL_JOINTS),
        contacts=foot_contact_labels(foot, fps, floor_z=floor_z),
        contact_names=tuple(FOOT_CONTACT_MARKERS),
    )
