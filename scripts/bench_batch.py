#!/usr/bin/env python
"""Benchmark ``lemo-phys batch`` throughput with 1 and 2 workers (physics-only mode).

Items: the ground-truth motions of a PROX-layout suite (``--suite``, default
``/tmp/suite_real``: ``recordings/*/gt.npz``, 100-150 frames at 30 fps each), written as
motion ``.npz`` files (AMASS-style, world z-up, metres, axis-angle) into one folder, then
``run_batch(folder, out, executor=..., jobs=J)`` with the physics checks (floor only, no
scene: every item gets the same world so the numbers measure the batch machinery and the
checks, not scene decomposition) for each ``J`` in ``--jobs``, ``--repeats`` times, each
into a fresh output folder (nothing is skipped). Reports per run: wall seconds including
the worker start-up (spawn + imports + body model), items/min, the median per-item seconds
inside the worker, and the workers' peak RSS (``ru_maxrss`` per worker process, and
``getrusage(RUSAGE_CHILDREN)`` of this process after the pool is gone); medians over the
repeats go to stdout and ``--out`` (JSON).

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/python scripts/bench_batch.py --jobs 1 2 --repeats 2 --copies 3 --simulate
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

from lemo_phys.app.batch import BatchConfig, run_batch
from lemo_phys.io.amass import write_motion_npz
from lemo_phys.io.gt import motion_from_gt
from lemo_phys.utils.atomic import write_json
from lemo_phys.utils.logs import setup_logging

log = logging.getLogger("bench_batch")


def make_items(suite: Path, folder: Path, limit: int | None, copies: int = 1) -> list[Path]:
    """Write the suite's ground-truth motions (each ``copies`` times) as motion files into ``folder``."""
    recs = sorted(p.parent for p in (suite / "recordings").glob("*/gt.npz"))[:limit]
    if not recs:
        raise SystemExit(f"{suite}: no recordings/*/gt.npz")
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for r in recs:
        motion = motion_from_gt(r)
        for c in range(copies):
            paths.append(write_motion_npz(folder / f"{r.name}_c{c}.npz", motion))
    return paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", type=Path, default=Path("/tmp/suite_real"))
    ap.add_argument("--items", type=int, default=None, help="use the first N recordings (default all)")
    ap.add_argument("--copies", type=int, default=1, help="each motion this many times (amortises worker start-up)")
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--executor", choices=["local", "ray"], default="local")
    ap.add_argument("--simulate", action="store_true", help="include the PD-tracking simulation check")
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_batch.json"))
    args = ap.parse_args()
    setup_logging()
    for noisy in ("lemo_phys",):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    work = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    items = make_items(args.suite, work / "motions", args.items, args.copies)
    frames = []
    import numpy as np

    for p in items:
        with np.load(p) as d:
            frames.append(int(d["trans"].shape[0]))
    cfg = BatchConfig(simulate=args.simulate)
    runs: dict[int, list[dict]] = {}
    for jobs in args.jobs:
        for rep in range(args.repeats):
            out = work / f"out_j{jobs}_r{rep}"
            t0 = time.perf_counter()
            res = run_batch(work / "motions", out, executor=args.executor, jobs=jobs, config=cfg, progress=False)
            wall = time.perf_counter() - t0
            ok = [r for r in res.results if r["status"] != "error"]
            run = {
                "jobs": jobs, "repeat": rep, "wall_s": wall, "items": len(res.results), "errors": res.count("error"),
                "items_per_min": 60.0 * len(res.results) / wall,
                "median_item_s": statistics.median(r["seconds"] for r in ok) if ok else None,
                "startup_overhead_s": wall - sum(r["seconds"] for r in ok) / jobs,
                "steady_items_per_min": 60.0 * jobs / statistics.median(r["seconds"] for r in ok) if ok else None,
                "max_worker_peak_rss_mb": max((r.get("peak_rss_mb") or 0.0) for r in ok) if ok else None,
                "load_avg_1min": os.getloadavg()[0],
            }  # fmt: skip
            runs.setdefault(jobs, []).append(run)
            log.warning("jobs=%d repeat=%d: %.1f s, %.2f items/min, median item %.2f s, worker peak RSS %.0f MiB, load %.1f",
                        jobs, rep, wall, run["items_per_min"], run["median_item_s"] or float("nan"),
                        run["max_worker_peak_rss_mb"] or float("nan"), run["load_avg_1min"])  # fmt: skip
    children_peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    summary = {
        "executor": args.executor, "simulate": args.simulate, "items": len(items), "frames": frames,
        "cpu_count": os.cpu_count(), "children_peak_rss_mb": children_peak_mb,
        "median": {j: {k: statistics.median(r[k] for r in rs) for k in ("wall_s", "items_per_min", "median_item_s", "startup_overhead_s", "steady_items_per_min", "max_worker_peak_rss_mb")}
                   for j, rs in runs.items()},
        "runs": runs,
    }  # fmt: skip
    write_json(args.out, summary)
    print(f"{len(items)} items ({sum(frames)} frames), executor {args.executor}, simulate={args.simulate}, {os.cpu_count()} CPUs")
    print(f"load average (1 min) during the runs: {[round(r['load_avg_1min'], 1) for rs in runs.values() for r in rs]}")
    print("| jobs | wall s | items/min | median item s | start-up overhead s | steady items/min | worker peak RSS MiB |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for j, m in summary["median"].items():
        print(f"| {j} | {m['wall_s']:.1f} | {m['items_per_min']:.2f} | {m['median_item_s']:.2f} | {m['startup_overhead_s']:.1f} "
              f"| {m['steady_items_per_min']:.1f} | {m['max_worker_peak_rss_mb']:.0f} |")
    print(f"peak RSS of any worker process (RUSAGE_CHILDREN): {children_peak_mb:.0f} MiB; wrote {args.out}")


if __name__ == "__main__":
    main()
