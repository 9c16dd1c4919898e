#!/usr/bin/env python
"""Which tracking controller makes the demo's simulated bodies: feed-forward vs MPC on the demo's motions.

Runs the physics checks with the tracking check (``CheckConfig.tracking_controller`` =
``feedforward`` and ``mpc``) on the ground truth of the demo recording and on the fitted stages of a
demo output folder (``<demo>/fit/stage<k>.npz``), in the demo room, ``--repeats`` times, and
prints one row per (controller, motion): the tracking numbers (mean joint error, median residual
root force, time of a fall; the same on every repeat when the controller is deterministic) and the
median wall time of the tracking and of the whole check. Times are wall clock on whatever machine
runs it (say which, and how loaded).

    MUJOCO_GL=egl .venv/bin/python scripts/bench_demo_tracking.py --demo /tmp/h2/demo --repeats 3
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import statistics
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--demo", type=Path, required=True, help="a `lemo-phys demo` output folder (its fit/stage*.npz)")
    ap.add_argument("--motions", default="ground_truth,stage3", help="comma list of ground_truth, stage1, stage2, stage3")
    ap.add_argument("--controllers", default="feedforward,mpc")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    from lemo_phys.app.demo import DEMO_RECORDING
    from lemo_phys.body import load_body_model
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.gt import motion_from_gt
    from lemo_phys.paths import cache_dir
    from lemo_phys.physics.checks import CheckConfig
    from lemo_phys.physics.human import PipelineConfig, build_human_world, check_human_motion
    from lemo_phys.scene import DEMO_SCENE_PLY, open_scene

    recs = sorted(cache_dir("demo").glob(f"prox-*/recordings/{DEMO_RECORDING}"), key=lambda p: p.stat().st_mtime)
    if not recs:
        raise SystemExit("no demo recording in the cache: run `lemo-phys demo` first")
    scene = open_scene(DEMO_SCENE_PLY)
    motions = {}
    for label in args.motions.split(","):
        motions[label] = motion_from_gt(recs[-1]) if label == "ground_truth" else read_amass(args.demo / "fit" / f"{label}.npz")
    body = load_body_model(next(iter(motions.values())).body_model)
    rows = []
    print(f"machine: {platform.machine()}, {platform.processor() or '?'}; recording {recs[-1]}")
    print("| controller | motion | frames | fell at (s) | mean joint error (mm) | median residual (m g) | tracking s (median) | check s (median) |")
    print("|---|---|---|---|---|---|---|---|")
    for ctrl in args.controllers.split(","):
        cfg = PipelineConfig(checks=replace(CheckConfig(), tracking_controller=ctrl), simulate=True)
        for label, m in motions.items():
            world = build_human_world(body, m.betas, scene.mesh, floor_z=scene.floor_z, cfg=cfg)
            runs = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                r = check_human_motion(m, scene.mesh, body=body, world=world, floor_z=scene.floor_z, cfg=cfg, name=label)
                s = r.summary
                runs.append({"check_s": time.perf_counter() - t0, "tracking_s": s["seconds_tracking"], "err_mm": 1000 * s["mean_tracking_error_m"],
                             "median_residual_m_g": s["median_residual_force_m_g"], "fall_s": s["time_to_fall_s"]})  # fmt: skip
            row = {"controller": ctrl, "motion": label, "frames": r.n_frames, "runs": runs,
                   "tracking_s_median": statistics.median(x["tracking_s"] for x in runs),
                   "check_s_median": statistics.median(x["check_s"] for x in runs)}  # fmt: skip
            rows.append(row)
            last = runs[-1]
            fall = "no fall" if last["fall_s"] is None else f"{last['fall_s']:.2f}"
            errs = sorted({round(x["err_mm"], 1) for x in runs})
            print(f"| {ctrl} | {label} | {r.n_frames} | {fall} | {'/'.join(map(str, errs))} | {last['median_residual_m_g']:.4f} | "
                  f"{row['tracking_s_median']:.1f} | {row['check_s_median']:.1f} |", flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
