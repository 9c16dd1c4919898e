"""Camera-to-scan registration on depth rendered from a known ``T_world_camera``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lemo_phys.errors import ConfigError, InputError
from lemo_phys.io.camera import KinectCalibration, default_kinect_calibration
from lemo_phys.io.prox import read_cam2world
from lemo_phys.prepare.masks import scene_depth_image
from lemo_phys.prepare.registration import (
    RegistrationConfig,
    RegistrationError,
    ScanSurface,
    background_depth,
    depth_cloud,
    fit_floor,
    pose_error,
    register_cloud,
    register_depth,
)
from lemo_phys.scene import open_scene
from lemo_phys.scene.mesh import concatenate
from lemo_phys.scene.raycast import MeshRaycaster
from lemo_phys.synth.camera_rig import look_at
from lemo_phys.synth.testing import _box_mesh, small_calibration

DEMO_ROOM = Path(__file__).resolve().parents[2] / "lemo_phys" / "data" / "scenes" / "demo_room.ply"

#: two cameras in the demo room, 1.5 m high, looking at opposite sides (yaws ~135 degrees apart)
EYE_A, TARGET_A = np.array([-1.4, -1.0, 1.5]), np.array([0.6, 1.5, 0.8])
EYE_B, TARGET_B = np.array([1.9, 3.6, 1.45]), np.array([0.3, -1.0, 0.7])


@pytest.fixture(scope="module")
def room():
    scene = open_scene(DEMO_ROOM)
    return scene, ScanSurface(scene.mesh.vertices, scene.mesh.faces)


def _frames(scene, calibration: KinectCalibration, T: np.ndarray, n: int = 8, noise_m: float = 0.002, person: bool = True):
    """``n`` noisy depth frames of the scene with a 'person' box walking across the view."""
    rng = np.random.default_rng(0)
    frames = []
    eye, forward = T[:3, 3], T[:3, 2]
    for i in range(n):
        mesh = scene.mesh
        if person:
            centre = eye + 2.5 * forward + (i / max(1, n - 1) - 0.5) * 1.5 * T[:3, 0]
            lo, hi = centre - [0.2, 0.15, 0], centre + [0.2, 0.15, 0]
            lo[2], hi[2] = 0.0, 1.7
            mesh = concatenate([scene.mesh, _box_mesh(lo, hi, "person")])
        z = scene_depth_image(MeshRaycaster(mesh.vertices, mesh.faces), calibration, T)
        z = np.where(np.isfinite(z) & (z < 8.0), z + noise_m * rng.standard_normal(z.shape), 0.0)
        frames.append(z.astype(np.float32))
    return frames


def test_demo_room_recovered_within_2cm_1deg(room):
    scene, scan = room
    cal = default_kinect_calibration()
    T_true = look_at(EYE_A, TARGET_A)
    frames = _frames(scene, cal, T_true)
    reg = register_depth(lambda i: frames[i], len(frames), cal, scene.mesh.vertices, scene.mesh.faces)
    t_m, r_deg = pose_error(reg.T_world_camera, T_true)
    assert t_m < 0.02 and r_deg < 1.0, (t_m, r_deg)
    assert reg.residual_m < 0.01 and reg.inlier_fraction > 0.9
    assert abs(reg.camera_height_m - 1.5) < 0.02
    json.dumps(reg.to_json())


def test_far_yaw_needs_the_yaw_search(room):
    scene, scan = room
    cal = default_kinect_calibration()
    T_true = look_at(EYE_B, TARGET_B)  # looking along -y: the levelled frame's yaw 0 is far off
    frames = _frames(scene, cal, T_true)
    cloud = depth_cloud(background_depth(lambda i: frames[i], len(frames)), cal)
    reg = register_cloud(cloud, scan)
    t_m, r_deg = pose_error(reg.T_world_camera, T_true)
    assert t_m < 0.02 and r_deg < 1.0, (t_m, r_deg)
    # one yaw hypothesis (the camera's own forward as world +x) and a single refinement: it must not find it
    one = RegistrationConfig(n_yaws=1, n_refine=1)
    try:
        wrong = register_cloud(cloud, scan, one)
    except RegistrationError:
        return
    t_m, r_deg = pose_error(wrong.T_world_camera, T_true)
    assert t_m > 0.1 or r_deg > 5.0


def test_background_drops_the_moving_person(room):
    scene, _ = room
    cal = small_calibration(color_div=5, depth_div=2)
    T = look_at(EYE_A, TARGET_A)
    frames = _frames(scene, cal, T, n=9, noise_m=0.0)
    empty = _frames(scene, cal, T, n=1, noise_m=0.0, person=False)[0]
    bg = background_depth(lambda i: frames[i], len(frames))
    both = (bg > 0) & (empty > 0)
    assert both.sum() > 0.9 * (empty > 0).sum()  # all but the pixels the person covers most of the time
    assert np.abs(bg[both] - empty[both]).max() < 1e-3  # the person is gone where the median has depth
    n_up, height_m, inliers = fit_floor(depth_cloud(bg, cal))
    assert abs(height_m - EYE_A[2]) < 0.01
    up_camera = T[:3, :3].T @ [0.0, 0.0, 1.0]
    assert np.degrees(np.arccos(np.clip(n_up @ up_camera, -1, 1))) < 0.5


def _clutter(T: np.ndarray, boxes: list[tuple[float, float, float, float, float]]):
    """Boxes standing on the floor in front of the camera ``T`` (not in the scan): each
    ``(ahead_m, right_m, size_x_m, size_y_m, height_m)`` from the camera's floor position."""
    eye, fwd, right = T[:3, 3], T[:3, 2].copy(), T[:3, 0].copy()
    fwd[2] = right[2] = 0.0
    fwd, right = fwd / np.linalg.norm(fwd), right / np.linalg.norm(right)
    meshes = []
    for ahead_m, right_m, sx, sy, h in boxes:
        c = eye + ahead_m * fwd + right_m * right
        meshes.append(_box_mesh(np.array([c[0] - sx / 2, c[1] - sy / 2, 0.0]), np.array([c[0] + sx / 2, c[1] + sy / 2, h]), "clutter"))
    return meshes


#: two boxes and a chair (seat + back) that the scan does not hold: ~14 % of the depth pixels
CLUTTER = [(1.8, 1.0, 0.5, 0.5, 0.6), (3.3, -1.1, 0.6, 0.4, 0.9), (2.2, -0.9, 0.45, 0.45, 0.45), (2.45, -0.9, 0.45, 0.05, 0.95)]


def test_clutter_missing_from_the_scan(room):
    """Objects in the capture that the scan lacks are outliers the registration absorbs (within
    2 cm / 1 deg, the clutter counted out of the inliers); clutter hiding the room (a screen
    across the view) stops it with a RegistrationError instead of a wrong camera."""
    from types import SimpleNamespace

    scene, _ = room
    cal = small_calibration(color_div=5, depth_div=2)  # 256x212 depth: the background is voxelised at 4 cm anyway
    T_true = look_at(EYE_B, TARGET_B)
    cluttered = SimpleNamespace(mesh=concatenate([scene.mesh, *_clutter(T_true, CLUTTER)]))
    frames = _frames(cluttered, cal, T_true, n=4)
    reg = register_depth(lambda i: frames[i], len(frames), cal, scene.mesh.vertices, scene.mesh.faces)
    t_m, r_deg = pose_error(reg.T_world_camera, T_true)
    assert t_m < 0.02 and r_deg < 1.0, (t_m, r_deg)
    assert 0.5 < reg.inlier_fraction < 0.95, reg.inlier_fraction  # the clutter is not matched to the scan
    T_a = look_at(EYE_A, TARGET_A)
    screen = SimpleNamespace(mesh=concatenate([scene.mesh, *_clutter(T_a, [(1.2, 0.0, 2.5, 0.3, 2.2)])]))
    frames = _frames(screen, cal, T_a, n=3)
    with pytest.raises(RegistrationError, match="did not converge"):
        register_depth(lambda i: frames[i], 3, cal, scene.mesh.vertices, scene.mesh.faces)


def test_wrong_scan_raises(room):
    from lemo_phys.scene.primitives import make_room

    scene, _ = room
    cal = default_kinect_calibration()
    frames = _frames(scene, cal, look_at(EYE_A, TARGET_A), n=3)
    other = make_room(seed=3)
    with pytest.raises(RegistrationError, match="did not converge"):
        register_depth(lambda i: frames[i], 3, cal, other.mesh.vertices, other.mesh.faces)


def test_too_few_points_raises(room):
    scene, _ = room
    cal = default_kinect_calibration()
    frames = _frames(scene, cal, look_at(EYE_A, TARGET_A), n=3)
    sparse = [np.where(np.arange(f.size).reshape(f.shape) % 997 == 0, f, 0.0).astype(np.float32) for f in frames]
    with pytest.raises(RegistrationError, match="background depth points") as info:
        register_depth(lambda i: sparse[i], 3, cal, scene.mesh.vertices, scene.mesh.faces)
    assert isinstance(info.value, InputError)


def test_prepare_registers_when_cam2world_is_missing(tmp_path, room):
    from lemo_phys.prepare.pipeline import PrepareConfig, prepare_recording
    from tests.prepare.helpers import write_plain

    scene, _ = room
    cal = small_calibration(color_div=5, depth_div=1)  # full-size depth, small colour images
    T_true = look_at(EYE_A, TARGET_A)
    depth = _frames(scene, cal, T_true, n=1, noise_m=0.0, person=False)[0]
    raw = write_plain(tmp_path / "raw", cal, depth, n=2)
    scan = tmp_path / "room.ply"
    scene.save(scan)
    res = prepare_recording(raw, scan, tmp_path / "out", "Room_00001_01", config=PrepareConfig(steps=("masks",)), progress=False)
    assert res.registration is not None and res.step_s["registration"] > 0
    written = read_cam2world(tmp_path / "out" / "cam2world" / "Room.json")
    t_m, r_deg = pose_error(written, T_true)
    assert t_m < 0.02 and r_deg < 1.0, (t_m, r_deg)
    report = json.loads((res.rec_dir / "registration.json").read_text())
    assert report["residual_m"] < 0.01 and np.allclose(report["T_world_camera"], written)


def test_config_checked():
    with pytest.raises(ConfigError):
        RegistrationConfig(n_yaws=0)
    with pytest.raises(ConfigError):
        RegistrationConfig(max_residual_m=-1.0)
    with pytest.raises(ConfigError):
        RegistrationConfig(icp_gate_m=0.01, icp_final_gate_m=0.05)


def _square_room():
    """An empty 4 m x 4 m room, 2.5 m high: the same from every quarter turn about its centre."""
    boxes = [_box_mesh([-2.0, -2.0, -0.1], [2.0, 2.0, 0.0], "floor")]
    for k, (lo, hi) in enumerate((([-2.1, -2.0, 0.0], [-2.0, 2.0, 2.5]), ([2.0, -2.0, 0.0], [2.1, 2.0, 2.5]),
                                  ([-2.0, -2.1, 0.0], [2.0, -2.0, 2.5]), ([-2.0, 2.0, 0.0], [2.0, 2.1, 2.5]))):  # fmt: skip
        boxes.append(_box_mesh(lo, hi, f"wall{k}"))
    return concatenate(boxes)


def test_ambiguous_view_raises_unless_allowed():
    """A camera in the middle of a square room sees the same walls after a quarter turn: a clear
    error (not a pose that may be 90 degrees off), or with ``allow_ambiguous`` a pose and a warning."""
    mesh = _square_room()
    cal = default_kinect_calibration()
    T_true = look_at(np.array([0.0, 0.0, 1.5]), np.array([1.5, 1.5, 0.6]))
    z = scene_depth_image(MeshRaycaster(mesh.vertices, mesh.faces), cal, T_true)
    frames = [np.where(np.isfinite(z) & (z < 8.0), z, 0.0).astype(np.float32)] * 3
    with pytest.raises(RegistrationError, match="ambiguous") as info:
        register_depth(lambda i: frames[i], 3, cal, mesh.vertices, mesh.faces)
    assert isinstance(info.value, InputError) and "--cam2world" in str(info.value)
    reg = register_depth(lambda i: frames[i], 3, cal, mesh.vertices, mesh.faces, RegistrationConfig(allow_ambiguous=True))
    assert reg.runner_up_inlier_fraction >= reg.inlier_fraction - 0.05
    with pytest.raises(ConfigError):
        RegistrationConfig(ambiguity_margin=1.5)


def test_person_standing_still_is_left_out(room):
    """A person who never moves stays in the background median; in front of the camera (a
    1.2 m wide, 1.6 m tall box 2 m ahead: ~45 % of the depth pixels) it stops the registration.
    Leaving the pixels of its colour-image region (here its true silhouette, as BlazePose's
    segmentation would give it) out of the samples registers the camera."""
    from types import SimpleNamespace

    from lemo_phys.prepare.person_region import depth_pixels_in, detection_region

    scene, _ = room
    cal = small_calibration(color_div=5, depth_div=2)
    T_true = look_at(EYE_A, TARGET_A)
    person = _clutter(T_true, [(2.0, 0.0, 1.2, 0.3, 1.6)])
    with_person = SimpleNamespace(mesh=concatenate([scene.mesh, *person]))
    frames = _frames(with_person, cal, T_true, n=4, person=False)
    with pytest.raises(RegistrationError):
        register_depth(lambda i: frames[i], 4, cal, scene.mesh.vertices, scene.mesh.faces)
    colour = KinectCalibration(cal.color, cal.color, np.eye(4))
    z_all = scene_depth_image(MeshRaycaster(with_person.mesh.vertices, with_person.mesh.faces), colour, T_true)
    z_scan = scene_depth_image(MeshRaycaster(scene.mesh.vertices, scene.mesh.faces), colour, T_true)
    silhouette = (z_all < z_scan - 1e-6).astype(np.float32)
    region = detection_region(None, silhouette, cal.color.size)
    excluded = depth_pixels_in(region, frames[0], cal)
    assert 0.3 < excluded.sum() / (frames[0] > 0).sum() < 0.7
    reg = register_depth(lambda i: frames[i], 4, cal, scene.mesh.vertices, scene.mesh.faces,
                         exclude=lambda i, depth: depth_pixels_in(region, depth, cal))
    t_m, r_deg = pose_error(reg.T_world_camera, T_true)
    assert t_m < 0.02 and r_deg < 1.0, (t_m, r_deg)
    bg = background_depth(lambda i: frames[i], 4, exclude=lambda i, depth: depth_pixels_in(region, depth, cal))
    assert not (bg[excluded] > 0).any()  # no sample of the person's pixels is left


def test_background_without_exclusion_is_unchanged(room):
    """``exclude`` returning nothing gives the background of no ``exclude``."""
    scene, _ = room
    cal = small_calibration(color_div=5, depth_div=2)
    frames = _frames(scene, cal, look_at(EYE_A, TARGET_A), n=5)
    a = background_depth(lambda i: frames[i], 5)
    b = background_depth(lambda i: frames[i], 5, exclude=lambda i, d: np.zeros(d.shape, bool))
    np.testing.assert_array_equal(a, b)


def test_valid_median_is_nanmedian_of_the_valid_samples():
    """The background's per-pixel median over the samples left in (odd and even counts, pixels
    with none) equals numpy's nanmedian of the masked stack."""
    import warnings

    from lemo_phys.prepare.registration import valid_median

    rng = np.random.default_rng(3)
    stack = rng.uniform(0.5, 4.0, (30, 40, 50)).astype(np.float32)
    valid = rng.uniform(size=stack.shape) < 0.7
    valid[:, 0, 0] = False  # never measured
    valid[:, 0, 1] = False
    valid[:2, 0, 1] = True  # an even count of two
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        expected = np.nanmedian(np.where(valid, stack, np.nan), axis=0)
    expected = np.where(np.isfinite(expected), expected, 0.0)
    got = valid_median(stack, valid)
    assert got.dtype == np.float32 and got[0, 0] == 0.0
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)
