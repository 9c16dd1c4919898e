"""The landmark-definition offsets between BlazePose's points and the body model's BODY_25 joints."""

from __future__ import annotations

import numpy as np
import pytest

from lemo_phys.io.keypoints import BODY25_NAMES
from lemo_phys.prepare.landmark_offsets import BASIS_NAMES, SEGMENTS, LandmarkOffsets, basis, fit_offsets, load_offsets

# a standing person facing the camera, about 400 px tall (x right, y down; the person's right on the image's left)
STAND = {
    "Nose": (500, 120), "Neck": (500, 160), "RShoulder": (460, 165), "RElbow": (450, 240), "RWrist": (445, 310),
    "LShoulder": (540, 165), "LElbow": (550, 240), "LWrist": (555, 310), "MidHip": (500, 320), "RHip": (475, 320),
    "RKnee": (472, 420), "RAnkle": (470, 510), "LHip": (525, 320), "LKnee": (528, 420), "LAnkle": (530, 510),
    "REye": (492, 112), "LEye": (508, 112), "REar": (482, 118), "LEar": (518, 118), "LBigToe": (534, 530),
    "LSmallToe": (0, 0), "LHeel": (528, 515), "RBigToe": (466, 530), "RSmallToe": (0, 0), "RHeel": (472, 515),
}  # fmt: skip


def _stand() -> np.ndarray:
    return np.array([STAND[n] for n in BODY25_NAMES], dtype=np.float64)


def _poses(n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, 25, 2)`` the standing person turned, scaled, moved and with jittered joints."""
    base = _stand() - [500, 320]
    out = np.empty((n, 25, 2))
    for i in range(n):
        yaw = rng.uniform(-1.2, 1.2)  # turning: the left-right axis foreshortens
        p = base.copy()
        p[:, 0] *= np.cos(yaw)
        p[:, 0] += np.sin(yaw) * np.where(np.isin(np.arange(25), (19, 22)), 60.0, 0.0)  # the toes point forward
        a = rng.uniform(-0.3, 0.3)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        out[i] = rng.uniform(0.5, 1.5) * p @ R.T + rng.uniform(300, 1500, 2) + rng.normal(0, 8, (25, 2))
    return out


def _random_table(rng: np.random.Generator) -> LandmarkOffsets:
    c = np.zeros((25, 3))
    for name in SEGMENTS:
        c[BODY25_NAMES.index(name)] = rng.uniform(-0.15, 0.15, 3)
    return LandmarkOffsets(c)


def test_a_known_offset_is_recovered_by_the_fit():
    rng = np.random.default_rng(3)
    raw = _poses(400, rng)
    table = _random_table(rng)
    true = table.apply(raw) + rng.normal(0, 2.0, raw.shape)  # detector noise
    outliers = rng.random(raw.shape[:2]) < 0.05
    true[outliers] += rng.normal(0, 80, (int(outliers.sum()), 2))  # a few far-off detections
    valid = np.ones(raw.shape[:2], bool)
    fitted, stats = fit_offsets(raw, true, valid, symmetric=False)
    for name in SEGMENTS:
        k = BODY25_NAMES.index(name)
        np.testing.assert_allclose(fitted.coefficients[k], table.coefficients[k], atol=0.02, err_msg=name)
        assert stats[name]["median_after_px"] < 2.8  # the 2 px noise's median norm is 2.35 px
    # keypoints without a segment (Neck, the small toes, hands) get no offset
    assert not fitted.coefficients[BODY25_NAMES.index("Neck")].any()
    # without the offset in the data the fit finds none
    zero, _ = fit_offsets(raw, raw + rng.normal(0, 2.0, raw.shape), valid, symmetric=False)
    assert np.abs(zero.coefficients).max() < 0.02


def test_symmetric_fit_mirrors_left_and_right():
    rng = np.random.default_rng(4)
    raw = _poses(300, rng)
    c = np.zeros((25, 3))
    for name in SEGMENTS:
        if name.startswith("R"):
            seg, out, fwd = rng.uniform(-0.15, 0.15, 3)
            c[BODY25_NAMES.index(name)] = (seg, -out, fwd)  # outward = towards the person's right
            c[BODY25_NAMES.index("L" + name[1:])] = (seg, out, fwd)
    table = LandmarkOffsets(c)
    fitted, _ = fit_offsets(raw, table.apply(raw), np.ones(raw.shape[:2], bool), symmetric=True)
    for name in ("RHip", "LHip", "RShoulder", "LShoulder", "RBigToe", "LBigToe"):
        k = BODY25_NAMES.index(name)
        np.testing.assert_allclose(fitted.coefficients[k], c[k], atol=1e-6)


def test_the_correction_rotates_and_scales_with_the_body():
    table = _random_table(np.random.default_rng(5))
    raw = _stand()
    off = table.offsets_px(raw)
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    moved = 1.8 * (raw - raw[8]) @ R.T + [900, 400]  # turned in the image, nearer, elsewhere
    np.testing.assert_allclose(table.offsets_px(moved), 1.8 * off @ R.T, atol=1e-9)


def test_the_correction_rotates_with_the_limb():
    c = np.zeros((25, 3))
    k = BODY25_NAMES.index("RWrist")
    c[k] = (0.2, 0.0, 0.0)  # 20 % of the forearm beyond the wrist
    table = LandmarkOffsets(c)
    raw = _stand()
    elbow = raw[BODY25_NAMES.index("RElbow")]
    np.testing.assert_allclose(table.offsets_px(raw)[k], 0.2 * (raw[k] - elbow))
    bent = raw.copy()
    bent[k] = elbow + [-70.0, 0.0]  # forearm raised to the horizontal
    np.testing.assert_allclose(table.offsets_px(bent)[k], [-14.0, 0.0])
    # the other keypoints do not move
    others = np.delete(np.arange(25), k)
    assert not table.offsets_px(bent)[others].any()


def test_lateral_and_forward_axes_foreshorten_with_the_turn():
    raw = _stand()
    B = basis(raw)
    k = BODY25_NAMES.index("RHip")
    np.testing.assert_allclose(B[k, :, BASIS_NAMES.index("lateral")], [50.0, 0.0])  # right to left hip
    side_on = raw.copy()
    side_on[:, 0] = 500.0  # seen from the side: left and right on top of each other
    side_on[[BODY25_NAMES.index(n) for n in ("LBigToe", "RBigToe")], 0] = 530.0  # the feet point right
    B = basis(side_on)
    np.testing.assert_allclose(B[k, :, BASIS_NAMES.index("lateral")], [0.0, 0.0])
    np.testing.assert_allclose(B[k, :, BASIS_NAMES.index("forward")], [30.0, 15.0])


def test_table_round_trips_through_json_and_the_shipped_one_loads():
    table = _random_table(np.random.default_rng(6))
    again = LandmarkOffsets.from_json(table.to_json())
    np.testing.assert_allclose(again.coefficients, table.coefficients, atol=1e-5)
    shipped = load_offsets()
    assert np.abs(shipped.coefficients).max() > 0.01
    assert np.abs(shipped.coefficients).max() < 0.5  # offsets are a fraction of a limb, not a limb
    from lemo_phys.errors import ConfigError

    with pytest.raises(ConfigError):
        LandmarkOffsets.from_json('{"keypoints": {"Neckk": {"segment": 0.1}}}')
    with pytest.raises(ConfigError):
        LandmarkOffsets(np.zeros((24, 3)))


def test_opt_out_gives_the_raw_mapping():
    from lemo_phys.prepare.keypoints import BLAZEPOSE_NAMES, BODY25_FROM_BLAZEPOSE, DetectorConfig, blazepose_to_body25

    rng = np.random.default_rng(7)
    lm = rng.uniform(200, 900, (33, 2))
    vis = np.full(33, 0.9)
    raw = blazepose_to_body25(lm, vis, 1920, 1080)
    for k, name in enumerate(BODY25_NAMES):
        src = BODY25_FROM_BLAZEPOSE[name]
        if src:
            np.testing.assert_allclose(raw[k, :2], np.mean([lm[BLAZEPOSE_NAMES.index(s)] for s in src], axis=0))
    corrected = blazepose_to_body25(lm, vis, 1920, 1080, load_offsets())
    np.testing.assert_allclose(corrected[:, :2], load_offsets().apply(raw[:, :2]) * (raw[:, 2:] > 0))
    np.testing.assert_array_equal(corrected[:, 2], raw[:, 2])
    assert DetectorConfig().landmark_offsets and not DetectorConfig(landmark_offsets=False).landmark_offsets
