#!/usr/bin/env python
"""Seconds per fit stage on one recording, repeated from scratch; medians reported.

    python scripts/bench_fit_speed.py REC [--scene SCENE.ply] [--repeats 3] [--threads 1] [--frames 100]

Each repeat fits into a fresh temporary folder (no resuming); the scene SDF and the Anny
cache are warm (built before the first repeat), as they are for any second run.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rec", type=Path)
    ap.add_argument("--scene", type=Path, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from lemo_phys.body import load_body_model
    from lemo_phys.fit.pipeline import FitConfig, fit_recording
    from lemo_phys.fit.scene_field import load_scene_field

    model = load_body_model("anny")
    sdf = load_scene_field(args.scene)
    runs = []
    for r in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            rec = fit_recording(args.rec, Path(tmp), args.scene, config=FitConfig(), model=model, scene_field=sdf)
            total = time.perf_counter() - t0
        row = {f"stage{k}": v["seconds"] for k, v in rec["stages"].items()}
        row.update(read=rec["read_seconds"], total=total, frames=rec["frames"])
        runs.append(row)
        print(json.dumps(row), flush=True)
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    machine = f"{platform.machine()}, {torch.get_num_threads()} torch thread(s)"
    print(f"median of {args.repeats} ({machine}): " + ", ".join(f"{k} {v:.1f}" for k, v in med.items()))


if __name__ == "__main__":
    main()
