"""Linearised collision constraints of a robot configuration: robot-scene and self-collision rows.

After ``mj_collision`` at a configuration, each contact ``c`` between geoms ``g1`` (body ``b1``)
and ``g2`` (body ``b2``) has a signed distance ``dist`` (m, negative = penetration) and a normal
``n`` pointing from ``g1`` to ``g2``. To first order in a joint-space update ``dq`` (``nv``),
``dist(q + dq) = dist + n^T (J_b2(p) - J_b1(p)) dq`` with ``J_b(p)`` the point Jacobian of body
``b`` at the contact point ``p`` (the world body's is zero). A row asks that distance to reach a
margin; rows exist only for contacts below their margin (one-sided: the caller rebuilds them
after each step, so a pair pushed apart drops out), as mink's ``CollisionAvoidanceLimit`` does
with inequalities.

* robot-scene contacts: penetration deeper than ``scene_tolerance_m`` asks ``dist ->
  -scene_target_m`` (a planted sole rests on the surface, so touching is not pushed); deeper
  than ``scene_max_depth_m`` is left alone (the motion itself goes through the object there,
  the normal is unreliable);
* robot-robot contacts, except pairs already touching in the rest pose (as the self-collision
  check does), closer than ``self_margin_m`` ask ``dist -> self_margin_m``. A pair once pushed
  (``active``, kept by the caller across iterations) keeps its row while it is closer than the
  geoms' collision margin (the caller sets ``geom_margin`` to ``self_detect_m``), so the
  targets do not pull it straight back in at the next iteration.

Row weight: ``sqrt(weight)`` scales each row and its constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class CollisionRowConfig:
    """Collision row settings.

    weight: cost of a metre of margin violation, relative to the IK point weights (default 100).
    self_collision: add robot-robot rows (default True).
    self_margin_m: robot-robot distance asked for (default 0.005).
    self_max_depth_m: deeper self-penetrations are still pushed, but by at most this per
        iteration (default 0.03).
    self_detect_m: distance (m) within which a pair pushed before keeps its row (default 0.03).
    scene: add robot-scene rows (default True).
    scene_tolerance_m: robot-scene penetration tolerated (default 0.003).
    scene_target_m: penetration a pushed contact is asked to reach (default 0.001).
    scene_max_depth_m: deeper robot-scene penetrations are ignored (default 0.05).
    """

    weight: float = 100.0
    self_collision: bool = True
    self_margin_m: float = 0.005
    self_max_depth_m: float = 0.03
    self_detect_m: float = 0.03
    scene: bool = True
    scene_tolerance_m: float = 0.003
    scene_target_m: float = 0.001
    scene_max_depth_m: float = 0.05


def default_config() -> CollisionRowConfig:
    """The default :class:`CollisionRowConfig`."""
    return CollisionRowConfig()


def rest_contact_pairs(model: mujoco.MjModel, robot_geoms: np.ndarray) -> set[tuple[int, int]]:
    """Robot-robot geom pairs (sorted ids) in contact in the rest pose ``qpos0``."""
    robot = set(np.asarray(robot_geoms).tolist())
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    mujoco.mj_collision(model, d)
    out = set()
    for c in d.contact[: d.ncon]:
        g1, g2 = int(c.geom1), int(c.geom2)
        if g1 in robot and g2 in robot:
            out.add((min(g1, g2), max(g1, g2)))
    return out


def collision_rows(
    model: mujoco.MjModel, data: mujoco.MjData, robot_geoms: set[int], scene_geoms: set[int],
    rest_pairs: set[tuple[int, int]], cfg: CollisionRowConfig = CollisionRowConfig(),
    active: set[tuple[int, int]] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``A (m, nv)`` and constants ``b (m,)`` (residual ``A dq + b``, metres x sqrt(weight))
    of the contacts in ``data`` (after ``mj_kinematics``, ``mj_comPos`` and ``mj_collision``).
    ``active``: robot-robot pairs (sorted geom ids) pushed before; updated in place."""
    nv = model.nv
    jac1 = np.zeros((3, nv))
    jac2 = np.zeros((3, nv))
    rows, consts = [], []
    w = np.sqrt(cfg.weight)
    for i in range(data.ncon):
        c = data.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        r1, r2 = g1 in robot_geoms, g2 in robot_geoms
        dist = float(c.dist)
        if r1 and r2:
            pair = (min(g1, g2), max(g1, g2))
            if not cfg.self_collision or pair in rest_pairs:
                continue
            if dist >= cfg.self_margin_m and (active is None or pair not in active):
                continue
            if active is not None:
                active.add(pair)
            goal = min(cfg.self_margin_m, dist + cfg.self_max_depth_m)
        elif (r1 and g2 in scene_geoms) or (r2 and g1 in scene_geoms):
            if not cfg.scene or -dist <= cfg.scene_tolerance_m or -dist > cfg.scene_max_depth_m:
                continue
            goal = -cfg.scene_target_m
        else:
            continue
        n = np.asarray(c.frame[:3])
        p = np.asarray(c.pos)
        b1, b2 = int(model.geom_bodyid[g1]), int(model.geom_bodyid[g2])
        jac1[:] = 0.0
        jac2[:] = 0.0
        if b1 > 0:
            mujoco.mj_jac(model, data, jac1, None, p, b1)
        if b2 > 0:
            mujoco.mj_jac(model, data, jac2, None, p, b2)
        rows.append(w * (n @ (jac2 - jac1)))
        consts.append(w * (dist - goal))
    if not rows:
        return np.zeros((0, nv)), np.zeros(0)
    return np.array(rows), np.array(consts)


__all__ = ["CollisionRowConfig", "collision_rows", "default_config", "rest_contact_pairs"]
