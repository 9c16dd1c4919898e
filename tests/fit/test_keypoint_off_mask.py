"""BlazePose keypoints off the person mask: found on constructed masks, their confidence scaled at
load for BlazePose recordings only."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from lemo_phys.errors import ConfigError
from lemo_phys.fit.observations import ObservationConfig, load_observations, off_mask_keypoints
from lemo_phys.io.body25 import write_keypoints_source
from lemo_phys.io.prox import ProxRecording


def _mask() -> np.ndarray:
    m = np.zeros((60, 80), bool)
    m[20:40, 30:50] = True  # the person: u 30..49, v 20..39
    return m


def test_off_mask_keypoints_on_a_square_person():
    kp = np.array([
        [40.0, 30.0, 0.9],   # inside
        [55.0, 30.0, 0.9],   # 6 px right of the last mask column (u 49)
        [49.0 + 3.0, 39.0 + 4.0, 0.9],  # 5 px diagonally off the corner (49, 39)
        [70.0, 5.0, 0.9],    # far off
        [70.0, 5.0, 0.0],    # far off but not reported
        [-5.0, 30.0, 0.9],   # outside the image: not judged
        [np.nan, 30.0, 0.9],
    ])  # fmt: skip
    m = _mask()
    np.testing.assert_array_equal(off_mask_keypoints(kp, m, 0.0), [False, True, True, True, False, False, False])
    np.testing.assert_array_equal(off_mask_keypoints(kp, m, 5.0), [False, True, False, True, False, False, False])
    np.testing.assert_array_equal(off_mask_keypoints(kp, m, 6.0), [False, False, False, True, False, False, False])
    assert not off_mask_keypoints(kp, m, 100.0).any()
    assert off_mask_keypoints(kp[:4], np.zeros_like(m), 10.0).tolist() == [True, True, True, True]


def test_config_is_checked():
    for bad in (dict(blazepose_off_mask_px=-1.0), dict(blazepose_off_mask_px=float("nan")), dict(blazepose_off_mask_weight=1.5),
                dict(blazepose_off_mask_weight=-0.1)):  # fmt: skip
        with pytest.raises(ConfigError):
            ObservationConfig(**bad)


def test_blazepose_keypoints_off_the_mask_are_scaled_at_load(tiny_rec, tmp_path):
    config = ObservationConfig(blazepose_off_mask_px=0.0, blazepose_off_mask_weight=0.25)
    plain = load_observations(tiny_rec)
    np.testing.assert_array_equal(load_observations(tiny_rec, config).keypoints, plain.keypoints)  # OpenPose: untouched
    root = tmp_path / "root"
    shutil.copytree(tiny_rec.parent.parent, root)
    rec = root / "recordings" / tiny_rec.name
    write_keypoints_source(rec, "blazepose", "test")
    recording = ProxRecording.open(root, rec.name)
    expected = np.stack([off_mask_keypoints(plain.keypoints[t], recording.read_mask(t), 0.0) for t in range(plain.num_frames)])
    assert expected.any() and (~expected & (plain.keypoints[..., 2] > 0)).any()  # the tiny walk has keypoints on and off it
    obs = load_observations(rec, config)
    np.testing.assert_array_equal(obs.keypoints[..., :2], plain.keypoints[..., :2])
    np.testing.assert_allclose(obs.keypoints[..., 2], np.where(expected, 0.25, 1.0) * plain.keypoints[..., 2])
    np.testing.assert_array_equal(load_observations(rec).keypoints, plain.keypoints)  # off by default
    dropped = load_observations(rec, ObservationConfig(blazepose_off_mask_px=0.0, blazepose_off_mask_weight=0.0))
    assert (dropped.keypoints[..., 2][expected] == 0).all()
