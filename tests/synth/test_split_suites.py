"""The tuning and test suites: windows only from their own split, distinct windows, skipped categories."""

from __future__ import annotations

import json

import pytest

from lemo_phys.errors import InputError
from lemo_phys.io.amass import write_motion_npz
from lemo_phys.synth.motion import synthetic_walk
from lemo_phys.synth.suite import SPLIT_SUITE, SUITES, SuiteEntry, find_windows, synthesize_suite
from lemo_phys.synth.testing import small_calibration


def test_split_suites_design():
    assert SUITES["tuning"].splits == ("val",) and SUITES["test"].splits == ("test",)
    assert SUITES["default"].splits == ("test", "val", "train") and not SUITES["default"].distinct_windows
    assert len(SPLIT_SUITE) >= 8
    cats = [e.category for e in SPLIT_SUITE]
    assert cats.count("walk") >= 3 and cats.count("turn") >= 2 and cats.count("idle") >= 3
    assert cats.count("walk") + cats.count("idle") >= 8  # a split without turns or sits still gives 8
    assert {e.occlusion for e in SPLIT_SUITE} == {"none", "partial", "heavy"}
    assert {e.room for e in SPLIT_SUITE} == {"demo", "primitive"}


def _write_clips(root, clips):
    entries = []
    for (subject, name, split), motion in clips.items():
        rel = f"clips/{subject}/{name}.npz"
        write_motion_npz(root / rel, motion)
        entries.append({"clip": f"{subject}/{name}", "subject": subject, "split": split, "frames": motion.n_frames,
                        "fps": 30.0, "accepted": True, "file": rel})  # fmt: skip
    (root / "manifest.json").write_text(json.dumps({"version": 1, "body_model": "anny", "clips": entries}))
    return root


@pytest.fixture(scope="module")
def split_clips(tmp_path_factory, anny_model):
    """val: one long walk (230 frames); test: a walk and an idle; train: an idle (what val lacks)."""
    root = tmp_path_factory.mktemp("split_clips")
    return _write_clips(root, {
        ("valwalker", "walk_long", "val"): synthetic_walk(anny_model, 230, speed_m_per_s=1.0),
        ("testwalker", "walk_01", "test"): synthetic_walk(anny_model, 110, speed_m_per_s=1.1),
        ("testidler", "idle_01", "test"): synthetic_walk(anny_model, 110, speed_m_per_s=0.0, swing_rad=0.0),
        ("trainidler", "idle_02", "train"): synthetic_walk(anny_model, 110, speed_m_per_s=0.0, swing_rad=0.0),
    })  # fmt: skip


def test_find_windows_exclusion(split_clips, anny_model):
    from lemo_phys.mocap.ingest import read_manifest

    val = read_manifest(split_clips, split="val")
    cache: dict = {}
    (best,) = find_windows(split_clips, val, "walk", 100, anny_model, cache)
    (other,) = find_windows(split_clips, val, "walk", 100, anny_model, cache, exclude={best.clip: [(best.start, best.stop)]})
    assert other.stop <= best.start or other.start >= best.stop
    # a clip whose every window overlaps a taken range gives none
    assert find_windows(split_clips, val, "walk", 100, anny_model, cache, exclude={best.clip: [(0, 230)]}) == []


def test_tuning_suite_never_leaves_val(tmp_path, split_clips, anny_model):
    entries = (
        SuiteEntry("walk", "demo", "none", 100),
        SuiteEntry("walk", "primitive", "none", 100),
        SuiteEntry("idle", "primitive", "none", 100),  # val has no idle: skipped, never taken from test or train
    )
    path = synthesize_suite(
        split_clips, tmp_path, seed=0, entries=entries, progress=False, attempts=2, body_model=anny_model,
        calibration=small_calibration(), gate_checks=(), contact_sheets=False, suite="tuning",
    )  # fmt: skip  (procedural clips: no physics gate, as in test_suite.py)
    suite = json.loads(path.read_text())
    assert suite["suite"] == "tuning" and suite["splits"] == ["val"] and suite["distinct_windows"]
    recs = suite["recordings"]
    assert [r["category"] for r in recs] == ["walk", "walk"]
    assert all(r["split_used"] == "val" and r["split_requested"] == "val" and not r["fallback"] for r in recs)
    assert {r["source_clip"] for r in recs} == {"valwalker/walk_long"}
    (a0, a1), (b0, b1) = (r["frames"] for r in recs)
    assert a1 <= b0 or b1 <= a0  # two windows of one clip share no frame
    assert suite["fallbacks"] == []
    (skip,) = suite["skipped"]
    assert skip["category"] == "idle" and "val split" in skip["reason"]


def test_test_suite_only_test_clips(tmp_path, split_clips, anny_model):
    entries = (SuiteEntry("walk", "demo", "none", 100), SuiteEntry("walk", "primitive", "none", 100))
    path = synthesize_suite(
        split_clips, tmp_path, seed=0, entries=entries, progress=False, attempts=2, body_model=anny_model,
        calibration=small_calibration(), gate_checks=(), contact_sheets=False, suite="test",
    )  # fmt: skip
    suite = json.loads(path.read_text())
    # the test split has one 110-frame walk: one window; the second walk entry may not use
    # the long val walk, nor overlap the first window
    assert [r["source_clip"] for r in suite["recordings"]] == ["testwalker/walk_01"]
    assert [s["entry"] for s in suite["skipped"]] == [1]


def test_split_suite_without_split_clips(tmp_path, anny_model):
    root = _write_clips(tmp_path / "clips", {("trainonly", "walk", "train"): synthetic_walk(anny_model, 110, speed_m_per_s=1.0)})
    with pytest.raises(InputError, match="val"):
        synthesize_suite(root, tmp_path / "out", entries=(SuiteEntry("walk", "demo", "none", 100),), progress=False,
                         body_model=anny_model, calibration=small_calibration(), gate_checks=(), contact_sheets=False, suite="tuning")  # fmt: skip
    with pytest.raises(InputError, match="unknown suite"):
        synthesize_suite(root, tmp_path / "out", suite="holdout", body_model=anny_model)
