import cv2
import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.io.keypoints import Keypoints2D
from lemo_phys.prepare.masks import MaskConfig, PersonMasker
from lemo_phys.scene.raycast import MeshRaycaster
from tests.prepare.helpers import PERSON_LO, setup


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def test_person_in_front_of_scan_is_masked():
    scene, cal, T, depth, gt = setup()
    masker = PersonMasker(cal, T, vertices=scene.mesh.vertices, faces=scene.mesh.faces)
    mask = masker.mask(depth)
    assert gt.sum() > 500
    assert _iou(mask, gt) > 0.8  # small 384x216 images: splat edges weigh a lot


def test_empty_room_gives_no_mask():
    scene, cal, T, _, _ = setup()
    masker = PersonMasker(cal, T, vertices=scene.mesh.vertices, faces=scene.mesh.faces)
    scan = np.where(np.isfinite(masker.scene_z), masker.scene_z, 0.0).astype(np.float32)
    assert not masker.mask(scan).any()  # depth == the scan
    assert not masker.mask(np.zeros_like(masker.scene_z, dtype=np.float32)).any()  # no measurements


def test_keypoints_choose_the_component():
    scene, cal, T, d_left, gt_left = setup(person_x_m=-0.9)
    _, _, _, d_right, gt_right = setup(person_x_m=0.9)
    depth = np.where((d_right > 0) & ((d_left == 0) | (d_right < d_left - 0.01)), d_right, d_left)  # two "people" (0 = no hit)
    masker = PersonMasker(cal, T, raycaster=MeshRaycaster(scene.mesh.vertices, scene.mesh.faces))
    v, u = np.nonzero(gt_right)
    kps = Keypoints2D.empty()
    kps.body[:5] = np.column_stack([u[:5], v[:5], np.ones(5)])
    mask = masker.mask(depth, kps)
    assert _iou(mask, gt_right) > 0.7 and _iou(mask, gt_left) < 0.05


def test_config_checked():
    with pytest.raises(ConfigError):
        MaskConfig(tolerance_m=-1)
    with pytest.raises(ConfigError):
        MaskConfig(work_scale=0)


def _masker():
    scene, cal, T, depth, gt = setup()
    return PersonMasker(cal, T, vertices=scene.mesh.vertices, faces=scene.mesh.faces), depth, gt


def test_segmentation_sharpens_the_depth_mask():
    masker, depth, gt = _masker()
    depth_only = _iou(masker.mask(depth), gt)
    # a segmentation at half resolution holding the true silhouette, plus a blob away from the person
    h, w = gt.shape
    seg = cv2.resize(gt.astype(np.float32), (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    seg[5:15, 5:15] = 1.0
    refined = masker.mask(depth, segmentation=seg)
    assert _iou(refined, gt) > max(0.95, depth_only + 0.05)
    assert not refined[:20, :20].any()  # the blob touches no depth foreground: dropped
    # the same with the work image computed beforehand
    np.testing.assert_array_equal(masker.mask(depth, segmentation=seg, work=masker.candidates(depth)), refined)
    # switched off: the depth mask
    scene, cal, T, _, _ = setup()
    off = PersonMasker(cal, T, vertices=scene.mesh.vertices, faces=scene.mesh.faces, config=MaskConfig(use_segmentation=False))
    np.testing.assert_array_equal(off.mask(depth, segmentation=seg), masker.mask(depth))


def test_segmentation_without_depth_person_gives_no_mask():
    masker, depth, gt = _masker()
    scan = np.where(np.isfinite(masker.scene_z), masker.scene_z, 0.0).astype(np.float32)
    assert not masker.mask(scan, segmentation=gt.astype(np.float32)).any()


def test_person_box_holds_the_person():
    masker, depth, gt = _masker()
    box = masker.person_box(masker.candidates(depth))
    v, u = np.nonzero(gt)
    x0, y0, x1, y1 = box
    assert x0 <= u.min() + 4 and y0 <= v.min() + 4 and x1 >= u.max() - 4 and y1 >= v.max() - 4
    assert (x1 - x0) < 1.3 * (np.ptp(u) + 1) and (y1 - y0) < 1.3 * (np.ptp(v) + 1)
    assert masker.person_box(np.zeros_like(masker.candidates(depth))) is None


def _feet_row_px(cal, T):
    """Colour row of the person box's bottom centre (its feet on the floor)."""
    from lemo_phys.io.camera import project_world_points

    return float(project_world_points(np.array([[0.0, PERSON_LO[1], 0.0]]), T, cal.color)[0, 1])


def test_person_box_reaches_the_floor_behind_furniture():
    scene, cal, T, depth, gt = setup(occluder_top_m=0.9)
    masker = PersonMasker(cal, T, vertices=scene.mesh.vertices, faces=scene.mesh.faces)
    feet_px = _feet_row_px(cal, T)
    work = masker.candidates(depth)
    x0, y0, x1, y1 = masker.person_box(work)
    assert y1 < feet_px - 20  # the legs behind the table: the depth person ends at its top
    fx0, fy0, fx1, fy1 = masker.person_box(work, to_floor=True)
    assert (fx0, fy0, fx1) == (x0, y0, x1)
    assert abs(fy1 - feet_px) < 0.05 * (feet_px - y0)  # down to the floor below the person
    off = PersonMasker(cal, T, vertices=scene.mesh.vertices, faces=scene.mesh.faces, config=MaskConfig(person_box_to_floor=False))
    assert off.person_box(off.candidates(depth), to_floor=True) == (x0, y0, x1, y1)


def test_person_box_to_floor_keeps_a_whole_person():
    masker, depth, gt = _masker()
    work = masker.candidates(depth)
    box, floor = masker.person_box(work), masker.person_box(work, to_floor=True)
    assert floor[:3] == box[:3]
    assert box[3] <= floor[3] < box[3] + 0.05 * (box[3] - box[1])  # the feet are on the floor already
    assert masker.person_box(np.zeros_like(work), to_floor=True) is None
