"""Tests of lemo_phys.retarget.tracking_support: support polygon margins and the capture point on
constructed cases."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from lemo_phys.physics.checks.balance import hull_2d
from lemo_phys.retarget.tracking_support import FootSupport, capture_point_m, support_margin_m

SQUARE = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 0.1], [0.0, 0.1], [0.1, 0.05]])  # an interior point too


def test_hull_drops_interior_points_and_is_counter_clockwise():
    h = hull_2d(SQUARE)
    assert len(h) == 4
    area2 = float(np.sum(h[:, 0] * np.roll(h[:, 1], -1) - np.roll(h[:, 0], -1) * h[:, 1]))
    assert area2 > 0 and math.isclose(area2 / 2, 0.02, rel_tol=1e-9)


def test_margin_inside_is_distance_to_nearest_edge_and_outside_is_negative():
    assert math.isclose(support_margin_m(np.array([0.1, 0.05]), SQUARE), 0.05, abs_tol=1e-12)
    assert math.isclose(support_margin_m(np.array([0.19, 0.05]), SQUARE), 0.01, abs_tol=1e-12)
    assert math.isclose(support_margin_m(np.array([0.25, 0.05]), SQUARE), -0.05, abs_tol=1e-12)
    assert math.isclose(support_margin_m(np.array([0.23, 0.14]), SQUARE), -0.05, abs_tol=1e-12)  # off a corner (3-4-5)


def test_degenerate_supports_are_never_inside():
    seg = np.array([[0.0, 0.0], [0.2, 0.0]])
    assert math.isclose(support_margin_m(np.array([0.1, 0.0]), seg), 0.0, abs_tol=1e-12)
    assert math.isclose(support_margin_m(np.array([0.1, 0.03]), seg), -0.03, abs_tol=1e-12)
    assert math.isclose(support_margin_m(np.array([0.0, 0.04]), np.array([[0.0, 0.0]])), -0.04, abs_tol=1e-12)
    assert support_margin_m(np.zeros(2), np.zeros((0, 2))) == -math.inf


def test_capture_point_leads_the_com_by_velocity_over_omega():
    xi = capture_point_m(np.array([0.0, 0.0, 0.6]), np.array([0.5, -0.2, 0.0]), 0.0, 9.81)
    np.testing.assert_allclose(xi, np.array([0.5, -0.2]) * math.sqrt(0.6 / 9.81))
    np.testing.assert_allclose(capture_point_m(np.array([1.0, 2.0, 0.7]), np.zeros(3), 0.1), [1.0, 2.0])


def test_foot_support_takes_the_spheres_near_the_floor():
    xml = """<mujoco><worldbody><geom name="floor" type="plane" size="0 0 1"/>
      <body name="foot" pos="0 0 0.005"><freejoint/>
        <geom type="sphere" size="0.005" pos="-0.05 0.03 0"/><geom type="sphere" size="0.005" pos="-0.05 -0.03 0"/>
        <geom type="sphere" size="0.005" pos="0.12 0.03 0.05"/><geom type="sphere" size="0.005" pos="0.12 -0.03 0.05"/>
      </body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    fs = FootSupport(m, np.array([m.body("foot").id]), tol_m=0.01)
    pts = fs.points(d, 0.0)
    np.testing.assert_allclose(sorted(pts[:, 1]), [-0.03, 0.03])  # the toe spheres are 5 cm up: heel only
    assert np.allclose(pts[:, 0], -0.05)
    assert len(FootSupport(m, np.array([m.body("foot").id]), tol_m=0.06).points(d, 0.0)) == 4
