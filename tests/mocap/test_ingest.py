"""Mocap ingestion end to end: a synthetic CMU-style BVH, and real clips when ../shared exists."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lemo_phys.app.cli import app
from lemo_phys.mocap.skeleton_fit import SkeletonFitConfig
from lemo_phys.io.amass import read_amass
from lemo_phys.mocap.ingest import discover_clips, ingest, load_splits, read_manifest, subject_of

FAST = SkeletonFitConfig(shape_frames=12, shape_iterations=40, pose_iterations=40, refine_iterations=15)

# A CMU "mb2"-style hierarchy: (name, parent, offset in BVH units of 0.056444 m)
_CMU = [
    ("Hips", None, (0, 0, 0)), ("LHipJoint", "Hips", (0, 0, 0)), ("LeftUpLeg", "LHipJoint", (1.36, -1.79, 0.84)),
    ("LeftLeg", "LeftUpLeg", (2.45, -6.73, 0)), ("LeftFoot", "LeftLeg", (2.56, -7.04, 0)),
    ("LeftToeBase", "LeftFoot", (0.16, -0.43, 2.32)), ("RHipJoint", "Hips", (0, 0, 0)),
    ("RightUpLeg", "RHipJoint", (-1.31, -1.79, 0.84)), ("RightLeg", "RightUpLeg", (-2.54, -6.99, 0)),
    ("RightFoot", "RightLeg", (-2.57, -7.06, 0)), ("RightToeBase", "RightFoot", (-0.16, -0.45, 2.36)),
    ("LowerBack", "Hips", (0, 0, 0)), ("Spine", "LowerBack", (0.03, 2.04, -0.19)), ("Spine1", "Spine", (0.06, 2.05, -0.04)),
    ("Neck", "Spine1", (0, 0, 0)), ("Neck1", "Neck", (-0.05, 1.75, 0.17)), ("Head", "Neck1", (0.1, 1.76, -0.12)),
    ("LeftShoulder", "Spine1", (0, 0, 0)), ("LeftArm", "LeftShoulder", (3.36, 1.2, -0.31)),
    ("LeftForeArm", "LeftArm", (4.98, 0, 0)), ("LeftHand", "LeftForeArm", (3.48, 0, 0)),
    ("LeftFingerBase", "LeftHand", (0, 0, 0)), ("LeftHandIndex1", "LeftFingerBase", (0.72, 0, 0)),
    ("LThumb", "LeftHand", (0, 0, 0)), ("RightShoulder", "Spine1", (0, 0, 0)),
    ("RightArm", "RightShoulder", (-3.36, 1.2, -0.31)), ("RightForeArm", "RightArm", (-4.98, 0, 0)),
    ("RightHand", "RightForeArm", (-3.48, 0, 0)), ("RightFingerBase", "RightHand", (0, 0, 0)),
    ("RightHandIndex1", "RightFingerBase", (-0.72, 0, 0)), ("RThumb", "RightHand", (0, 0, 0)),
]


def write_cmu_like_bvh(path: Path, frames: int = 40, fps: float = 120.0) -> Path:
    """A walking-in-place CMU-style clip: arms down, legs swinging (Y up, BVH units)."""
    children: dict[str | None, list] = {}
    for name, parent, off in _CMU:
        children.setdefault(parent, []).append((name, off))
    order: list[str] = []
    lines = ["HIERARCHY"]

    def emit(name: str, off, depth: int, root: bool) -> None:
        ind = "\t" * depth
        lines.append(f"{ind}{'ROOT' if root else 'JOINT'} {name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {off[0]} {off[1]} {off[2]}")
        ch = "6 Xposition Yposition Zposition Zrotation Yrotation Xrotation" if root else "3 Zrotation Yrotation Xrotation"
        lines.append(f"{ind}\tCHANNELS {ch}")
        order.append(name)
        kids = children.get(name, [])
        for k, o in kids:
            emit(k, o, depth + 1, False)
        if not kids:
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET 0 0 1", f"{ind}\t}}"])
        lines.append(f"{ind}}}")

    emit("Hips", (0, 0, 0), 0, True)
    lines += ["MOTION", f"Frames: {frames + 1}", f"Frame Time: {1.0 / fps:.6f}"]
    t = np.arange(frames + 1) / fps
    for i, ti in enumerate(t):
        row = []
        for name in order:
            if name == "Hips":
                row += [0.0, 17.5, 3.0 * ti, 0.0, 0.0, 0.0]
                continue
            zyx = [0.0, 0.0, 0.0]
            if i > 0 and name in ("LeftUpLeg", "RightUpLeg"):
                zyx[2] = (25.0 if name == "LeftUpLeg" else -25.0) * np.sin(2 * np.pi * ti)
            if name == "LeftArm":
                zyx[0] = -70.0
            if name == "RightArm":
                zyx[0] = 70.0
            row += zyx
        lines.append(" ".join(f"{v:.4f}" for v in row))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_subjects_and_splits() -> None:
    assert subject_of("cmu/07/07_01.bvh") == "cmu07"
    assert subject_of("cmu_daz/07/07_01.bvh") == "cmu07"  # a CMU derivative: the same subject, the same split
    assert subject_of("cmu_daz/13_10.bvh") == "cmu13"
    assert subject_of("reactidle/013_acted.bvh") == "reactidle013"
    assert subject_of("deepmimic/humanoid3d_walk.txt") == "deepmimic"
    splits = load_splits()
    assert splits["cmu07"] == "test" and splits["cmu09"] == "val" and "cmu01" not in splits


def test_ingest_synthetic_clip_and_resume(anny_model, tmp_path: Path) -> None:
    src = tmp_path / "mocap"
    write_cmu_like_bvh(src / "cmu" / "07" / "07_99.bvh")
    out = tmp_path / "clips"
    summary = ingest(src, out, jobs=1, config=FAST, progress=False)
    (rec,) = summary.records
    assert rec.accepted, rec.reason
    assert rec.split == "test" and rec.subject == "cmu07" and rec.frames == 10  # 40 frames at 120 fps -> 10 at 30
    motion = read_amass(out / rec.file)
    assert motion.body_model == "anny" and motion.fps == 30.0
    assert motion.markers.shape == (10, 81, 3) and motion.contacts.shape == (10, 4)
    # the floor is at z = 0: the lowest foot marker sits on it, within the marker radius
    foot = motion.markers[:, [motion.marker_names.index(n) for n in ("LHEE", "RHEE", "LTOE", "RTOE")]]
    assert -0.02 < float(foot[..., 2].min()) < 0.04
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["splits"]["test"]["accepted"] == 1 and manifest["conventions"]["up"] == "z"
    assert read_manifest(out, split="test")[0]["clip"] == "cmu07/07_99"
    # resume: nothing to do, same record
    mtime = (out / rec.file).stat().st_mtime_ns
    again = ingest(src, out, jobs=1, config=FAST, progress=False)
    assert again.records[0].mean_error_m == rec.mean_error_m and (out / rec.file).stat().st_mtime_ns == mtime


def test_bad_inputs(tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["ingest", "--src", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "does not exist" in res.output
    (tmp_path / "empty").mkdir()
    res = runner.invoke(app, ["ingest", "--src", str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no mocap clips" in res.output
    bad = tmp_path / "bad" / "cmu" / "01" / "01_01.bvh"
    write_cmu_like_bvh(bad)
    bad.write_text(bad.read_text().replace("Frames: 41", "Frames: 45"))
    summary = ingest(tmp_path / "bad", tmp_path / "o2", config=FAST, progress=False)
    (rec,) = summary.records
    assert not rec.accepted and "01_01.bvh" in rec.reason and not list((tmp_path / "o2").rglob("*.npz"))


@pytest.mark.slow
def test_ingest_real_clips(anny_model, shared: Path, tmp_path: Path) -> None:
    files = discover_clips(shared / "data" / "mocap")
    assert len(files) >= 130
    # two short real clips of two skeletons (the CLI on the whole folder is the benchmark)
    src = tmp_path / "src"
    for rel in ("cmu/07/07_01.bvh", "deepmimic/humanoid3d_walk.txt"):
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).symlink_to(shared / "data" / "mocap" / rel)
    runner = CliRunner()
    res = runner.invoke(app, ["ingest", "--src", str(src), "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    recs = read_manifest(tmp_path / "out", accepted_only=False)
    assert len(recs) == 2 and all(r["accepted"] for r in recs), recs
    assert all(r["mean_error_m"] < 0.04 for r in recs)
