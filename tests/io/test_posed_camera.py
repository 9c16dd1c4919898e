"""One posed camera (issue 17 item 3): :class:`lemo_phys.io.camera.PosedCamera` behind the fit's
projector, the 2DJE metric's projection and the synthesiser's camera view, with the numbers
each computed before (written out here as they were).

Camera frame OpenCV's (x right, y down, z forward); ``T_world_camera`` maps camera points to the world.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from lemo_phys.io.camera import CameraIntrinsics, PosedCamera, invert_rigid, project_world_points


def _camera() -> tuple[CameraIntrinsics, np.ndarray]:
    K = np.array([[600.0, 0.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])
    intr = CameraIntrinsics(K=K, dist=np.array([0.1, -0.05, 0.001, -0.002, 0.01]), width=640, height=480)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [-100.0, 5.0, 30.0], degrees=True).as_matrix()
    T[:3, 3] = [1.0, -2.5, 1.4]
    return intr, T


def _world_points(n: int = 200) -> np.ndarray:
    intr, T = _camera()
    rng = np.random.default_rng(0)
    p_cam = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(-0.5, 4.0, n)])
    return p_cam @ T[:3, :3].T + T[:3, 3]


def test_numpy_projection_matches_the_former_metric() -> None:
    intr, T = _camera()
    p = _world_points()
    T_cw = np.linalg.inv(T)  # fit/metrics.py before
    old = intr.project(p @ T_cw[:3, :3].T + T_cw[:3, 3])
    new = project_world_points(p, T, intr)
    assert np.array_equal(np.isnan(old), np.isnan(new)) and np.isnan(new).any()
    np.testing.assert_allclose(new, old, rtol=1e-12, atol=1e-9)
    from lemo_phys.fit import metrics

    assert metrics.project_world_points is project_world_points
    with pytest.raises(ValueError, match=r"T_world_camera must be \(4, 4\)"):
        project_world_points(p, T[:3], intr)


def test_fit_projector_is_bitwise_the_former_one() -> None:
    from lemo_phys.fit.body_points import CameraProjector

    intr, T = _camera()
    p = torch.as_tensor(_world_points(), dtype=torch.float32)
    T_cw = invert_rigid(T)  # fit/body_points.py before
    R, t = torch.as_tensor(T_cw[:3, :3], dtype=torch.float32), torch.as_tensor(T_cw[:3, 3], dtype=torch.float32)
    old_cam = p @ R.T + t
    proj = CameraProjector(intr, T)
    assert torch.equal(proj.to_camera(p), old_cam)
    assert torch.equal(proj.project(p), intr.project_torch(old_cam, min_z=0.05))
    assert torch.equal(proj.p_camera_in_world, torch.tensor(T[:3, 3], dtype=torch.float32))


def test_render_view_matches_the_former_one() -> None:
    from lemo_phys.synth.render import CameraView

    intr, T = _camera()
    p = _world_points()
    view = CameraView(intr, T)
    old = (p - T[:3, 3]) @ T[:3, :3]  # synth/render.py before
    np.testing.assert_allclose(view.to_camera(p), old, rtol=0, atol=1e-12)
    uv, z = view.project(p)
    np.testing.assert_allclose(z, old[:, 2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(uv, intr.project(old), rtol=1e-12, atol=1e-9)
    assert np.array_equal(view.R, T[:3, :3]) and np.array_equal(view.center, T[:3, 3])


def test_torch_and_numpy_agree() -> None:
    intr, T = _camera()
    cam = PosedCamera(intr, T)
    p = _world_points()
    front = cam.to_camera(p)[:, 2] > 0
    uv_t = cam.project_torch(torch.as_tensor(p, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(uv_t[front], cam.project(p)[front], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(cam.to_camera(cam.p_camera_in_world[None]), [[0.0, 0.0, 0.0]], atol=1e-12)
