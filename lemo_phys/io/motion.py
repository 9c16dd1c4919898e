"""The motion record (:class:`~lemo_phys.io.amass.AmassMotion`) and its conversions.

* body-model parameters -> record: :func:`params_motion` (parameters only),
  :func:`body_motion` (plus joints, LEMO markers and foot contacts);
* record -> body-model parameters: :func:`motion_params` (checks in :func:`motion_poses`);
* record -> MuJoCo qpos and back: :mod:`lemo_phys.physics.qpos`;
* a frame range of a record: :func:`slice_motion`.

World z-up, metres, seconds; rotations axis-angle (radians).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from lemo_phys.body.contacts import foot_contact_labels
from lemo_phys.body.markers import FOOT_CONTACT_MARKERS, SSM2_81
from lemo_phys.body.model import CANONICAL_JOINTS, BodyModel, BodyParams, pose_motion
from lemo_phys.errors import InputFileError
from lemo_phys.io.amass import AmassMotion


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
    :mod:`lemo_phys.body.contacts`, floor at ``floor_z`` metres), posed by
    :func:`~lemo_phys.body.model.pose_motion` (chunked, bounded memory on long clips).
    """
    joints, _, markers_np = pose_motion(model, params, markers=SSM2_81, dtype=np.float32)
    foot = markers_np[:, [SSM2_81.index(n) for n in FOOT_CONTACT_MARKERS]]
    return replace(
        params_motion(params, fps, model.name, tuple(model.joint_names), gender),
        markers=markers_np,
        marker_names=tuple(SSM2_81),
        joints=joints,
        joint_positions_names=tuple(CANONICAL_JOINTS),
        contacts=foot_contact_labels(foot, fps, floor_z=floor_z),
        contact_names=tuple(FOOT_CONTACT_MARKERS),
    )


def motion_poses(
    motion: AmassMotion, body_model: str, joint_names: tuple[str, ...], num_betas: int | None = None, remedy: str = ""
) -> np.ndarray:
    """``(T, J, 3)`` float64 axis-angle poses of ``motion`` in ``joint_names`` order, after
    checking that the record fits a ``body_model`` body (the one check shared by
    :func:`motion_params` and :func:`lemo_phys.physics.qpos.motion_to_qpos`).

    The motion's joints are matched by name (a file may list them in another order, or carry
    extra joints); every one of ``joint_names`` needs a rotation, and with ``num_betas`` the
    shape vector must have that length. Raises :class:`InputFileError` naming the file
    (``motion.source``) and the offending key; ``remedy`` is appended to the body-model message.
    Shapes and finite values are checked when the record is built (:class:`AmassMotion`).
    """
    what = motion.source or "motion"
    if motion.body_model != body_model:
        raise InputFileError(f"{what}: key 'body_model' is {motion.body_model!r}, expected {body_model!r}{remedy}")
    names = tuple(motion.joint_names)
    missing = [n for n in joint_names if n not in names]
    if missing:
        raise InputFileError(f"{what}: key 'poses' has no rotation for the {body_model} model's joints {missing}")
    if num_betas is not None:
        n = np.asarray(motion.betas).size
        if n != num_betas:
            raise InputFileError(f"{what}: key 'betas' has {n} betas, the {body_model} model needs {num_betas}")
    T = motion.n_frames
    poses = np.asarray(motion.poses, dtype=np.float64).reshape(T, len(names), 3)
    if names != tuple(joint_names):
        poses = poses[:, [names.index(n) for n in joint_names]]
    return poses


def motion_params(motion: AmassMotion, model: BodyModel, dtype: torch.dtype = torch.float32) -> BodyParams:
    """Body-model parameters of ``motion``; :class:`InputFileError` if they do not fit ``model``.

    The motion's joints are matched to the model's by name (a file may list them in another
    order, or carry extra joints); every model joint needs a rotation.
    """
    poses = motion_poses(motion, model.name, tuple(model.joint_names), model.num_betas)
    betas = np.asarray(motion.betas, dtype=np.float64).reshape(-1)
    return BodyParams(
        torch.as_tensor(np.ascontiguousarray(motion.root_orient), dtype=dtype),  # contiguous: optimisers view their grads flat
        torch.as_tensor(np.ascontiguousarray(motion.trans), dtype=dtype),
        torch.as_tensor(np.ascontiguousarray(poses), dtype=dtype),
        torch.as_tensor(betas[None], dtype=dtype),
    )


def slice_motion(motion: AmassMotion, start: int, stop: int) -> AmassMotion:
    """Frames ``start:stop`` of ``motion`` (extras are dropped)."""
    if not 0 <= start < stop <= motion.n_frames:
        raise ValueError(f"frame range {start}:{stop} outside the motion's {motion.n_frames} frames")
    s = slice(start, stop)
    return AmassMotion(
        trans=motion.trans[s], root_orient=motion.root_orient[s], poses=motion.poses[s], betas=motion.betas,
        fps=motion.fps, gender=motion.gender, body_model=motion.body_model, joint_names=motion.joint_names,
        markers=None if motion.markers is None else motion.markers[s], marker_names=motion.marker_names,
        joints=None if motion.joints is None else motion.joints[s], joint_positions_names=motion.joint_positions_names,
        contacts=None if motion.contacts is None else motion.contacts[s], contact_names=motion.contact_names,
        source=motion.source,
    )  # fmt: skip
