"""Rendering, camera rig, BODY_25 keypoint vertices and the contact sheet of the synthesiser."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.io.camera import CameraIntrinsics, KinectCalibration
from lemo_phys.scene import load_demo_scene
from lemo_phys.io.body25 import ANNY_BODY25_VERTICES, body25_sources, derive_anny_body25_vertices
from lemo_phys.synth.camera_rig import CameraConfig, choose_camera, evaluate_camera, look_at
from lemo_phys.synth.render import CameraView, MeshRaycaster, RenderConfig, SceneRenderer, body_window, rasterize
from lemo_phys.synth.testing import box_scene, small_calibration


@pytest.fixture(scope="module")
def standing(anny_model):
    """``(V, 3)`` vertices and ``(22, 3)`` joints of the zero-pose body standing at (0.3, 1.0) on z = 0."""
    p = anny_model.empty_params(1)
    p.transl[:] = torch.tensor([0.3, 1.0, 0.0])
    with torch.no_grad():
        out = anny_model(p)
    V, J = out.vertices[0].double().numpy(), out.joints[0].double().numpy()
    dz = V[:, 2].min()
    return V - [0, 0, dz], J - [0, 0, dz]


def test_rasterizer_matches_ray_casting(anny_model, standing):
    V, _ = standing
    scene = load_demo_scene()
    T = look_at(np.array([0.3, 4.0, 1.5]), np.array([0.3, 0.8, 0.9]))
    cal = small_calibration(2, 2)
    a = SceneRenderer(scene, cal, T, anny_model.faces, RenderConfig(body_backend="raster")).render(V)
    b = SceneRenderer(scene, cal, T, anny_model.faces, RenderConfig(body_backend="embree")).render(V)
    assert a.mask.sum() > 1000
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_array_equal(a.depth_person, b.depth_person)
    np.testing.assert_allclose(a.depth, b.depth, atol=2e-5)
    assert np.abs(a.color.astype(int) - b.color.astype(int)).max() <= 1


def test_rasterize_square_depth_is_perspective_correct():
    # a square tilted away from a pinhole camera: its depth is a plane, exact at every pixel
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 39.5], [0, 0, 1]])
    cam = CameraIntrinsics(K=K, dist=np.zeros(5), width=100, height=80)
    verts = np.array([[-1.0, -1.0, 2.0], [1.0, -1.0, 2.0], [1.0, 1.0, 4.0], [-1.0, 1.0, 4.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uv = cam.project(verts)
    px = rasterize(uv, verts[:, 2], faces, (0, 0, 100, 80))
    rows, cols = px.rows_cols()
    # ray through each pixel hits the plane y = z - 3 (points with z = 2 + (y + 1))
    x, y = (cols - 49.5) / 100.0, (rows - 39.5) / 100.0
    z_expected = 3.0 / (1.0 - y)  # y_cam = y z  on  y_cam = z - 3
    np.testing.assert_allclose(px.z, z_expected, rtol=1e-9)
    inside = (np.abs(x * z_expected) <= 1.0 + 1e-6) & (z_expected >= 2.0 - 1e-6) & (z_expected <= 4.0 + 1e-6)
    assert inside.all()
    # and every pixel centre inside the square's projection is covered
    poly = uv.reshape(-1, 1, 2).astype(np.float32)
    vv, uu = np.mgrid[0:80, 0:100]
    dist = np.array([cv2.pointPolygonTest(poly, (float(a), float(b)), True) for a, b in zip(uu.ravel(), vv.ravel())])
    covered = np.zeros(80 * 100, bool)
    covered[rows * 100 + cols] = True
    assert covered[dist > 1e-6].all() and not covered[dist < -1e-6].any()
    assert len(np.unique(px.pix)) == len(px.pix)
    np.testing.assert_allclose(px.bary.sum(axis=1), 1.0, atol=1e-9)


def test_point_visibility_and_window(anny_model, standing):
    V, J = standing
    scene = box_scene(boxes=(("crate_0", "other", (0.0, 1.9, 0.0), (0.6, 2.2, 0.6)),))
    T = look_at(np.array([0.3, 4.2, 1.3]), np.array([0.3, 1.0, 0.85]))
    r = SceneRenderer(scene, small_calibration(), T, anny_model.faces)
    vis = r.point_visibility(J)
    feet = [CANONICAL_JOINTS.index(n) for n in ("left_ankle", "left_foot", "right_ankle", "right_foot")]
    assert vis.in_view.all()
    assert vis.occluded[feet].all() and not vis.occluded[CANONICAL_JOINTS.index("head")]
    assert np.all(vis.scene_z[vis.occluded] < vis.z[vis.occluded] - 0.1)
    assert body_window(np.array([[np.nan, np.nan]]), 10, 10, 1) is None
    assert body_window(np.array([[-50.0, -50.0], [-20.0, -30.0]]), 10, 10, 1) is None


def test_raycaster_returns_z_depth():
    scene = box_scene(boxes=())
    rc = MeshRaycaster(scene.mesh.vertices, scene.mesh.faces)
    t, face, uv = rc.first_hit(np.array([0.0, 0.0, 2.0]), np.array([[0.0, 0.0, -1.0], [0.5, 0.0, -2.0], [0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(t[:2], [2.0, 1.0], atol=1e-6)
    assert np.isinf(t[2]) and face[2] == -1 and face[0] >= 0
    with pytest.raises(ValueError):
        MeshRaycaster(np.zeros((0, 3)), np.zeros((0, 3), int))


def test_look_at_is_opencv():
    T = look_at(np.array([0.0, -3.0, 1.5]), np.array([0.0, 0.0, 1.5]))
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0, 1, 0], atol=1e-12)  # z forward
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)  # y down
    np.testing.assert_allclose(R[:, 0], [1, 0, 0], atol=1e-12)  # x right


def test_choose_camera(anny_model, standing):
    _, J = standing
    joints = np.repeat(J[None], 10, axis=0)
    scene = load_demo_scene()
    cal = small_calibration()
    cfg = CameraConfig(candidates=150)
    a = choose_camera(scene, joints, cal, cfg, seed=1)
    b = choose_camera(scene, joints, cal, cfg, seed=1)
    np.testing.assert_array_equal(a.T_world_camera, b.T_world_camera)
    h = a.position[2] - scene.floor_z
    d = float(np.linalg.norm(a.position[:2] - J[0, :2]))
    assert 1.2 <= h <= 1.8 and 1.9 <= d <= 4.1
    assert a.stats["in_view"] >= cfg.min_in_view and a.stats["occlusion_met"]
    rc = MeshRaycaster(scene.mesh.vertices, scene.mesh.faces)
    again = evaluate_camera(a.T_world_camera, joints, cal, rc)
    assert again["lower_occluded"] == a.stats["lower_occluded"]
    # a crate between the camera and the legs: heavy lower-body occlusion when asked for
    crate = box_scene(boxes=(("crate_0", "other", (0.0, 1.55, 0.0), (0.6, 1.75, 0.75)),), floor=((-3.0, -4.0), (3.0, 6.0)))
    heavy = choose_camera(crate, joints, cal, CameraConfig(occlusion="heavy", occluder="crate_0", candidates=150), seed=0)
    assert heavy.stats["occlusion_met"], heavy.stats
    assert heavy.stats["lower_occluded"] >= 0.6 and heavy.stats["upper_occluded"] <= 0.25


def test_body25_vertex_rules(anny_model):
    assert derive_anny_body25_vertices(anny_model) == ANNY_BODY25_VERTICES
    is_joint, joint_index, vertex_id = body25_sources(anny_model)
    assert is_joint.sum() == 14 and (vertex_id >= 0).sum() == 11
    with torch.no_grad():
        out = anny_model(anny_model.empty_params(1))
    V, J = out.vertices[0].numpy(), out.joints[0].numpy()
    v = {k: V[i] for k, i in ANNY_BODY25_VERTICES.items()}
    head = J[CANONICAL_JOINTS.index("head")]
    # anatomy in the rest frame (facing -y, left +x): the nose is the most anterior, eyes above it,
    # ears lateral and behind the eyes, toes in front of the heels, big toes medial
    assert v["Nose"][1] < v["LEye"][1] and v["Nose"][2] < v["LEye"][2]
    assert v["LEye"][0] > 0 > v["REye"][0] and v["LEye"][2] > head[2]
    assert v["LEar"][0] > v["LEye"][0] and v["LEar"][1] > v["LEye"][1]
    assert v["LBigToe"][1] < v["LHeel"][1] - 0.15 and v["LBigToe"][0] < v["LSmallToe"][0]
    assert v["RBigToe"][0] > v["RSmallToe"][0]
    np.testing.assert_allclose(v["LHeel"] * [-1, 1, 1], v["RHeel"], atol=1e-4)


def test_calibration_with_distortion_uses_ray_casting(anny_model, standing):
    V, _ = standing
    cal = small_calibration()
    color = CameraIntrinsics(K=cal.color.K, dist=np.array([0.05, -0.01, 0.0, 0.0, 0.0]), width=cal.color.width, height=cal.color.height)
    dist_cal = KinectCalibration(color, cal.depth, cal.T_color_depth)
    T = look_at(np.array([0.3, 4.0, 1.5]), np.array([0.3, 0.8, 0.9]))
    r = SceneRenderer(box_scene(boxes=()), dist_cal, T, anny_model.faces)
    assert r.body_backend == "embree"
    frame = r.render(V)
    # the mask lies where the distorted projection of the body puts it
    uv = CameraView(color, T).project(V)[0]
    px = np.round(uv).astype(int)
    ok = (px[:, 0] >= 0) & (px[:, 0] < color.width) & (px[:, 1] >= 0) & (px[:, 1] < color.height)
    near = cv2.dilate(frame.mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert near[px[ok, 1], px[ok, 0]].mean() > 0.99


def test_contact_sheet(tmp_path, anny_model):
    from lemo_phys.synth.contact_sheet import contact_sheet_png
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.recording import synthesize_recording

    motion = synthetic_walk(anny_model, 4, speed_m_per_s=0.5)
    synthesize_recording(motion, load_demo_scene(), tmp_path, "SynDemo_s01_01", calibration=small_calibration(), body_model=anny_model, progress=False)
    out = contact_sheet_png(tmp_path, "SynDemo_s01_01", tmp_path / "sheet.png", frames=3, panel_width=240)
    img = cv2.imread(str(out))
    h = int(round(216 * 240 / 384))
    assert img is not None and img.shape[0] >= 3 * h
    assert img.shape[1] == 240 + 4 + int(round(128 * h / 106)) + 4 + 240
