"""The keypoints-against-depth check: keypoints on the depth person pass, shifted ones fail."""

from __future__ import annotations

import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.io.keypoints import Keypoints2D
from lemo_phys.prepare.keypoint_check import KeypointCheckConfig, is_consistent, keypoint_distances_px, keypoint_support
from lemo_phys.prepare.masks import PersonMasker
from tests.prepare.helpers import setup


@pytest.fixture(scope="module")
def world():
    scene, cal, T, depth, gt = setup()
    masker = PersonMasker(cal, T, vertices=scene.mesh.vertices, faces=scene.mesh.faces)
    return masker, depth, gt


def _on_mask(gt: np.ndarray, n: int = 12, seed: int = 0) -> Keypoints2D:
    """``n`` confident keypoints on pixels of the true person mask, away from its edge."""
    import cv2

    inner = cv2.erode(gt.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    v, u = np.nonzero(inner)
    pick = np.random.default_rng(seed).choice(len(v), n, replace=False)
    kps = Keypoints2D.empty()
    kps.body[:n] = np.column_stack([u[pick], v[pick], np.full(n, 0.9)])
    return kps


def _shifted(kps: Keypoints2D, dx: float, dy: float) -> Keypoints2D:
    body = kps.body.copy()
    body[body[:, 2] > 0, 0] += dx
    body[body[:, 2] > 0, 1] += dy
    return Keypoints2D(body, kps.hands, kps.face)


def test_keypoints_on_the_depth_person_are_kept(world):
    masker, depth, gt = world
    work = masker.candidates(depth)
    kps = _on_mask(gt)
    support = keypoint_support(kps, masker.depth_person(work, kps), masker.config.work_scale)
    assert support >= 0.9 and is_consistent(support)


@pytest.mark.parametrize("dx_px,dy_px", [(-60.0, 0.0), (60.0, 0.0), (45.0, 45.0)])
def test_shifted_keypoints_are_flagged(world, dx_px, dy_px):
    """The test images are 1/5 of full HD: 60 px here are 300 px there, beside the person
    (a 0.4 m wide box ~70 px across at 3 m)."""
    masker, depth, gt = world
    work = masker.candidates(depth)
    moved = _shifted(_on_mask(gt), dx_px, dy_px)
    moved.body[(moved.body[:, 0] < 0) | (moved.body[:, 0] > gt.shape[1] - 1), 2] = 0.0
    support = keypoint_support(moved, masker.depth_person(work, moved), masker.config.work_scale)
    assert not is_consistent(support), support


def test_empty_depth_person_fails_and_few_keypoints_are_not_judged(world):
    masker, _, gt = world
    kps = _on_mask(gt)
    assert keypoint_support(kps, None, 2) == 0.0  # the depth shows nobody
    assert np.isinf(keypoint_distances_px(kps.body[:3, :2], None, 2)).all()
    few = Keypoints2D.empty()
    few.body[:2] = [[10, 10, 0.9], [20, 20, 0.9]]
    s = keypoint_support(few, None, 2)
    assert np.isnan(s) and is_consistent(s)  # not judged: kept
    with pytest.raises(ConfigError):
        KeypointCheckConfig(min_support=1.5)


def _person_behind(occluder_lo: tuple[float, float, float], occluder_hi: tuple[float, float, float], mask_config=None):
    """A 1.7 m box person standing behind a box occluder that is part of the scan, seen by the
    small test Kinect from 3.2 m: ``(masker, depth (m, 0 = no measurement), whole_body)``, the
    last the person's full silhouette in the colour image, the hidden part included."""
    from lemo_phys.io.camera import KinectCalibration
    from lemo_phys.prepare.masks import scene_depth_image
    from lemo_phys.scene.mesh import concatenate
    from lemo_phys.scene.raycast import MeshRaycaster
    from lemo_phys.synth.camera_rig import look_at
    from lemo_phys.synth.testing import _box_mesh, small_calibration

    floor = _box_mesh((-3.0, -4.0, -0.1), (3.0, 3.0, 0.0), "floor")
    occluder = _box_mesh(occluder_lo, occluder_hi, "occluder")
    person = _box_mesh((-0.2, -0.15, 0.0), (0.2, 0.15, 1.7), "person")
    scan = concatenate([floor, occluder])
    cal = small_calibration()
    T = look_at(np.array([0.0, -3.2, 1.3]), np.array([0.0, 0.0, 0.9]))

    def render(meshes, calibration):
        mesh = concatenate(meshes)
        return scene_depth_image(MeshRaycaster(mesh.vertices, mesh.faces), calibration, T)

    depth = render([floor, occluder, person], cal)
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    colour = KinectCalibration(cal.color, cal.color, np.eye(4))
    whole_body = render([floor, person], colour) < render([floor], colour) - 1e-6
    kwargs = {} if mask_config is None else {"config": mask_config}
    return PersonMasker(cal, T, vertices=scan.vertices, faces=scan.faces, **kwargs), depth, whole_body


def test_keypoints_hidden_behind_the_scan_are_not_judged():
    """A person behind a 0.9 m crate of the scan: the depth person is the upper body only, and
    keypoints spread over the whole body fail the plain check; with the depth seen from the
    colour camera the ones on the crate (in front of the person) are not judged and the frame
    passes, while keypoints shifted beside the person still fail."""
    masker, depth, whole_body = _person_behind((-0.6, -1.35, 0.0), (0.6, -1.05, 0.9))
    work = masker.candidates(depth)
    kps = _on_mask(whole_body, n=16, seed=1)
    person_px = masker.depth_person(work, kps)
    s = masker.config.work_scale
    plain = keypoint_support(kps, person_px, s)
    z_color = masker.depth_in_color(depth)
    aware = keypoint_support(kps, person_px, s, z_color=z_color)
    assert not is_consistent(plain) and is_consistent(aware), (plain, aware)
    moved = _shifted(kps, 60.0, 0.0)
    moved.body[moved.body[:, 0] > whole_body.shape[1] - 1, 2] = 0.0
    assert not is_consistent(keypoint_support(moved, masker.depth_person(work, moved), s, z_color=z_color))


def test_person_split_in_two_by_an_occluder_passes_against_its_pieces():
    """A person behind a plank of the scan at hip height (0.8-1.05 m, 0.4 m in front): the
    depth foreground is two pieces, the upper body and the legs. Keypoints spread over the whole
    body fail against either piece alone, also with the keypoints behind the plank unjudged (the
    other piece is at the person's own depth, not in front of it); against the person's pieces
    they pass, and the same keypoints shifted beside the person still fail."""
    from lemo_phys.prepare.keypoint_check import default_config
    from lemo_phys.prepare.masks import MaskConfig

    # the test images are 1/5 of full HD: each piece is ~1000-1250 px of the colour image, under the default 1500
    masker, depth, whole_body = _person_behind((-0.8, -0.6, 0.8), (0.8, -0.5, 1.05), MaskConfig(min_component_px=400))
    work = masker.candidates(depth)
    import cv2

    n_pieces = sum(1 for a in np.bincount(cv2.connectedComponents(work, connectivity=8)[1].ravel())[1:]
                   if a * masker.config.work_scale**2 >= masker.config.min_component_px)
    assert n_pieces == 2, n_pieces
    kps = _on_mask(whole_body, n=16, seed=2)
    s = masker.config.work_scale
    z_color = masker.depth_in_color(depth)
    check = default_config()
    person_px = masker.depth_person(work, kps)
    single = keypoint_support(kps, person_px, s, check, z_color)
    pieces = masker.depth_person_pieces(work, kps, z_color, check.piece_depth_gap_m)
    assert pieces.sum() > person_px.sum()
    both = keypoint_support(kps, pieces, s, check, z_color)
    assert not is_consistent(single, check) and is_consistent(both, check), (single, both)
    # a piece far behind the person in depth is not one of its pieces
    assert masker.depth_person_pieces(work, kps, z_color - np.where(person_px, 0.0, 1.0), 0.5).sum() == person_px.sum()
    for dx in (-60.0, 60.0):
        moved = _shifted(kps, dx, 0.0)
        moved.body[(moved.body[:, 0] < 0) | (moved.body[:, 0] > whole_body.shape[1] - 1), 2] = 0.0
        region = masker.depth_person_pieces(work, moved, z_color, check.piece_depth_gap_m)
        assert not is_consistent(keypoint_support(moved, region, s, check, z_color), check), dx


def test_depth_view_is_where_the_depth_camera_sees_at_that_depth(world):
    masker, _, _ = world
    cal, s = masker.calibration, masker.config.work_scale
    z_m = 3.0
    view = masker.depth_view(z_m)
    assert 0.3 < view.mean() < 0.95  # the colour camera sees wider than the depth camera here
    # brute force: every work pixel's colour ray at z_m, into the depth camera
    h, w = view.shape
    v, u = np.mgrid[0:h, 0:w]
    uv = np.column_stack([(u.ravel() + 0.5) * s - 0.5, (v.ravel() + 0.5) * s - 0.5])
    K = cal.color.K
    p_color = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z_m, (uv[:, 1] - K[1, 2]) / K[1, 1] * z_m, np.full(len(uv), z_m)])
    T_depth_color = np.linalg.inv(cal.T_color_depth)
    p_depth = p_color @ T_depth_color[:3, :3].T + T_depth_color[:3, 3]
    uv_d = cal.depth.project(p_depth)
    W, H = cal.depth.size
    seen = ((uv_d[:, 0] >= -0.5) & (uv_d[:, 0] <= W - 0.5) & (uv_d[:, 1] >= -0.5) & (uv_d[:, 1] <= H - 0.5)).reshape(h, w)
    assert (seen != view).mean() < 0.02  # the border pixels may go either way


def test_keypoints_outside_the_depth_view_are_not_judged():
    """A person at the colour image's left edge, partly left of what the depth camera sees: the
    keypoints there have no depth and count as off the depth person unless left unjudged."""
    scene, cal, T, depth, gt = setup(person_x_m=-2.35)
    masker = PersonMasker(cal, T, vertices=scene.mesh.vertices, faces=scene.mesh.faces)
    s = masker.config.work_scale
    work = masker.candidates(depth)
    kps = _on_mask(gt, n=12, seed=1)
    xs = kps.body[:12, 0]
    person = masker.depth_person(work, kps)
    assert person is not None
    z = masker.depth_in_color(depth)
    from lemo_phys.prepare.keypoint_check import outside_view, person_depth_m

    view = masker.depth_view(person_depth_m(person, z))
    out = outside_view(kps.body[:12, :2], view, s)
    assert 3 <= out.sum() <= 9, xs  # the person straddles the depth view's edge
    plain = keypoint_support(kps, person, s, KeypointCheckConfig(), z)
    assert not is_consistent(plain), plain
    assert is_consistent(keypoint_support(kps, person, s, KeypointCheckConfig(), z, view))
    # keypoints shifted into the view beside the person are still judged and fail
    moved = _shifted(kps, 60.0, 0.0)
    assert not is_consistent(keypoint_support(moved, masker.depth_person(work, moved), s, KeypointCheckConfig(), z, view))
