"""scripts/bench_fit.py's per-recording, statistics and target tables on a made-up result."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_fit", REPO / "scripts" / "bench_fit.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _stages(mpjpe, occl2, occl3, pskl1, pskl3, skate3, foot3, facing3):
    return {
        "Stage 1": {"frames": 100.0, "MPJPE_m": mpjpe[0], "MPJPE_occluded_m": 0.09, "PSKL_J_PA": pskl1, "skating_ratio": 0.2,
                    "foot_skating_ratio": 0.3, "facing_wrong_frames": 4.0},
        "S2": {"frames": 100.0, "MPJPE_m": mpjpe[1], "MPJPE_occluded_m": occl2},
        "S3": {"frames": 100.0, "MPJPE_m": mpjpe[2], "MPJPE_occluded_m": occl3, "PSKL_J_PA": pskl3, "skating_ratio": skate3,
               "foot_skating_ratio": foot3, "facing_wrong_frames": facing3, "ankles_crossed_ratio": 0.0},
        "gt": {"frames": 100.0, "MPJPE_m": 0.0, "foot_skating_ratio": 0.01, "ankles_crossed_ratio": 0.0},
    }  # fmt: skip


PER_REC = {
    # occluded 50 -> 35 mm (30 % gain), PSKL 0.9 -> 0.2, all targets met
    "SynDemo01_a_01": _stages((0.050, 0.045, 0.040), 0.050, 0.035, 0.9, 0.2, 0.05, 0.08, 0.0),
    # occluded 60 -> 57 mm (5 % gain), S3 worse than S1, skating and facing fail
    "SynRoom02_b_02": _stages((0.040, 0.042, 0.044), 0.060, 0.057, 0.6, 0.3, 0.20, 0.30, 7.0),
    # no occluded joints (occlusion none): the gain is undefined, not zero
    "SynRoom03_c_03": _stages((0.030, 0.030, 0.030), float("nan"), float("nan"), 0.5, 0.1, 0.0, 0.0, 0.0),
}


def test_recording_rows_and_statistics(bench):
    rows = [bench.recording_row(k, v, {"category": "walk", "occlusion_achieved": {"level": "heavy"}}) for k, v in PER_REC.items()]
    a, b, c = rows
    assert a["occl_gain_pct"] == pytest.approx(30.0) and b["occl_gain_pct"] == pytest.approx(5.0)
    assert math.isnan(c["occl_gain_pct"])
    assert a["PSKL_ratio_S3_S1"] == pytest.approx(0.2 / 0.9) and a["MPJPE_S3_mm"] == pytest.approx(40.0)
    assert a["category"] == "walk" and a["occlusion"] == "heavy" and a["foot_skating_gt"] == pytest.approx(0.01)
    stats = {r["recording"]: r for r in bench.summary_rows(rows)}
    assert stats["mean"]["MPJPE_S3_mm"] == pytest.approx((40 + 44 + 30) / 3)
    assert stats["median"]["MPJPE_S3_mm"] == pytest.approx(40.0)
    assert stats["min"]["occl_gain_pct"] == pytest.approx(5.0) and stats["max"]["occl_gain_pct"] == pytest.approx(30.0)
    assert stats["mean"]["occl_gain_pct"] == pytest.approx(17.5)  # NaN of the unoccluded recording ignored
    assert stats["std"]["occl_S3_mm"] == pytest.approx(11.0)


def test_targets(bench):
    rows = [bench.recording_row(k, v) for k, v in PER_REC.items()]
    t = {r["target"]: r for r in bench.target_rows(rows, {"Stage 1": 0.6, "S3": 0.15})}
    # gain of the set means: 55 -> 46 mm = 16.4 %, below 20 %: fails although one recording passes
    assert t["occluded_gain"]["measured"] == pytest.approx(100 * (1 - 46 / 55)) and not t["occluded_gain"]["passed"]
    assert (t["occluded_gain"]["recordings_passing"], t["occluded_gain"]["recordings_judged"]) == (1, 2)
    assert t["pskl_ratio"]["measured"] == pytest.approx(0.25) and t["pskl_ratio"]["passed"]
    assert t["pskl_ratio"]["recordings_passing"] == 2  # 0.22 and 0.2 pass, 0.5 does not
    assert t["skating"]["measured"] == pytest.approx(0.25 / 3) and t["skating"]["passed"]
    assert not t["foot_skating"]["passed"] and t["foot_skating"]["recordings_passing"] == 2
    assert t["mpjpe"]["passed"] and t["mpjpe"]["recordings_passing"] == 2
    assert t["facing"]["measured"] == 7.0 and not t["facing"]["passed"] and t["facing"]["recordings_passing"] == 2
    # without set-level PSKL: the mean of per-recording ratios
    t2 = {r["target"]: r for r in bench.target_rows(rows)}
    assert t2["pskl_ratio"]["measured"] == pytest.approx((0.2 / 0.9 + 0.5 + 0.2) / 3) and t2["pskl_ratio"]["passed"]  # 0.307


def test_tables_from_json(bench, tmp_path, monkeypatch):
    src = tmp_path / "in" / "bench_fit.json"
    src.parent.mkdir()
    mean = [{"name": "Stage 1", "PSKL_J_PA": 0.6}, {"name": "S3", "PSKL_J_PA": 0.15}]
    src.write_text(json.dumps({"machine": "test", "per_recording": PER_REC, "mean": mean, "recordings": list(PER_REC),
                               "suite": {"name": "test", "splits": ["test"], "root": "/x"},
                               "suite_recordings": {"SynDemo01_a_01": {"category": "walk"}}}))  # fmt: skip
    monkeypatch.setattr(sys, "argv", ["bench_fit.py", "--tables-from", str(src), "--out", str(tmp_path / "out")])
    bench.main()
    md = (tmp_path / "out" / "bench_fit.md").read_text()
    assert "test suite (test split)" in md
    lines = md.splitlines()
    row = next(line for line in lines if line.startswith("| SynDemo01_a_01 | walk |"))
    assert "| 30.0 |" in row
    assert any(line.startswith("| median |") for line in lines) and any(line.startswith("| std |") for line in lines)
    assert sum("FAIL" in line for line in lines) == 3 and sum("PASS" in line for line in lines) == 3
    out = json.loads((tmp_path / "out" / "bench_fit.json").read_text())
    assert [t["passed"] for t in out["targets"]] == [False, True, True, False, True, False]
