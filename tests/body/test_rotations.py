"""Tests of lemo_phys.body.rotations: round trips (near 0 and near pi), numpy = torch, the
SO(3) log at 180 degrees, and agreement with the backends it replaced (RoMa, SciPy)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from lemo_phys.body import rotations as R

unit = st.tuples(*[st.floats(-1, 1)] * 3).map(np.array).filter(lambda v: np.linalg.norm(v) > 1e-3).map(lambda v: v / np.linalg.norm(v))
#: angles across [0, pi], weighted towards the two ends where log maps break
angle = st.one_of(
    st.floats(0.0, np.pi),
    st.floats(0.0, 1e-6),
    st.floats(np.pi - 1e-6, np.pi),
    st.sampled_from([0.0, 1e-12, 1e-7, 1e-3, np.pi - 1e-3, np.pi - 1e-7, np.pi]),
)


def _same_rotation_vector(a: np.ndarray, b: np.ndarray, atol: float) -> bool:
    """Equal rotation vectors, allowing the two representatives v and -v of a half turn."""
    if np.allclose(a, b, atol=atol):
        return True
    return abs(np.linalg.norm(b) - np.pi) < 1e-6 and np.allclose(a, -b, atol=atol)


@settings(max_examples=300, deadline=None)
@given(unit, angle)
def test_axis_angle_matrix_round_trip_near_0_and_pi(axis, theta):
    v = axis * theta
    M = R.axis_angle_to_matrix(v)
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-11)
    assert np.linalg.det(M) == pytest.approx(1.0, abs=1e-11)  # Rodrigues just above its 1e-6 rad switch: ~1e-12
    back = R.matrix_to_axis_angle(M)
    assert np.linalg.norm(back) <= np.pi + 1e-12
    assert _same_rotation_vector(back, v, atol=1e-9), (v, back)
    np.testing.assert_allclose(R.axis_angle_to_matrix(back), M, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(unit, angle)
def test_quaternion_round_trips(axis, theta):
    v = axis * theta
    q = R.axis_angle_to_quat_wxyz(v)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12) and q[0] >= -1e-12
    assert _same_rotation_vector(R.quat_wxyz_to_axis_angle(q), v, atol=1e-9)
    assert _same_rotation_vector(R.quat_wxyz_to_axis_angle(-3.0 * q), v, atol=1e-9)  # sign and scale free
    M = R.axis_angle_to_matrix(v)
    np.testing.assert_allclose(R.quat_wxyz_to_matrix(q), M, atol=1e-12)
    q2 = R.matrix_to_quat_wxyz(M)
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9


@settings(max_examples=200, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(-np.pi / 2 + 1e-6, np.pi / 2 - 1e-6), st.floats(-np.pi, np.pi))
def test_euler_xyz_round_trip_matches_scipy(a, b, c):
    e = np.array([a, b, c])
    M = R.euler_xyz_to_matrix(e)
    np.testing.assert_allclose(M, Rotation.from_euler("XYZ", e).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(R.euler_xyz_to_matrix(R.matrix_to_euler_xyz(M)), M, atol=1e-9)


def test_euler_xyz_gimbal_lock():
    for b in (np.pi / 2, -np.pi / 2):
        M = R.euler_xyz_to_matrix(np.array([0.3, b, -0.2]))
        e = R.matrix_to_euler_xyz(M)
        assert e[2] == 0.0 and e[1] == pytest.approx(b)
        np.testing.assert_allclose(R.euler_xyz_to_matrix(e), M, atol=1e-12)


def test_log_so3_at_180_degrees_is_not_zero():
    """The hand-written log of retarget/ik.py returned 0 for half turns (sin(theta) = 0)."""
    for axis in np.eye(3).tolist() + [[1 / np.sqrt(2), 1 / np.sqrt(2), 0.0], [0.6, 0.0, -0.8]]:
        axis = np.asarray(axis)
        for theta in (np.pi, np.pi - 1e-9, np.pi - 1e-5, np.pi - 1e-3):
            v = R.log_so3(R.axis_angle_to_matrix(axis * theta)[None])[0]
            assert np.linalg.norm(v) == pytest.approx(theta, abs=1e-7)
            assert abs(abs(v @ axis) - theta) < 1e-7  # along the axis (either sign at pi)


def test_numpy_and_torch_agree_and_torch_keeps_dtype_and_grad():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 4, 3)) * 1.5
    t = torch.tensor(v, requires_grad=True)
    M = R.axis_angle_to_matrix(t)
    assert M.shape == (50, 4, 3, 3) and M.dtype == torch.float64
    np.testing.assert_allclose(M.detach().numpy(), R.axis_angle_to_matrix(v), atol=1e-14)
    for fn, x in (
        (R.matrix_to_axis_angle, R.axis_angle_to_matrix(v)),
        (R.matrix_to_quat_wxyz, R.axis_angle_to_matrix(v)),
        (R.quat_wxyz_to_axis_angle, R.axis_angle_to_quat_wxyz(v)),
        (R.quat_wxyz_to_matrix, R.axis_angle_to_quat_wxyz(v)),
        (R.matrix_to_euler_xyz, R.axis_angle_to_matrix(v)),
        (R.euler_xyz_to_matrix, v),
    ):
        np.testing.assert_allclose(fn(torch.as_tensor(x)).numpy(), fn(x), atol=1e-14)
    R.matrix_to_axis_angle(M).sum().backward()
    assert torch.isfinite(t.grad).all()
    z = torch.zeros(2, 3, requires_grad=True)  # differentiable at the identity
    R.axis_angle_to_matrix(z).sum().backward()
    assert torch.isfinite(z.grad).all()
    assert R.axis_angle_to_matrix(torch.zeros(3, dtype=torch.float32)).dtype == torch.float32


def test_torch_is_bit_identical_to_roma():
    """The formulas are RoMa's: replacing roma changed no number of the body model."""
    roma = pytest.importorskip("roma")
    g = torch.Generator().manual_seed(0)
    for dtype in (torch.float32, torch.float64):
        v = torch.randn(500, 3, generator=g, dtype=dtype) * 1.5
        v[:3] = torch.tensor([[0.0, 0.0, 0.0], [1e-8, 0.0, 0.0], [np.pi, 0.0, 0.0]], dtype=dtype)
        M = roma.rotvec_to_rotmat(v)
        assert torch.equal(R.axis_angle_to_matrix(v), M)
        assert torch.equal(R.matrix_to_axis_angle(M), roma.rotmat_to_rotvec(M))
        xyzw = roma.rotvec_to_unitquat(v)
        assert torch.equal(R.axis_angle_to_quat_wxyz(v), R.quat_xyzw_to_wxyz(xyzw))
        q = torch.randn(500, 4, generator=g, dtype=dtype)
        qx = R.quat_wxyz_to_xyzw(q)
        assert torch.equal(R.quat_wxyz_to_axis_angle(q), roma.unitquat_to_rotvec(qx / qx.norm(dim=-1, keepdim=True)))


def test_numpy_matches_scipy():
    rot = Rotation.random(2000, random_state=1)
    v, M, q = rot.as_rotvec(), rot.as_matrix(), R.quat_xyzw_to_wxyz(rot.as_quat())
    np.testing.assert_allclose(R.axis_angle_to_matrix(v), M, atol=1e-14)
    np.testing.assert_allclose(R.matrix_to_axis_angle(M), v, atol=1e-13)
    np.testing.assert_allclose(R.quat_wxyz_to_matrix(q), M, atol=1e-14)
    np.testing.assert_allclose(R.matrix_to_euler_xyz(M), rot.as_euler("XYZ"), atol=1e-13)
    np.testing.assert_array_equal(R.quat_wxyz_to_xyzw(q), rot.as_quat())
