"""Streamed observations (issue 21 item 7): the masks and depth images are read per window
from disk, hold a bounded number of frames, equal the eagerly loaded arrays, and give the fit
bit-identical results."""

from __future__ import annotations

import functools
import shutil
from pathlib import Path

import numpy as np
import pytest

from lemo_phys.errors import InputError
from lemo_phys.fit.observations import FrameImages, load_observations

N_FRAMES = 24
REC = "SynDemo_s03_01"


@pytest.fixture(scope="module")
def tiny_rec(tmp_path_factory, anny_model) -> Path:
    from tests.tiny_recording import tiny_walk_recording

    return tiny_walk_recording(tmp_path_factory.mktemp("obs_rec"), anny_model, N_FRAMES, REC, seed=5)


def test_streamed_observations_equal_eager_ones(tiny_rec):
    from lemo_phys.fit.pipeline import observation_digest

    eager = load_observations(tiny_rec, stream=False)
    lazy = load_observations(tiny_rec)
    assert isinstance(lazy.depth, FrameImages) and isinstance(lazy.masks, FrameImages) and lazy.streamed
    assert isinstance(eager.depth, np.ndarray) and not eager.streamed
    for name in ("keypoints", "points", "points_valid", "valid"):
        np.testing.assert_array_equal(getattr(lazy, name), getattr(eager, name))
    assert lazy.frame_names == eager.frame_names
    assert lazy.depth.shape == eager.depth.shape and lazy.masks.shape == eager.masks.shape
    assert lazy.depth.dtype == eager.depth.dtype and lazy.masks.dtype == eager.masks.dtype
    np.testing.assert_array_equal(np.asarray(lazy.depth), eager.depth)
    np.testing.assert_array_equal(np.asarray(lazy.masks), eager.masks)
    np.testing.assert_array_equal(lazy.depth[3:9], eager.depth[3:9])
    np.testing.assert_array_equal(lazy.masks[-1], eager.masks[-1])
    np.testing.assert_array_equal(lazy.depth[1:20:3], eager.depth[1:20:3])
    # a slice is a view: nothing read until indexed, and indexes relative to its start
    sub_l, sub_e = lazy.slice(4, 13), eager.slice(4, 13)
    assert isinstance(sub_l.depth, FrameImages) and len(sub_l.depth) == 9
    np.testing.assert_array_equal(sub_l.depth[2:7], sub_e.depth[2:7])
    np.testing.assert_array_equal(sub_l.masks[:], sub_e.masks)
    # one digest for both, the images included
    assert lazy.images_digest() == eager.images_digest() is not None
    assert observation_digest(lazy) == observation_digest(eager)
    assert sub_l.images_digest() == sub_e.images_digest() != lazy.images_digest()


def test_streamed_images_hold_a_bounded_number_of_frames(tiny_rec):
    """Sliding windows over a streamed recording: at most two windows' frames are held at
    once, and a frame shared by consecutive windows is decoded once."""
    obs = load_observations(tiny_rec, keep_first_frames=0)
    source = obs.depth.source
    assert source.frames_held == 0 and source.frames_read == 0  # this load pass keeps no image
    window, stride = 6, 4
    starts = list(range(0, N_FRAMES - window + 1, stride))
    for s in starts:
        sl = slice(s, s + window)
        d = obs.depth[sl]
        m = obs.masks[sl]
        assert d.shape[0] == m.shape[0] == window and not d.flags.writeable
        assert obs.depth[sl] is d  # the same window again: no read
        sub = obs.slice(s, s + window)  # Stage 1's sub-problems see the same block
        assert sub.depth[:] is d
        assert source.frames_held <= window
    assert source.peak_frames_held <= 2 * window
    assert source.frames_read == starts[-1] + window  # each frame once
    # a larger cache keeps more blocks, still bounded by cache_blocks + 1 windows
    obs3 = load_observations(tiny_rec, cache_blocks=2, keep_first_frames=0)
    for s in starts:
        obs3.depth[s : s + window]
    assert obs3.depth.source.frames_held <= 2 * window and obs3.depth.source.peak_frames_held <= 3 * window


def test_first_window_is_kept_from_the_load_pass(tiny_rec):
    """The load pass keeps the first frames it decoded, so the first window is not read again;
    the images are the same as an eager load's."""
    window = 6
    obs = load_observations(tiny_rec, keep_first_frames=window)
    eager = load_observations(tiny_rec, stream=False)
    source = obs.depth.source
    assert source.frames_held == window and source.frames_read == 0
    first = obs.depth[0:window]
    assert source.frames_read == 0 and not first.flags.writeable
    np.testing.assert_array_equal(first, eager.depth[0:window])
    np.testing.assert_array_equal(obs.masks[0:window], eager.masks[0:window])
    nxt = obs.depth[4 : 4 + window]  # overlaps the kept block: only frames 6..9 are decoded
    assert source.frames_read == 4
    np.testing.assert_array_equal(nxt, eager.depth[4 : 4 + window])
    assert load_observations(tiny_rec).depth.source.frames_held == N_FRAMES  # default: up to 100 frames


def test_streamed_frame_changed_on_disk_is_an_input_error(tiny_rec, tmp_path):
    import cv2

    root = tmp_path / "root"
    shutil.copytree(tiny_rec.parent.parent, root)
    rec = root / "recordings" / REC
    obs = load_observations(rec, keep_first_frames=0)  # (frames kept from the load pass are what was digested)
    before = obs.images_digest()
    png = sorted((rec / "Depth").glob("*.png"))[5]
    raw = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    raw[raw > 0] += 7
    cv2.imwrite(str(png), raw)
    np.testing.assert_array_equal(obs.depth[0:5].shape[0], 5)  # other frames still read
    with pytest.raises(InputError, match="changed on disk while the fit ran"):
        obs.depth[3:8]
    assert load_observations(rec).images_digest() != before  # and a new load hashes the new bytes


def test_fit_with_streamed_observations_is_bit_identical(tiny_rec, tmp_path, anny_model, monkeypatch):
    """Stages 1-3 on the tiny recording: streamed observations (default) vs all images in
    memory (the loader before streaming) give the same arrays, bit for bit."""
    import lemo_phys.fit.pipeline as pipeline
    from lemo_phys.fit.pipeline import FitConfig, fit_recording
    from lemo_phys.fit.stage1 import Stage1Config
    from lemo_phys.fit.temporal import TemporalConfig

    cfg = FitConfig(
        stages=(1, 2, 3),
        stage1=Stage1Config(root_iterations=4, iterations=4),
        stage2=TemporalConfig(window=10, stride=6, iterations=3),
        stage3=TemporalConfig(window=16, stride=8, iterations=2, init_sigma_frames=0.0),  # the infiller needs 16 frames
    )
    scene = tiny_rec.parent.parent / "scenes" / "SynDemo.ply"
    fit_recording(tiny_rec, tmp_path / "lazy", scene, config=cfg, model=anny_model)
    monkeypatch.setattr(pipeline, "load_observations", functools.partial(load_observations, stream=False))
    fit_recording(tiny_rec, tmp_path / "eager", scene, config=cfg, model=anny_model)
    for s in (1, 2, 3):
        with np.load(tmp_path / "lazy" / f"stage{s}.npz") as a, np.load(tmp_path / "eager" / f"stage{s}.npz") as b:
            assert a.files == b.files
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"stage {s} {k}")


def test_take_gathers_frames_in_any_order(tiny_rec):
    """Observations.take: the chosen frames of every per-frame field, streamed images read."""
    import numpy as np

    from lemo_phys.fit.observations import load_observations

    obs = load_observations(tiny_rec)
    sub = obs.take([5, 2, 9])
    assert sub.num_frames == 3 and sub.frame_names == (obs.frame_names[5], obs.frame_names[2], obs.frame_names[9])
    assert np.array_equal(sub.keypoints, obs.keypoints[[5, 2, 9]])
    assert np.array_equal(sub.points_valid, obs.points_valid[[5, 2, 9]])
    assert np.array_equal(np.asarray(sub.depth[1]), np.asarray(obs.depth[2]))
    assert np.array_equal(np.asarray(sub.masks[0]), np.asarray(obs.masks[5]))
    with pytest.raises(ValueError, match="take"):
        obs.take([obs.num_frames])
