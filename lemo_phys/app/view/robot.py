"""A retargeted robot motion posed for the viewer: MuJoCo forward kinematics of its qpos.

``robot_motion.npz`` (``qpos (T, nq)``, root position + quaternion **wxyz** + joint angles,
``fps``) is played through ``robot_scene.xml`` (the robot in its scene, as ``lemo-phys
retarget`` writes them). For every geom of the robot's bodies (the scene's geoms hang on the
world body and are skipped: the viewer shows the scene mesh itself) this gives its shape once
(a mesh in the geom's frame, or a primitive's size) and its pose in every frame
(``geom_xpos``, ``geom_xmat`` after ``mj_kinematics``). When the robot has visual-only geoms
(``contype = conaffinity = 0``, e.g. Unitree G1's meshes) only those are shown, else its
collision geoms (the CMU humanoid's capsules).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lemo_phys.errors import InputFileError


@dataclass
class RobotGeom:
    """One geom: ``kind`` is a MuJoCo geom type name (``mesh``, ``box``, ``capsule``, ...)."""

    name: str
    kind: str
    size: np.ndarray  # (3,) MuJoCo geom_size
    rgba: np.ndarray  # (4,) uint8
    positions: np.ndarray  # (T, 3) float32, world
    rotations: np.ndarray  # (T, 3, 3) float32, world (columns = geom axes)
    vertices: np.ndarray | None = None  # (V, 3) float32 in the geom frame (meshes)
    faces: np.ndarray | None = None  # (F, 3) uint32


@dataclass
class PosedRobot:
    name: str
    fps: float
    geoms: list[RobotGeom]
    body_names: tuple[str, ...]
    body_positions: np.ndarray  # (T, B, 3) float32: the robot's body origins
    body_parents: tuple[int, ...]  # index into body_names (-1: attached to the world)

    @property
    def n_frames(self) -> int:
        return int(self.body_positions.shape[0])


def read_robot_motion(path: Path) -> tuple[np.ndarray, float, str]:
    """``(qpos (T, nq), fps, robot name)`` of a ``robot_motion.npz``."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if "qpos" not in data.files:
                raise InputFileError(f"{path}: no 'qpos' key; not a lemo-phys robot_motion.npz")
            qpos = np.asarray(data["qpos"], dtype=np.float64)
            fps = float(data["fps"]) if "fps" in data.files else 30.0
            name = str(data["robot"]) if "robot" in data.files else "robot"
    except (OSError, ValueError) as exc:
        raise InputFileError(f"{path}: cannot read the robot motion ({exc})") from None
    if qpos.ndim != 2 or len(qpos) == 0 or not np.isfinite(qpos).all():
        raise InputFileError(f"{path}: 'qpos' must be a finite (T, nq) array, got shape {qpos.shape}")
    if not (np.isfinite(fps) and fps > 0):
        raise InputFileError(f"{path}: 'fps' must be positive, got {fps}")
    return qpos, fps, name


def pose_robot(motion_path: Path, mjcf_path: Path) -> PosedRobot:
    """Pose every frame of ``motion_path`` in ``mjcf_path`` (see the module docstring)."""
    import mujoco

    qpos, fps, name = read_robot_motion(motion_path)
    try:
        model = mujoco.MjModel.from_xml_path(str(mjcf_path))
    except ValueError as exc:
        raise InputFileError(f"{mjcf_path}: MuJoCo cannot load it ({str(exc).splitlines()[0]})") from None
    if qpos.shape[1] != model.nq:
        raise InputFileError(f"{motion_path}: qpos has {qpos.shape[1]} columns but {mjcf_path.name} has nq = {model.nq}")
    data = mujoco.MjData(model)
    robot_geoms = np.flatnonzero(model.geom_bodyid != 0)
    visual = [g for g in robot_geoms if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0]
    shown = np.array(visual if visual else list(robot_geoms), dtype=np.int64)
    shown = np.array([g for g in shown if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE and model.geom_rgba[g, 3] > 0], dtype=np.int64)
    bodies = np.arange(1, model.nbody)
    T = len(qpos)
    pos = np.empty((T, len(shown), 3), dtype=np.float32)
    rot = np.empty((T, len(shown), 3, 3), dtype=np.float32)
    body_pos = np.empty((T, len(bodies), 3), dtype=np.float32)
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        pos[t] = data.geom_xpos[shown]
        rot[t] = data.geom_xmat[shown].reshape(-1, 3, 3)
        body_pos[t] = data.xpos[bodies]
    geoms: list[RobotGeom] = []
    used: set[str] = set()
    for k, g in enumerate(shown):
        kind = mujoco.mjtGeom(int(model.geom_type[g])).name.removeprefix("mjGEOM_").lower()
        gname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom{g}"
        gname = "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in gname)
        while gname in used:
            gname += "_"
        used.add(gname)
        rgba = np.clip(np.round(255 * model.geom_rgba[g]), 0, 255).astype(np.uint8)
        if model.geom_matid[g] >= 0 and np.allclose(model.geom_rgba[g], [0.5, 0.5, 0.5, 1.0]):
            rgba = np.clip(np.round(255 * model.mat_rgba[model.geom_matid[g]]), 0, 255).astype(np.uint8)
        geom = RobotGeom(gname, kind, model.geom_size[g].copy(), rgba, pos[:, k], rot[:, k])
        if kind == "mesh":
            m = int(model.geom_dataid[g])
            v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
            geom.vertices = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float32)
            geom.faces = np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.uint32)
        geoms.append(geom)
    names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(b)) or f"body{b}" for b in bodies)
    parents = tuple(int(model.body_parentid[b]) - 1 for b in bodies)
    return PosedRobot(name, fps, geoms, names, body_pos, parents)
