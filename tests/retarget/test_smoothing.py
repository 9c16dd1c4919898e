"""Tests of lemo_phys.retarget.smoothing: the banded normal equations equal the dense least
squares, a constant-velocity motion (zero jerk) is left as it is, a noisy one is smoothed while
its contact-locked points stay put, and self-collision rows push overlapping links apart."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from lemo_phys.retarget.collision_rows import CollisionRowConfig
from lemo_phys.retarget.smoothing import _D3, TrajectorySmoothingConfig, _BlockBanded, smooth_trajectory

XML = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="root" pos="0 0 1">
      <freejoint/>
      <geom name="torso" type="box" size="0.1 0.1 0.1" mass="1"/>
      <site name="root_site" pos="0 0 0"/>
      <body name="arm" pos="0.15 0 0">
        <joint name="a" type="hinge" axis="0 0 1" range="-3 3"/>
        <joint name="b" type="hinge" axis="0 1 0" range="-3 3"/>
        <geom name="upper" type="capsule" fromto="0 0 0 0.2 0 0" size="0.03" mass="0.5"/>
        <site name="elbow" pos="0.2 0 0"/>
        <body name="fore" pos="0.2 0 0">
          <joint name="c" type="hinge" axis="0 0 1" range="-3 3"/>
          <geom name="lower" type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.3"/>
          <site name="hand" pos="0.3 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
FPS = 30.0


def _model():
    return mujoco.MjModel.from_xml_string(XML)


def _sites(model, qpos, site_ids):
    d = mujoco.MjData(model)
    out = np.empty((len(qpos), len(site_ids), 3))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        out[t] = d.site_xpos[site_ids]
    return out


def _jerk(x):
    return float(np.linalg.norm(np.diff(x, n=3, axis=0) * FPS**3, axis=-1).mean())


def _trajectory(T, noise=0.0, seed=0):
    """Constant-velocity motion: root moving along x at 0.9 m/s, hinges turning at fixed rates."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / FPS
    q = np.zeros((T, 10))
    q[:, 0] = 0.9 * t
    q[:, 2] = 1.0
    q[:, 3] = 1.0
    q[:, 7] = -0.5 + 0.6 * t
    q[:, 8] = 0.2 + 0.3 * t
    q[:, 9] = 0.4 - 0.5 * t
    q[:, 7:] += noise * rng.standard_normal((T, 3))
    q[:, :3] += 0.3 * noise * rng.standard_normal((T, 3))
    return q


def _smooth(model, q, targets, weights, locked=None, cfg=TrajectorySmoothingConfig(), scene=()):
    site_ids = np.array([model.site(n).id for n in ("root_site", "elbow", "hand")])
    T, K = targets.shape[:2]
    R = np.tile(np.eye(3), (T, K, 1, 1))
    robot = np.arange(model.ngeom)
    return smooth_trajectory(model, q, site_ids, targets, weights, R, np.zeros((T, K)), robot, np.asarray(scene, int), cfg, locked=locked)


def test_banded_normal_equations_match_dense_least_squares():
    rng = np.random.default_rng(3)
    T, nv, m = 9, 4, 5
    J = rng.standard_normal((T, m, nv))
    r = rng.standard_normal((T - 3, m))
    frame_rows = [(t, rng.standard_normal((3, nv)), rng.standard_normal(3)) for t in range(T)]
    nrm = _BlockBanded(T, nv)
    nrm.add_stencil(J, 2.0 * r, 2.0)
    for t, B, b in frame_rows:
        nrm.add_frame(t, B, b)
    dq = nrm.solve(1e-3)
    # the same problem as one dense least-squares system
    rows, rhs = [], []
    for t in range(T - 3):
        A = np.zeros((m, T * nv))
        for i, c in enumerate(_D3):
            A[:, (t + i) * nv : (t + i + 1) * nv] = 2.0 * c * J[t + i]
        rows.append(A)
        rhs.append(2.0 * r[t])
    for t, B, b in frame_rows:
        A = np.zeros((3, T * nv))
        A[:, t * nv : (t + 1) * nv] = B
        rows.append(A)
        rhs.append(b)
    A, b = np.concatenate(rows), np.concatenate(rhs)
    dense = np.linalg.solve(A.T @ A + 1e-3 * np.eye(T * nv), -A.T @ b)
    np.testing.assert_allclose(dq.reshape(-1), dense, atol=1e-9)


def test_constant_velocity_motion_is_left_unchanged():
    model = _model()
    q = _trajectory(40)
    site_ids = np.array([model.site(n).id for n in ("root_site", "elbow", "hand")])
    targets = _sites(model, q, site_ids)
    out, _ = _smooth(model, q, targets, np.ones((40, 3)))
    # hinge angles linear in time: zero joint jerk; the sites are not linear in time, so the point
    # jerk term may bend them a little, but the motion stays within a millimetre / milliradian
    np.testing.assert_allclose(out[:, 7:], q[:, 7:], atol=1e-3)
    np.testing.assert_allclose(out[:, :3], q[:, :3], atol=1e-3)


def test_noisy_motion_is_smoothed_and_locked_points_stay():
    model = _model()
    T = 60
    clean = _trajectory(T)
    noisy = _trajectory(T, noise=0.02, seed=1)
    site_ids = np.array([model.site(n).id for n in ("root_site", "elbow", "hand")])
    targets = _sites(model, noisy, site_ids)
    clean_sites = _sites(model, clean, site_ids)
    # the hand is "planted" in frames 20-29: its target holds the frame-25 position there
    targets[20:30, 2] = targets[25, 2]
    locked = np.zeros((T, 3), bool)
    locked[20:30, 2] = True
    weights = np.ones((T, 3))
    out, _ = _smooth(model, noisy, targets, weights, locked=locked)
    out_sites = _sites(model, out, site_ids)
    j_noisy, j_out, j_clean = _jerk(targets), _jerk(out_sites), _jerk(clean_sites)
    assert j_noisy > 5 * j_clean + 100  # the metric reads the added noise
    assert j_out < 0.5 * j_noisy
    lock_err = np.linalg.norm(out_sites[20:30, 2] - targets[20:30, 2], axis=-1)
    free_err = np.linalg.norm(out_sites[:, 2] - targets[:, 2], axis=-1)
    # the target steps onto the planted position at frames 20 and 29 (no blend here), so the
    # jerk term rounds those two frames off; inside the lock the point holds within 3 mm
    assert lock_err[1:-1].max() < 0.003
    assert lock_err.max() < 0.02
    assert lock_err.mean() < 0.5 * free_err[np.r_[0:20, 30:T]].mean()
    # without the lock the same points move away from their targets
    out_free, _ = _smooth(model, noisy, targets, weights, locked=None)
    assert np.linalg.norm(_sites(model, out_free, site_ids)[20:30, 2] - targets[20:30, 2], axis=-1).mean() > 2 * lock_err.mean()


def _min_self_distance(model, qpos):
    d = mujoco.MjData(model)
    g_torso = model.geom("torso").id
    g_lower = model.geom("lower").id
    out = []
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        out.append(mujoco.mj_geomDistance(model, d, g_torso, g_lower, 0.2, None))
    return np.array(out)


@pytest.mark.parametrize("self_collision", [True, False])
def test_self_collision_rows_push_the_forearm_out_of_the_torso(self_collision):
    model = _model()
    T = 20
    q = _trajectory(T)
    q[:, 0] = 0.0
    # forearm folded back through the torso: c = 3.0 rad puts the hand 5 cm inside the torso box
    q[:, 7:] = [0.0, 0.0, 3.0]
    dist0 = _min_self_distance(model, q)
    assert (dist0 < -0.02).all()
    site_ids = np.array([model.site(n).id for n in ("root_site", "elbow", "hand")])
    targets = _sites(model, q, site_ids)
    cfg = TrajectorySmoothingConfig(iterations=6, collisions=CollisionRowConfig(self_collision=self_collision))
    out, stats = _smooth(model, q, targets, np.ones((T, 3)), cfg=cfg)
    dist = _min_self_distance(model, out)
    if self_collision:
        assert stats["collision_rows"][0] > 0
        assert dist.min() > -0.003
    else:
        assert stats["collision_rows"] == [0] * 6
        np.testing.assert_allclose(dist, dist0, atol=2e-3)


def test_collide_with_margins_finds_pairs_within_a_margin_raised_at_run_time():
    """Two multi-geom bodies 2 cm apart, margins raised to 3 cm after compiling: MuJoCo's mid-phase
    (bounding volumes compiled without the margin) drops the pair; the smoother's collision call finds it."""
    from lemo_phys.retarget.smoothing import collide_with_margins

    xml = """<mujoco><worldbody>
      <body name="a" pos="0 0 1"><freejoint/><geom type="box" size="0.05 0.05 0.05" pos="0 0 0"/><geom type="box" size="0.05 0.05 0.05" pos="0 0.2 0"/></body>
      <body name="b" pos="0.12 0 1"><freejoint/><geom type="box" size="0.05 0.05 0.05" pos="0 0 0"/><geom type="box" size="0.05 0.05 0.05" pos="0 0.2 0"/></body>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    m.geom_margin[:] = 0.03
    mujoco.mj_collision(m, d)
    plain = d.ncon
    collide_with_margins(m, d)
    assert d.ncon >= 2 and all(0.015 < d.contact[i].dist < 0.025 for i in range(d.ncon))
    assert plain < d.ncon  # the case the mid-phase misses
    assert not m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)  # the model's flags restored
