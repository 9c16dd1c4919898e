"""Physics report: report.json content, self-contained report.html, and a headless-Chromium
load (screenshot not blank, no console errors). Quaternions wxyz."""

from __future__ import annotations

import json
import os
import re

import mujoco
import numpy as np
import pytest

from lemo_phys.physics.checks import CheckConfig, check_motion
from lemo_phys.report.browser import find_chromium, load_page
from lemo_phys.report.physics_report import write_report

SITES = ["contact/l_heel", "contact/r_heel", "contact/l_toe", "contact/r_toe"]
FPS = 30.0


def _toy_model() -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1], rgba=[0.8, 0.8, 0.8, 1])
    spec.worldbody.add_geom(name="scene/box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.2], pos=[1.2, 0, 0.2])
    b = spec.worldbody.add_body(name="torso")
    b.add_freejoint(name="root")
    b.add_geom(name="body/torso", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.12, 0.35, 0], pos=[0, 0, 0.6], rgba=[0.2, 0.4, 0.9, 1])
    for side, y in (("l", 0.12), ("r", -0.12)):
        b.add_geom(name=f"body/{side}_foot", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.12, 0.05, 0.03], pos=[0.04, y, 0.03])
        b.add_site(name=f"contact/{side}_heel", pos=[-0.07, y, 0.0])
        b.add_site(name=f"contact/{side}_toe", pos=[0.15, y, 0.0])
    return spec.compile()


@pytest.fixture(scope="module")
def results():
    model = _toy_model()
    T = 30
    good = np.zeros((T, 7))
    good[:, 3] = 1.0
    good[:, 0] = 0.02 * np.arange(T) / FPS
    bad = good.copy()
    bad[:, 2] = -0.02 + 0.03 * np.sin(np.arange(T) / 4.0)  # sinks and hovers
    bad[:, 0] = 0.6 * np.arange(T) / FPS  # slides towards the box
    return {
        "stage1": check_motion(model, bad, FPS, contact_sites=SITES, name="stage1"),
        "refined": check_motion(model, good, FPS, contact_sites=SITES, name="refined"),
    }


def test_report_json_and_html(results, tmp_path):
    json_path, html_path = write_report(results, tmp_path / "rep", frames_to_render=3)
    doc = json.loads(json_path.read_text())
    assert doc["conventions"]["quaternion_order"] == "wxyz" and doc["conventions"]["up"] == "z"
    assert list(doc["motions"]) == ["stage1", "refined"]
    m = doc["motions"]["stage1"]
    assert set(m["passed"]) == {"penetration", "ghost_force", "skating", "floating", "balance"}
    assert m["passed"]["skating"] is False and doc["motions"]["refined"]["passed"]["skating"] is True
    assert len(m["series"]["penetration_max_m"]) == 30
    assert m["thresholds"]["max_mean_penetration"] == CheckConfig().max_mean_penetration
    assert m["verdicts"]["skating"]["status"] == "fail" and doc["verdicts"]["stage1"].startswith("stage1: NOT physically plausible")
    assert doc["comparison"]["mean_penetration_m"]["stage1"] > doc["comparison"]["mean_penetration_m"]["refined"]
    page = html_path.read_text()
    assert page.count("<svg") >= 4  # penetration, ghost force, contact force, skating (+ support)
    assert page.count('src="data:image/png;base64,') == 2  # one frame strip per motion
    assert "Side-by-side comparison" in page
    # the verdict comes first: one line per motion, each failed check with its value, limit and reason
    verdict = page[page.index("<h2>Verdict</h2>"):page.index("<h2>Checks</h2>")]
    assert "stage1: NOT physically plausible" in verdict and "refined: physically plausible" in verdict
    assert re.search(r"<b>skating</b>: feet in contact slide at a median \d+ cm/s", verdict)
    assert "median slide speed of feet in contact" in verdict and "&gt; 14.0 cm/s" in verdict
    assert page.index("<h2>Verdict</h2>") < page.index("<h2>Checks</h2>") < page.index("<h2>Thresholds</h2>")
    # self-contained: no external resources
    assert not re.search(r'(src|href)="(https?:)?//', page)
    assert "<link" not in page


def test_single_result_without_frames(results, tmp_path):
    _, html_path = write_report(results["refined"], tmp_path, frames_to_render=0)
    page = html_path.read_text()
    assert "data:image/png" not in page and "Side-by-side" not in page
    assert "PASS" in page


def test_report_in_headless_chromium(results, tmp_path):
    if find_chromium() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (CI must install it: apt-get install -y chromium)")
        pytest.skip("chromium not installed (apt-get install -y chromium); set CI=1 to make this a failure")
    _, html_path = write_report(results, tmp_path, frames_to_render=2)
    load = load_page(html_path, tmp_path / "shot.png", width=1100, height=1800)
    ready = [c for c in load.console if c.startswith("lemo-phys report ready")]
    assert ready, f"the page's script did not run; console: {load.console}\n{load.log[-1500:]}"
    assert ready[0].endswith("motions=2 errors=0"), ready
    verdicts = [c for c in load.console if c.startswith("lemo-phys verdict: ")]
    assert verdicts == ["lemo-phys verdict: stage1: NOT physically plausible", "lemo-phys verdict: refined: physically plausible"], load.console
    assert not load.errors, load.errors
    from PIL import Image

    img = np.asarray(Image.open(load.screenshot).convert("L"), dtype=float)
    assert img.shape == (1800, 1100)
    assert img.std() > 10.0  # not blank
    assert (img < 128).mean() > 0.002  # some dark text/lines drawn


def test_report_warns_about_unsound_ground_truth_and_worse_refinement(results, tmp_path):
    gt = results["stage1"]
    gt.name = "ground_truth"
    extra = {"refinement": {"input": "stage1", "before_after": {"max_penetration_m": {"before": 0.0071, "after": 0.0204},
                                                                "skating_ratio": {"before": 0.2, "after": 0.1}}}}
    _, html_path = write_report({"refined": results["refined"], "ground_truth": gt}, tmp_path, frames_to_render=0, extra=extra)
    page = html_path.read_text()
    assert "ground truth is not physically sound" in page
    assert "Refinement of stage1 made these worse: max penetration 7.1 → 20.4 mm." in page
    assert "skating frames" not in page[page.index("made these worse"):page.index("made these worse") + 200]


def test_browser_catches_a_broken_page(tmp_path):
    if find_chromium() is None:
        pytest.skip("chromium not installed")
    page = tmp_path / "broken.html"
    page.write_text("<html><body><p>x</p><script>undefined_function_call();</script></body></html>")
    load = load_page(page, tmp_path / "b.png", width=300, height=200)
    assert any("Uncaught" in e for e in load.errors)
