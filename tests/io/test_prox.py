"""Tests for lemo_phys.io.prox: PROX layout writer -> reader round trips, geometry, bad input.

Recordings are made here with :class:`ProxWriter` at small image sizes (colour 192x108,
depth 96x80) so the suite stays fast; one test uses the full Kinect sizes.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from lemo_phys.errors import InputError
from lemo_phys.io.camera import CameraIntrinsics, KinectCalibration, default_kinect_calibration
from lemo_phys.io.keypoints import Keypoints2D
from lemo_phys.io.prox import (
    MAX_DEPTH_M,
    ProxRecording,
    ProxWriter,
    format_frame_name,
    frame_name,
    frame_sort_key,
    parse_frame_name,
    person_point_cloud,
    scene_from_recording,
)

REC = "N3OpenArea_00157_01"
SCENE = "N3OpenArea"
DEPTH_STEP_M = 1.0 / 8000.0

# Box standing on the floor (z-up world), 2.5 m in front of the camera: the "person".
BOX_LO = np.array([0.7, 1.5, 0.0])
BOX_HI = np.array([1.3, 1.9, 1.7])
WALL_Y = 3.5


def _rigid(rvec: list[float], t: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array(rvec, dtype=np.float64))[0]
    T[:3, 3] = t
    return T


def _small_calibration() -> KinectCalibration:
    color = CameraIntrinsics(
        K=np.array([[106.0, 0.0, 95.6], [0.0, 106.0, 53.7], [0.0, 0.0, 1.0]]),
        dist=np.array([0.02, -0.03, 0.0005, -0.0004, 0.0]),
        width=192,
        height=108,
    )
    depth = CameraIntrinsics(
        K=np.array([[68.4, 0.0, 47.6], [0.0, 68.4, 39.8], [0.0, 0.0, 1.0]]),
        dist=np.array([0.09, -0.27, 0.0005, -0.0003, 0.09]),
        width=96,
        height=80,
    )
    return KinectCalibration(color, depth, _rigid([0.002, 0.008, -0.001], [-0.052, 0.0008, 0.0015]))


def _camera_pose(position: tuple[float, float, float] = (0.5, -1.0, 1.4), pitch_deg: float = 15.0) -> np.ndarray:
    """T_world_camera of an OpenCV camera looking along world +y, pitched down."""
    s, c = np.sin(np.radians(pitch_deg)), np.cos(np.radians(pitch_deg))
    x_axis = np.array([1.0, 0.0, 0.0])
    z_axis = np.array([0.0, c, -s])
    y_axis = np.cross(z_axis, x_axis)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_axis, y_axis, z_axis])
    T[:3, 3] = position
    return T


def _rays(cam: CameraIntrinsics) -> np.ndarray:
    """``(H, W, 3)`` per-pixel rays (x, y, 1) in the camera, computed with OpenCV directly."""
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    xy = cv2.undistortPoints(uv, cam.K, cam.dist, criteria=criteria).reshape(cam.height, cam.width, 2)
    return np.concatenate([xy, np.ones((cam.height, cam.width, 1))], axis=2)


def _render(cam: CameraIntrinsics, T_world_cam: np.ndarray, with_background: bool) -> tuple[np.ndarray, np.ndarray]:
    """Analytic z-depth image (0 = no hit) and a box-is-nearest mask for one camera."""
    d_cam = _rays(cam)
    d_world = d_cam @ T_world_cam[:3, :3].T  # ray parameter s = camera z-depth
    origin = T_world_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (BOX_LO - origin) / d_world
        t2 = (BOX_HI - origin) / d_world
        s_enter = np.minimum(t1, t2).max(axis=2)
        s_exit = np.maximum(t1, t2).min(axis=2)
        s_box = np.where((s_exit >= s_enter) & (s_enter > 0), s_enter, np.inf)
        s_floor = np.where(d_world[..., 2] < 0, -origin[2] / d_world[..., 2], np.inf)
        s_wall = np.where(d_world[..., 1] > 0, (WALL_Y - origin[1]) / d_world[..., 1], np.inf)
    s_background = np.minimum(s_floor, s_wall) if with_background else np.full(s_box.shape, np.inf)
    s = np.minimum(s_box, s_background)
    depth = np.where(np.isfinite(s), s, 0.0)
    return depth, s_box < s_background


def _box_distance(p: np.ndarray) -> np.ndarray:
    """Unsigned distance (m) of ``(N, 3)`` points to the box surface."""
    q = np.maximum(BOX_LO - p, p - BOX_HI)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return np.abs(outside + inside)


def _person_keypoints(offset: float = 0.0) -> Keypoints2D:
    kps = Keypoints2D.empty()
    kps.body[:, 0] = 60.0 + offset + np.arange(25)
    kps.body[:, 1] = 20.0 + 2.0 * np.arange(25)
    kps.body[:, 2] = 0.8
    return kps


def _asymmetric_color(calib: KinectCalibration, value: int) -> np.ndarray:
    w, h = calib.color.size
    img = np.zeros((h, w, 3), dtype=np.uint8)
    img[:, : w // 4] = (250, 120, 10)  # left quarter orange
    img[:, w // 4 :, 2] = value
    return img


# ---- frame names -----------------------------------------------------------------------


def test_frame_name_examples() -> None:
    assert frame_name(1) == "s001_frame_00001__00.00.00.033"
    assert frame_name(30) == "s001_frame_00030__00.00.01.000"
    assert frame_name(108000) == "s001_frame_108000__01.00.00.000"
    assert parse_frame_name("s001_frame_00001__00.00.00.029") == (1, 0.029)
    assert parse_frame_name("s001_frame_01234__00.01.02.345") == (1234, 62.345)


@settings(max_examples=200, deadline=None)
@given(index=st.integers(1, 10_000_000), fps=st.floats(1.0, 240.0))
def test_frame_name_parse_round_trip(index: int, fps: float) -> None:
    parsed_index, seconds = parse_frame_name(frame_name(index, fps))
    assert parsed_index == index
    assert abs(seconds - index / fps) <= 0.0005 + 1e-9 * index / fps


@settings(max_examples=200, deadline=None)
@given(index=st.integers(1, 999_999), total_msec=st.integers(0, 200 * 3_600_000), prefix=st.sampled_from(["s001", "s2"]))
def test_parse_format_round_trip(index: int, total_msec: int, prefix: str) -> None:
    name = format_frame_name(index, total_msec / 1000.0, prefix)
    parsed_index, seconds = parse_frame_name(name)
    assert parsed_index == index and round(seconds * 1000) == total_msec
    assert format_frame_name(parsed_index, seconds, prefix) == name


@settings(max_examples=50, deadline=None)
@given(indices=st.lists(st.integers(1, 200_000), min_size=2, max_size=20, unique=True))
def test_frame_names_sort_by_index(indices: list[int]) -> None:
    names = [frame_name(i) for i in indices]
    assert [parse_frame_name(n)[0] for n in sorted(names, key=frame_sort_key)] == sorted(indices)


@pytest.mark.parametrize(
    "name",
    ["frame_00001", "s001_frame_00001__00.00.00.033.jpg", "s001_frame_00001_00.00.00.033", "s001_frame_00000__00.00.00.000",
     "s001_frame_00001__00.61.00.000", "s001_frame_00001__00.00.00.33"],
)  # fmt: skip
def test_bad_frame_names(name: str) -> None:
    with pytest.raises(InputError, match="frame"):
        parse_frame_name(name)


def test_bad_frame_name_arguments() -> None:
    with pytest.raises(InputError, match=">= 1"):
        frame_name(0)
    with pytest.raises(InputError, match="fps"):
        frame_name(1, fps=0.0)
    with pytest.raises(InputError, match="prefix"):
        frame_name(1, prefix="s_1")


def test_scene_from_recording() -> None:
    assert scene_from_recording("N3OpenArea_00157_01") == "N3OpenArea"
    assert scene_from_recording("vicon_03301_01") == "vicon"
    with pytest.raises(InputError, match="Scene"):
        scene_from_recording("N3OpenArea")


# ---- scene recording (geometry) ---------------------------------------------------------------


@pytest.fixture(scope="module")
def scene_recording(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A 3-frame recording of a box in a room, rendered analytically, written with ProxWriter."""
    root = tmp_path_factory.mktemp("prox")
    calib = _small_calibration()
    T_world_camera = _camera_pose()
    T_world_depth = T_world_camera @ calib.T_color_depth
    depth_full, _ = _render(calib.depth, T_world_depth, with_background=True)
    depth_box, _ = _render(calib.depth, T_world_depth, with_background=False)
    _, color_box_mask = _render(calib.color, T_world_camera, with_background=True)
    eroded = cv2.erode(color_box_mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    frames = [
        (depth_box, np.ones_like(color_box_mask)),  # 0: box only, everything "person"
        (depth_full, eroded),                        # 1: full room, eroded box silhouette
        (depth_full, np.zeros_like(color_box_mask) | (np.arange(192)[None, :] < 96)),  # 2: left half
    ]  # fmt: skip
    writer = ProxWriter(root, REC, calib, T_world_camera, SCENE)
    for i, (depth, mask) in enumerate(frames):
        writer.write_frame(i, _asymmetric_color(calib, 40 * i), depth, mask, _person_keypoints(i))
    return {"root": root, "calib": calib, "T_world_camera": T_world_camera, "T_world_depth": T_world_depth,
            "frames": frames}  # fmt: skip


def test_round_trip_of_metadata(scene_recording: dict) -> None:
    rec = ProxRecording.open(scene_recording["root"], REC, check_images=True)
    assert rec.num_frames == 3 and len(rec) == 3
    assert rec.frames == tuple(frame_name(i) for i in (1, 2, 3))
    assert rec.valid.all() and rec.problems == {}
    assert rec.scene_name == SCENE and rec.fps == 30.0
    assert rec.calibration.isclose(scene_recording["calib"], atol=1e-12)
    np.testing.assert_allclose(rec.T_world_camera, scene_recording["T_world_camera"], atol=1e-15)
    np.testing.assert_array_equal(rec.frame_numbers, [1, 2, 3])
    np.testing.assert_allclose(rec.timestamps, [0.033, 0.067, 0.1])


def test_round_trip_of_images_and_keypoints(scene_recording: dict) -> None:
    rec = ProxRecording.open(scene_recording["root"], REC)
    calib = scene_recording["calib"]
    for i, (depth, mask) in enumerate(scene_recording["frames"]):
        depth_read = rec.read_depth(i)
        assert depth_read.dtype == np.float32 and depth_read.shape == (80, 96)
        assert np.abs(depth_read - depth).max() <= DEPTH_STEP_M / 2 + 1e-6
        assert np.array_equal(depth_read == 0, depth == 0)
        np.testing.assert_array_equal(rec.read_mask(i), mask)
        color = rec.read_color(i)
        assert color.dtype == np.uint8 and color.shape == (108, 192, 3)
        assert np.abs(color.astype(int) - _asymmetric_color(calib, 40 * i)).mean() < 2.0
        assert rec.read_keypoints(i).isclose(_person_keypoints(i))
    body = rec.load_all_keypoints()
    assert body.shape == (3, 25, 3)
    np.testing.assert_allclose(body[2], _person_keypoints(2).body)
    assert rec.load_all_hand_keypoints().shape == (3, 2, 21, 3)
    assert rec.load_all_face_keypoints().shape == (3, 70, 3)


def test_files_on_disk_are_mirrored(scene_recording: dict) -> None:
    root, calib = scene_recording["root"], scene_recording["calib"]
    rec = ProxRecording.open(root, REC)
    depth, mask = scene_recording["frames"][2]
    raw_depth = cv2.imread(str(rec.files[2].depth), cv2.IMREAD_UNCHANGED)
    assert raw_depth.dtype == np.uint16
    np.testing.assert_array_equal(raw_depth, np.round(depth * 8000).astype(np.uint16)[:, ::-1])
    raw_mask = cv2.imread(str(rec.files[2].mask), cv2.IMREAD_GRAYSCALE)
    assert set(np.unique(raw_mask).tolist()) == {0, 255}
    np.testing.assert_array_equal(raw_mask == 0, mask[:, ::-1])  # person = 0, mirrored
    raw_bgr = cv2.imread(str(rec.files[2].color))
    w = calib.color.width
    assert raw_bgr[:, -w // 4 + 2 :, 2].mean() > 240 and raw_bgr[:, : w // 4 - 2, 2].mean() < 5  # orange on the right
    assert rec.read_color(2)[:, : w // 4 - 2, 0].mean() > 240  # and back on the left after reading
    keypoint_json = json.loads(rec.files[2].keypoints.read_text())
    np.testing.assert_allclose(keypoint_json["people"][0]["pose_keypoints_2d"][0], 62.0)  # not mirrored


def test_point_cloud_in_world_matches_the_rendered_points(scene_recording: dict) -> None:
    rec = ProxRecording.open(scene_recording["root"], REC)
    depth_box, _ = scene_recording["frames"][0]
    T_world_depth = scene_recording["T_world_depth"]
    rays = _rays(scene_recording["calib"].depth)
    hit = depth_box > 0
    p_known_in_world = (rays[hit] * depth_box[hit][:, None]) @ T_world_depth[:3, :3].T + T_world_depth[:3, 3]
    assert hit.sum() > 300

    p_point_in_world = rec.point_cloud(0, frame="world")
    assert p_point_in_world.shape == p_known_in_world.shape  # every box pixel, nothing else
    distance, index = cKDTree(p_known_in_world).query(p_point_in_world)
    assert distance.max() < 1.5 * DEPTH_STEP_M  # the quantisation of depth, along the ray
    assert len(np.unique(index)) == len(index)
    assert _box_distance(p_point_in_world).max() < 5e-4

    p_point_in_camera = rec.point_cloud(0)  # default: colour-camera frame
    assert p_point_in_camera[:, 2].min() > 0.01
    back = p_point_in_camera @ rec.T_world_camera[:3, :3].T + rec.T_world_camera[:3, 3]
    np.testing.assert_allclose(back, p_point_in_world, atol=1e-12)


def test_point_cloud_keeps_only_person_pixels(scene_recording: dict) -> None:
    rec = ProxRecording.open(scene_recording["root"], REC)
    p_box = rec.point_cloud(1, frame="world")  # room behind the box, eroded box mask
    n_box_pixels = int((scene_recording["frames"][0][0] > 0).sum())
    assert 0.3 * n_box_pixels < len(p_box) < n_box_pixels
    assert _box_distance(p_box).max() < 5e-4  # no floor or wall point leaks in

    p_left = rec.point_cloud(2)  # left half of the colour image is "person"
    assert len(p_left) > 500
    calib = rec.calibration
    uv = cv2.projectPoints(p_left, np.zeros(3), np.zeros(3), calib.color.K, calib.color.dist)[0].reshape(-1, 2)
    assert np.round(uv[:, 0]).max() <= 95


def test_point_cloud_function_validates_shapes(scene_recording: dict) -> None:
    calib = scene_recording["calib"]
    with pytest.raises(ValueError, match="depth"):
        person_point_cloud(np.zeros((10, 10)), np.zeros((108, 192), bool), calib)
    with pytest.raises(ValueError, match="mask"):
        person_point_cloud(np.zeros((80, 96)), np.zeros((108, 192), np.uint8), calib)
    rec = ProxRecording.open(scene_recording["root"], REC)
    with pytest.raises(InputError, match="'camera' or 'world'"):
        rec.point_cloud(0, frame="depth")  # type: ignore[arg-type]
    with pytest.raises(IndexError):
        rec.read_depth(3)


# ---- Kinect sizes and genuine-style files -----------------------------------------------------


def test_full_kinect_sizes_with_genuine_style_calibration(tmp_path: Path) -> None:
    calib = default_kinect_calibration()
    writer = ProxWriter(tmp_path, REC, calib, np.eye(4), SCENE)
    color = np.zeros((1080, 1920, 3), dtype=np.uint8)
    color[:, :100] = 200
    depth = np.full((424, 512), 2.0)
    mask = np.zeros((1080, 1920), dtype=bool)
    mask[300:800, 800:1100] = True
    writer.write_frame(0, color, depth, mask, _person_keypoints())
    for name in ("Color.json", "IR.json"):  # genuine PROX files have no size keys
        path = tmp_path / "calibration" / name
        data = json.loads(path.read_text())
        del data["width"], data["height"]
        path.write_text(json.dumps(data))
    for extra in ("Infrared", "Skeleton", "BodyIndex"):  # present in PROX, not needed
        (tmp_path / "recordings" / REC / extra).mkdir()
    rec = ProxRecording.open(tmp_path, REC, check_images=True)
    assert rec.valid.all()
    assert rec.read_color(0).shape == (1080, 1920, 3) and rec.read_color(0)[:, :100].mean() > 190
    assert rec.read_depth(0).shape == (424, 512) and rec.read_mask(0).shape == (1080, 1920)
    cloud = rec.point_cloud(0)
    assert len(cloud) > 100 and np.allclose(cloud[:, 2], 2.0, atol=1e-3)


# ---- bad frames are flagged, never shifted --------------------------------------------------


def _simple_recording(root: Path, n: int = 5, calib: KinectCalibration | None = None) -> ProxWriter:
    """Frames whose depth is 1 + 0.1 i metres everywhere, so a shift would show."""
    calib = calib or _small_calibration()
    writer = ProxWriter(root, REC, calib, _camera_pose(), SCENE)
    w, h = calib.color.size
    for i in range(n):
        mask = np.zeros((h, w), dtype=bool)
        mask[20:80, 60:120] = True
        depth = np.full((calib.depth.height, calib.depth.width), 1.0 + 0.1 * i)
        writer.write_frame(i, _asymmetric_color(calib, 10 * i), depth, mask, _person_keypoints(i))
    return writer


def _color(root: Path, i: int) -> Path:
    return root / "recordings" / REC / "Color" / f"{frame_name(i + 1)}.jpg"


def _depth(root: Path, i: int) -> Path:
    return root / "recordings" / REC / "Depth" / f"{frame_name(i + 1)}.png"


def _mask(root: Path, i: int) -> Path:
    return root / "recordings" / REC / "BodyIndexColor" / f"{frame_name(i + 1)}.png"


def _keyp(root: Path, i: int) -> Path:
    return root / "keypoints" / REC / f"{frame_name(i + 1)}_keypoints.json"


def test_missing_depth_frame_is_flagged_not_shifted(tmp_path: Path) -> None:
    _simple_recording(tmp_path)
    _depth(tmp_path, 2).unlink()
    rec = ProxRecording.open(tmp_path, REC)
    assert rec.num_frames == 5
    np.testing.assert_array_equal(rec.valid, [True, True, False, True, True])
    np.testing.assert_array_equal(rec.valid_indices, [0, 1, 3, 4])
    assert list(rec.problems) == [frame_name(3)]
    assert str(_depth(tmp_path, 2)) in rec.problems[frame_name(3)]
    for i in (0, 1, 3, 4):
        assert rec.frames[i] == frame_name(i + 1)
        assert rec.read_depth(i)[0, 0] == pytest.approx(1.0 + 0.1 * i, abs=1e-4)
    with pytest.raises(InputError, match="missing depth file") as info:
        rec.read_depth(2)
    assert str(_depth(tmp_path, 2)) in str(info.value)
    assert rec.read_color(2).shape == (108, 192, 3)  # the other parts of frame 2 still read


def test_missing_and_extra_files_across_folders(tmp_path: Path) -> None:
    writer = _simple_recording(tmp_path, n=4)
    _color(tmp_path, 1).unlink()
    _keyp(tmp_path, 3).unlink()
    writer.write_frame(6, keypoints=_person_keypoints())  # keypoints only: no images at all
    rec = ProxRecording.open(tmp_path, REC)
    assert rec.frames == tuple(frame_name(i) for i in (1, 2, 3, 4, 7))
    problems = rec.problems
    assert set(problems) == {frame_name(2), frame_name(4), frame_name(7)}
    assert f"missing colour file {_color(tmp_path, 1)}" in problems[frame_name(2)]
    assert f"missing keypoint file {_keyp(tmp_path, 3)}" in problems[frame_name(4)]
    assert str(_depth(tmp_path, 6)) in problems[frame_name(7)] and str(_color(tmp_path, 6)) in problems[frame_name(7)]
    assert rec.missing_frame_numbers == [5, 6]
    assert rec.load_all_keypoints()[3].sum() == 0.0  # no file -> zeros, flagged
    with pytest.raises(InputError, match="missing keypoint file"):
        rec.read_keypoints(3)


def test_frame_without_a_person_is_flagged(tmp_path: Path) -> None:
    writer = _simple_recording(tmp_path, n=4)
    writer.write_frame(1, keypoints=[])  # OpenPose found nobody
    calib = writer.calibration
    writer.write_frame(2, mask=np.zeros((calib.color.height, calib.color.width), dtype=bool))  # empty mask
    rec = ProxRecording.open(tmp_path, REC)
    assert f"no person in keypoint file {_keyp(tmp_path, 1)}" in rec.problems[frame_name(2)]
    assert not rec.read_keypoints(1).has_person()
    assert frame_name(3) not in rec.problems  # masks are only decoded on demand ...
    assert "no person in mask" in (rec.check_frame(2) or "")  # ... like this
    assert str(_mask(tmp_path, 2)) in rec.problems[frame_name(3)]
    assert rec.point_cloud(2).shape == (0, 3)
    rec_checked = ProxRecording.open(tmp_path, REC, check_images=True)
    np.testing.assert_array_equal(rec_checked.valid, [True, False, False, True])


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_corrupt_colour_image_is_flagged_and_named(tmp_path: Path, damage: str) -> None:
    _simple_recording(tmp_path, n=3)
    path = _color(tmp_path, 1)
    data = path.read_bytes()
    path.write_bytes({"garbage": b"not a jpeg at all" * 10, "truncated": data[: len(data) // 2], "empty": b""}[damage])
    rec = ProxRecording.open(tmp_path, REC, check_images=True)
    np.testing.assert_array_equal(rec.valid, [True, False, True])
    assert str(path) in rec.problems[frame_name(2)] and "corrupt" in rec.problems[frame_name(2)]
    with pytest.raises(InputError, match="corrupt colour image") as info:
        rec.read_color(1)
    assert str(path) in str(info.value)


def test_corrupt_or_wrong_depth_and_mask_images(tmp_path: Path) -> None:
    _simple_recording(tmp_path, n=3)
    cv2.imwrite(str(_depth(tmp_path, 0)), np.zeros((80, 96), np.uint8))  # 8-bit depth
    cv2.imwrite(str(_depth(tmp_path, 1)), np.zeros((40, 48), np.uint16))  # wrong size
    _mask(tmp_path, 2).write_bytes(_mask(tmp_path, 2).read_bytes()[:50])  # truncated PNG
    rec = ProxRecording.open(tmp_path, REC, check_images=True)
    assert not rec.valid.any()
    assert "16-bit" in rec.problems[frame_name(1)] and str(_depth(tmp_path, 0)) in rec.problems[frame_name(1)]
    assert "48x40, expected 96x80" in rec.problems[frame_name(2)]
    assert "corrupt person mask" in rec.problems[frame_name(3)]


def test_malformed_keypoint_file_is_flagged_and_named(tmp_path: Path) -> None:
    _simple_recording(tmp_path, n=3)
    _keyp(tmp_path, 0).write_text('{"people": [{"pose_keypoints_2d": [1, 2]}]}')
    _keyp(tmp_path, 2).write_text("{oops")
    rec = ProxRecording.open(tmp_path, REC)
    np.testing.assert_array_equal(rec.valid, [False, True, False])
    assert "pose_keypoints_2d" in rec.problems[frame_name(1)] and str(_keyp(tmp_path, 0)) in rec.problems[frame_name(1)]
    assert "malformed JSON" in rec.problems[frame_name(3)]
    with pytest.raises(InputError, match="malformed JSON"):
        rec.read_keypoints(2)


def test_duplicate_frame_numbers_and_stray_files(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    writer = _simple_recording(tmp_path, n=2)
    writer.write_frame(1, depth_m=np.full((80, 96), 2.0), seconds=0.070)  # frame 2 again, other time
    (tmp_path / "recordings" / REC / "Color" / "Thumbs.db").write_bytes(b"x")
    (tmp_path / "recordings" / REC / "Color" / ".DS_Store").write_bytes(b"x")
    with caplog.at_level(logging.WARNING):
        rec = ProxRecording.open(tmp_path, REC)
    assert "Thumbs.db" in caplog.text and ".DS_Store" not in caplog.text
    assert rec.num_frames == 3
    assert rec.frames[1] == frame_name(2) and rec.frames[2] == "s001_frame_00002__00.00.00.070"
    assert "appears under several names" in rec.problems[frame_name(2)]
    assert not rec.valid[1:].any()


def test_missing_mask_folder_is_allowed_but_masks_are_unavailable(tmp_path: Path) -> None:
    _simple_recording(tmp_path, n=2)
    shutil.rmtree(tmp_path / "recordings" / REC / "BodyIndexColor")
    rec = ProxRecording.open(tmp_path, REC)
    assert rec.valid.all() and not rec.has_masks
    with pytest.raises(InputError, match="BodyIndexColor"):
        rec.read_mask(0)
    with pytest.raises(InputError, match="BodyIndexColor"):
        rec.point_cloud(0)


# ---- problems that make the whole recording unusable ---------------------------------------


def test_missing_cam2world_names_the_file(tmp_path: Path) -> None:
    _simple_recording(tmp_path, n=1)
    path = tmp_path / "cam2world" / f"{SCENE}.json"
    path.unlink()
    with pytest.raises(InputError, match="not found") as info:
        ProxRecording.open(tmp_path, REC)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], "4x4"),
        ([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "rotation"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]], "bottom row"),
        ("[[1, 0], ", "malformed JSON"),
    ],
)
def test_bad_cam2world(tmp_path: Path, content: object, match: str) -> None:
    _simple_recording(tmp_path, n=1)
    path = tmp_path / "cam2world" / f"{SCENE}.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(InputError, match=match) as info:
        ProxRecording.open(tmp_path, REC)
    assert str(path) in str(info.value)


def test_calibration_with_wrong_shapes_names_the_file(tmp_path: Path) -> None:
    _simple_recording(tmp_path, n=1)
    path = tmp_path / "calibration" / "IR.json"
    data = json.loads(path.read_text())
    data["camera_mtx"] = [[365.0, 0.0, 256.0], [0.0, 365.0, 212.0]]
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="camera_mtx") as info:
        ProxRecording.open(tmp_path, REC)
    assert str(path) in str(info.value)
    (tmp_path / "calibration" / "Color.json").unlink()
    with pytest.raises(InputError, match=r"Color\.json: file not found"):
        ProxRecording.open(tmp_path, REC)


def test_missing_folders(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="dataset folder not found"):
        ProxRecording.open(tmp_path / "nope", REC)
    _simple_recording(tmp_path, n=1)
    with pytest.raises(InputError, match=r"recording folder not found \(available: N3OpenArea_00157_01\)"):
        ProxRecording.open(tmp_path, "N3OpenArea_00157_02")
    shutil.rmtree(tmp_path / "keypoints" / REC)
    with pytest.raises(InputError, match="keypoint folder not found"):
        ProxRecording.open(tmp_path, REC)
    shutil.rmtree(tmp_path / "recordings" / REC / "Color")
    with pytest.raises(InputError, match="Color: colour folder not found"):
        ProxRecording.open(tmp_path, REC)


def test_recording_without_frames(tmp_path: Path) -> None:
    _simple_recording(tmp_path, n=0)
    for folder in ("Color", "Depth"):
        (tmp_path / "recordings" / REC / folder).mkdir(parents=True)
    (tmp_path / "keypoints" / REC).mkdir(parents=True)
    with pytest.raises(InputError, match="no frames found"):
        ProxRecording.open(tmp_path, REC)


# ---- writer --------------------------------------------------------------------------------


def test_writer_rejects_bad_frames(tmp_path: Path) -> None:
    writer = ProxWriter(tmp_path, REC, _small_calibration(), np.eye(4), SCENE)
    good_depth = np.ones((80, 96))
    with pytest.raises(ValueError, match="NaN"):
        writer.write_frame(0, depth_m=np.where(good_depth > 0, np.nan, 0.0))
    with pytest.raises(ValueError, match="values must lie"):
        writer.write_frame(0, depth_m=good_depth * (MAX_DEPTH_M + 0.01))
    with pytest.raises(ValueError, match="expected shape"):
        writer.write_frame(0, depth_m=np.ones((424, 512)))
    with pytest.raises(ValueError, match="bool"):
        writer.write_frame(0, mask=np.ones((108, 192), dtype=np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        writer.write_frame(0, color=np.zeros((108, 192, 3), dtype=np.float32))
    with pytest.raises(InputError, match=">= 0"):
        writer.write_frame(-1, depth_m=good_depth)
    assert not (tmp_path / "recordings").exists() or not any((tmp_path / "recordings").rglob("*.png"))


def test_writer_checks_scene_and_shared_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="scene name"):
        ProxWriter(tmp_path, REC, _small_calibration(), np.eye(4), "BasementSittingBooth")
    ProxWriter(tmp_path, REC, _small_calibration(), np.eye(4), SCENE)
    ProxWriter(tmp_path, "N3OpenArea_00157_02", _small_calibration(), np.eye(4), SCENE)  # same files: fine
    with pytest.raises(InputError, match="different calibration"):
        ProxWriter(tmp_path, REC, default_kinect_calibration(), np.eye(4), SCENE)
    with pytest.raises(InputError, match="different T_world_camera"):
        ProxWriter(tmp_path, REC, _small_calibration(), _camera_pose(), SCENE)
    ProxWriter(tmp_path, REC, default_kinect_calibration(), _camera_pose(), SCENE, overwrite=True)
    assert KinectCalibration.from_prox_dir(tmp_path / "calibration").isclose(default_kinect_calibration())


def test_scene_mesh_and_sdf(tmp_path: Path) -> None:
    writer = _simple_recording(tmp_path, n=1)
    rec = ProxRecording.open(tmp_path, REC)
    with pytest.raises(InputError, match=r"N3OpenArea\.ply: scene mesh not found"):
        _ = rec.scene_mesh_path
    with pytest.raises(ValueError, match="SDF"):
        _ = rec.sdf_dir
    ply = b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n"
    writer.write_scene(ply)
    assert rec.scene_mesh_path.read_bytes() == ply
    source = tmp_path / "source.ply"
    source.write_bytes(ply)
    writer.write_scene(source)
    with pytest.raises(ValueError, match="PLY"):
        writer.write_scene(b"solid stl")
    writer.write_sdf(np.zeros((4, 4, 4)), [-1.0, -1.0, -1.0], [1.0, 1.0, 2.0])
    assert rec.sdf_dir == tmp_path / "sdf"
    meta = json.loads((tmp_path / "sdf" / f"{SCENE}.json").read_text())
    assert meta == {"min": [-1.0, -1.0, -1.0], "max": [1.0, 1.0, 2.0], "dim": 4}
    assert np.load(tmp_path / "sdf" / f"{SCENE}_sdf.npy").shape == (4, 4, 4)
    assert not list(tmp_path.rglob(".tmp-*"))  # atomic writes leave no temporaries


# ---- frame rate from the frame names --------------------------------------------------------


def test_rate_from_frame_names_known_answers():
    from lemo_phys.io.prox import format_frame_name, rate_from_frame_names

    assert rate_from_frame_names([frame_name(i, 30.0) for i in range(1, 80)]) == 30.0
    assert rate_from_frame_names([frame_name(i, 15.0) for i in range(1, 40)]) == 15.0
    assert rate_from_frame_names([frame_name(i, 12.5) for i in range(1, 40)]) == 12.5  # no nominal rate near
    # Kinect-style jittered times (ms precision, +-4 ms) and a dropped frame: still 30
    rng = np.random.default_rng(0)
    idx = [i for i in range(1, 120) if i != 50]
    jittered = [format_frame_name(i, max(0.0, i / 30.0 + rng.uniform(-0.004, 0.004))) for i in idx]
    assert rate_from_frame_names(jittered) == 30.0
    assert rate_from_frame_names([frame_name(i, 29.97) for i in range(1, 300)]) == 30.0  # snaps (2 %)
    assert rate_from_frame_names([frame_name(1), frame_name(2)]) is None  # too few
    assert rate_from_frame_names([format_frame_name(i, 1.0) for i in (1, 2, 3)]) is None  # times do not increase


def test_open_takes_the_rate_from_the_names(tmp_path):
    calib = _small_calibration()
    writer = ProxWriter(tmp_path, REC, calib, _camera_pose(), SCENE, fps=15.0)
    w, h = calib.color.size
    for i in range(6):
        mask = np.zeros((h, w), dtype=bool)
        mask[20:80, 60:120] = True
        writer.write_frame(i, _asymmetric_color(calib, 10 * i), np.full((calib.depth.height, calib.depth.width), 1.5), mask, _person_keypoints(i))
    assert ProxRecording.open(tmp_path, REC).fps == 15.0
    assert ProxRecording.open(tmp_path, REC, fps=30.0).fps == 30.0  # an explicit rate wins
    with pytest.raises(InputError):
        ProxRecording.open(tmp_path, REC, fps=-1.0)
