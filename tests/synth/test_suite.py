"""The benchmark suite: clip selection by motion statistics, split fallback, suite.json."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lemo_phys.errors import InputError
from lemo_phys.io.amass import AmassMotion, write_motion_npz
from lemo_phys.io.prox import ProxRecording
from lemo_phys.synth.motion import synthetic_walk
from lemo_phys.synth.suite import MAX_FRAMES, MIN_FRAMES, SUITE, SuiteEntry, synthesize_suite, window_score
from lemo_phys.synth.testing import small_calibration


def test_default_suite_design():
    assert len(SUITE) >= 6
    assert all(MIN_FRAMES <= e.frames <= MAX_FRAMES for e in SUITE)
    assert {e.category for e in SUITE} == {"walk", "turn", "sit", "idle"}
    assert {e.room for e in SUITE} == {"demo", "primitive"}
    assert {e.occlusion for e in SUITE} == {"none", "partial", "heavy"}


def test_window_scores():
    base = {"root_speed_m_per_s": 0.0, "yaw_change_deg": 0.0, "pelvis_drop_m": 0.0, "pelvis_min_m": 0.9, "feet_at_sit_m": 0.05, "sit_frame": 50.0, "extent_m": 0.1}
    assert window_score("idle", base, 100) is not None and window_score("walk", base, 100) is None
    assert window_score("walk", {**base, "root_speed_m_per_s": 1.1, "extent_m": 3.0}, 100) is not None
    assert window_score("turn", {**base, "yaw_change_deg": 120.0}, 100) == 120.0
    sit = {**base, "pelvis_drop_m": 0.4, "pelvis_min_m": 0.5}
    assert window_score("sit", sit, 100) == 0.4
    assert window_score("sit", {**sit, "sit_frame": 5.0}, 100) is None  # the lowest frame must be mid-window
    with pytest.raises(InputError):
        window_score("dance", base, 100)


def _crouch(anny_model, n: int) -> AmassMotion:
    from lemo_phys.io.motion import motion_params
    from lemo_phys.synth.motion import sole_points

    import torch

    base = synthetic_walk(anny_model, n, speed_m_per_s=0.0, swing_rad=0.0)
    J = anny_model.joint_names
    s = np.sin(np.linspace(0.0, math.pi, n)) * 1.45
    poses = base.poses.reshape(n, -1, 3).copy()
    for side in ("left", "right"):
        poses[:, J.index(f"{side}_hip"), 0] = -s
        poses[:, J.index(f"{side}_knee"), 0] = s
    params = motion_params(base, anny_model)
    params.body_pose = torch.as_tensor(poses, dtype=torch.float32)
    feet = sole_points(anny_model, params)[..., 2].min(axis=1)
    trans = base.trans.copy()
    trans[:, 2] -= feet - feet[0]
    return AmassMotion(trans=trans, root_orient=base.root_orient, poses=poses.reshape(n, -1), betas=base.betas, fps=30.0,
                       gender="neutral", body_model="anny", joint_names=base.joint_names)


@pytest.fixture(scope="module")
def clips_root(tmp_path_factory, anny_model):
    """A tiny ingested-clip folder: test = a walk and an idle clip, train = a crouch (sit)."""
    root = tmp_path_factory.mktemp("clips")
    n = 110
    clips = {
        ("synwalk", "walk_01", "test"): synthetic_walk(anny_model, n, speed_m_per_s=1.0),
        ("synidle", "idle_01", "test"): synthetic_walk(anny_model, n, speed_m_per_s=0.0, swing_rad=0.0),
        ("syncrouch", "crouch_01", "train"): _crouch(anny_model, n),
    }
    entries = []
    for (subject, name, split), motion in clips.items():
        rel = f"clips/{subject}/{name}.npz"
        write_motion_npz(root / rel, motion)
        entries.append({"clip": f"{subject}/{name}", "subject": subject, "split": split, "frames": n, "fps": 30.0, "accepted": True, "file": rel})
    (root / "manifest.json").write_text(json.dumps({"version": 1, "body_model": "anny", "clips": entries}))
    return root


def test_suite_end_to_end(tmp_path, clips_root, anny_model):
    entries = (
        SuiteEntry("walk", "demo", "none", 100),
        SuiteEntry("sit", "primitive", "none", 100),
        SuiteEntry("idle", "primitive", "heavy", 100, target="sofa"),
        SuiteEntry("turn", "primitive", "none", 100),  # no clip turns: skipped
    )
    path = synthesize_suite(
        clips_root, tmp_path, seed=0, entries=entries, progress=False, attempts=3, body_model=anny_model,
        calibration=small_calibration(), gate_checks=(),
    )  # fmt: skip  (procedural clips, not mocap: no physics gate here; test_suite_refuses_unsound_ground_truth has it)
    suite = json.loads(path.read_text())
    recs = {r["category"]: r for r in suite["recordings"]}
    assert suite["gt_physics_gate"]["checks"] == [] and suite["version"] == 3
    for r in suite["recordings"]:
        judged = set(r["gt_physics"]["passed"]) | set(r["gt_physics"]["not_judged"])
        assert judged >= {"penetration", "ghost_force", "skating", "floating", "balance"}
    assert set(recs) == {"walk", "sit", "idle"}
    assert recs["walk"]["source_clip"] == "synwalk/walk_01" and recs["walk"]["split_used"] == "test"
    assert recs["idle"]["source_clip"] == "synidle/idle_01" and not recs["idle"]["fallback"]
    assert recs["sit"]["source_clip"] == "syncrouch/crouch_01"
    assert recs["sit"]["split_used"] == "train" and recs["sit"]["fallback"]
    assert [f["category"] for f in suite["fallbacks"]] == ["sit"]
    assert [s["category"] for s in suite["skipped"]] == ["turn"]
    assert {r["room"] for r in suite["recordings"]} == {"demo", "primitive"}
    assert recs["idle"]["occlusion_achieved"]["level"] == "heavy"
    assert recs["sit"]["placement"]["mode"] == "sit"
    for r in suite["recordings"]:
        assert r["n_frames"] == 100
        rec = ProxRecording.open(tmp_path, r["name"])
        assert rec.num_frames == 100 and rec.valid.all()
        assert (tmp_path / r["contact_sheet"]).is_file()
    # recordings with different cameras have different scene names (cam2world is per scene)
    assert len({r["scene_name"] for r in suite["recordings"]}) == len(suite["recordings"])


def test_suite_refuses_unsound_ground_truth(tmp_path, clips_root, anny_model):
    path = synthesize_suite(
        clips_root, tmp_path, seed=0, entries=(SuiteEntry("sit", "primitive", "none", 100), SuiteEntry("walk", "demo", "none", 100)),
        progress=False, attempts=1, body_model=anny_model, calibration=small_calibration(), contact_sheets=False,
        gate_checks=("penetration",),
    )  # fmt: skip  (the synthetic crouch sinks its legs into the chair; the procedural walk does not)
    suite = json.loads(path.read_text())
    assert [r["category"] for r in suite["recordings"]] == ["walk"]
    assert suite["recordings"][0]["gt_physics"]["passed"]["penetration"]
    (skip,) = suite["skipped"]
    assert skip["category"] == "sit" and "not physically sound" in skip["reason"] and "penetration" in skip["reason"]
    # the refused recording's files are gone
    names = {p.name for p in (tmp_path / "recordings").iterdir()}
    assert names == {suite["recordings"][0]["name"]}


def test_suite_without_manifest(tmp_path):
    with pytest.raises(InputError, match="manifest"):
        synthesize_suite(tmp_path / "nowhere", tmp_path / "out")
