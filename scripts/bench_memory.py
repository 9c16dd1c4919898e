#!/usr/bin/env python
"""Peak memory (RSS) of fitting a long recording with sliding windows vs a short one.

    OMP_NUM_THREADS=1 python scripts/bench_memory.py [--frames 300 1000 5000] [--runs 3] [--eager]
        [--depth-div 4] [--work DIR] [--json OUT.json]

For each length a synthetic walking-in-place recording (``synthetic_walk``, slow glide so the
body stays in the demo room) is rendered at the reduced ``small_calibration()`` image sizes
(``--depth-div 1`` renders the depth camera at Kinect resolution, 512x424: slower), then
fitted (Stages 1 and 2, reduced iterations: the memory pattern is the same as with the
default iterations, only the run time differs) in a fresh child process, so each peak RSS
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``) belongs to one fit alone; with ``--runs`` the
median over that many fits per length. The recordings are kept in ``--work`` and reused (the
5000-frame one takes minutes to render).

Bounded memory means the 5000-frame peak is about the 300-frame one: the masks and depth
images are streamed per window (``lemo_phys.fit.observations.FrameImages``), so what grows
with the length is only the small per-frame arrays (keypoints, point clouds of 250 points,
per-frame parameters and visibility flags: a few KiB a frame), never the images or the
optimisation graph (one window at a time). ``--eager`` fits with every image in memory (the
loader before streaming, ``load_observations(stream=False)``) for comparison.

Units: RSS in MiB, times in seconds. World frame z up, metres; quaternions are not used here.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

log = logging.getLogger("bench_memory")

REC_FMT = "SynDemo_mem{frames}_01"


def _child_fit(rec: Path, out: Path, scene: Path, window: int, stride: int, iterations: int, eager: bool = False) -> None:
    """Fit one recording in this (child) process and print a JSON line with its peak RSS."""
    import torch

    torch.set_num_threads(1)
    from lemo_phys.body import load_body_model
    from lemo_phys.fit.pipeline import FitConfig, fit_recording

    if eager:
        import functools

        import lemo_phys.fit.pipeline as pipeline
        from lemo_phys.fit.observations import load_observations

        pipeline.load_observations = functools.partial(load_observations, stream=False)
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


def _child_sweep(rec: Path, scene: Path, window: int, stride: int, eager: bool = False) -> None:
    """``--mode windows``: the fit's observation path without its optimisation, in this (child)
    process: load the observations, build the fit problem, and for every Stage 2/3 window run
    the two readers of the images (``FitProblem.refresh_visibility`` on the depth images,
    Stage 3's ``marker_occlusion`` on depth and masks) at a rest-pose body placed on the
    person's point cloud. Prints a JSON line with the peak RSS."""
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from lemo_phys.body import load_body_model
    from lemo_phys.body.markers import SSM2_81
    from lemo_phys.body.model import BodyParams
    from lemo_phys.fit.observations import load_observations
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import load_scene_field
    from lemo_phys.fit.stage3 import marker_occlusion
    from lemo_phys.fit.windows import make_windows

    model = load_body_model("anny")
    rss_model = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    t0 = time.perf_counter()
    obs = load_observations(rec, stream=False) if eager else load_observations(rec)
    problem = FitProblem(model, obs, load_scene_field(scene), Priors())
    T = obs.num_frames
    pts, ok = obs.points_in_world(), obs.points_valid
    centre = np.where(ok.any(1)[:, None], (pts * ok[..., None]).sum(1) / np.maximum(ok.sum(1), 1)[:, None], 0.0)
    params = BodyParams.zeros(T, model.num_joints, torch.zeros(1, model.num_betas))
    params.transl[:] = torch.as_tensor(centre, dtype=torch.float32)
    hidden = 0.0
    for w in make_windows(T, window, stride):
        sl, p = slice(w.start, w.stop), params.slice(w.start, w.stop)
        problem.refresh_visibility(p, sl)
        with torch.no_grad():
            m81 = model(p, return_vertices=False, markers=SSM2_81).markers.double().numpy()
        hidden += float(marker_occlusion(problem, m81, sl).mean())
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"frames": T, "peak_rss_mib": peak, "rss_after_model_mib": rss_model, "fit_seconds": seconds}), flush=True)


def _synthesise(work: Path, frames: int, depth_div: int = 4) -> Path:
    from lemo_phys.body import load_body_model
    from lemo_phys.scene import load_demo_scene
    from lemo_phys.synth.motion import synthetic_walk
    from lemo_phys.synth.noise import NoiseConfig
    from lemo_phys.synth.placement import PlacementConfig
    from lemo_phys.synth.recording import synthesize_recording
    from lemo_phys.synth.testing import small_calibration

    name = REC_FMT.format(frames=frames)
    work = work / (f"len{frames}" + (f"_d{depth_div}" if depth_div != 4 else ""))  # one PROX root per length: each recording has its own camera
    rec = work / "recordings" / name
    if (rec / "gt.npz").is_file():
        return rec
    model = load_body_model("anny")
    # a slow glide (0.02 m/s): 2000 frames cover 1.3 m, so the person stays in the room
    walk = synthetic_walk(model, frames, speed_m_per_s=0.02)
    return synthesize_recording(
        walk, load_demo_scene(), work, name, placement=PlacementConfig(mode="walk"), noise=NoiseConfig.none(),
        seed=3, calibration=small_calibration(depth_div=depth_div), body_model=model, progress=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, nargs="+", default=[300, 1000, 5000])
    ap.add_argument("--runs", type=int, default=1, help="fits per length (fresh processes); the median peak is reported")
    ap.add_argument("--eager", action="store_true", help="keep every mask and depth image in memory (the loader before streaming)")
    ap.add_argument("--depth-div", type=int, default=4, help="depth image size = Kinect's / this (1: 512x424)")
    ap.add_argument("--mode", choices=("fit", "windows"), default="fit",
                    help="fit: Stages 1-2 (slow: ~2 s a frame on a busy 2-core machine); windows: the fit's "
                         "observation path per window without the optimisation (minutes for 5000 frames)")  # fmt: skip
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
        if args.mode == "windows":
            _child_sweep(rec, scene, args.window, args.stride, args.eager)
        else:
            _child_fit(rec, out, scene, args.window, args.stride, args.iterations, args.eager)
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
        rec = _synthesise(work, frames, args.depth_div)
        synth_s = time.perf_counter() - t0
        scene = rec.parent.parent / "scenes" / "SynDemo.ply"
        runs = []
        for _ in range(max(1, args.runs)):
            with tempfile.TemporaryDirectory() as out:
                cmd = [sys.executable, __file__, "--window", str(args.window), "--stride", str(args.stride),
                       "--iterations", str(args.iterations), "--mode", args.mode, *(["--eager"] if args.eager else []), "--_child", str(rec), out, str(scene)]  # fmt: skip
                res = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if res.returncode != 0:
                sys.stderr.write(res.stderr[-4000:])
                raise SystemExit(f"fit of {rec} failed (exit {res.returncode})")
            runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
            log.info("%s", json.dumps(runs[-1]))
        row = {k: statistics.median(r[k] for r in runs) for k in ("peak_rss_mib", "rss_after_model_mib", "fit_seconds")}
        row.update(frames=runs[0]["frames"], runs=len(runs), peak_rss_runs_mib=[r["peak_rss_mib"] for r in runs], synth_seconds=synth_s)
        rows.append(row)
    base = rows[0]
    loader = "eager (all images in memory)" if args.eager else "streamed images"
    what = f"{args.iterations} iterations" if args.mode == "fit" else "observation path only (--mode windows)"
    machine = (f"{platform.machine()}, {os.cpu_count()} CPUs, 1 torch thread, depth images 1/{args.depth_div} Kinect size, {loader}, "
               f"window {args.window}/stride {args.stride}, {what}")  # fmt: skip
    print(f"peak RSS ({machine}; median of {args.runs} run(s)):")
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
