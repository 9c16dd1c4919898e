"""Side-by-side MP4 of the human motion and the retargeted robot in the scene (MuJoCo offscreen).

Left panel: the human as a capsule skeleton of its 22 joints (drawn as extra scene geoms);
right panel: the robot, with the human skeleton faintly overlaid. Both panels use the
same camera, following the person (1 s moving average) from the room-centre side. Offscreen rendering needs ``MUJOCO_GL=egl`` (Mesa's EGL works on
CPU-only machines) or ``osmesa``; the MP4 is written with OpenCV (``mp4v`` codec).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from lemo_phys.errors import InputError
from lemo_phys.retarget.scaling import CANONICAL_PARENTS
from lemo_phys.utils.atomic import atomic_path

log = logging.getLogger(__name__)


def _add_skeleton(scene, joints: np.ndarray, rgba: tuple[float, float, float, float], radius: float = 0.03) -> None:
    import mujoco

    for j, p in enumerate(CANONICAL_PARENTS):
        if scene.ngeom >= scene.maxgeom - 1:
            return
        g = scene.geoms[scene.ngeom]
        if p < 0:
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius * 1.5, 0, 0]), joints[j], np.eye(3).reshape(-1), np.array(rgba, np.float32))
        else:
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).reshape(-1), np.array(rgba, np.float32))
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, joints[p].astype(np.float64), joints[j].astype(np.float64))
        scene.ngeom += 1


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    cv2.putText(img, text, (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (20, 20, 20), 2, cv2.LINE_AA)
    return img


def render_side_by_side(
    path: str | Path,
    model,
    qpos: np.ndarray,
    human_joints: np.ndarray,
    fps: float,
    width: int = 400,
    height: int = 320,
    stride: int = 3,
    titles: tuple[str, str] = ("human", "robot"),
) -> Path:
    """Write ``path`` (MP4): left the human skeleton ``(T, 22, 3)`` m, right the robot along
    ``qpos (T, nq)`` (root quaternion WXYZ) in ``model``; every ``stride``-th frame."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import cv2
    import mujoco

    if len(qpos) != len(human_joints):
        raise InputError(f"video: {len(qpos)} robot frames but {len(human_joints)} human frames")
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # no GL context available
        raise InputError(f"cannot create an offscreen MuJoCo renderer ({exc}); set MUJOCO_GL=egl or osmesa, or pass --no-video") from None
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    pelvis = human_joints[:, 0].astype(np.float64)
    k = max(1, int(fps))  # ~1 s moving average keeps the camera calm
    kernel = np.ones(k) / k
    look = np.stack([np.convolve(np.pad(pelvis[:, i], (k // 2, k - 1 - k // 2), mode="edge"), kernel, mode="valid") for i in range(3)], axis=1)
    # Look from the room's centre side (so walls stay behind the person), fixed for the clip.
    center = np.asarray(model.stat.center[:2], np.float64)
    away = pelvis[:, :2].mean(axis=0) - center
    azimuth = float(np.degrees(np.arctan2(away[1], away[0]))) if np.linalg.norm(away) > 0.3 else 135.0
    cam.distance, cam.azimuth, cam.elevation = 2.8, azimuth, -25.0
    opt = mujoco.MjvOption()
    for g in range(6):
        opt.geomgroup[g] = 1 if g in (0, 1, 2) else 0
    fourcc = cv2.VideoWriter_fourcc(*"mp4v")
    with atomic_path(path, suffix=".mp4") as tmp:
        writer = cv2.VideoWriter(str(tmp), fourcc, float(fps) / stride, (2 * width, height))
        if not writer.isOpened():
            raise InputError("OpenCV cannot open an MP4 writer (mp4v); install opencv-python-headless with FFmpeg support")
        try:
            hidden = qpos[0].copy()
            hidden[2] -= 100.0  # robot out of view for the human panel
            for t in range(0, len(qpos), stride):
                cam.lookat[:] = look[t] + np.array([0.0, 0.0, 0.1])
                panels = []
                for side in (0, 1):
                    data.qpos[:] = hidden if side == 0 else qpos[t]
                    if side == 0:
                        data.qpos[:2] = qpos[t, :2]
                    mujoco.mj_kinematics(model, data)
                    renderer.update_scene(data, camera=cam, scene_option=opt)
                    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
                        renderer.scene.flags[flag] = 0  # 5x faster on CPU (llvmpipe)
                    _add_skeleton(renderer.scene, human_joints[t], (0.85, 0.45, 0.2, 1.0) if side == 0 else (0.85, 0.45, 0.2, 0.25), 0.03 if side == 0 else 0.012)
                    img = renderer.render()
                    panels.append(_label(np.ascontiguousarray(img[:, :, ::-1]), f"{titles[side]}  frame {t}"))
                writer.write(np.concatenate(panels, axis=1))
        finally:
            writer.release()
            renderer.close()
    return Path(path)
