"""Exact mapping between body-model motion and the MJCF humanoid's ``qpos``.

Layout of ``qpos (T, nq)`` (see :meth:`Humanoid.qpos_layout`): columns 0:3 the pelvis
joint's world position in metres (``transl + j_root_rest``), 3:7 the root orientation as a
**wxyz** quaternion, then per non-root part in MuJoCo's tree order
(:attr:`Humanoid.qpos_slices`): ball joints a wxyz quaternion of the local rotation, hinge3
joints the intrinsic X-Y-Z Euler angles in radians. The local rotation is the body model's
``body_pose`` rotation (relative to the parent, world-aligned rest axes), so
``mj_kinematics`` on this qpos puts every MuJoCo body origin on the body model's joint
(tested to < 1 mm).
"""

from __future__ import annotations

import numpy as np
import torch

from lemo_phys.body.model import BodyModel, BodyParams
from lemo_phys.body.rotations import axis_angle_to_matrix, axis_angle_to_quat_wxyz, matrix_to_axis_angle, matrix_to_euler_xyz, quat_wxyz_to_axis_angle
from lemo_phys.errors import InputFileError
from lemo_phys.io.amass import AmassMotion
from lemo_phys.io.motion import body_motion, motion_poses, params_motion
from lemo_phys.physics.humanoid import Humanoid, JointLimitReport, joint_limit_violations  # noqa: F401 (re-exported)

__all__ = [
    "JointLimitReport", "joint_limit_violations", "motion_to_qpos", "params_to_qpos", "qpos_to_motion", "qpos_to_params",
]


def _check_motion(humanoid: Humanoid, motion: AmassMotion) -> np.ndarray:
    """``(T, 21, 3)`` poses of ``motion`` in the humanoid's part order (checked by
    :func:`lemo_phys.io.motion.motion_poses`, plus the humanoid's own betas)."""
    remedy = (
        f" (the humanoid is built from the {humanoid.body_model!r} body model); rebuild the humanoid with "
        f"build_humanoid(<{motion.body_model} model>, motion.betas)"
    )
    poses = motion_poses(motion, humanoid.body_model, tuple(humanoid.actuated_parts), remedy=remedy)
    betas = np.asarray(motion.betas, dtype=np.float64).reshape(-1)
    if betas.shape != humanoid.betas.shape or not np.allclose(betas, humanoid.betas, atol=1e-6):
        raise InputFileError(
            f"{motion.source or 'motion'}: key 'betas' differs from the humanoid's: build the humanoid with the motion's betas"
        )
    return poses


def params_to_qpos(humanoid: Humanoid, root_orient: np.ndarray, transl: np.ndarray, body_pose: np.ndarray) -> np.ndarray:
    """``(T, nq)`` qpos from body-model parameters.

    Args:
        humanoid: the target humanoid (its rest pelvis position turns ``transl`` into the
            root position).
        root_orient: ``(T, 3)`` axis-angle radians, world axes.
        transl: ``(T, 3)`` metres (SMPL convention: root joint = ``transl + j_root_rest``).
        body_pose: ``(T, 21, 3)`` axis-angle radians, in :attr:`Humanoid.actuated_parts` order.
    """
    root_orient = np.asarray(root_orient, dtype=np.float64).reshape(-1, 3)
    T = root_orient.shape[0]
    transl = np.asarray(transl, dtype=np.float64).reshape(T, 3)
    body_pose = np.asarray(body_pose, dtype=np.float64).reshape(T, len(humanoid.actuated_parts), 3)
    qpos = np.zeros((T, humanoid.nq))
    qpos[:, 0:3] = transl + humanoid.rest_joints[0]
    qpos[:, 3:7] = axis_angle_to_quat_wxyz(root_orient)
    ball = humanoid.config.joints == "ball"
    local = axis_angle_to_quat_wxyz(body_pose) if ball else matrix_to_euler_xyz(axis_angle_to_matrix(body_pose))
    for j, name in enumerate(humanoid.actuated_parts):
        qpos[:, humanoid.qpos_slices[name]] = local[:, j]
    return qpos


def motion_to_qpos(humanoid: Humanoid, motion: AmassMotion, body: BodyModel | None = None) -> np.ndarray:
    """``(T, nq)`` qpos of ``motion`` (root xyz metres, root quat wxyz, then per joint:
    ball -> wxyz quaternion, hinge3 -> 3 angles in radians).

    ``body`` (optional) is only checked for consistency with the humanoid's backend.
    Raises :class:`InputFileError` when the motion's body model or betas differ from the humanoid's,
    :class:`ValueError` when ``body`` is not the humanoid's body model (a programming error).
    """
    if body is not None and body.name != humanoid.body_model:
        raise ValueError(f"body model {body.name!r} differs from the humanoid's {humanoid.body_model!r}")
    poses = _check_motion(humanoid, motion)
    return params_to_qpos(humanoid, motion.root_orient, motion.trans, poses)


def qpos_to_params(humanoid: Humanoid, qpos: np.ndarray, dtype: torch.dtype = torch.float32) -> BodyParams:
    """Inverse of :func:`params_to_qpos`: :class:`BodyParams` of ``qpos (T, nq)``
    (``body_pose (T, 21, 3)`` in the body model's joint order, betas the humanoid's)."""
    pos, quat = humanoid.root_pose(qpos)
    norm = np.linalg.norm(quat, axis=1, keepdims=True)
    if np.any(norm < 1e-9):
        raise ValueError("qpos has a zero root quaternion")
    root = quat_wxyz_to_axis_angle(quat / norm)
    pose = matrix_to_axis_angle(humanoid.local_rotations(qpos))
    transl = pos - humanoid.rest_joints[0]
    return BodyParams(
        torch.as_tensor(root, dtype=dtype),
        torch.as_tensor(transl, dtype=dtype),
        torch.as_tensor(pose, dtype=dtype),
        torch.as_tensor(humanoid.betas[None], dtype=dtype),
    )


def qpos_to_motion(humanoid: Humanoid, qpos: np.ndarray, fps: float, body: BodyModel | None = None, floor_z: float = 0.0) -> AmassMotion:
    """:class:`AmassMotion` of ``qpos (T, nq)`` at ``fps`` frames per second.

    With ``body`` the record is complete (joints, 81 markers, foot contacts via
    :func:`lemo_phys.io.motion.body_motion`, floor at ``floor_z`` metres); without it only the
    parameters are filled.
    """
    params = qpos_to_params(humanoid, qpos, dtype=torch.float64 if body is None else getattr(body, "dtype", torch.float32))
    if body is not None:
        if body.name != humanoid.body_model:
            raise ValueError(f"body model {body.name!r} differs from the humanoid's {humanoid.body_model!r}")
        return body_motion(body, params, fps, floor_z=floor_z)
    return params_motion(params, fps, humanoid.body_model, tuple(humanoid.actuated_parts))
