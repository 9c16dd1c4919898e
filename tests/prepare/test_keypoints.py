import numpy as np
import pytest

from lemo_phys.io.keypoints import BODY25_NAMES
from lemo_phys.prepare.keypoints import BLAZEPOSE_NAMES, BODY25_FROM_BLAZEPOSE, blazepose_to_body25, mediapipe_available

needs_mediapipe = pytest.mark.skipif(not mediapipe_available(), reason="mediapipe not installed (docs/prepare.md)")


def test_mapping_covers_body25():
    assert set(BODY25_FROM_BLAZEPOSE) == set(BODY25_NAMES)
    assert all(s in BLAZEPOSE_NAMES for sources in BODY25_FROM_BLAZEPOSE.values() for s in sources)
    assert len(BLAZEPOSE_NAMES) == 33


def test_blazepose_to_body25():
    xy = np.column_stack([np.arange(33) * 10.0 + 5, np.arange(33) * 5.0 + 3])
    vis = np.linspace(0.2, 1.0, 33)
    body = blazepose_to_body25(xy, vis, 1000, 1000)
    idx = {n: i for i, n in enumerate(BODY25_NAMES)}
    b = {n: i for i, n in enumerate(BLAZEPOSE_NAMES)}
    np.testing.assert_allclose(body[idx["RWrist"]], [*xy[b["right_wrist"]], vis[b["right_wrist"]]])
    np.testing.assert_allclose(body[idx["Neck"], :2], (xy[b["left_shoulder"]] + xy[b["right_shoulder"]]) / 2)
    assert body[idx["Neck"], 2] == pytest.approx(min(vis[b["left_shoulder"]], vis[b["right_shoulder"]]))
    np.testing.assert_allclose(body[idx["MidHip"], :2], (xy[b["left_hip"]] + xy[b["right_hip"]]) / 2)
    np.testing.assert_allclose(body[idx["LBigToe"], :2], xy[b["left_foot_index"]])
    assert body[idx["LSmallToe"], 2] == 0 and body[idx["RSmallToe"], 2] == 0
    # outside the image: not detected, written as (0, 0, 0)
    body = blazepose_to_body25(xy, vis, 100, 100)
    assert np.all(body[idx["RHeel"]] == 0)


@needs_mediapipe
def test_detector_runs_offline_on_blank_image():
    from lemo_phys.prepare.keypoints import BlazePoseDetector

    with BlazePoseDetector(video=False) as det:
        assert det.detect(np.zeros((240, 320, 3), np.uint8)) is None


@needs_mediapipe
def test_detector_on_a_real_photograph():
    data = pytest.importorskip("skimage.data", reason="scikit-image not installed (real-photo smoke test)")
    from lemo_phys.prepare.keypoints import BlazePoseDetector

    image = data.astronaut()  # 512x512, upper body
    with BlazePoseDetector(video=False) as det:
        kps = det.detect(image)
    assert kps is not None
    idx = {n: i for i, n in enumerate(BODY25_NAMES)}
    for name in ("Nose", "LShoulder", "RShoulder"):
        assert kps.body[idx[name], 2] > 0.5, name
    # her right shoulder is on the image's left
    assert kps.body[idx["RShoulder"], 0] < kps.body[idx["LShoulder"], 0]
    assert 150 < kps.body[idx["Nose"], 0] < 300 and 50 < kps.body[idx["Nose"], 1] < 200
