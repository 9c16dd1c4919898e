#!/usr/bin/env python
"""Seconds per fit stage on one recording, repeated from scratch; medians reported.

    python scripts/bench_fit_speed.py REC [--scene SCENE.ply] [--repeats 3] [--threads 1] [--eval] [--json OUT.jsonl]
    python scripts/bench_fit_speed.py REC [--scene SCENE.ply] --evaluations 20 [--threads 1]

Each repeat fits into a fresh temporary folder (no resuming); the scene SDF and the Anny
cache are warm (built before the first repeat), as they are for any second run. ``--threads
0`` keeps torch's default (what the CLI runs with). Each stage is reported as wall seconds
(``stageN``, the pipeline's own timer) and as this process's CPU seconds (``stageN_cpu``, all
threads; on a loaded machine the CPU time is the steadier measure of the work; Stage 1 includes
the flip repair, as the wall timer does). With ``--eval`` and a synthetic recording
(``gt.npz``), the last repeat's stages are scored against the ground truth in the same run
(MPJPE, occluded MPJPE, PSKL-J, skating), so a speed-up that costs accuracy shows. Compare two
versions of the code by running this script alternately with each on ``PYTHONPATH`` (a loaded
machine drifts): the medians of each are only comparable when interleaved.

A whole fit is chaotic in its inputs: a change at float-rounding level (another but equally
near neighbour in E_D) changes how many L-BFGS iterations and evaluations each phase runs, so
two versions' fit times differ by their work as well as their speed. ``--evaluations N`` times
the work unit instead: N Stage-1 energy evaluations with their backward pass (the last weight
stage: every Stage-1 term on) at the root-initialised start, and N visibility refreshes, on the
recording's first 100 frames; median seconds of each (wall and CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch

#: metrics printed per stage with --eval (keys of lemo_phys.fit.evaluate's stage rows)
EVAL_KEYS = ("MPJPE_m", "MPJPE_occluded_m", "PSKL_J_PA", "PSKL_J_AP", "skating_ratio")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rec", type=Path)
    ap.add_argument("--scene", type=Path, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0 = torch's default, as the CLI)")
    ap.add_argument("--eval", action="store_true", help="score the last repeat against the recording's gt.npz")
    ap.add_argument("--json", type=Path, default=None, help="append one JSON line per repeat (and the metrics) here")
    ap.add_argument("--evaluations", type=int, default=0, help="time this many Stage-1 evaluations instead of whole fits")
    args = ap.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    if args.evaluations > 0:
        per_evaluation(args)
        return

    import lemo_phys
    from lemo_phys.body import load_body_model
    from lemo_phys.fit.pipeline import FitConfig, fit_recording
    from lemo_phys.fit.scene_field import load_scene_field

    model = load_body_model("anny")
    sdf = load_scene_field(args.scene)
    cpu = _count_stage_cpu()
    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}, {torch.get_num_threads()} torch thread(s)"
    code = str(Path(lemo_phys.__file__).parent)
    runs = []
    metrics = None
    for r in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            cpu.clear()
            t0, c0 = time.perf_counter(), time.process_time()
            rec = fit_recording(args.rec, Path(tmp), args.scene, config=FitConfig(), model=model, scene_field=sdf)
            total, total_cpu = time.perf_counter() - t0, time.process_time() - c0
            if args.eval and r == args.repeats - 1:
                from lemo_phys.fit.evaluate import evaluate_fit

                metrics = evaluate_fit(Path(tmp), args.rec, sdf.sdf, model)["stages"]
        row = {f"stage{k}": v["seconds"] for k, v in rec["stages"].items()}
        row.update({f"stage{k}_cpu": v for k, v in cpu.items()})
        row.update(read=rec["read_seconds"], total=total, total_cpu=total_cpu, frames=rec["frames"])
        runs.append(row)
        line = {"rec": args.rec.name, "repeat": r, "code": code, "machine": machine, **row}
        print(json.dumps(line), flush=True)
        if args.json is not None:
            with args.json.open("a") as f:
                f.write(json.dumps(line) + "\n")
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    print(f"median of {args.repeats} ({machine}): " + ", ".join(f"{k} {v:.1f}" for k, v in med.items()))
    if metrics is not None:
        for stage, m in metrics.items():
            vals = {k: round(float(m[k]), 4) for k in EVAL_KEYS if k in m}
            print(f"{stage}: " + ", ".join(f"{k} {v}" for k, v in vals.items()))
            if args.json is not None:
                with args.json.open("a") as f:
                    f.write(json.dumps({"rec": args.rec.name, "code": code, "stage": stage, **vals}) + "\n")


def _count_stage_cpu() -> dict[int, float]:
    """Wrap the pipeline's stage functions so that each stage's CPU seconds (this process,
    all threads) land in the returned dict, keyed by stage number: Stage 1 = the windowed fit and
    the flip repair, Stages 2 and 3 = the first and second :func:`fit_temporal` call of a fit.
    Timing only; the functions' results are unchanged."""
    import functools

    from lemo_phys.fit import pipeline

    cpu: dict[int, float] = {}

    def timed(fn, stage_of):
        @functools.wraps(fn)
        def wrapper(*a, **k):
            c0 = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                stage = stage_of()
                cpu[stage] = cpu.get(stage, 0.0) + time.process_time() - c0

        return wrapper

    pipeline._fit_stage1_windows = timed(pipeline._fit_stage1_windows, lambda: 1)
    pipeline.repair_flips = timed(pipeline.repair_flips, lambda: 1)
    pipeline.fit_temporal = timed(pipeline.fit_temporal, lambda: 2 if 2 not in cpu else 3)
    return cpu


def per_evaluation(args: argparse.Namespace) -> None:
    """Median seconds of one Stage-1 energy evaluation + backward, and of one visibility refresh."""
    import lemo_phys
    from lemo_phys.body import load_body_model
    from lemo_phys.fit.init import initialise_root
    from lemo_phys.fit.observations import load_observations
    from lemo_phys.fit.problem import FitProblem, Priors
    from lemo_phys.fit.scene_field import load_scene_field
    from lemo_phys.fit.stage1 import Stage1Config
    from lemo_phys.priors.pose_prior import PosePrior

    model = load_body_model("anny")
    obs = load_observations(args.rec)
    obs = obs.slice(0, min(100, obs.num_frames))
    problem = FitProblem(model, obs, load_scene_field(args.scene), Priors(pose=PosePrior.load()))
    params = initialise_root(model, obs, model.default_betas().reshape(1, -1).float())
    problem.refresh_visibility(params)  # reads the frames' images once
    weights = Stage1Config().schedule[-1]
    variables = [params.global_orient, params.transl, params.body_pose]
    for v in variables:
        v.requires_grad_(True)
    times: dict[str, list[float]] = {"evaluation": [], "evaluation_cpu": [], "refresh": [], "refresh_cpu": []}
    energy = None
    for _ in range(args.evaluations):
        t0, c0 = time.perf_counter(), time.process_time()
        total, terms = problem.energy(params, weights)
        total.backward()
        times["evaluation"].append(time.perf_counter() - t0)
        times["evaluation_cpu"].append(time.process_time() - c0)
        energy = terms["total"]
        t0, c0 = time.perf_counter(), time.process_time()
        problem.refresh_visibility(params.detach())
        times["refresh"].append(time.perf_counter() - t0)
        times["refresh_cpu"].append(time.process_time() - c0)
    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}, {torch.get_num_threads()} torch thread(s)"
    med = {k: statistics.median(v) for k, v in times.items()}
    row = {"rec": args.rec.name, "frames": obs.num_frames, "code": str(Path(lemo_phys.__file__).parent), "machine": machine, "energy": energy, **med}
    print(json.dumps(row))
    if args.json is not None:
        with args.json.open("a") as f:
            f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
