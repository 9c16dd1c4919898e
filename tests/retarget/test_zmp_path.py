"""Tests of lemo_phys.retarget.zmp_path: the ZMP-feasible centre-of-mass path."""

from __future__ import annotations

import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.physics.checks.balance import support_distance
from lemo_phys.retarget.pipeline import RetargetConfig, retarget_motion
from lemo_phys.retarget.robots import load_robot
from lemo_phys.retarget.zmp_path import ZmpPathConfig, cart_table_zmp, project_into_support, zmp_feasible_com
from tests.real_motion import demo_joint_motion
from tests.retarget.helpers import site_positions

FPS = 30.0


def _walk(sway_m: float, T: int = 150) -> tuple[np.ndarray, list[np.ndarray]]:
    """A CoM walking 0.3 m/s along x at 0.7 m with a 1 Hz lateral sway of ``sway_m``, and a fixed
    17 x 6 cm support rectangle under it every frame."""
    t = np.arange(T) / FPS
    com = np.column_stack([0.3 * t, sway_m * np.sin(2 * np.pi * t), np.full(T, 0.7)])
    rect = np.array([[-0.085, -0.03], [0.085, -0.03], [0.085, 0.03], [-0.085, 0.03]])
    return com, [rect + [x, 0.0] for x in com[:, 0]]


def test_cart_table_zmp_of_a_sine():
    # p = c - h/g c'': a sine of amplitude A has a ZMP sine of amplitude A (1 + h w^2 / g).
    com, _ = _walk(0.02)
    p = cart_table_zmp(com, FPS, 0.0)
    w = 2 * np.pi
    np.testing.assert_allclose(np.abs(p[5:-5, 1]).max(), 0.02 * (1 + 0.7 * w**2 / 9.81), rtol=0.02)
    np.testing.assert_allclose(p[5:-5, 0], com[5:-5, 0], atol=1e-9)  # constant velocity: no x shift


def test_path_leaving_the_support_is_moved_inside():
    com, support = _walk(0.02)
    res = zmp_feasible_com(com, support, FPS, 0.0, ZmpPathConfig())
    assert res.outside_before.mean() > 0.5  # the constructed case does leave the rectangle
    assert not res.outside_after.any()
    for t in range(len(com)):
        assert support_distance(res.zmp_after_m[t], support[t]) <= 1e-6
    # the new ZMP is the cart-table ZMP of the new path, and the height is kept
    np.testing.assert_allclose(cart_table_zmp(res.com_m, FPS, 0.0), res.zmp_after_m, atol=1e-9)
    np.testing.assert_array_equal(res.com_m[:, 2], com[:, 2])
    # the fix is a smaller sway, not a jump: bounded and smooth
    assert np.abs(res.shift_m).max() < 0.03
    assert np.abs(np.diff(res.shift_m, 3, axis=0)).max() < 1e-3


def test_path_already_inside_is_unchanged():
    com, support = _walk(0.003)
    res = zmp_feasible_com(com, support, FPS, 0.0, ZmpPathConfig())
    assert not res.outside_before.any()
    np.testing.assert_allclose(res.com_m, com, atol=1e-9)


def test_frames_without_support_ask_nothing():
    com, support = _walk(0.02)
    res = zmp_feasible_com(com, [np.zeros((0, 2))] * len(com), FPS, 0.0)
    assert not res.supported.any() and not res.outside_before.any()
    np.testing.assert_allclose(res.com_m, com)


def test_projection_into_support():
    rect = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 0.1], [0.0, 0.1]])
    np.testing.assert_allclose(project_into_support([0.1, 0.05], rect, 0.01), [0.1, 0.05])
    q = project_into_support([0.1, 0.5], rect, 0.01)
    assert -support_distance(q, rect) >= 0.01 - 1e-9 and q[1] < 0.1
    # a sole narrower than twice the margin: the point lands between the edges, inside
    thin = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 0.01], [0.0, 0.01]])
    q = project_into_support([0.1, -0.3], thin, 0.02)
    assert support_distance(q, thin) <= 0.0


def test_config_checked():
    with pytest.raises(ConfigError):
        ZmpPathConfig(margin_m=-0.01)
    with pytest.raises(ConfigError):
        ZmpPathConfig(w_track=0.0, w_smooth=0.0)
    with pytest.raises(ConfigError):
        ZmpPathConfig(passes=0)


def test_pipeline_pass_keeps_planted_feet_planted(shared):
    """G1 on the embedded walk: the pass lowers the share of frames with the ZMP off the soles, and
    the contact-locked foot points stay where the contact handling put them."""
    robot = load_robot("g1", shared / "robots")
    motion = demo_joint_motion(60)
    on = retarget_motion(motion, robot, cfg=RetargetConfig())
    off = retarget_motion(motion, robot, cfg=RetargetConfig(zmp=ZmpPathConfig(enabled=False)), world=on.world)
    assert on.zmp is not None and off.zmp is None
    assert on.zmp["zmp_outside_before_ratio"] > 0.2
    assert on.zmp["zmp_outside_after_ratio"] < 0.8 * on.zmp["zmp_outside_before_ratio"]
    keys = on.targets.keys
    feet = [k for ft in robot.config.feet for k in (ft.ankle, ft.toe)]
    idx = [keys.index(k) for k in feet]
    sites = [robot.config.frame(k).site for k in feet]
    base_w = np.array([robot.config.frame(k).weight for k in feet])
    locked = on.targets.weights[:, idx] > base_w[None, :] * (1 + 1e-9)
    assert locked.sum() > 20
    for res in (on, off):
        err = np.linalg.norm(site_positions(res.world.model, res.qpos, sites) - res.targets.points[:, idx], axis=-1)[locked]
        res.foot_err = err
    assert np.median(on.foot_err) < 0.01
    assert np.percentile(on.foot_err, 95) < np.percentile(off.foot_err, 95) + 0.01
    # the pelvis moved (the pass did something), by at most the configured shift
    d = np.linalg.norm(on.qpos[:, :2] - off.qpos[:, :2], axis=1)
    assert d.max() > 0.005 and d.max() < ZmpPathConfig().max_shift_m * ZmpPathConfig().passes + 0.03


def test_pipeline_pass_never_raises_the_outside_share(shared):
    """T1 on the walk's first 20 frames: the re-solved ZMP got worse (45 -> 75 % of frames outside)
    before a pass that does not lower the share was undone; the pass must leave it no higher."""
    robot = load_robot("t1", shared / "robots")
    res = retarget_motion(demo_joint_motion(40), robot, frames=slice(0, 20))
    assert res.zmp is not None
    assert res.zmp["zmp_outside_after_ratio"] <= res.zmp["zmp_outside_before_ratio"]
