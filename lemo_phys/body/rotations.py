"""The rotation conversions of lemo-phys: one backend for numpy and torch.

Axis-angle vectors are radians times the unit axis. Quaternions are **wxyz** (scalar
first, MuJoCo's order) everywhere inside lemo-phys; ``xyzw`` appears only at file
boundaries (:func:`quat_xyzw_to_wxyz`, :func:`quat_wxyz_to_xyzw`). Euler angles are
intrinsic X-Y-Z (the humanoid's hinge3 joints; scipy's ``"XYZ"``).

Every function takes a torch tensor (batched over leading dimensions, differentiable, in
the input's dtype and device) or a numpy array / sequence (float64 numpy, computed with numpy:
fast enough for per-iteration IK). Both run the same formulas, through the small :class:`_Ops`
shim. They are those of RoMa 1.8 (BSD-3-Clause; itself adapted from SciPy), so torch results
are bit-identical to the ``roma`` calls they replace, and numpy results agree with SciPy's
``Rotation`` to ~1e-15:

* axis-angle -> matrix: Rodrigues, first order below 1e-6 rad;
* matrix -> quaternion: Markley's variant of Shepperd's method (any angle, unit output);
* quaternion -> axis-angle: ``2 atan2(|v|, w)`` on the ``w >= 0`` hemisphere, so the
  angle is in ``[0, pi]`` and the log map is exact at and near 180 degrees.

MuJoCo's ``mju_*`` functions remain where MuJoCo state itself is manipulated.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

Array = TypeVar("Array", torch.Tensor, np.ndarray)


class _Ops:
    """The array operations the formulas need, for torch (``xp = torch``) or numpy."""

    def __init__(self, x) -> None:
        self.torch = isinstance(x, torch.Tensor)

    def asarray(self, x):
        return x if self.torch else np.asarray(x, dtype=np.float64)

    def stack(self, xs, dim):
        return torch.stack(xs, dim=dim) if self.torch else np.stack(xs, axis=dim)

    def cat(self, xs, dim):
        return torch.cat(xs, dim=dim) if self.torch else np.concatenate(xs, axis=dim)

    def norm(self, x, keepdim=False):
        return torch.norm(x, dim=-1, keepdim=keepdim) if self.torch else np.linalg.norm(x, axis=-1, keepdims=keepdim)

    def where(self, c, a, b):
        return torch.where(c, a, b) if self.torch else np.where(c, a, b)

    def clamp_min(self, x, v):
        return torch.clamp_min(x, v) if self.torch else np.maximum(x, v)

    def atan2(self, y, x):
        return torch.atan2(y, x) if self.torch else np.arctan2(y, x)

    def hypot(self, x, y):
        return torch.hypot(x, y) if self.torch else np.hypot(x, y)

    def ones_like(self, x):
        return torch.ones_like(x) if self.torch else np.ones_like(x)

    def zeros_like(self, x):
        return torch.zeros_like(x) if self.torch else np.zeros_like(x)

    def sin(self, x):
        return torch.sin(x) if self.torch else np.sin(x)

    def cos(self, x):
        return torch.cos(x) if self.torch else np.cos(x)

    def eps(self, x) -> float:
        return torch.finfo(x.dtype).eps if self.torch else float(np.finfo(x.dtype).eps)

    def swap_last(self, x):
        return x.transpose(-1, -2) if self.torch else np.swapaxes(x, -1, -2)

    def cast(self, mask, like):
        return mask.to(like.dtype) if self.torch else mask.astype(like.dtype)

    def pick_row(self, x, i):
        """``x[..., i, :]`` per batch element (``x (..., 4, 4)``, ``i (...)``)."""
        if self.torch:
            return torch.gather(x, -2, i[..., None, None].expand(*i.shape, 1, 4))[..., 0, :]
        return np.take_along_axis(x, i[..., None, None], axis=-2)[..., 0, :]


def _taylor_threshold(ops: _Ops, x) -> float:
    """Magnitude below which sinc and its inverse use their Taylor series (RoMa's choice:
    ~5e-3 in float64, ~0.14 in float32, minimising the error of the first derivative)."""
    return 2.0 * ops.eps(x) ** (1 / 6)


def _sinc(ops: _Ops, x):
    """``sin(x) / x``, smooth at 0."""
    mask = abs(x) < _taylor_threshold(ops, x)
    denominator = ops.where(mask, ops.ones_like(x), x)
    return ops.where(mask, 1 - x**2 / 6 + x**4 / 120, ops.sin(x) / denominator)


def _inv_sinc(ops: _Ops, x):
    """``x / sin(x)``, smooth at 0."""
    mask = abs(x) < _taylor_threshold(ops, x)
    denominator = ops.where(mask, ops.ones_like(x), ops.sin(x))
    return ops.where(mask, 1 + x**2 / 6 + 7 * x**4 / 360, x / denominator)


def axis_angle_to_matrix(rotvec: Array, epsilon: float = 1e-6) -> Array:
    """``(..., 3)`` axis-angle -> ``(..., 3, 3)`` rotation matrices (Rodrigues; first order
    below ``epsilon`` radians, so differentiable at 0)."""
    ops = _Ops(rotvec)
    rotvec = ops.asarray(rotvec)
    theta = ops.norm(rotvec)
    small = theta < epsilon
    axis = rotvec / ops.clamp_min(theta[..., None], epsilon)  # clamped: no NaN gradient at 0
    kx, ky, kz = axis[..., 0], axis[..., 1], axis[..., 2]
    sin_t, one_minus_cos = ops.sin(theta), 1 - ops.cos(theta)
    xs, ys, zs = kx * sin_t, ky * sin_t, kz * sin_t
    xyc, xzc, yzc = kx * ky * one_minus_cos, kx * kz * one_minus_cos, ky * kz * one_minus_cos
    xxc, yyc, zzc = kx**2 * one_minus_cos, ky**2 * one_minus_cos, kz**2 * one_minus_cos
    # fmt: off
    R = ops.stack([1 - yyc - zzc, xyc - zs, xzc + ys,
                   xyc + zs, 1 - xxc - zzc, -xs + yzc,
                   xzc - ys, xs + yzc, 1 - xxc - yyc], -1)
    x, y, z = rotvec[..., 0], rotvec[..., 1], rotvec[..., 2]
    one = ops.ones_like(x)
    R1 = ops.stack([one, -z, y,
                    z, one, -x,
                    -y, x, one], -1)
    # fmt: on
    return ops.where(small[..., None], R1, R).reshape(tuple(rotvec.shape[:-1]) + (3, 3))


def _matrix_to_quat_xyzw(ops: _Ops, rotmat):
    """Markley (2008): of the four vectors ``4 q_i q`` computable from the entries of the
    matrix, normalise the one with the largest ``q_i^2`` (unit even for slightly
    non-orthonormal input). xyzw, the order of the formulas."""
    A = ops.swap_last(rotmat)
    a11, a12, a13 = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    a21, a22, a23 = A[..., 1, 0], A[..., 1, 1], A[..., 1, 2]
    a31, a32, a33 = A[..., 2, 0], A[..., 2, 1], A[..., 2, 2]
    # fmt: off
    x = ops.stack([1 + a11 - a22 - a33, a12 + a21, a13 + a31, a23 - a32,
                   a21 + a12, 1 + a22 - a33 - a11, a23 + a32, a31 - a13,
                   a31 + a13, a32 + a23, 1 + a33 - a11 - a22, a12 - a21,
                   a23 - a32, a31 - a13, a12 - a21, 1 + a11 + a22 + a33], -1).reshape(tuple(a11.shape) + (4, 4))
    # fmt: on
    i = x.diagonal(0, -2, -1).argmax(-1)
    x_i = ops.pick_row(x, i)
    return x_i / ops.norm(x_i, keepdim=True)


def _unit_quat_xyzw_to_axis_angle(ops: _Ops, xyzw):
    """Unit xyzw quaternion -> axis-angle on the ``w >= 0`` hemisphere (angle in [0, pi])."""
    sign = ops.cast(xyzw[..., 3:] > 0, xyzw) * 2.0 - 1.0  # shortest arc
    xyzw = xyzw * sign
    half = ops.atan2(ops.norm(xyzw[..., :3]), xyzw[..., 3])
    return (2.0 * _inv_sinc(ops, half))[..., None] * xyzw[..., :3]


def matrix_to_quat_wxyz(rotmat: Array) -> Array:
    """``(..., 3, 3)`` rotation matrices -> ``(..., 4)`` unit quaternions, wxyz (the component
    of largest magnitude positive)."""
    ops = _Ops(rotmat)
    xyzw = _matrix_to_quat_xyzw(ops, ops.asarray(rotmat))
    return ops.cat([xyzw[..., 3:], xyzw[..., :3]], -1)


def quat_wxyz_to_matrix(quat: Array) -> Array:
    """``(..., 4)`` quaternions, wxyz -> ``(..., 3, 3)`` rotation matrices (normalised first)."""
    ops = _Ops(quat)
    quat = ops.asarray(quat)
    q = quat / ops.norm(quat, keepdim=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    # fmt: off
    return ops.stack([x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw),
                      2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw),
                      2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2], -1).reshape(tuple(quat.shape[:-1]) + (3, 3))
    # fmt: on


def axis_angle_to_quat_wxyz(rotvec: Array) -> Array:
    """``(..., 3)`` axis-angle -> ``(..., 4)`` unit quaternions, wxyz (``w >= 0`` for angles <= pi)."""
    ops = _Ops(rotvec)
    rotvec = ops.asarray(rotvec)
    half = ops.norm(rotvec) / 2
    scale = _sinc(ops, half) / 2.0
    return ops.cat([ops.cos(half)[..., None], scale[..., None] * rotvec], -1)


def quat_wxyz_to_axis_angle(quat: Array) -> Array:
    """``(..., 4)`` quaternions, wxyz -> ``(..., 3)`` axis-angle of angle in ``[0, pi]``
    (normalised first; ``q`` and ``-q`` give the same vector)."""
    ops = _Ops(quat)
    quat = ops.asarray(quat)
    xyzw = ops.cat([quat[..., 1:], quat[..., :1]], -1)
    return _unit_quat_xyzw_to_axis_angle(ops, xyzw / ops.norm(xyzw, keepdim=True))


def matrix_to_axis_angle(rotmat: Array) -> Array:
    """``(..., 3, 3)`` rotation matrices -> ``(..., 3)`` axis-angle, angle in ``[0, pi]``:
    the SO(3) log map, exact at and near 180 degrees (via the quaternion)."""
    ops = _Ops(rotmat)
    return _unit_quat_xyzw_to_axis_angle(ops, _matrix_to_quat_xyzw(ops, ops.asarray(rotmat)))


#: rotations within this angle (rad) of pi take the quaternion path in :func:`log_so3`
LOG_NEAR_PI_RAD = 1e-2


def log_so3(rotmat: Array) -> Array:
    """The SO(3) logarithm: ``(..., 3, 3)`` rotation matrices -> ``(..., 3)`` rotation vectors
    (the same values as :func:`matrix_to_axis_angle`, angle in ``[0, pi]``).

    A numpy input takes a fast path for the IK loop: ``theta / (2 sin theta) * vee(R - R^T)``,
    and only the rotations within :data:`LOG_NEAR_PI_RAD` of pi (where ``R - R^T`` vanishes)
    go through the quaternion.
    """
    if not isinstance(rotmat, np.ndarray):
        return matrix_to_axis_angle(rotmat)
    R = np.asarray(rotmat, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    cos = np.clip((np.trace(flat, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    vee = np.stack([flat[:, 2, 1] - flat[:, 1, 2], flat[:, 0, 2] - flat[:, 2, 0], flat[:, 1, 0] - flat[:, 0, 1]], axis=1)
    sin = np.sin(theta)
    scale = np.where(sin > 1e-8, theta / (2.0 * np.maximum(sin, 1e-300)), 0.5)  # theta -> 0: 1/2
    out = vee * scale[:, None]
    near_pi = theta > np.pi - LOG_NEAR_PI_RAD
    if near_pi.any():
        out[near_pi] = matrix_to_axis_angle(flat[near_pi])
    return out.reshape(R.shape[:-2] + (3,))


def euler_xyz_to_matrix(angles: Array) -> Array:
    """``(..., 3)`` intrinsic X-Y-Z Euler angles, radians -> ``(..., 3, 3)``: ``Rx(a) Ry(b) Rz(c)``."""
    ops = _Ops(angles)
    angles = ops.asarray(angles)
    ca, sa = ops.cos(angles[..., 0]), ops.sin(angles[..., 0])
    cb, sb = ops.cos(angles[..., 1]), ops.sin(angles[..., 1])
    cc, sc = ops.cos(angles[..., 2]), ops.sin(angles[..., 2])
    # fmt: off
    return ops.stack([cb * cc, -cb * sc, sb,
                      ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb,
                      sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb], -1).reshape(tuple(angles.shape[:-1]) + (3, 3))
    # fmt: on


def matrix_to_euler_xyz(rotmat: Array) -> Array:
    """``(..., 3, 3)`` -> ``(..., 3)`` intrinsic X-Y-Z Euler angles, radians: the middle angle
    in ``[-pi/2, pi/2]``, the others in ``(-pi, pi]``; at gimbal lock (``|b| = pi/2``) the
    third angle is set to 0 (scipy's convention)."""
    ops = _Ops(rotmat)
    R = ops.asarray(rotmat)
    cb = ops.hypot(R[..., 0, 0], R[..., 0, 1])
    b = ops.atan2(R[..., 0, 2], cb)
    lock = cb < 1e-9
    # at gimbal lock R[1:, :2] holds only a +- c: put all of it into a
    a = ops.where(lock, ops.atan2(R[..., 2, 1], R[..., 1, 1]), ops.atan2(-R[..., 1, 2], R[..., 2, 2]))
    c = ops.where(lock, ops.zeros_like(cb), ops.atan2(-R[..., 0, 1], R[..., 0, 0]))
    return ops.stack([a, b, c], -1)


def quat_xyzw_to_wxyz(quat: Array) -> Array:
    """Reorder ``(..., 4)`` quaternions from a file's xyzw (scalar last) to wxyz."""
    return quat[..., [3, 0, 1, 2]]


def quat_wxyz_to_xyzw(quat: Array) -> Array:
    """Reorder ``(..., 4)`` wxyz quaternions to xyzw (scalar last), for files that need it."""
    return quat[..., [1, 2, 3, 0]]
