"""The physics checks of a robot on the flat floor of a retarget world: the floor plane is an
invisible collision geom (the world draws a separate visual floor), and the checks' height rays
must still find it (MuJoCo's mj_ray with a group filter skips geoms of alpha 0)."""

from __future__ import annotations

import mujoco
import numpy as np

from lemo_phys.physics.checks import CheckConfig
from lemo_phys.physics.checks.replay import replay_motion
from lemo_phys.retarget.robots import load_robot
from lemo_phys.retarget.world import build_world


def test_site_heights_above_the_invisible_floor_plane_are_finite():
    robot = load_robot("cmu_humanoid")
    world = build_world(robot, None)
    m = world.model
    assert m.geom_rgba[m.geom("floor").id, 3] == 0.0  # the case the rays used to miss
    site = robot.config.frames[0].site
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    mujoco.mj_kinematics(m, d)
    q = np.tile(m.qpos0, (5, 1))
    q[:, 2] += 0.5 - d.site_xpos[m.site(site).id, 2]  # the site 0.5 m above the floor
    rep = replay_motion(m, q, 30.0, CheckConfig(), contact_sites=[site])
    np.testing.assert_allclose(rep.site_height_m[:, 0], 0.5, atol=1e-6)
