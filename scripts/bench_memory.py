#!/usr/bin/env python
"""Peak memory (RSS) of fitting a long recording with sliding windows vs a short one.

    OMP_NUM_THREADS=1 python scripts/bench_memory.py [--frames 200 2000] [--work DIR] [--json OUT.json]

For each length a synthetic walking-in-place recording (``synthetic_walk``, slow glide so the
body stays in the demo room) is rendered at the reduced ``small_calibration()`` image sizes,
then fitted (Stages 1 and 2, reduced iterations: the memory pattern is the same as with the
default iterations, only the run time differs) in a fresh child process, so each peak RSS
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``) belongs to one fit alone. Bounded memory
means the 2000-frame peak is a small multiple of the 200-frame one: what grows with the
length is only the per-frame observation arrays (keypoints, downsampled masks and depth)
and the per-frame parameters, never the optimisation graph (one window at a time).

Units: RSS in MiB, times in seconds. World frame z up, metres; quaternions are not used here.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

log = logging.getLogger("bench_memory")

REC_FMT = "SynDemo_mem{frames}_01"


def _child_fit(rec: Path, out: Path, scene: Path, window: int, stride: int, iterations: int) -> None:
    """Fit one recording in this (child) process and print a JSON line with its peak RSS."""
    import torch

    torch.set_num_threads(1)
    from lemo_phys.body import load_body_model
    from lemo_phys.fit.pipeline import FitConfig, fit_recording
    from lemo_phys.fit.stage1 import Stage1Config
    from lemo_phys.fit.temporal import TemporalConfig

    model = load_body_model("anny")
    rss_model = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    cfg = FitConfig(
        stages=(1, 2),
        stage1=Stage1Config(root_iterations=max(2, iterations // 2), iterations=iterations),
        stage2=TemporalConfig(window=window, stride=stride, iterations=iterations),
    )
    t0 = time.perf_counter()
    record = fit_recording(rec, out, scene, config=cfg, model=model)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB -> MiB
    print(json.dumps({"frames": record["frames"], "peak_rss_mib": peak, "rss_after_model_mib": rss_model, "fit_seconds": seconds}), flush=True)


def _synthesise(work: Path, frames: int) -> Path:
    from lemo_phys.body import load_body_model
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.noise import NoiseConfig
    from lemo_phys.synth.placement import PlacementConfig
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    name = REC_FMT.format(frames=frames)
    work = work / f"len{frames}"  # one PROX root per length: each recording has its own camera
    rec = work / "recordings" / name
    if (rec / "gt.npz").is_file():
        return rec
    model = load_body_model("anny")
    # a slow glide (0.02 m/s): 2000 frames cover 1.3 m, so the person stays in the room
    walk = synthetic_walk(model, frames, speed_mps=0.02)
    return synthesize_recording(
        walk, load_demo_scene(), work, name, placement=PlacementConfig(mode="walk"), noise=NoiseConfig.none(),
        seed=3, calibration=small_calibration(), body_model=model, progress=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, nargs="+", default=[200, 2000])
    ap.add_argument("--work", type=Path, default=None, help="folder for the synthetic recordings (default: a temporary one)")
    ap.add_argument("--window", type=int, default=100)
    ap.add_argument("--stride", type=int, default=70)
    ap.add_argument("--iterations", type=int, default=4, help="L-BFGS iterations per window and stage")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    ap.add_argument("--_child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if args._child:
        rec, out, scene = (Path(p) for p in args._child)
        _child_fit(rec, out, scene, args.window, args.stride, args.iterations)
        return

    import torch

    torch.set_num_threads(1)
    tmp = None
    if args.work is None:
        tmp = tempfile.TemporaryDirectory()
        work = Path(tmp.name)
    else:
        work = args.work
        work.mkdir(parents=True, exist_ok=True)
    rows = []
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    for frames in args.frames:
        t0 = time.perf_counter()
        rec = _synthesise(work, frames)
        synth_s = time.perf_counter() - t0
        scene = rec.parent.parent / "scenes" / "SynDemo.ply"
        with tempfile.TemporaryDirectory() as out:
            cmd = [sys.executable, __file__, "--window", str(args.window), "--stride", str(args.stride),
                   "--iterations", str(args.iterations), "--_child", str(rec), out, str(scene)]  # fmt: skip
            res = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if res.returncode != 0:
            sys.stderr.write(res.stderr[-4000:])
            raise SystemExit(f"fit of {rec} failed (exit {res.returncode})")
        row = json.loads(res.stdout.strip().splitlines()[-1])
        row["synth_seconds"] = synth_s
        rows.append(row)
        log.info("%s", json.dumps(row))
    base = rows[0]
    machine = f"{platform.machine()}, 1 torch thread, window {args.window}/stride {args.stride}, {args.iterations} iterations"
    print(f"peak RSS ({machine}):")
    for r in rows:
        print(f"  {r['frames']:5d} frames: {r['peak_rss_mib']:7.0f} MiB peak ({r['peak_rss_mib'] - r['rss_after_model_mib']:6.0f} MiB above the loaded body model), "
              f"fit {r['fit_seconds']:.0f} s, x{r['peak_rss_mib'] / base['peak_rss_mib']:.2f} of the {base['frames']}-frame peak")  # fmt: skip
    if args.json is not None:
        from lemo_phys.utils.atomic import write_json

        write_json(args.json, {"machine": machine, "runs": rows})
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
