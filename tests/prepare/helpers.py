"""A tiny static-camera capture for the prepare tests: a box room (``box_scene``), a
standing "person" box, the small Kinect calibration, depth by ray casting."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from lemo_phys.io.camera import KinectCalibration
from lemo_phys.prepare.masks import scene_depth_image
from lemo_phys.scene.mesh import concatenate
from lemo_phys.scene.raycast import MeshRaycaster
from lemo_phys.synth.camera_rig import look_at
from lemo_phys.synth.testing import _box_mesh, box_scene, small_calibration

PERSON_LO, PERSON_HI = (-0.2, -0.15, 0.0), (0.2, 0.15, 1.7)


def setup(person_x_m: float = 0.0, occluder_top_m: float | None = None):
    """``(scene, calibration, T_world_camera, depth_m (H_d, W_d), gt colour mask (H_c, W_c))``;
    ``occluder_top_m``: a table in the scan between the camera and the person, this high."""
    boxes = (("crate_0", "other", (1.0, 0.8, 0.0), (1.6, 1.4, 0.6)),)
    if occluder_top_m is not None:
        boxes += (("table_0", "table", (-0.6, -0.9, 0.0), (0.6, -0.6, occluder_top_m)),)
    scene = box_scene(boxes=boxes)
    calibration = small_calibration()
    T = look_at(np.array([0.0, -3.2, 1.3]), np.array([0.0, 0.0, 0.9]))
    lo = np.array(PERSON_LO) + [person_x_m, 0, 0]
    hi = np.array(PERSON_HI) + [person_x_m, 0, 0]
    person = _box_mesh(lo, hi, "person")
    both = concatenate([scene.mesh, person])
    rc_both = MeshRaycaster(both.vertices, both.faces)
    depth = scene_depth_image(rc_both, calibration, T)
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    color_cal = KinectCalibration(calibration.color, calibration.color, np.eye(4))
    z_both = scene_depth_image(rc_both, color_cal, T)
    z_scene = scene_depth_image(MeshRaycaster(scene.mesh.vertices, scene.mesh.faces), color_cal, T)
    gt_mask = z_both < z_scene - 1e-6
    return scene, calibration, T, depth, gt_mask


def write_plain(folder: Path, calibration: KinectCalibration, depth_m: np.ndarray, n: int = 3, scale_m: float = 0.001,
                registered: bool = False) -> Path:
    """A plain capture folder (color/, depth/, intrinsics.json) of ``n`` identical frames."""
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir()
    cw, ch = calibration.color.size
    for i in range(n):
        color = np.full((ch, cw, 3), 90 + 10 * i, np.uint8)
        cv2.imwrite(str(folder / "color" / f"{i:06d}.png"), color)
        cv2.imwrite(str(folder / "depth" / f"{i:06d}.png"), np.round(depth_m / scale_m).astype(np.uint16))
    cam = lambda c: {"K": c.K.tolist(), "width": c.width, "height": c.height}  # noqa: E731
    data = {"color": cam(calibration.color), "depth_scale_m": scale_m, "fps": 15}
    if registered:
        data["registered"] = True
    else:
        data.update(depth=cam(calibration.depth), T_color_depth=calibration.T_color_depth.tolist())
    (folder / "intrinsics.json").write_text(json.dumps(data))
    return folder
