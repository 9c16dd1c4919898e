"""Writers of a retargeted robot motion (all atomic, via :mod:`lemo_phys.utils.atomic`).

* ``robot_motion.npz``: ``fps``, ``qpos (T, nq)`` [root xyz m, root quaternion **WXYZ**,
  joint angles rad], ``qvel (T, nv)``, ``joint_names``, ``body_names``, ``body_pos (T, B, 3)``
  world m, ``contacts (T, C)`` with ``contact_names``, ``robot``, ``conventions`` (JSON).
* GMR-compatible pickle: ``fps``, ``root_pos (T, 3)``, ``root_rot (T, 4)`` quaternion
  **XYZW**, ``dof_pos (T, n)``, ``local_body_pos (T, B, 3)`` body positions in the root
  frame, ``link_body_list`` (B body names).
* Unitree/BeyondMimic-style CSV: one row per frame, **no header** (``np.loadtxt(f,
  delimiter=",")`` reads it, as ``csv_to_npz.py`` of BeyondMimic and unitree_rl_lab do):
  root xyz (m), root quaternion **XYZW**, joint angles (rad) in the robot's joint order. The
  column names, frame rate, quaternion order and robot are in the sidecar
  ``<name>.csv.json`` (:func:`csv_sidecar`); the CSV itself carries no frame rate, so pass
  the sidecar's ``fps`` as the loader's ``--input_fps``.
* :func:`resample_result` resamples a result to another frame rate (``--fps``): root
  position and hinge/slide joints interpolated linearly, free/ball-joint quaternions slerped,
  contacts from the nearest source frame; velocities recomputed.
* ``robot_scene.xml``: the robot in the scene as MJCF (loads with ``MjModel.from_xml_path``); the
  robot's mesh/texture files are copied into ``assets/`` beside it and referenced relatively, so
  the folder can be moved (:func:`write_scene_xml`).
"""

from __future__ import annotations

import dataclasses
import io
import json
import pickle
from pathlib import Path

import mujoco
import numpy as np

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.utils.atomic import write_bytes, write_json, write_npz, write_text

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
    """Column names of the Unitree-style CSV (quaternion XYZW); they are in the sidecar, not the CSV."""
    return ["root_x", "root_y", "root_z", "root_qx", "root_qy", "root_qz", "root_qw", *joint_names]


def csv_rows(qpos: np.ndarray) -> np.ndarray:
    """``(T, 7 + n)`` CSV rows of ``qpos (T, nq)``: root xyz, root quaternion XYZW, joints."""
    return np.concatenate([qpos[:, :3], wxyz_to_xyzw(qpos[:, 3:7]), qpos[:, 7:]], axis=1)


def sidecar_path(csv_path: str | Path) -> Path:
    """The sidecar JSON of a CSV: ``robot_motion.csv`` -> ``robot_motion.csv.json``."""
    csv_path = Path(csv_path)
    return csv_path.with_name(csv_path.name + ".json")


def csv_sidecar(result, csv_name: str) -> dict:
    """What the header-less CSV's columns mean, its frame rate and quaternion order."""
    names = csv_header(result.robot.joint_names)
    return {
        "file": csv_name,
        "format": "unitree-beyondmimic-csv",
        "header": False,
        "delimiter": ",",
        "fps": float(result.fps),
        "frames": int(len(result.qpos)),
        "duration_s": float((len(result.qpos) - 1) / result.fps),
        "robot": result.robot.config.name,
        "columns": names,
        "quaternion_order": "xyzw",
        "root_quaternion_columns": [3, 4, 5, 6],
        "joint_columns_start": 7,
        "joint_names": list(result.robot.joint_names),
        "units": "metres, radians",
        "up": "z",
        "load": "np.loadtxt(path, delimiter=',') -> root xyz [:, :3], root quat xyzw [:, 3:7], joints [:, 7:]; "
        "pass fps as csv_to_npz.py --input_fps",
    }


def write_csv(path: str | Path, result) -> Path:
    """Header-less Unitree/BeyondMimic CSV (root xyz, root quaternion XYZW, joint angles rad)
    plus its sidecar ``<path>.json`` (:func:`csv_sidecar`). Returns the CSV path."""
    path = Path(path)
    buf = io.StringIO()
    np.savetxt(buf, csv_rows(result.qpos), delimiter=",", fmt="%.6f")
    write_text(path, buf.getvalue())
    write_json(sidecar_path(path), csv_sidecar(result, path.name))
    return path


def _slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Shortest-path slerp of unit quaternions ``(N, 4)`` (any component order) by ``a (N,)``."""
    q0 = q0 / np.linalg.norm(q0, axis=1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=1, keepdims=True)
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-8
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / safe)
    w1 = np.where(small, a, np.sin(a * theta) / safe)
    out = w0[:, None] * q0 + w1[:, None] * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def resample_times(n_frames: int, fps_in: float, fps_out: float) -> np.ndarray:
    """Source-frame coordinates (fractional indices) of the ``fps_out`` frames spanning
    ``n_frames`` frames at ``fps_in``: ``0, fps_in/fps_out, ...``, the last one included
    when it lands on the output grid."""
    if not (np.isfinite(fps_out) and fps_out > 0):
        raise OptionError(f"--fps must be a positive frame rate, got {fps_out}")
    if n_frames < 1:
        raise InputFileError("cannot resample a motion with no frames")
    duration = (n_frames - 1) / fps_in
    n = int(np.floor(duration * fps_out + 1e-6)) + 1
    return np.minimum(np.arange(n) * (fps_in / fps_out), n_frames - 1)


def resample_qpos(model: mujoco.MjModel, qpos: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """``qpos (T, nq)`` at ``fps_in`` -> ``(T', nq)`` at ``fps_out``: positions and hinge/slide
    angles interpolated linearly, free- and ball-joint quaternions (WXYZ) slerped."""
    x = resample_times(len(qpos), fps_in, fps_out)
    i0 = np.floor(x).astype(int)
    i1 = np.minimum(i0 + 1, len(qpos) - 1)
    a = x - i0
    out = qpos[i0] * (1.0 - a[:, None]) + qpos[i1] * a[:, None]
    for j in range(model.njnt):
        adr = int(model.jnt_qposadr[j])
        typ = model.jnt_type[j]
        if typ == mujoco.mjtJoint.mjJNT_FREE:
            sl = slice(adr + 3, adr + 7)
        elif typ == mujoco.mjtJoint.mjJNT_BALL:
            sl = slice(adr, adr + 4)
        else:
            continue
        out[:, sl] = _slerp(qpos[i0, sl], qpos[i1, sl], a)
    return out


def resample_result(result, fps: float):
    """A copy of ``result`` (a :class:`~lemo_phys.retarget.pipeline.RetargetResult`) at ``fps``:
    ``qpos`` resampled (:func:`resample_qpos`), ``qvel`` recomputed, ``contacts`` from the
    nearest source frame. Only the motion is resampled: ``targets``, ``free_points`` and the
    timings stay at the source rate (the checks run on the source result)."""
    from lemo_phys.retarget.ik import qvel_from_qpos

    fps = float(fps)
    if abs(fps - float(result.fps)) < 1e-9:
        return result
    model = result.robot.model
    qpos = resample_qpos(model, result.qpos, float(result.fps), fps)
    x = resample_times(len(result.qpos), float(result.fps), fps)
    nearest = np.minimum(np.rint(x).astype(int), len(result.qpos) - 1)
    return dataclasses.replace(
        result, fps=fps, qpos=qpos, qvel=qvel_from_qpos(model, qpos, fps), contacts=np.asarray(result.contacts)[nearest]
    )


#: folder (beside robot_scene.xml) that the robot's mesh/texture files are copied into
SCENE_ASSETS = "assets"


def _asset_source(spec: mujoco.MjSpec, file: str, kind: str) -> Path:
    """Absolute path of an asset ``file`` of ``spec`` (``kind`` ``mesh`` or ``texture``): as
    MuJoCo resolves it, relative to ``meshdir``/``texturedir``, themselves relative to the
    model file's folder."""
    path = Path(file)
    if path.is_absolute():
        return path
    base = Path(spec.meshdir if kind == "mesh" else spec.texturedir or "")
    if not base.is_absolute():
        base = Path(spec.modelfiledir or ".") / base
    return base / path


def relocate_assets(spec: mujoco.MjSpec, out_dir: str | Path, assets: str = SCENE_ASSETS) -> list[Path]:
    """Copy every file asset of ``spec`` (meshes, height fields, skins, textures, cube-map
    faces) into ``out_dir/assets/`` and point ``spec`` at the copies with relative paths
    (``meshdir = texturedir = "assets"``), so an XML written to ``out_dir`` keeps loading
    when the folder is moved or copied elsewhere. In-memory meshes (scene hulls given by
    vertices) stay inline. Relative layouts under the source folders are kept; an absolute
    or ``..`` file name is copied by its base name (made unique). Returns the written files."""
    out = Path(out_dir) / assets
    copied: dict[Path, str] = {}
    used: set[str] = set()
    written: list[Path] = []

    def place(src: Path, file: str) -> str:
        src = src.resolve()
        if src in copied:
            return copied[src]
        rel = Path(file)
        name = rel.as_posix() if not rel.is_absolute() and ".." not in rel.parts else rel.name
        stem, k = name, 1
        while name in used:
            name, k = f"{Path(stem).stem}_{k}{Path(stem).suffix}", k + 1
        used.add(name)
        data = spec.assets.get(file) if spec.assets else None
        if data is None:
            if not src.is_file():
                raise InputFileError(f"{src}: asset file of the robot MJCF not found; cannot write robot_scene.xml")
            data = src.read_bytes()
        written.append(write_bytes(out / name, bytes(data)))
        copied[src] = name
        return name

    for kind, elements in (("mesh", spec.meshes), ("mesh", spec.hfields), ("mesh", spec.skins), ("texture", spec.textures)):
        for el in elements:
            if getattr(el, "file", ""):
                el.file = place(_asset_source(spec, el.file, kind), el.file)
            if kind == "texture" and any(el.cubefiles):
                el.cubefiles = [place(_asset_source(spec, f, kind), f) if f else "" for f in el.cubefiles]
    spec.meshdir = assets if written else ""
    spec.texturedir = assets if written else ""
    return written


def write_scene_xml(path: str | Path, result) -> Path:
    """The robot-in-scene MJCF, with the first frame as the initial pose and a keyframe.

    The robot's mesh and texture files are copied into ``assets/`` beside ``path`` and
    referenced relatively (:func:`relocate_assets`), so the folder can be moved; the file is
    loaded back from where it was written before returning."""
    path = Path(path)
    # a fresh spec from the world's MJCF (MjSpec.copy() of this spec fails to compile in MuJoCo 4.1:
    # "texture '' not found in material"); the world's own spec is left untouched
    spec = mujoco.MjSpec.from_string(result.world.spec.to_xml())
    for key in list(spec.keys):
        spec.delete(key)
    key = spec.add_key()
    key.name = "retarget_first_frame"
    key.qpos = result.qpos[0].tolist()
    relocate_assets(spec, path.parent)
    spec.modelfiledir = str(path.parent.resolve()) + "/"  # to_xml compiles: resolve the relative assets there
    out = write_text(path, spec.to_xml())
    try:
        mujoco.MjModel.from_xml_path(str(out))
    except Exception as exc:  # fail here, not in the user's loader
        raise RuntimeError(f"{out}: the written robot scene does not load ({exc}) (bug)") from exc
    return out
