"""The simulated body in the physics report (lemo_phys.report.simulated): strips of a tiny
tracked motion (frames, sizes, a fall that shows), ``simulated_<label>.npz`` of
``run_physics`` read back by the AMASS reader, and the page in headless Chromium.

World z-up, metres, seconds; qpos root quaternion wxyz.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from lemo_phys.physics.checks import check_motion
from lemo_phys.physics.tracking import TrackingControlConfig
from lemo_phys.report.browser import find_chromium, load_page
from lemo_phys.report.frames import render_frames
from lemo_phys.report.physics_report import write_report
from lemo_phys.report.simulated import animation_bytes, has_simulation, render_simulated, simulated_qpos, tracking_facts
from tests.physics.floor_world import CONTACT_SITES, standing_qpos

FPS = 30.0
T = 24
SIZE = 96
#: no residual root force and a lost-track limit of 10 cm: a body asked to hover 30 cm drops and "falls"
FALLING = TrackingControlConfig(max_residual_force_m_g=0.0, lost_error_m=0.1)


@pytest.fixture(scope="module")
def world(anny_model):
    """``(humanoid, compiled MjModel)``: Anny's mean shape on a floor plane at z = 0."""
    from lemo_phys.physics.humanoid import build_humanoid
    from lemo_phys.physics.world import build_world

    hum = build_humanoid(anny_model, None)
    return hum, build_world(hum, None, floor_z=0.0).compile()


@pytest.fixture(scope="module")
def tracked(world):
    """``{"stands": result, "falls": result}``: checks with tracking of a standing body and of a
    body whose reference hovers 30 cm above the floor (no residual allowed)."""
    hum, model = world
    stand = check_motion(model, standing_qpos(hum, model, T), FPS, contact_sites=CONTACT_SITES, name="stands", simulate=True,
                         tracking_config=TrackingControlConfig())  # fmt: skip
    hover = check_motion(model, standing_qpos(hum, model, T, lift=0.3), FPS, contact_sites=CONTACT_SITES, name="falls", simulate=True,
                         tracking_config=FALLING)  # fmt: skip
    return {"stands": stand, "falls": hover}


def _diff(a: list[np.ndarray], b: list[np.ndarray]) -> np.ndarray:
    return np.array([np.abs(x.astype(np.float32) - y.astype(np.float32)).mean() for x, y in zip(a, b)])


def test_result_keeps_the_simulated_trajectory(tracked, world):
    hum, model = world
    stand, fall = tracked["stands"], tracked["falls"]
    assert has_simulation(stand) and has_simulation(fall)
    assert stand.simulation.qpos.shape == (T, hum.nq) and not stand.simulation.fell
    assert fall.simulation.fell and fall.summary["time_to_fall_s"] is not None
    # a result without the tracking check has none, and the JSON does not carry the trajectory
    plain = check_motion(model, standing_qpos(hum, model, T), FPS, contact_sites=CONTACT_SITES, name="plain")
    assert plain.simulation is None and not has_simulation(plain)
    assert "_simulation" not in json.dumps(stand.to_json(include_series=False))
    q, held = simulated_qpos(fall)
    k = int(fall.simulation.fall_frame)
    assert np.isfinite(q).all() and q.shape == fall.qpos.shape
    if k + 1 < T:  # frames after the stop hold the last simulated frame
        assert held[k + 1:].all() and np.allclose(q[k + 1:], q[k])
    assert not held[: k + 1].any()
    facts = tracking_facts(fall)
    assert facts["controller"] == "feedforward" and facts["status"] == "not judged" and facts["time_to_fall_s"] == fall.summary["time_to_fall_s"]


def test_strip_of_the_simulated_body(tracked, world):
    """Frames exist with the asked size; a fallen simulated body looks unlike its kinematic
    motion, a standing one does not; the kinematic ghost is drawn."""
    _, model = world
    frames = [0, T - 1]
    diffs = {}
    for name, r in tracked.items():
        images, labels = render_simulated(r, frames, width=SIZE, height=SIZE)
        assert len(images) == len(labels) == 2 and all(im.shape == (SIZE, SIZE, 3) and im.dtype == np.uint8 for im in images)
        assert all(im.std() > 5 for im in images)  # not blank
        q, _ = simulated_qpos(r)
        bare = render_frames(model, q, frames, width=SIZE, height=SIZE)
        kin = render_frames(model, r.qpos, frames, width=SIZE, height=SIZE)
        diffs[name] = _diff(bare, kin)
        if name == "falls":
            assert _diff(images, bare)[-1] > 0.5  # the ghost (the kinematic body, elsewhere) is in the picture
            assert "fell at" in labels[-1] or r.simulation.fall_frame >= T - 1
    assert diffs["stands"].max() < 1.0, diffs
    assert diffs["falls"][-1] > 3.0 * max(diffs["stands"][-1], 0.3), diffs


def test_animation_is_an_animated_image(tracked):
    from PIL import Image
    import io

    data, mime = animation_bytes(tracked["falls"], size_px=64, max_frames=8)
    assert mime in ("image/webp", "image/gif")
    im = Image.open(io.BytesIO(data))
    assert im.size == (128, 64) and getattr(im, "is_animated", False)
    first = np.asarray(im.convert("RGB"), dtype=np.float32)
    im.seek(im.n_frames - 1)
    last = np.asarray(im.convert("RGB"), dtype=np.float32)
    assert np.abs(first[:, 64:] - last[:, 64:]).mean() > 1.0  # the simulated half moves (the body drops)


def test_report_shows_simulated_bodies_and_loads_in_chromium(tracked, world, tmp_path, monkeypatch):
    monkeypatch.setattr("lemo_phys.report.simulated.MAX_ANIMATION_FRAMES", 4)  # the test's time
    hum, model = world
    plain = check_motion(model, standing_qpos(hum, model, T), FPS, contact_sites=CONTACT_SITES, name="plain")
    results = {"falls": tracked["falls"], "plain": plain}
    _, html_path = write_report(results, tmp_path / "rep", frames_to_render=1, extra={"simulated": {"falls": "simulated_falls.npz"}})
    page = html_path.read_text()
    assert page.count('class="strip sim"') == 1 and page.count('class="anim"') == 1  # the tracked motion only
    table = page[page.index('id="simulations"'):]
    table = table[: table.index("</table>")]
    assert "feedforward" in table and "not judged" in table and 'href="simulated_falls.npz"' in table
    assert "plain" not in table
    if find_chromium() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (CI must install it: apt-get install -y chromium)")
        pytest.skip("chromium not installed (apt-get install -y chromium); set CI=1 to make this a failure")
    load = load_page(html_path, tmp_path / "shot.png", width=1100, height=1800)
    assert load.errors == [], load.errors
    assert any("report ready: motions=2 errors=0" in c for c in load.console), load.console


def test_run_physics_writes_simulated_npz(anny_model, tmp_path, monkeypatch):
    """``simulated_<label>.npz`` per simulated motion, read by the AMASS reader, in metres at the motion's rate."""
    monkeypatch.setattr("lemo_phys.report.simulated.MAX_ANIMATION_FRAMES", 2)
    from lemo_phys.app.runs import run_physics
    from lemo_phys.io.amass import read_amass, write_motion_npz
    from lemo_phys.io.motion import slice_motion
    from tests.real_motion import demo_walk_motion

    walk = slice_motion(demo_walk_motion(anny_model), 0, 20)
    src = write_motion_npz(tmp_path / "walk.npz", walk)
    res = run_physics([src], None, tmp_path / "out", frames_to_render=1, tracking_controllers={"walk": "feedforward"})
    path = tmp_path / "out" / "simulated_walk.npz"
    assert res["simulated"] == {"walk": path} and path.is_file()
    assert res["tracking"]["walk"]["controller"] == "feedforward" and res["tracking"]["walk"]["status"] == "not judged"
    m = read_amass(path)
    assert m.body_model == walk.body_model and m.fps == walk.fps
    assert 1 <= m.n_frames <= walk.n_frames and m.trans.shape == (m.n_frames, 3) and m.root_orient.shape == (m.n_frames, 3)
    assert m.poses.shape[0] == m.n_frames and np.allclose(m.betas, walk.betas)
    assert m.conventions["up"] == "z" and m.joints is not None and m.joints.shape[1:] == (walk.joints.shape[1], 3)
    # metres, the body where the walk was (the feed-forward tracker drifts by centimetres, not metres)
    assert np.abs(m.trans[0] - walk.trans[0]).max() < 0.05
    assert np.linalg.norm(m.joints[:, 0] - walk.joints[: m.n_frames, 0], axis=1).max() < 0.5
    doc = json.loads((tmp_path / "out" / "report.json").read_text())
    assert doc["extra"]["simulated"] == {"walk": "simulated_walk.npz"}
    assert doc["motions"]["walk"]["details"]["tracking"]["controller"] == "feedforward"
    from lemo_phys.errors import OptionError

    with pytest.raises(OptionError, match="not among the motions"):
        run_physics([src], None, tmp_path / "o2", frames_to_render=0, tracking_controllers={"stage3": "mpc"})

