"""Balance measures of a simulated robot: its support polygon and where its capture point lies.

The robot MPC (:mod:`lemo_phys.retarget.tracking_mpc`) costs a rollout whose **capture point**
``xi = c_xy + v_xy / omega`` (``c`` the centre of mass, ``v`` its velocity, ``omega = sqrt(g / h)``,
``h`` the CoM height above the floor) leaves the **support polygon** (the convex hull, in the
horizontal plane, of the foot collision geoms' lowest points within a tolerance of the floor):
outside it the robot cannot stop without a step (the linear inverted pendulum's rule). The
reference itself may put it there (a retargeted walk whose zero-moment point lies outside G1's
small feet, ``docs/retarget.md``); the term then trades tracking for staying up.

World z up, metres, seconds.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from lemo_phys.physics.checks.balance import support_distance


def support_margin_m(point_m: np.ndarray, support_m: np.ndarray) -> float:
    """Signed distance (m) of ``point_m (2,)`` to the convex hull of ``support_m (N, 2)``: positive
    inside (distance to the nearest edge), negative outside (minus the distance to the hull); a
    hull of 1 or 2 points (a point or segment support) is never "inside"; no support: ``-inf``.
    The balance check's :func:`lemo_phys.physics.checks.balance.support_distance` with the sign
    the MPC's cost uses."""
    return -support_distance(point_m, support_m)


def capture_point_m(com_m: np.ndarray, com_vel_m_per_s: np.ndarray, floor_z_m: float, gravity_m_per_s2: float = 9.81) -> np.ndarray:
    """``(2,)`` the instantaneous capture point ``c_xy + v_xy / omega``, ``omega = sqrt(g / h)``
    with ``h`` the CoM height above the floor (at least 1 cm)."""
    h = max(float(com_m[2]) - floor_z_m, 0.01)
    return np.asarray(com_m[:2], dtype=np.float64) + np.asarray(com_vel_m_per_s[:2], dtype=np.float64) * math.sqrt(h / gravity_m_per_s2)


class FootSupport:
    """The support polygon of a robot's feet in a MuJoCo state.

    Each foot body's (and its child bodies') collision geoms give support points: a sphere its
    centre, a box its 8 corners, a capsule/cylinder its two end centres, anything else its centre;
    a point supports when its lowest extent (sphere/capsule radius below) is within ``tol_m`` of
    the floor height.
    """

    def __init__(self, model: mujoco.MjModel, foot_bodies: np.ndarray, tol_m: float = 0.01) -> None:
        self.tol_m = float(tol_m)
        bodies: set[int] = set()
        for fb in np.asarray(foot_bodies, dtype=int):
            bodies |= {int(fb)} | {int(b) for b in np.flatnonzero(model.body_parentid == fb)}
        self.geoms = np.array([g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bodies
                               and (model.geom_contype[g] or model.geom_conaffinity[g])], dtype=int)  # fmt: skip
        self.types = model.geom_type[self.geoms].copy()
        self.sizes = model.geom_size[self.geoms].copy()

    def points(self, data: mujoco.MjData, floor_z_m: float) -> np.ndarray:
        """``(P, 2)`` horizontal positions of the supporting points (after ``mj_kinematics``)."""
        out = []
        for g, ty, sz in zip(self.geoms, self.types, self.sizes):
            c, R = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)
            if ty == int(mujoco.mjtGeom.mjGEOM_SPHERE):
                cand, low = c[None], np.array([sz[0]])
            elif ty == int(mujoco.mjtGeom.mjGEOM_BOX):
                signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
                cand, low = c + (signs * sz[:3]) @ R.T, np.zeros(8)
            elif ty in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
                ax = R[:, 2] * sz[1]
                cand = np.stack([c - ax, c + ax])
                low = np.array([sz[0], sz[0]]) if ty == int(mujoco.mjtGeom.mjGEOM_CAPSULE) else np.zeros(2)
            else:
                cand, low = c[None], np.zeros(1)
            keep = cand[:, 2] - low - floor_z_m <= self.tol_m
            out.extend(cand[keep, :2])
        return np.array(out).reshape(-1, 2)


__all__ = ["FootSupport", "capture_point_m", "support_margin_m"]
