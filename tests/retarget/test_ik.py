"""Tests of the orientation rows of lemo_phys.retarget.ik.PointsTask: the error is the SO(3)
log of ``R(q) R*^T`` (correct at a half turn, where the old hand-written log returned 0) and
the Jacobian is its derivative (checked by finite differences)."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

from lemo_phys.body.rotations import axis_angle_to_matrix, log_so3
from lemo_phys.retarget.ik import PointsTask

XML = """
<mujoco>
  <worldbody>
    <body name="root" pos="0 0 1">
      <freejoint/>
      <geom type="box" size="0.1 0.1 0.1" mass="1"/>
      <body name="arm" pos="0.2 0 0">
        <joint name="a" type="hinge" axis="0 0 1"/>
        <joint name="b" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.5"/>
        <site name="tip" pos="0.3 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _task(q: np.ndarray, target_rot: np.ndarray, target_pos: np.ndarray | None = None):
    model = mujoco.MjModel.from_xml_string(XML)
    cfg = mink.Configuration(model, q)
    site = model.site("tip").id
    task = PointsTask(model, np.array([site]), lm_damping=0.0)
    pos = cfg.data.site_xpos[site].copy() if target_pos is None else target_pos
    task.set_targets(pos[None], np.ones(1), target_rot[None], np.ones(1))
    return model, cfg, task, site


def _q(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=4)
    return np.concatenate([[0.1, -0.2, 1.0], quat / np.linalg.norm(quat), rng.uniform(-1, 1, 2)])


@pytest.mark.parametrize("theta", [np.pi, np.pi - 1e-6, np.pi - 1e-3, 2.0, 1e-3, 0.0])
def test_orientation_error_is_the_log_even_at_a_half_turn(theta):
    model, cfg, _, site = _task(_q(0), np.eye(3))
    R_cur = cfg.data.site_xmat[site].reshape(3, 3)
    axis = np.array([0.48, -0.6, 0.64])
    target = axis_angle_to_matrix(-axis * theta) @ R_cur  # R_cur R*^T = exp(axis * theta)
    _, cfg, task, _ = _task(_q(0), target)
    err = task.compute_error(cfg)
    assert err.shape == (6,)
    np.testing.assert_allclose(err[:3], 0.0, atol=1e-12)
    assert np.linalg.norm(err[3:]) == pytest.approx(theta, abs=1e-6)
    if theta > 0:
        assert abs(abs(err[3:] @ axis) - theta) < 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobian_matches_finite_differences_of_the_error(seed):
    q0 = _q(seed)
    model, cfg, _, site = _task(q0, np.eye(3))
    target_rot = cfg.data.site_xmat[site].reshape(3, 3).copy()  # zero error: d log = world angular velocity
    target_pos = cfg.data.site_xpos[site].copy()
    _, cfg, task, _ = _task(q0, target_rot, target_pos)
    J = task.compute_jacobian(cfg)
    e0 = task.compute_error(cfg)
    h = 1e-6
    J_fd = np.empty_like(J)
    for i in range(model.nv):
        dq = np.zeros(model.nv)
        dq[i] = h
        q = q0.copy()
        mujoco.mj_integratePos(model, q, dq, 1.0)
        cfg.update(q)
        J_fd[:, i] = (task.compute_error(cfg) - e0) / h
    cfg.update(q0)
    np.testing.assert_allclose(J, J_fd, atol=1e-5)
    assert np.linalg.norm(log_so3(np.eye(3)[None])) == 0.0
