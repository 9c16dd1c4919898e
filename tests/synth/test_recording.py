"""Synthetic PROX recordings: write with synthesize_recording, read back with ProxRecording.

Recordings are small (8 frames, colour 384x216, depth 128x106 via small_calibration) so the
module runs in seconds; the defaults (Kinect sizes) are covered by the benchmark script.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from lemo_phys.body.markers import SSM2_81
from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.errors import ConfigError, InputError
from lemo_phys.io.amass import read_amass
from lemo_phys.io.prox import ProxRecording
from lemo_phys.scene import load_demo_scene
from lemo_phys.scene.scene import Scene
from lemo_phys.synth.camera_rig import CameraConfig, look_at
from lemo_phys.synth.noise import DRIFT_COMPONENTS, NoiseConfig
from lemo_phys.synth.placement import Placement
from lemo_phys.synth.recording import synthesize_recording
from lemo_phys.io.gt import gt_vertices, load_gt
from lemo_phys.synth.render import CameraView, SceneRenderer
from lemo_phys.synth.testing import box_scene, small_calibration

N_FRAMES = 8
NO_NOISE_CLEAN = dataclasses.replace(NoiseConfig.none(), registration_ghosts=False)
# camera 3.2 m in front of a person at the origin (the rest pose faces -y), crate between
BOX_CAMERA = look_at(np.array([0.0, -3.2, 1.3]), np.array([0.0, 0.0, 0.85]))


@pytest.fixture(scope="module")
def walk(anny_model):
    from lemo_phys.synth.motion import synthetic_walk

    return synthetic_walk(anny_model, N_FRAMES, speed_m_per_s=0.8)


@pytest.fixture(scope="module")
def stand(anny_model):
    from lemo_phys.synth.motion import synthetic_walk

    return synthetic_walk(anny_model, N_FRAMES, speed_m_per_s=0.0, swing_rad=0.0)


@pytest.fixture(scope="module")
def demo_scene() -> Scene:
    return load_demo_scene()


@pytest.fixture(scope="module")
def demo_rec(tmp_path_factory, walk, demo_scene, anny_model) -> Path:
    root = tmp_path_factory.mktemp("demo_rec")
    synthesize_recording(walk, demo_scene, root, "SynDemo_s01_01", seed=3, calibration=small_calibration(), body_model=anny_model, progress=False)
    return root


@pytest.fixture(scope="module")
def box_rec(tmp_path_factory, stand, anny_model) -> Path:
    root = tmp_path_factory.mktemp("box_rec")
    synthesize_recording(
        stand, box_scene(), root, "Box_s01_01", placement=Placement(0.0, [0.0, 0.0, 0.0]),
        camera=CameraConfig(T_world_camera=BOX_CAMERA.tolist()), noise=NoiseConfig.none(),
        calibration=small_calibration(), body_model=anny_model, progress=False,
    )  # fmt: skip
    return root


def _project(view: CameraView, points: np.ndarray) -> np.ndarray:
    uv, _ = view.project(points)
    return uv


def test_layout_reads_back(demo_rec):
    rec = ProxRecording.open(demo_rec, "SynDemo_s01_01", check_images=True)
    assert rec.num_frames == N_FRAMES
    assert rec.valid.all(), rec.problems
    cal = small_calibration()
    assert rec.calibration.isclose(cal)
    assert rec.read_color(0).shape == (cal.color.height, cal.color.width, 3)
    assert rec.read_depth(0).shape == (cal.depth.height, cal.depth.width)
    assert rec.read_mask(0).any()
    assert (demo_rec / "scenes" / "SynDemo.ply").is_file()
    gt = load_gt(demo_rec / "recordings" / "SynDemo_s01_01")
    np.testing.assert_allclose(gt["T_world_camera"], rec.T_world_camera, atol=1e-12)
    assert [str(n) for n in gt["frame_names"]] == list(rec.frames)


def test_gt_contents(demo_rec, walk):
    rec_dir = demo_rec / "recordings" / "SynDemo_s01_01"
    motion = read_amass(rec_dir / "gt.npz")  # an AMASS-style motion file
    T = N_FRAMES
    assert motion.n_frames == T and motion.body_model == "anny"
    assert motion.joints.shape == (T, 22, 3) and motion.markers.shape == (T, 81, 3)
    assert motion.contacts.shape == (T, 4) and motion.contacts.dtype == bool
    gt = load_gt(rec_dir)
    for key, shape in (("marker_occluded", (T, 81)), ("joint_occluded", (T, 22)), ("keypoint_occluded", (T, 25))):
        assert gt[key].shape == shape and gt[key].dtype == bool
    assert gt["conventions"]["up"] == "z" and gt["conventions"]["quaternion_order"] == "wxyz"
    assert gt["noise_json"]["kp_sigma_px"] == NoiseConfig().kp_sigma_px
    # poses are the clip's; the placement moved the body rigidly
    np.testing.assert_allclose(motion.poses, walk.poses, atol=1e-12)
    V = gt_vertices(rec_dir, frames=slice(0, 2))
    assert V.shape == (2, 13718, 3)
    # feet on the floor after placement
    assert abs(float(np.percentile(V[..., 2].min(axis=1), 5))) < 0.02


def test_keypoints_match_gt_projections(demo_rec):
    rec = ProxRecording.open(demo_rec, "SynDemo_s01_01")
    gt = load_gt(demo_rec / "recordings" / "SynDemo_s01_01")
    cal = small_calibration()
    view = CameraView(cal.color, gt["T_world_camera"])
    # the stored exact keypoints are the projections of the world keypoints (joints for 14)
    uv = _project(view, gt["keypoint_points"].reshape(-1, 3)).reshape(N_FRAMES, 25, 2)
    np.testing.assert_allclose(gt["keypoints_gt"], uv, atol=1e-6)
    neck = _project(view, gt["joints"][:, CANONICAL_JOINTS.index("neck")])
    np.testing.assert_allclose(gt["keypoints_gt"][:, 1], neck, atol=1e-6)
    noise = NoiseConfig()
    kps = rec.load_all_keypoints()  # (T, 25, 3)
    for i in range(N_FRAMES):
        if gt["keypoint_swapped"][i]:
            continue
        det = kps[i, :, 2] > 0
        assert det.sum() >= 15
        err = np.linalg.norm(kps[i, det, :2] - gt["keypoints_gt"][i, det], axis=1)
        occ = gt["keypoint_occluded"][i, det]
        sigma = np.where(occ, noise.kp_sigma_occluded_px, noise.kp_sigma_px)
        drift_bound = np.sqrt(2 * DRIFT_COMPONENTS) * noise.kp_drift_occluded_px * np.sqrt(2)  # per axis, both axes
        assert (err < 5.0 * sigma + np.where(occ, drift_bound, 0.0)).all()
        # undetected keypoints follow OpenPose's convention
        assert np.all(kps[i, ~det] == 0)


def test_point_cloud_on_body_surface(demo_rec, anny_model):
    rec_name = "SynDemo_s01_01"
    rec = ProxRecording.open(demo_rec, rec_name)
    V = gt_vertices(demo_rec / "recordings" / rec_name, body_model=anny_model)
    noise = NoiseConfig()
    for i in (0, N_FRAMES - 1):
        pts = rec.point_cloud(i, "world")
        assert len(pts) > 50
        d, _ = cKDTree(V[i]).query(pts)
        z = np.linalg.norm(pts - rec.T_world_camera[:3, 3], axis=1)
        sigma = noise.depth_sigma(z)
        assert np.median(d) < 0.015
        assert np.mean(d < 0.02 + 3 * sigma) > 0.97


def test_point_cloud_exact_without_noise(tmp_path, walk, demo_scene, anny_model):
    synthesize_recording(
        walk, demo_scene, tmp_path, "SynDemo_s01_02", seed=3, noise=NO_NOISE_CLEAN, calibration=small_calibration(),
        body_model=anny_model, progress=False,
    )  # fmt: skip
    rec = ProxRecording.open(tmp_path, "SynDemo_s01_02")
    V = gt_vertices(tmp_path / "recordings" / "SynDemo_s01_02", body_model=anny_model)
    for i in range(0, N_FRAMES, 3):
        d, _ = cKDTree(V[i]).query(rec.point_cloud(i, "world"))
        assert np.percentile(d, 99) < 0.02
        assert d.max() < 0.05


def test_occlusion_masks_consistent(box_rec, anny_model):
    rec_name = "Box_s01_01"
    rec = ProxRecording.open(box_rec, rec_name)
    gt = load_gt(box_rec / "recordings" / rec_name)
    occ = gt["joint_occluded"]
    feet = [CANONICAL_JOINTS.index(n) for n in ("left_ankle", "right_ankle", "left_foot", "right_foot")]
    head = [CANONICAL_JOINTS.index(n) for n in ("head", "neck", "left_shoulder", "right_shoulder")]
    assert occ[:, feet].all() and not occ[:, head].any()
    assert gt["marker_occluded"][:, SSM2_81.index("LHEE")].all()
    assert not gt["marker_occluded"][:, SSM2_81.index("LFHD")].any()
    # independent check with trimesh's own ray tracer through each marker's pixel
    import trimesh

    scene = box_scene()
    tm = trimesh.Trimesh(scene.mesh.vertices, scene.mesh.faces, process=False)
    intersector = trimesh.ray.ray_triangle.RayMeshIntersector(tm)
    cam = gt["T_world_camera"]
    c, R = cam[:3, 3], cam[:3, :3]
    markers = gt["markers"][0].astype(np.float64)
    z = (markers - c) @ R[:, 2]
    dirs = (markers - c) / np.linalg.norm(markers - c, axis=1, keepdims=True)
    loc, ray, _ = intersector.intersects_location(np.tile(c, (len(markers), 1)), dirs, multiple_hits=False)
    scene_z = np.full(len(markers), np.inf)
    scene_z[ray] = (loc - c) @ R[:, 2]
    expected = scene_z < z - 0.1
    assert np.mean(expected == gt["marker_occluded"][0]) > 0.97
    occluded = gt["marker_occluded"][0]
    assert (scene_z[occluded] < z[occluded] - 0.1 + 1e-3).all()
    # the depth image agrees: the depth pixel of an occluded marker sees the crate, nearer
    depth = rec.read_depth(0)
    cal = rec.calibration
    dview = CameraView(cal.depth, cam @ cal.T_color_depth)
    uv, zd = dview.project(markers[occluded])
    px = np.round(uv).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < cal.depth.width) & (px[:, 1] >= 0) & (px[:, 1] < cal.depth.height)
    d = depth[px[inside, 1], px[inside, 0]]
    assert np.mean((d > 0) & (d < zd[inside] - 0.1)) > 0.9


def test_zero_noise_depth_is_exact_quantised_render(box_rec, anny_model):
    rec_name = "Box_s01_01"
    rec = ProxRecording.open(box_rec, rec_name)
    gt = load_gt(box_rec / "recordings" / rec_name)
    renderer = SceneRenderer(box_scene(), small_calibration(), gt["T_world_camera"], anny_model.faces)
    V = gt_vertices(box_rec / "recordings" / rec_name, frames=slice(0, 2), body_model=anny_model)
    for i in range(2):
        clean = renderer.render(V[i]).depth
        expected = np.round(clean.astype(np.float64) * 8000) / 8000
        np.testing.assert_array_equal(rec.read_depth(i).astype(np.float64), expected.astype(np.float32).astype(np.float64))
    # and without noise the keypoints are the exact projections with confidence 1
    kp = rec.read_keypoints(0).body
    vis = gt["keypoint_in_view"][0]
    np.testing.assert_allclose(kp[vis, :2], gt["keypoints_gt"][0, vis], atol=1e-9)
    assert np.all(kp[vis, 2] == 1.0)


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_deterministic(tmp_path, walk, demo_scene, anny_model):
    kw = dict(calibration=small_calibration(), body_model=anny_model, progress=False)
    a = synthesize_recording(walk, demo_scene, tmp_path / "a", "SynDemo_s01_01", seed=3, **kw)
    b = synthesize_recording(walk, demo_scene, tmp_path / "b", "SynDemo_s01_01", seed=3, io_threads=0, **kw)
    da, db = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert da == db and len(da) > 4 * N_FRAMES
    c = synthesize_recording(walk, demo_scene, tmp_path / "c", "SynDemo_s01_01", seed=4, **kw)
    dc = _digest(tmp_path / "c")
    assert dc != da
    assert a.name == b.name == c.name


def test_bad_inputs(tmp_path, walk, demo_scene, anny_model):
    kw = dict(calibration=small_calibration(), body_model=anny_model, progress=False)
    floating = dataclasses.replace(walk, trans=walk.trans + np.array([0.0, 0.0, 1.0]))
    with pytest.raises(InputError, match="not standing on a floor"):
        synthesize_recording(floating, demo_scene, tmp_path, "SynDemo_s01_01", **kw)
    no_floor = Scene(demo_scene.mesh, [o for o in demo_scene.objects if o.category != "floor"], name="nofloor")
    with pytest.raises(InputError, match="no floor"):
        synthesize_recording(walk, no_floor, tmp_path, "SynDemo_s01_01", **kw)
    empty = Scene(demo_scene.mesh, [], name="empty")
    with pytest.raises(InputError, match="no floor"):
        synthesize_recording(walk, empty, tmp_path, "SynDemo_s01_01", **kw)
    away = look_at(np.array([0.0, -3.2, 1.3]), np.array([0.0, -6.0, 1.3]))  # looks away from the person
    with pytest.raises(InputError, match="cannot see the person"):
        synthesize_recording(
            walk, box_scene(), tmp_path, "Box_s01_01", placement=Placement(0.0, [0, 0, 0]),
            camera=CameraConfig(T_world_camera=away.tolist()), **kw,
        )  # fmt: skip
    with pytest.raises(InputError, match="Scene"):
        synthesize_recording(walk, demo_scene, tmp_path, "nounderscore", **kw)
    with pytest.raises(ConfigError):
        CameraConfig(occlusion="total")  # type: ignore[arg-type]
    # nothing half-written for the refused recordings
    assert not (tmp_path / "recordings").exists()


def test_half_size_colour_and_vertex_occlusion(tmp_path, stand, anny_model, box_rec):
    from lemo_phys.io.gt import vertex_occlusion
    from lemo_phys.synth.render import RenderConfig

    synthesize_recording(
        stand, box_scene(), tmp_path, "Box_s01_01", placement=Placement(0.0, [0.0, 0.0, 0.0]),
        camera=CameraConfig(T_world_camera=BOX_CAMERA.tolist()), noise=NoiseConfig.none(), render=RenderConfig(color_scale=2),
        calibration=small_calibration(), body_model=anny_model, progress=False, vertex_occlusion=True,
    )  # fmt: skip
    half = ProxRecording.open(tmp_path, "Box_s01_01")
    full = ProxRecording.open(box_rec, "Box_s01_01")
    a, b = half.read_mask(0), full.read_mask(0)
    assert a.shape == b.shape
    assert (a & b).sum() / (a | b).sum() > 0.85
    gt = load_gt(tmp_path / "recordings" / "Box_s01_01")
    occ = vertex_occlusion(gt)
    assert occ.shape == (N_FRAMES, anny_model.num_vertices)
    V = gt_vertices(tmp_path / "recordings" / "Box_s01_01", frames=slice(0, 1), body_model=anny_model)[0]
    # the crate hides the lower legs, never the head
    assert occ[0, V[:, 2] < 0.25].mean() > 0.9 and not occ[0, V[:, 2] > 1.3].any()
    with pytest.raises(InputError):
        vertex_occlusion(load_gt(box_rec / "recordings" / "Box_s01_01"))


def test_existing_recording_needs_overwrite(tmp_path, stand, anny_model):
    kw = dict(
        placement=Placement(0.0, [0.0, 0.0, 0.0]), camera=CameraConfig(T_world_camera=BOX_CAMERA.tolist()),
        calibration=small_calibration(), body_model=anny_model, progress=False,
    )  # fmt: skip
    synthesize_recording(stand, box_scene(), tmp_path, "Box_s01_01", **kw)
    with pytest.raises(InputError, match="exists"):
        synthesize_recording(stand, box_scene(), tmp_path, "Box_s01_01", **kw)
    from lemo_phys.io.motion import slice_motion

    synthesize_recording(slice_motion(stand, 0, 3), box_scene(), tmp_path, "Box_s01_01", overwrite=True, **kw)
    assert ProxRecording.open(tmp_path, "Box_s01_01").num_frames == 3  # no stale frames left
