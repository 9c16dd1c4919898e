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
