"""Writers of a retargeted robot motion (all atomic, via :mod:`lemo_phys.utils.atomic`).

* ``robot_motion.npz``: ``fps``, ``qpos (T, nq)`` [root xyz m, root quaternion **WXYZ**,
  joint angles rad], ``qvel (T, nv)``, ``joint_names``, ``body_names``, ``body_pos (T, B, 3)``
  world m, ``contacts (T, C)`` with ``contact_names``, ``robot``, ``conventions`` (JSON).
* GMR-compatible pickle: ``fps``, ``root_pos (T, 3)``, ``root_rot (T, 4)`` quaternion
  **XYZW**, ``dof_pos (T, n)``, ``local_body_pos (T, B, 3)`` body positions in the root
  frame, ``link_body_list`` (B body names).
* Unitree-style CSV: one row per frame, header ``root_x,root_y,root_z,root_qx,root_qy,
  root_qz,root_qw,<joint names>`` (quaternion **XYZW**, as Unitree's retargeted datasets).
* ``robot_scene.xml``: the robot in the scene as MJCF (loads with ``MjModel.from_xml_path``).
"""

from __future__ import annotations

import io
import json
import pickle
from pathlib import Path

import mujoco
import numpy as np

from lemo_phys.utils.atomic import write_bytes, write_npz, write_text

CONVENTIONS = {
    "up": "z",
    "units": "metres, seconds, radians",
    "qpos": "root xyz (m), root quaternion wxyz, then joint angles in joint_names order (rad)",
    "quaternion_order": "wxyz",
}


def body_positions(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """World positions ``(T, B, 3)`` of bodies 1..nbody-1 along ``qpos (T, nq)``."""
    data = mujoco.MjData(model)
    out = np.empty((len(qpos), model.nbody - 1, 3))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[t] = data.xpos[1:]
    return out


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` WXYZ -> XYZW."""
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def write_robot_npz(path: str | Path, result) -> Path:
    """``robot_motion.npz`` of a :class:`~lemo_phys.retarget.pipeline.RetargetResult`."""
    robot = result.robot
    conv = dict(CONVENTIONS, fps=result.fps, robot=robot.config.name)
    return write_npz(
        path,
        dict(
        fps=np.float64(result.fps),
        qpos=result.qpos,
        qvel=result.qvel,
        joint_names=np.array(robot.joint_names),
        body_names=np.array(robot.body_names),
        body_pos=body_positions(robot.model, result.qpos).astype(np.float32),
        contacts=result.contacts.astype(bool),
        contact_names=np.array(result.contact_names),
        robot=np.array(robot.config.name),
        conventions=np.array(json.dumps(conv)),
        ),
    )


def gmr_dict(result) -> dict:
    """The GMR pickle's content (see module doc)."""
    robot = result.robot
    body_pos = body_positions(robot.model, result.qpos)
    root_pos = result.qpos[:, :3]
    R_world_root = np.empty((len(result.qpos), 3, 3))
    for t, q in enumerate(result.qpos[:, 3:7]):
        m = np.empty(9)
        mujoco.mju_quat2Mat(m, q)
        R_world_root[t] = m.reshape(3, 3)
    local = np.einsum("tji,tbj->tbi", R_world_root, body_pos - root_pos[:, None])
    return {
        "fps": float(result.fps),
        "root_pos": root_pos.astype(np.float64),
        "root_rot": wxyz_to_xyzw(result.qpos[:, 3:7]).astype(np.float64),
        "dof_pos": result.qpos[:, 7:].astype(np.float64),
        "local_body_pos": local.astype(np.float64),
        "link_body_list": list(robot.body_names),
    }


def write_gmr_pickle(path: str | Path, result) -> Path:
    """GMR-compatible pickle (root_rot XYZW)."""
    return write_bytes(path, pickle.dumps(gmr_dict(result), protocol=4))


def csv_header(joint_names: tuple[str, ...]) -> list[str]:
    """Column names of the Unitree-style CSV (quaternion XYZW)."""
    return ["root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw", *joint_names]


def write_csv(path: str | Path, result) -> Path:
    """Unitree-style CSV: header row, then root xyz, root quaternion XYZW, joint angles (rad)."""
    q = result.qpos
    rows = np.concatenate([q[:, :3], wxyz_to_xyzw(q[:, 3:7]), q[:, 7:]], axis=1)
    buf = io.StringIO()
    buf.write(",".join(csv_header(result.robot.joint_names)) + "\n")
    np.savetxt(buf, rows, delimiter=",", fmt="%.6f")
    return write_text(path, buf.getvalue())


def write_scene_xml(path: str | Path, result) -> Path:
    """The robot-in-scene MJCF, with the first frame as the initial pose and a keyframe."""
    spec = result.world.spec
    for key in list(spec.keys):
        spec.delete(key)
    key = spec.add_key()
    key.name = "retarget_first_frame"
    key.qpos = result.qpos[0].tolist()
    xml = spec.to_xml()
    spec.delete(key)
    return write_text(path, xml)
