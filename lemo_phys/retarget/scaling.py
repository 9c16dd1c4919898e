"""Scale human joint trajectories to a robot's proportions, and derive segment frames.

The retarget points of a robot (its YAML ``frames``) form a tree that follows the SMPL
kinematic tree of the 22 canonical human joints: each point's parent is the point of its
nearest mapped human ancestor. Every segment (parent point -> point) keeps the human's
direction per frame but takes the robot's length: ``p'_k = p'_parent + s_k (p_k - p_parent)``
with ``s_k = robot segment length / human segment length`` (robot lengths from its rest
pose ``qpos0``, human lengths the median over frames), unless the YAML's ``scale`` fixes
``s_k``. The root point keeps the human's horizontal position (so the robot stays where the
human was in the scene) and scales its height above the floor by the leg ratio.
All positions are metres in the world frame, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.errors import ConfigError
from lemo_phys.retarget.robots import Robot

#: SMPL parents of the 22 canonical joints (-1 = root).
CANONICAL_PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)


@dataclass(frozen=True)
class Scaling:
    """Per-point scale factors: ``keys`` retarget point names, ``parents[i]`` index of the
    parent point (-1 for the root), ``scales[i]`` dimensionless segment ratio, ``root_scale``
    the ratio applied to the root's height above ``floor_z`` (metres)."""

    keys: tuple[str, ...]
    human_ids: np.ndarray
    parents: np.ndarray
    scales: np.ndarray
    root_scale: float
    floor_z: float

    def as_dict(self) -> dict[str, float]:
        """``{key: scale}`` plus ``"root_height"``, for reports."""
        out = {k: float(s) for k, s in zip(self.keys, self.scales)}
        out["root_height"] = float(self.root_scale)
        return out


def robot_rest_points(robot: Robot) -> dict[str, np.ndarray]:
    """World positions ``(3,)`` metres of every retarget site at the robot's ``qpos0``."""
    data = mujoco.MjData(robot.model)
    mujoco.mj_kinematics(robot.model, data)
    return {f.key: data.site(f.site).xpos.copy() for f in robot.config.frames}


def _tree(robot: Robot) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    keys = tuple(f.key for f in robot.config.frames)
    human_ids = np.array([CANONICAL_JOINTS.index(f.human) for f in robot.config.frames])
    roots = [i for i, h in enumerate(human_ids) if h == 0]
    if len(roots) != 1:
        raise ConfigError(f"{robot.config.source}: exactly one frame must map the human 'pelvis' (the root), found {len(roots)}")
    parents = np.full(len(keys), -1)
    for i, h in enumerate(human_ids):
        if i == roots[0]:
            continue
        a = CANONICAL_PARENTS[h]
        while a >= 0 and a not in human_ids:
            a = CANONICAL_PARENTS[a]
        parents[i] = int(np.flatnonzero(human_ids == max(a, 0))[0])
    return keys, human_ids, parents


def fit_scaling(robot: Robot, joints: np.ndarray, floor_z: float = 0.0) -> Scaling:
    """Scale factors from the robot's rest pose and the human joints ``(T, 22, 3)`` metres."""
    keys, human_ids, parents = _tree(robot)
    rest = robot_rest_points(robot)
    scales = np.ones(len(keys))
    for i, k in enumerate(keys):
        if parents[i] < 0:
            continue
        if k in robot.config.scale:
            scales[i] = robot.config.scale[k]
            continue
        human_len = float(np.median(np.linalg.norm(joints[:, human_ids[i]] - joints[:, human_ids[parents[i]]], axis=-1)))
        robot_len = float(np.linalg.norm(rest[k] - rest[keys[parents[i]]]))
        scales[i] = robot_len / human_len if human_len > 1e-4 else 1.0
    # Leg ratio: (thigh + shank) robot / human, through the chain pelvis <- hip <- knee <- ankle.
    leg_r, leg_h = 0.0, 0.0
    for ankle_name in ("left_ankle", "right_ankle"):
        j = CANONICAL_JOINTS.index(ankle_name)
        if j not in human_ids:
            continue
        i = int(np.flatnonzero(human_ids == j)[0])
        while parents[i] >= 0:
            p = parents[i]
            leg_r += float(np.linalg.norm(rest[keys[i]] - rest[keys[p]]))
            leg_h += float(np.median(np.linalg.norm(joints[:, human_ids[i]] - joints[:, human_ids[p]], axis=-1)))
            i = p
    root_key = keys[int(np.flatnonzero(parents < 0)[0])]
    root_scale = robot.config.scale.get(root_key, leg_r / leg_h if leg_h > 1e-4 else 1.0)
    return Scaling(keys, human_ids, parents, scales, float(root_scale), float(floor_z))


def scale_joints(scaling: Scaling, joints: np.ndarray) -> np.ndarray:
    """Scaled retarget-point trajectories ``(T, K, 3)`` metres from human joints ``(T, 22, 3)``."""
    human = joints[:, scaling.human_ids].astype(np.float64)
    out = np.empty_like(human)
    order = _topological(scaling.parents)
    for i in order:
        p = scaling.parents[i]
        if p < 0:
            out[:, i, :2] = human[:, i, :2]
            out[:, i, 2] = scaling.floor_z + scaling.root_scale * (human[:, i, 2] - scaling.floor_z)
        else:
            out[:, i] = out[:, p] + scaling.scales[i] * (human[:, i] - human[:, p])
    return out


def _topological(parents: np.ndarray) -> list[int]:
    order: list[int] = []
    seen: set[int] = set()

    def visit(i: int) -> None:
        if i in seen:
            return
        if parents[i] >= 0:
            visit(int(parents[i]))
        seen.add(i)
        order.append(i)

    for i in range(len(parents)):
        visit(i)
    return order


def frame_from_axes(left: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` with columns (forward, left, up): ``left`` is kept
    (normalised), ``up`` is orthogonalised against it, forward = left x up."""
    y = left / np.maximum(np.linalg.norm(left, axis=-1, keepdims=True), 1e-9)
    z = up - np.sum(up * y, axis=-1, keepdims=True) * y
    z = z / np.maximum(np.linalg.norm(z, axis=-1, keepdims=True), 1e-9)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)
