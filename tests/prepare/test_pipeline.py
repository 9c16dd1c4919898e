import json

import numpy as np
import pytest

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.io.prox import ProxRecording, parse_frame_name
from lemo_phys.prepare.capture import open_capture
from lemo_phys.prepare.keypoints import mediapipe_available
from lemo_phys.prepare.pipeline import PrepareConfig, prepare_recording
from lemo_phys.prepare.registration import RegistrationError
from tests.prepare.helpers import setup, write_plain


@pytest.fixture(scope="module")
def world():
    return setup()


def _scan(tmp_path, scene):
    path = tmp_path / "room.ply"
    scene.save(path)
    return path


def _cam2world(tmp_path, T):
    path = tmp_path / "cam2world.json"
    path.write_text(json.dumps(np.asarray(T).tolist()))
    return path


@pytest.mark.parametrize("registered", [False, True])
def test_plain_capture_reads(tmp_path, world, registered):
    scene, cal, T, depth, _ = world
    if registered:
        from lemo_phys.io.camera import KinectCalibration
        from lemo_phys.prepare.masks import scene_depth_image
        from lemo_phys.scene.raycast import MeshRaycaster

        cal = KinectCalibration(cal.color, cal.color, np.eye(4))
        depth = scene_depth_image(MeshRaycaster(scene.mesh.vertices, scene.mesh.faces), cal, T)
        depth = np.where(np.isfinite(depth), depth, 0).astype(np.float32)
    raw = write_plain(tmp_path / "raw", cal, depth, n=3, registered=registered)
    (raw / "timestamps.txt").write_text("10.0\n10.07\n10.13\n")
    cap = open_capture(raw)
    assert cap.layout == "plain" and cap.num_frames == 3 and cap.fps == 15
    assert [round(f.seconds, 3) for f in cap.frames] == [0.0, 0.07, 0.13]
    np.testing.assert_allclose(cap.read_depth(1), depth, atol=0.0006)
    assert cap.read_color(0).shape == (cal.color.height, cal.color.width, 3)


def test_plain_capture_errors(tmp_path, world):
    _, cal, _, depth, _ = world
    raw = write_plain(tmp_path / "raw", cal, depth, n=2)
    data = json.loads((raw / "intrinsics.json").read_text())
    del data["depth_scale_m"]
    (raw / "intrinsics.json").write_text(json.dumps(data))
    with pytest.raises(InputFileError, match="depth_scale_m"):
        open_capture(raw)
    with pytest.raises(InputFileError, match="neither a PROX-layout root"):
        open_capture(tmp_path)
    (raw / "intrinsics.json").write_text(json.dumps({**data, "depth_scale_m": 0.001}))
    (raw / "depth" / "000001.png").unlink()
    with pytest.raises(InputFileError, match="colour or depth but not both"):
        open_capture(raw)


def test_prepare_masks_then_fit_reads_it(tmp_path, world):
    scene, cal, T, depth, gt = world
    raw = write_plain(tmp_path / "raw", cal, depth, n=3)
    scan = _scan(tmp_path, scene)
    # without cam2world the camera is registered; a floor, one crate and a 128x106 depth image do not pin it down
    with pytest.raises(RegistrationError, match="did not converge"):
        prepare_recording(raw, scan, tmp_path / "out", "Room_00001_01", config=PrepareConfig(steps=("masks",)), progress=False)
    assert not (tmp_path / "out").exists()  # nothing written
    res = prepare_recording(raw, scan, tmp_path / "out", "Room_00001_01", cam2world=_cam2world(tmp_path, T),
                            config=PrepareConfig(steps=("masks",)), progress=False)
    assert res.n_masked == 3 and res.n_detected is None
    names = sorted(p.stem for p in (res.rec_dir / "Color").iterdir())
    assert [round(parse_frame_name(n)[1], 3) for n in names] == [0.0, 0.067, 0.133]  # 15 fps
    assert (tmp_path / "out" / "scenes" / "Room.ply").is_file()
    # without keypoints the recording does not open, and says what to run
    with pytest.raises(InputFileError, match="lemo-phys prepare"):
        ProxRecording.open(tmp_path / "out", "Room_00001_01")
    (tmp_path / "out" / "keypoints" / "Room_00001_01").mkdir(parents=True)
    rec = ProxRecording.open(tmp_path / "out", "Room_00001_01")
    mask = rec.read_mask(0)
    assert (mask & gt).sum() / (mask | gt).sum() > 0.8
    np.testing.assert_allclose(rec.read_depth(0), depth, atol=0.0006)  # mm input
    # existing outputs are not replaced silently
    with pytest.raises(OptionError, match="--overwrite"):
        prepare_recording(raw, scan, tmp_path / "out", "Room_00001_01", cam2world=_cam2world(tmp_path, T),
                          config=PrepareConfig(steps=("masks",)), progress=False)


@pytest.mark.skipif(not mediapipe_available(), reason="mediapipe not installed (docs/prepare.md)")
def test_prepare_prox_layout_in_place(tmp_path, world):
    scene, cal, T, depth, _ = world
    out = tmp_path / "out"
    prepare_recording(write_plain(tmp_path / "raw", cal, depth, n=2), _scan(tmp_path, scene), out, "Room_00001_01",
                      cam2world=_cam2world(tmp_path, T), config=PrepareConfig(steps=("masks",)), progress=False)
    res = prepare_recording(out, out / "scenes" / "Room.ply", out, config=PrepareConfig(steps=("keypoints",)), progress=False)
    assert res.rec == "Room_00001_01" and res.n_detected == 0  # flat colour frames: nobody to see
    rec = ProxRecording.open(out, "Room_00001_01")
    assert rec.num_frames == 2 and not rec.valid.any()  # keypoint files with no person are flagged
    from lemo_phys.io.body25 import read_keypoints_source

    assert read_keypoints_source(out / "recordings" / "Room_00001_01") == "blazepose"  # the fit uses BlazePose's points


def test_cli_prepare_help_and_bad_steps(tmp_path):
    from typer.testing import CliRunner

    from lemo_phys.app.cli import app

    runner = CliRunner()
    assert runner.invoke(app, ["prepare", "--help"]).exit_code == 0
    scan = tmp_path / "s.ply"
    scan.write_text("ply\n")
    res = runner.invoke(app, ["prepare", str(tmp_path), "--scene", str(scan), "--out", str(tmp_path / "o"), "--steps", "pose"])
    assert res.exit_code == 2 and "--steps" in res.output
