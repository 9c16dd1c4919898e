"""The retarget video plays in headless Chromium, and the floor does not z-fight.

The page embeds the video with :func:`lemo_phys.retarget.render.video_html` (the snippet the
HTML reports use) and reports, through the console, the ``<video>``'s ``readyState``,
``error``, ``networkState``, size, duration and whether playback advanced. Chromium is driven
as the report tests drive it (:mod:`lemo_phys.report.browser`). A control clip in OpenCV's
``mp4v`` (what ``retarget.mp4`` used to be) must be refused by the same page, so the check
can fail.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import mujoco
import numpy as np
import pytest

from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.paths import PACKAGE_DATA_DIR
from lemo_phys.report.browser import find_chromium, load_page
from lemo_phys.retarget.render import H264, PLANE_DROP_M, VP9, drop_planes, render_side_by_side, video_encoder, video_html
from lemo_phys.retarget.robots import load_robot
from lemo_phys.retarget.world import build_world

os.environ.setdefault("MUJOCO_GL", "egl")
N = 12

PAGE = """<!doctype html><html><body>{video}
<script>
const v = document.querySelector('video');
let sourceError = false, advanced = false, done = false;
v.querySelectorAll('source').forEach(s => s.addEventListener('error', () => {{ sourceError = true; report('source-error'); }}));
function report(tag) {{
  if (done) return;
  if (tag !== 'timeout' && tag !== 'source-error' && tag !== 'error' && !(advanced && v.readyState >= 2)) return;
  done = true;
  console.log('VIDEO ' + tag + ' readyState=' + v.readyState + ' error=' + (v.error ? v.error.code : 'none')
    + ' networkState=' + v.networkState + ' sourceError=' + sourceError + ' w=' + v.videoWidth + ' h=' + v.videoHeight
    + ' duration=' + v.duration + ' advanced=' + advanced);
}}
v.addEventListener('loadeddata', () => {{ v.play().catch(e => console.log('play rejected ' + e)); }});
v.addEventListener('timeupdate', () => {{ if (v.currentTime > 0) {{ advanced = true; report('played'); }} }});
v.addEventListener('error', () => report('error'));
setTimeout(() => report('timeout'), 4000);
</script></body></html>
"""


def _chromium_or_skip() -> None:
    if find_chromium() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (CI must install it: apt-get install -y chromium)")
        pytest.skip("chromium not installed (apt-get install -y chromium); set CI=1 to make this a failure")


def _play(video: Path, tmp_path: Path) -> dict[str, str]:
    page = video.parent / f"{video.stem}_page.html"
    page.write_text(PAGE.format(video=video_html(video.name, width=800)))
    load = load_page(page, tmp_path / f"{video.stem}.png", width=900, height=400)
    lines = [c for c in load.console if c.startswith("VIDEO ")]
    assert lines, f"the page's script did not report; console: {load.console}\n{load.log[-1500:]}"
    return dict(re.findall(r"(\w+)=(\S+)", lines[0]))


@pytest.fixture(scope="module")
def clip():
    """A short real render input: the embedded walk's skeleton and the CMU humanoid in a floor world."""
    d = np.load(PACKAGE_DATA_DIR / "demo" / "demo_walk_joints.npz")
    names = [str(n) for n in d["joint_names"]]
    src = d["joints"][:N].astype(np.float64)
    joints = np.stack(
        [0.5 * (src[:, names.index("spine2")] + src[:, names.index("neck")]) if n == "spine3" else src[:, names.index(n)] for n in CANONICAL_JOINTS],
        axis=1,
    )
    joints[..., 2] -= joints[..., 2].min()
    world = build_world(load_robot("cmu_humanoid"), None)
    qpos = np.tile(world.model.qpos0, (N, 1))
    qpos[:, :2] = joints[:, 0, :2]
    qpos[:, 2] = 1.0
    return world.model, qpos, joints


def _stream_info(path: Path) -> str:
    import imageio_ffmpeg

    return subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True, text=True).stderr


def test_default_video_is_h264_yuv420p_and_plays_in_chromium(tmp_path: Path, clip):
    _chromium_or_skip()
    model, qpos, joints = clip
    assert video_encoder() == H264  # imageio-ffmpeg is a dependency
    path = render_side_by_side(tmp_path / "retarget.mp4", model, qpos, joints, 30.0, stride=1)
    assert path == tmp_path / "retarget.mp4"
    info = _stream_info(path)
    assert re.search(r"Video: h264 .*yuv420p", info), info
    assert "800x320" in info
    # whether playback advances before the page's 4 s (Chromium's virtual time, which can outrun
    # the real-time decoder on a busy machine) is timing; a clip that loads but never advances
    # fails all three loads
    for _ in range(3):
        got = _play(path, tmp_path)
        assert int(got["readyState"]) >= 2 and got["error"] == "none" and got["sourceError"] == "false", got
        assert (got["w"], got["h"]) == ("800", "320"), got
        assert abs(float(got["duration"]) - N / 30.0) < 0.05, got
        if got["advanced"] == "true":
            break
    assert got["advanced"] == "true", got


def test_webm_fallback_plays_in_chromium(tmp_path: Path, clip):
    _chromium_or_skip()
    model, qpos, joints = clip
    (tmp_path / "retarget.mp4").write_bytes(b"stale")
    path = render_side_by_side(tmp_path / "retarget.mp4", model, qpos, joints, 30.0, stride=2, encoder=VP9)
    assert path == tmp_path / "retarget.webm" and path.stat().st_size > 1000
    assert not (tmp_path / "retarget.mp4").exists()  # no stale file of the other format
    got = _play(path, tmp_path)
    assert int(got["readyState"]) >= 2 and got["error"] == "none" and got["sourceError"] == "false", got


def test_mp4v_control_is_refused_by_chromium(tmp_path: Path):
    """What retarget.mp4 used to be (OpenCV mp4v): the same page must report it unplayable."""
    _chromium_or_skip()
    import cv2

    path = tmp_path / "old.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (320, 240))
    for i in range(6):
        w.write(np.full((240, 320, 3), 30 * i, np.uint8))
    w.release()
    got = _play(path, tmp_path)
    assert int(got["readyState"]) < 2 and got["sourceError"] == "true", got


def _floor_world() -> mujoco.MjModel:
    """A floor plane and a scanned floor mesh (a flat quad) at the same height, as a scene world has."""
    xml = """<mujoco><asset>
      <texture name="grid" type="2d" builtin="checker" rgb1=".2 .3 .4" rgb2=".1 .15 .2" width="64" height="64"/>
      <material name="grid" texture="grid" texrepeat="8 8"/>
      <mesh name="scan_floor" vertex="-1 -1 0  1 -1 0  1 1 0  -1 1 0  -1 -1 -0.01  1 -1 -0.01  1 1 -0.01  -1 1 -0.01"/>
    </asset><worldbody>
      <geom name="floor" type="plane" size="0 0 0.05" material="grid" group="1"/>
      <geom name="scene/visual/floor_0" type="mesh" mesh="scan_floor" rgba="0.9 0.88 0.8 1" contype="0" conaffinity="0" group="1"/>
    </worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def _plane_ids(model: mujoco.MjModel, drop: float | None) -> np.ndarray:
    """Segmentation ``(H, W)`` geom ids of a view of the floor, planes lowered by ``drop`` m (None: the real render path's default)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [0, 0, 0]
    cam.distance, cam.azimuth, cam.elevation = 2.8, 135.0, -25.0
    r = mujoco.Renderer(model, 240, 320)
    try:
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=cam)
        if drop is None:
            assert drop_planes(r.scene, model) == 1
        elif drop > 0:
            drop_planes(r.scene, model, drop)
        return r.render()[..., 0].copy()
    finally:
        r.close()


def test_floor_plane_is_drawn_below_the_scanned_floor():
    import cv2

    model = _floor_world()
    plane, mesh = model.geom("floor").id, model.geom("scene/visual/floor_0").id
    # The mesh's footprint in the image: the plane 1 m below cannot show through it. Eroded by
    # 2 px so the outline's rasterisation does not count.
    footprint = cv2.erode((_plane_ids(model, 1.0) == mesh).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert footprint.sum() > 10000
    zfight = lambda ids: float((ids[footprint] == plane).mean())  # noqa: E731
    before, after = zfight(_plane_ids(model, 0.0)), zfight(_plane_ids(model, None))
    assert before > 0.05, before  # coplanar: the plane shows through much of the scanned floor
    assert after == 0.0, after
    assert 0 < PLANE_DROP_M < 0.02
