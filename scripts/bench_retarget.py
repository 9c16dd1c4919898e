#!/usr/bin/env python
"""Benchmark: retargeting the synthetic suite's ground-truth motions, ours vs the GMR-like baseline.

For every recording ``SUITE/recordings/<name>/gt.npz`` (world-frame motion in the scene
``SUITE/scenes/<scene>.ply``) and each method (``ours`` = contact- and scene-aware IK with
smoothing and foot refinement; ``baseline`` = plain per-frame IK, same scaling and solver,
no contact/scene handling, no smoothing) it retargets to the robot ``--runs`` times and
reports the median IK throughput (frames/s) plus the robot checks
(:mod:`lemo_phys.retarget.checks`): joint-limit violations, foot sliding during labelled
contact (m/s), robot-scene penetration (m), floating ratio, jitter (mean |jerk|, m/s^3) and
the mean end-effector error after scaling per retarget point.

Prints a Markdown table and writes JSON (``--out``). Example::

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_retarget.py --robot g1 --runs 3 --out /tmp/bench_retarget.json
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from lemo_phys.io.amass import read_amass  # noqa: E402
from lemo_phys.retarget.checks import robot_checks  # noqa: E402
from lemo_phys.retarget.pipeline import RetargetConfig, retarget_motion  # noqa: E402
from lemo_phys.retarget.robots import load_robot  # noqa: E402
from lemo_phys.retarget.world import build_world  # noqa: E402
from lemo_phys.utils.atomic import write_json  # noqa: E402

log = logging.getLogger("bench_retarget")

METRICS = (
    ("ik_frames_per_s", "IK fps", 1.0, "{:.0f}"),
    ("joint_limit_violations", "limit viol.", 1.0, "{:.0f}"),
    ("foot_slide_mean_m_per_s", "slide cm/s", 100.0, "{:.2f}"),
    ("scene_penetration_max_m", "pen. max cm", 100.0, "{:.1f}"),
    ("labelled_contact_float_ratio", "floating %", 100.0, "{:.1f}"),
    ("contact_gap_mean_m", "contact gap cm", 100.0, "{:.2f}"),
    ("jitter_mean_jerk_m_s3", "jerk m/s^3", 1.0, "{:.0f}"),
    ("ee_error_mean_m", "EE err cm", 100.0, "{:.1f}"),
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", type=Path, default=Path("/tmp/suite_real"))
    ap.add_argument("--robot", default="g1")
    ap.add_argument("--robot-path", type=Path, default=None)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--recordings", nargs="*", default=None, help="names (default: all)")
    ap.add_argument("--out", type=Path, default=Path("bench_retarget.json"))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    recs = sorted(p.parent for p in (args.suite / "recordings").glob("*/gt.npz"))
    if args.recordings:
        recs = [r for r in recs if r.name in args.recordings]
    if not recs:
        print(f"no recordings under {args.suite}/recordings", file=sys.stderr)
        return 2
    robot = load_robot(args.robot, args.robot_path)
    methods = {"ours": RetargetConfig(), "baseline": RetargetConfig.baseline()}
    rows = []
    for rec in recs:
        gt = np.load(rec / "gt.npz")
        scene_name = str(gt["scene_name"])
        scene = args.suite / "scenes" / f"{scene_name}.ply"
        motion = read_amass(rec / "gt.npz")
        world = build_world(robot, scene)
        for method, cfg in methods.items():
            runs = []
            for _ in range(args.runs):
                res = retarget_motion(motion, robot, scene, cfg, world=world)
                runs.append((res.ik_fps, res))
            fps = statistics.median(r[0] for r in runs)
            checks = robot_checks(runs[-1][1])
            s = dict(checks["summary"], ik_frames_per_s=fps)
            rows.append({
                "recording": rec.name, "scene": scene_name, "method": method, "frames": s["frames"],
                "contact_ratio": float(np.asarray(gt["contacts"]).mean()), "summary": s,
                "per_point_error_m": checks["per_point_error_m"], "ik_fps_runs": [r[0] for r in runs],
            })
            log.warning("%s %s: %s", rec.name, method, {k: round(s[k], 4) for k, *_ in METRICS})
    # Aggregate per method: medians over recordings (and over contact-labelled recordings for sliding).
    agg = {}
    for method in methods:
        rs = [r for r in rows if r["method"] == method]
        agg[method] = {k: float(np.median([r["summary"][k] for r in rs])) for k, *_ in METRICS}
        agg[method]["joint_limit_violations"] = int(sum(r["summary"]["joint_limit_violations"] for r in rs))
        agg[method]["ee_error_per_point_m"] = {k: float(np.mean([r["per_point_error_m"][k] for r in rs])) for k in rs[0]["per_point_error_m"]}
    # Means over the recordings that have labelled contacts in walking (some but not all frames).
    walk = {}
    for method in methods:
        rs = [r for r in rows if r["method"] == method and 0.0 < r["contact_ratio"] < 1.0]
        if rs:
            walk[method] = {k: float(np.mean([r["summary"][k] for r in rs])) for k, *_ in METRICS}
    machine = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(), "python": platform.python_version()}
    lines = ["| recording | method | frames | " + " | ".join(m[1] for m in METRICS) + " |", "|" + "---|" * (3 + len(METRICS))]
    for r in rows:
        lines.append(f"| {r['recording']} | {r['method']} | {r['frames']} | " + " | ".join(f.format(r["summary"][k] * sc) for k, _, sc, f in METRICS) + " |")
    for method in methods:
        lines.append(f"| **median (all)** | **{method}** | | " + " | ".join(f.format(agg[method][k] * sc) for k, _, sc, f in METRICS) + " |")
    for method in walk:
        lines.append(f"| **mean (walks)** | **{method}** | | " + " | ".join(f.format(walk[method][k] * sc) for k, _, sc, f in METRICS) + " |")
    table = "\n".join(lines)
    print(f"robot {robot.config.name}, {args.runs} runs each (IK fps = median of runs), machine: {machine}\n")
    print(table)
    print("\nmean end-effector error after scaling per point (cm), ours:")
    print(", ".join(f"{k} {100 * v:.1f}" for k, v in agg["ours"]["ee_error_per_point_m"].items()))
    write_json(args.out, {"robot": robot.config.name, "runs": args.runs, "machine": machine, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "rows": rows, "aggregate": agg, "walks_mean": walk, "table_markdown": table})
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
