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
    assert np.all(body[idx["Neck"]] == 0)  # not detected: the shoulders' midpoint is no neck
    np.testing.assert_allclose(body[idx["MidHip"], :2], (xy[b["left_hip"]] + xy[b["right_hip"]]) / 2)
    assert body[idx["MidHip"], 2] == pytest.approx(min(vis[b["left_hip"]], vis[b["right_hip"]]))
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


#: hand-labelled pixels of scikit-image's astronaut photograph (512x512; labelled by eye on the
#: image, not taken from a detection): nose tip, eye centres, the shoulder joints under the suit
ASTRONAUT_PX: dict[str, tuple[tuple[float, float], float]] = {
    "Nose": ((222.0, 130.0), 12.0), "REye": ((203.0, 104.0), 12.0), "LEye": ((247.0, 110.0), 12.0),
    "RShoulder": ((112.0, 245.0), 40.0), "LShoulder": ((312.0, 255.0), 40.0),
}  # fmt: skip


@needs_mediapipe
def test_detector_on_a_real_photograph():
    """BlazePose on a real person (an upper-body portrait): the face and shoulders land at the
    hand-labelled pixels, and on the mirrored photograph left and right trade places."""
    data = pytest.importorskip("skimage.data", reason="scikit-image not installed (real-photo smoke test)")
    from lemo_phys.prepare.keypoints import BlazePoseDetector

    image = data.astronaut()  # 512x512, upper body
    width = image.shape[1]
    idx = {n: i for i, n in enumerate(BODY25_NAMES)}
    with BlazePoseDetector(video=False) as det:
        kps = det.detect(image)
        mirrored = det.detect(np.ascontiguousarray(image[:, ::-1]))
    assert kps is not None and mirrored is not None
    for name, ((x, y), tol_px) in ASTRONAUT_PX.items():
        assert kps.body[idx[name], 2] > 0.5, name
        assert np.hypot(kps.body[idx[name], 0] - x, kps.body[idx[name], 1] - y) < tol_px, (name, kps.body[idx[name]])
        # mirrored: her right is now on the image's right, at the mirrored pixel
        other = name.replace("R", "#").replace("L", "R").replace("#", "L") if name != "Nose" else name
        mx, my = mirrored.body[idx[other], :2]
        assert mirrored.body[idx[other], 2] > 0.5, other
        assert np.hypot(width - 1 - mx - x, my - y) < tol_px, (other, mirrored.body[idx[other]])
    # the legs are out of the picture: not reported as confident
    for name in ("RKnee", "LKnee", "RAnkle", "LAnkle"):
        assert kps.body[idx[name], 2] < 0.5, name


def test_input_reduction():
    from lemo_phys.prepare.keypoints import input_reduction

    assert input_reduction((1920, 1080), 960) == 2
    assert input_reduction((1920, 1080), 961) == 1
    assert input_reduction((3840, 2160), 960) == 4
    assert input_reduction((640, 480), 960) == 1
    assert input_reduction((20000, 10000), 960) == 8


def test_detector_config_checked():
    from lemo_phys.errors import ConfigError
    from lemo_phys.prepare.keypoints import DetectorConfig

    with pytest.raises(ConfigError):
        DetectorConfig(roi_scale=0.5)
    with pytest.raises(ConfigError):
        DetectorConfig(roi_side_px=10)


class _FakePose:
    """Stands in for MediaPipe's Pose: "detects" the white square only when it fills at least
    2 % of the image (BlazePose's person detector misses small people), all 33 landmarks at its
    centre, the segmentation = the white pixels."""

    def __init__(self, static_image_mode, **kwargs):
        self.static = static_image_mode
        self.calls = 0

    def process(self, image):
        from types import SimpleNamespace

        self.calls += 1
        white = image[:, :, 0] > 127
        if white.mean() < 0.02:
            return SimpleNamespace(pose_landmarks=None, segmentation_mask=None)
        v, u = np.nonzero(white)
        h, w = white.shape
        x, y = (u.mean() + 0.5) / w, (v.mean() + 0.5) / h
        lm = [SimpleNamespace(x=x, y=y, visibility=0.9) for _ in range(33)]
        return SimpleNamespace(pose_landmarks=SimpleNamespace(landmark=lm), segmentation_mask=white.astype(np.float32))

    def close(self):
        pass


def _fake_detector(config):
    from types import SimpleNamespace

    from lemo_phys.prepare.keypoints import BlazePoseDetector

    det = BlazePoseDetector.__new__(BlazePoseDetector)  # no MediaPipe: the graph is the fake above
    det._mp_pose, det.config, det._roi_pose = SimpleNamespace(Pose=_FakePose), config, None
    det._offsets = None  # all 33 landmarks at one point: the offsets would be zero anyway
    det._pose = det._start(static=False)
    return det


def test_roi_fallback_finds_a_small_person():
    from lemo_phys.prepare.keypoints import DetectorConfig

    full = (1920, 1080)
    small = np.zeros((540, 960, 3), np.uint8)  # decoded at half size
    small[200:240, 700:720] = 255  # full-frame x 1400..1440, y 400..480: 0.15 % of the image
    det = _fake_detector(DetectorConfig())
    assert det.detect_frame(small, full).keypoints is None  # no region: nobody
    found = det.detect_frame(small, full, roi_box_px=(1390.0, 390.0, 1450.0, 490.0))
    assert found.from_roi and found.keypoints is not None
    np.testing.assert_allclose(found.keypoints.body[BODY25_NAMES.index("RShoulder"), :2], [1420, 440], atol=3)  # full-frame px
    seg = found.segmentation
    assert seg.shape == (540, 960)
    inside = seg[205:235, 703:717]
    assert inside.min() > 0.9 and seg[seg > 0.5].size < 1.3 * 40 * 20
    # the next frames go to the crop first; the whole frame again every roi_retry_frames
    box = (1390.0, 390.0, 1450.0, 490.0)
    whole_calls = det._pose.calls
    for _ in range(4):  # streak 1..4: the crop only
        assert det.detect_frame(small, full, roi_box_px=box).from_roi
    assert det._pose.calls == whole_calls
    assert det.detect_frame(small, full, roi_box_px=box).from_roi  # streak 5: the whole frame is tried first
    assert det._pose.calls == whole_calls + 1
    big = np.zeros_like(small)
    big[100:400, 300:600] = 255  # now large: the whole frame finds it on its next try
    found = [det.detect_frame(big, full, roi_box_px=(600.0, 200.0, 1200.0, 800.0)).from_roi for _ in range(5)]
    assert found[-1] is False and sum(found) <= 4
    off = _fake_detector(DetectorConfig(roi_fallback=False))
    assert off.detect_frame(small, full, roi_box_px=(1390.0, 390.0, 1450.0, 490.0)).keypoints is None
