"""Tests for lemo_phys.io.camera: projection, distortion, PROX calibration files."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lemo_phys.errors import InputError
from lemo_phys.io.camera import (
    CameraIntrinsics,
    KinectCalibration,
    default_kinect_calibration,
    distort_normalized,
    invert_rigid,
    project_points_torch,
    undistort_normalized,
)

KINECT_LIKE_DIST = np.array([0.09, -0.27, 0.0005, -0.0003, 0.09])


def _camera(dist: np.ndarray = KINECT_LIKE_DIST) -> CameraIntrinsics:
    K = np.array([[365.0, 0.0, 258.0], [0.0, 366.0, 208.0], [0.0, 0.0, 1.0]])
    return CameraIntrinsics(K=K, dist=dist, width=512, height=424)


def _rigid(rvec: list[float], t: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array(rvec, dtype=np.float64))[0]
    T[:3, 3] = t
    return T


mild_dist = st.tuples(
    st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-2e-3, 2e-3), st.floats(-2e-3, 2e-3), st.floats(-0.05, 0.05)
).map(np.array)


# ---- projection ------------------------------------------------------------------------


def test_project_matches_cv2_project_points() -> None:
    cam = _camera()
    rng = np.random.default_rng(0)
    p_point_in_camera = rng.uniform([-1.5, -1.2, 1.0], [1.5, 1.2, 4.0], size=(200, 3))
    expected = cv2.projectPoints(p_point_in_camera, np.zeros(3), np.zeros(3), cam.K, cam.dist)[0].reshape(-1, 2)
    np.testing.assert_allclose(cam.project(p_point_in_camera), expected, atol=1e-9)


def test_project_keeps_leading_shape_and_marks_points_behind_camera() -> None:
    cam = _camera()
    p = np.array([[[0.1, 0.2, 2.0], [0.0, 0.0, -1.0]], [[0.0, 0.0, 0.0], [0.3, -0.1, 1.0]]])
    uv = cam.project(p)
    assert uv.shape == (2, 2, 2)
    assert np.all(np.isfinite(uv[0, 0])) and np.all(np.isfinite(uv[1, 1]))
    assert np.all(np.isnan(uv[0, 1])) and np.all(np.isnan(uv[1, 0]))


def test_project_torch_matches_numpy_and_is_differentiable() -> None:
    cam = _camera()
    rng = np.random.default_rng(1)
    p = rng.uniform([-1.0, -1.0, 1.0], [1.0, 1.0, 3.0], size=(4, 5, 3))
    uv_torch = cam.project_torch(torch.tensor(p))
    np.testing.assert_allclose(uv_torch.numpy(), cam.project(p), atol=1e-9)

    points = torch.tensor(p[0], requires_grad=True)
    K = torch.tensor(cam.K, requires_grad=True)
    dist = torch.tensor(cam.dist, requires_grad=True)
    assert torch.autograd.gradcheck(project_points_torch, (points, K, dist))


def test_project_torch_gradient_matches_cv2_jacobian() -> None:
    cam = _camera()
    p = np.array([0.3, -0.2, 2.0])
    points = torch.tensor(p[None], requires_grad=True)
    jac = torch.autograd.functional.jacobian(lambda x: cam.project_torch(x)[0], points)[:, 0, :]
    # cv2's jacobian w.r.t. the translation equals d(uv)/d(point) for zero rotation.
    cv_jac = cv2.projectPoints(np.zeros((1, 3)), np.zeros(3), p, cam.K, cam.dist)[1][:, 3:6]
    np.testing.assert_allclose(jac.numpy(), cv_jac, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(u=st.floats(0.0, 511.0), v=st.floats(0.0, 423.0), depth=st.floats(0.3, 8.0))
def test_project_unproject_round_trip_over_the_whole_image(u: float, v: float, depth: float) -> None:
    cam = _camera()  # Kinect-IR-like distortion, invertible over the whole image
    uv = np.array([[u, v]])
    p = cam.unproject(uv, np.array([depth]))
    assert p[0, 2] == pytest.approx(depth)
    np.testing.assert_allclose(cam.project(p), uv, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    xy=st.tuples(st.floats(-0.6, 0.6), st.floats(-0.5, 0.5)),
    depth=st.floats(0.3, 8.0),
    dist=mild_dist,
)
def test_project_unproject_round_trip_for_any_mild_distortion(
    xy: tuple[float, float], depth: float, dist: np.ndarray
) -> None:
    # Pixels are drawn as projections of rays, so they are attainable: strong barrel
    # distortion maps no ray to the far image corners, and there is nothing to invert.
    cam = _camera(dist)
    uv = cam.project(np.array([[xy[0], xy[1], 1.0]]))
    p = cam.unproject(uv, np.array([depth]))
    np.testing.assert_allclose(cam.project(p), uv, atol=1e-6)
    np.testing.assert_allclose(p[0], [xy[0] * depth, xy[1] * depth, depth], atol=1e-9)


def test_pixels_outside_an_invertible_distortion_are_reported(caplog: pytest.LogCaptureFixture) -> None:
    K = np.array([[40.0, 0, 20], [0, 40, 15], [0, 0, 1]])
    cam = CameraIntrinsics(K=K, dist=np.array([-0.3, -0.3, 0, 0, 0]), width=80, height=60)
    with caplog.at_level(logging.WARNING):
        cam.pixel_grid_rays()
    assert "cannot be undistorted" in caplog.text


@settings(max_examples=60, deadline=None)
@given(
    xy=st.tuples(st.floats(-0.7, 0.7), st.floats(-0.6, 0.6)).map(np.array),
    dist=mild_dist,
)
def test_distortion_round_trip(xy: np.ndarray, dist: np.ndarray) -> None:
    xy_distorted = distort_normalized(xy, dist)
    np.testing.assert_allclose(undistort_normalized(xy_distorted, dist), xy, atol=1e-9)


def test_unproject_project_round_trip_of_points() -> None:
    cam = _camera()
    rng = np.random.default_rng(2)
    p = rng.uniform([-1.0, -0.8, 1.0], [1.0, 0.8, 5.0], size=(500, 3))
    np.testing.assert_allclose(cam.unproject(cam.project(p), p[:, 2]), p, atol=1e-8)


def test_pixel_grid_rays_match_unproject() -> None:
    cam = CameraIntrinsics(K=np.array([[40.0, 0, 20], [0, 40, 15], [0, 0, 1]]), dist=KINECT_LIKE_DIST, width=40, height=30)
    rays = cam.pixel_grid_rays()
    assert rays.shape == (30, 40, 2)
    p = cam.unproject(np.array([[7.0, 11.0]]), np.array([1.0]))
    np.testing.assert_allclose(rays[11, 7], p[0, :2], atol=1e-12)


# ---- validation ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("K", "dist", "width", "match"),
    [
        (np.eye(2), np.zeros(5), 10, "3x3"),
        (np.array([[1.0, 0.5, 1], [0, 1, 1], [0, 0, 1]]), np.zeros(5), 10, "skew"),
        (np.array([[-1.0, 0, 1], [0, 1, 1], [0, 0, 1]]), np.zeros(5), 10, "positive"),
        (np.array([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]]), np.zeros(3), 10, "coefficients"),
        (np.array([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]]), np.r_[np.zeros(5), 0.1, 0, 0], 10, "k4"),
        (np.array([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]]), np.zeros(5), 0, "width"),
        (np.array([[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]]), np.zeros(5), 10, "NaN"),
    ],
)
def test_bad_intrinsics_are_rejected(K: np.ndarray, dist: np.ndarray, width: int, match: str) -> None:
    with pytest.raises(InputError, match=match):
        CameraIntrinsics(K=K, dist=dist, width=width, height=10)


def test_short_and_zero_padded_distortion_lists_are_accepted() -> None:
    K = np.array([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]])
    assert CameraIntrinsics(K, [0.1, 0.2, 0.0, 0.0], 4, 4).dist.tolist() == [0.1, 0.2, 0.0, 0.0, 0.0]
    assert CameraIntrinsics(K, [], 4, 4).dist.tolist() == [0.0] * 5
    assert CameraIntrinsics(K, [0.1, 0, 0, 0, 0.3, 0, 0, 0], 4, 4).dist.tolist() == [0.1, 0, 0, 0, 0.3]


# ---- PROX calibration files ---------------------------------------------------------------


def test_prox_json_round_trip(tmp_path: Path) -> None:
    cam = _camera()
    T = _rigid([0.01, -0.02, 0.005], [-0.052, 0.001, 0.002])
    path = cam.to_prox_json(tmp_path / "Color.json", T_camera_reference=T)
    data = json.loads(path.read_text())
    assert set(data) >= {"camera_mtx", "k", "view_mtx", "R", "T", "f", "c"}
    assert np.asarray(data["view_mtx"]).shape == (3, 4)
    back = CameraIntrinsics.from_prox_json(path)
    assert back.isclose(cam)


def _genuine_style_json(path: Path, K: list[list[float]], k: list[float], view: list[list[float]], R: list[float], T: list[float]) -> None:
    """A calibration file as PROX ships it: nested lists, no width/height keys."""
    data = {"c": [K[0][2], K[1][2]], "f": [K[0][0], K[1][1]], "k": k, "camera_mtx": K, "view_mtx": view, "R": R, "T": T}
    path.write_text(json.dumps(data, indent=2))


def test_genuine_style_json_needs_a_default_size(tmp_path: Path) -> None:
    K = [[1060.5, 0.0, 955.0], [0.0, 1060.5, 540.5], [0.0, 0.0, 1.0]]
    path = tmp_path / "Color.json"
    _genuine_style_json(path, K, [0.04, -0.05, 0.0, 0.0], [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], [0, 0, 0], [0, 0, 0])
    cam = CameraIntrinsics.from_prox_json(path, default_size=(1920, 1080))
    assert cam.size == (1920, 1080) and cam.fx == 1060.5 and cam.dist[4] == 0.0
    with pytest.raises(InputError, match=r"Color\.json.*width"):
        CameraIntrinsics.from_prox_json(path)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("camera_mtx", [[1, 0, 1], [0, 1, 1]], "camera_mtx"),
        ("view_mtx", [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "view_mtx"),
        ("view_mtx", [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], "view_mtx"),
        ("k", [0.1, 0.2, 0.3], "k"),
        ("R", [0.0, 0.0], "'R'"),
        ("T", [0.0, 0.0, 0.0, 1.0], "'T'"),
        ("camera_mtx", "abc", "camera_mtx"),
        ("k", [float("nan"), 0, 0, 0, 0], "'k'"),
    ],
)
def test_bad_calibration_file_names_file_and_key(tmp_path: Path, key: str, value: object, match: str) -> None:
    path = tmp_path / "IR.json"
    _camera().to_prox_json(path)
    data = json.loads(path.read_text())
    data[key] = value
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=match) as info:
        CameraIntrinsics.from_prox_json(path)
    assert str(path) in str(info.value)


def test_missing_key_and_malformed_calibration(tmp_path: Path) -> None:
    path = tmp_path / "Color.json"
    _camera().to_prox_json(path)
    data = json.loads(path.read_text())
    del data["view_mtx"]
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"Color\.json: missing key 'view_mtx'"):
        KinectCalibration.from_prox_dir(tmp_path)
    path.write_text("{not json")
    with pytest.raises(InputError, match=r"Color\.json: malformed JSON"):
        KinectCalibration.from_prox_dir(tmp_path)
    path.unlink()
    with pytest.raises(InputError, match=r"Color\.json: file not found"):
        KinectCalibration.from_prox_dir(tmp_path)


def test_f_c_disagreeing_with_camera_mtx_warns(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "Color.json"
    _camera().to_prox_json(path)
    data = json.loads(path.read_text())
    data["f"] = [100.0, 100.0]
    path.write_text(json.dumps(data))
    with caplog.at_level(logging.WARNING):
        cam = CameraIntrinsics.from_prox_json(path)
    assert cam.fx == 365.0
    assert "key 'f'" in caplog.text


def test_kinect_calibration_round_trip(tmp_path: Path) -> None:
    calib = KinectCalibration(
        color=CameraIntrinsics(np.array([[106.0, 0, 80], [0, 106, 45], [0, 0, 1]]), np.array([0.02, -0.03, 0, 0, 0]), 160, 90),
        depth=_camera(),
        T_color_depth=_rigid([0.0, 0.01, 0.0], [-0.052, 0.0, 0.001]),
    )
    calib.to_prox_dir(tmp_path)
    back = KinectCalibration.from_prox_dir(tmp_path)
    assert back.isclose(calib, atol=1e-12)


def test_t_color_depth_follows_prox_algebra_for_any_reference_frame(tmp_path: Path) -> None:
    """With a non-identity IR view_mtx, T_color_depth must reproduce PROX's two-step maths."""
    T_ir_ref = _rigid([0.2, -0.1, 0.3], [0.5, -0.2, 1.0])
    T_color_depth_true = _rigid([0.003, 0.01, -0.002], [-0.052, 0.0005, 0.001])
    T_color_ref = T_color_depth_true @ T_ir_ref
    K_ir = [[365.0, 0.0, 256.0], [0.0, 365.0, 212.0], [0.0, 0.0, 1.0]]
    K_c = [[1060.0, 0.0, 960.0], [0.0, 1060.0, 540.0], [0.0, 0.0, 1.0]]
    rvec = cv2.Rodrigues(T_color_ref[:3, :3])[0].ravel().tolist()
    _genuine_style_json(tmp_path / "IR.json", K_ir, [0.0] * 5, T_ir_ref[:3].tolist(), [0, 0, 0], [0, 0, 0])
    _genuine_style_json(tmp_path / "Color.json", K_c, [0.0] * 5, T_color_ref[:3].tolist(), rvec, T_color_ref[:3, 3].tolist())
    calib = KinectCalibration.from_prox_dir(tmp_path)
    np.testing.assert_allclose(calib.T_color_depth, T_color_depth_true, atol=1e-12)
    np.testing.assert_allclose(calib.T_color_depth_projection, T_color_depth_true, atol=1e-9)

    # PROX: p_ref = (p_ir - t) @ R  (R, t from IR view_mtx), then p_color = view_mtx_color @ p_ref.
    p_ir = np.random.default_rng(3).uniform(-1, 1, size=(10, 3)) + [0, 0, 3]
    view_ir, view_c = T_ir_ref[:3], T_color_ref[:3]
    p_ref = (p_ir - view_ir[:, 3]) @ view_ir[:, :3]
    p_color_prox = p_ref @ view_c[:, :3].T + view_c[:, 3]
    p_color_ours = p_ir @ calib.T_color_depth[:3, :3].T + calib.T_color_depth[:3, 3]
    np.testing.assert_allclose(p_color_ours, p_color_prox, atol=1e-12)


def test_inconsistent_r_t_and_view_mtx_warn(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    calib = default_kinect_calibration()
    calib.to_prox_dir(tmp_path)
    data = json.loads((tmp_path / "Color.json").read_text())
    data["T"] = [-0.1, 0.0, 0.0]
    (tmp_path / "Color.json").write_text(json.dumps(data))
    with caplog.at_level(logging.WARNING):
        back = KinectCalibration.from_prox_dir(tmp_path)
    assert "differ" in caplog.text
    assert back.T_color_depth[0, 3] == pytest.approx(-0.052)
    assert back.T_color_depth_projection[0, 3] == pytest.approx(-0.1)


def test_default_kinect_calibration() -> None:
    calib = default_kinect_calibration()
    assert calib.color.size == (1920, 1080) and calib.depth.size == (512, 424)
    assert calib.color.fx == pytest.approx(1060) and calib.color.cx == pytest.approx(960)
    assert calib.depth.fx == pytest.approx(365) and calib.depth.cy == pytest.approx(212)
    assert np.linalg.norm(calib.T_color_depth[:3, 3]) == pytest.approx(0.052)
    np.testing.assert_allclose(invert_rigid(calib.T_color_depth) @ calib.T_color_depth, np.eye(4), atol=1e-15)
