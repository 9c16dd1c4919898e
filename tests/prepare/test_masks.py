import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.io.keypoints import Keypoints2D
from lemo_phys.prepare.masks import MaskConfig, PersonMasker
from lemo_phys.scene.raycast import MeshRaycaster
from tests.prepare.helpers import setup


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
