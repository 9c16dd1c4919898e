"""The demo's second fit from prepared inputs: the stripped capture and the overlay's frame matching
(the full demo run is tests/app/test_cli_demo.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from lemo_phys.app.demo import _stripped_capture
from lemo_phys.errors import InputFileError
from lemo_phys.io.prox import ProxWriter
from lemo_phys.prepare.capture import open_capture
from lemo_phys.report.overlay import _motion_rows
from lemo_phys.synth.testing import small_calibration


def test_stripped_capture_has_frames_but_no_keypoints_masks_or_cam2world(tmp_path):
    cal = small_calibration()
    writer = ProxWriter(tmp_path / "src", "Room_00001_01", cal, np.eye(4), "Room")
    cw, ch = cal.color.size
    dw, dh = cal.depth.size
    for i in range(3):
        writer.write_frame(i, color=np.full((ch, cw, 3), 100, np.uint8), depth_m=np.full((dh, dw), 2.0, np.float32),
                           mask=np.zeros((ch, cw), bool), keypoints=[])
    assert (tmp_path / "src" / "cam2world" / "Room.json").is_file()
    raw = _stripped_capture(tmp_path / "src", "Room_00001_01", tmp_path / "raw")
    cap = open_capture(raw)
    assert cap.layout == "prox" and cap.num_frames == 3 and cap.T_world_camera is None
    assert not (raw / "keypoints").exists() and not (raw / "recordings" / "Room_00001_01" / "BodyIndexColor").exists()
    np.testing.assert_allclose(cap.read_depth(0), 2.0, atol=1e-3)


def test_overlay_matches_frames_by_name():
    frames = ("f1", "f2", "f3", "f4")
    full = SimpleNamespace(n_frames=4, extras={})
    assert _motion_rows(full, frames, "x").tolist() == [0, 1, 2, 3]
    partial = SimpleNamespace(n_frames=2, extras={"frame_names": np.array(["f2", "f4"])})
    assert _motion_rows(partial, frames, "x").tolist() == [-1, 0, -1, 1]
    with pytest.raises(InputFileError, match="frame names"):
        _motion_rows(SimpleNamespace(n_frames=2, extras={}), frames, "x")
