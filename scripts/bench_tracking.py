#!/usr/bin/env python
"""Calibrate the tracking controller (``lemo_phys.physics.tracking``) on known answers.

The windows of ``scripts/bench_checks.py`` (every accepted clip of the chosen split(s) of an
ingested clip folder, cut into up to ``--windows`` windows of ``--frames`` frames and placed in
a suite scene by its :func:`place`) are tracked in simulation clean and with the corruptions of
that benchmark that need a force no contact gives (:func:`bench_checks.corrupt`):

| corruption | what is done | expected |
| --- | --- | --- |
| float +3 cm | whole body 3 cm up | residual above threshold, or a fall |
| teleport 10 cm | from the middle frame on, 10 cm further along the heading | residual or fall |
| slide 0.15 m/s | the body drifts sideways at 0.15 m/s (stance feet slide) | residual, fall, or the stance glide (planted reference soles glide in one direction over planted simulated ones) |
| speed 1.5x | the same frames played 1.5 times faster | none needed: performable (``docs/tracking.md`` "Round 6", ``scripts/tracking_speed_feasibility.py``) |

Per window and motion it records the tracking summary (fall, mean joint error, median residual
force, speed) to ``--out`` (JSON lines, resumable) and prints per row the medians and the share
judged "pass" (tracked to the end without a fall, mean joint error <= ``max_tracking_error``,
median residual <= ``max_median_residual_force`` of :class:`CheckConfig`, or ``--config``).
Choose thresholds on the tuning split(s) (``--split train,val``); report ``--split test``.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_tracking.py --clips /tmp/ingest_tune /tmp/ingest_val --split train,val --out /tmp/track_tune.jsonl

``--controller mpc`` runs the sampling-based MPC of ``lemo_phys.physics.tracking_mpc`` instead
(``--config`` then overrides ``MpcTrackingConfig`` fields; ``--kinds`` limits the motions).
``--only`` picks clips by name, ``--statistic median|mean|p90`` judges another residual statistic
over the frames, ``--series`` also stores each motion's per-frame joint error and residual force.
MPC seeds: ``--config '{"seed": S}'``, one output file per seed; ``scripts/tracking_rule_search.py
--seeds`` judges the files as ``CheckConfig.tracking_seeds`` would (median run per criterion).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_checks import bench_rooms, corrupt, place, read_clips, read_done, windows_of, world_with_box  # noqa: E402

log = logging.getLogger("bench_tracking")

CORRUPTIONS = ("float +3 cm", "teleport 10 cm", "slide 0.15 m/s", "speed 1.5x")
ROWS = ("clean",) + CORRUPTIONS


#: the residual statistics a threshold may be put on (keys of ``TrackingResult.summary()``)
STATISTICS = {"median": "median_residual_force_m_g", "mean": "mean_residual_force_m_g", "p90": "p90_residual_force_m_g"}


def judge(s: dict, max_err: float, max_res: float, statistic: str = "median") -> bool:
    """Pass: tracked to the end without a fall, joint error and the residual ``statistic`` within their limits."""
    r = s.get(STATISTICS[statistic])
    return (not s["fell"]) and s["mean_joint_error_m"] is not None and s["mean_joint_error_m"] <= max_err and r is not None and r <= max_res


def print_table(records: list[dict], max_err: float, max_res: float, statistic: str = "median") -> None:
    recs = [r for r in records if "results" in r]
    if not recs:
        print("no windows tracked")
        return
    print(f"\n{len(recs)} windows from {len({r['clip'] for r in recs})} clips; medians over windows; "
          f"pass = no fall, mean joint error <= {100 * max_err:.1f} cm, {statistic} residual <= {max_res:.3f} m g\n")
    print("| motion | windows | fell % | mean joint error (cm) | median residual force (m g) | mean residual (m g) | p95 residual (m g) | pass % | s per 100 frames |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in ROWS:
        ss = [r["results"][row] for r in recs if row in r["results"]]
        if not ss:
            continue
        err = np.array([np.nan if s["mean_joint_error_m"] is None else s["mean_joint_error_m"] for s in ss], dtype=float)
        res = np.array([np.nan if s["median_residual_force_m_g"] is None else s["median_residual_force_m_g"] for s in ss], dtype=float)
        p95 = np.array([np.nan if s["p95_residual_force_m_g"] is None else s["p95_residual_force_m_g"] for s in ss], dtype=float)
        mres = np.array([np.nan if s.get("mean_residual_force_m_g") is None else s["mean_residual_force_m_g"] for s in ss], dtype=float)
        fell = 100.0 * np.mean([s["fell"] for s in ss])
        ok = 100.0 * np.mean([judge(s, max_err, max_res, statistic) for s in ss])
        spd = np.median([s["seconds_per_100_frames"] for s in ss])
        print(f"| {row} | {len(ss)} | {fell:.0f} | {100 * np.nanmedian(err):.1f} | {np.nanmedian(res):.3f} | {np.nanmedian(mres):.3f} | {np.nanmedian(p95):.3f} | {ok:.0f} | {spd:.1f} |")
    print("\nquantiles 5 / 50 / 95 % per row (for choosing thresholds):")
    for key in ("mean_joint_error_m", "max_joint_error_m") + tuple(STATISTICS.values()):
        cells = []
        for row in ROWS:
            v = np.array([np.nan if r["results"][row].get(key) is None else r["results"][row][key] for r in recs if row in r["results"]], dtype=float)
            q = np.nanpercentile(v, [5, 50, 95]) if np.isfinite(v).any() else [np.nan] * 3
            cells.append(f"{row}: " + " / ".join(f"{x:.3g}" for x in q))
        print(f"  {key}: " + "; ".join(cells))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=Path, required=True, nargs="+", help="ingested clip folder(s) (manifest.json)")
    ap.add_argument("--split", default="val", help="train | val | test | comma-separated")
    ap.add_argument("--out", type=Path, required=True, help="JSON lines, one per window (resumable)")
    ap.add_argument("--frames", type=int, default=100, help="window length, frames (30 fps)")
    ap.add_argument("--windows", type=int, default=1, help="windows per clip")
    ap.add_argument("--limit", type=int, default=None, help="first N clips only")
    ap.add_argument("--only", default=None, help="these clips only (comma-separated manifest clip names, e.g. 02_01,001_acted)")
    ap.add_argument("--config", default="{}", help="overrides as JSON: TrackingControlConfig fields, or with --controller mpc "
                    "MpcTrackingConfig fields (its nominal controller's as \"nominal\": {...})")
    ap.add_argument("--kinds", default=",".join(ROWS), help="motions to track, comma-separated (default: all rows)")
    ap.add_argument("--controller", choices=("feedforward", "mpc"), default="feedforward",
                    help="feedforward: physics/tracking.py; mpc: sampling-based MPC, physics/tracking_mpc.py")
    ap.add_argument("--max-error", type=float, default=None, help="judge with this mean joint error limit, m (default: CheckConfig)")
    ap.add_argument("--max-residual", type=float, default=None, help="judge with this residual limit, m g (default: CheckConfig)")
    ap.add_argument("--statistic", choices=tuple(STATISTICS), default=None,
                    help="residual statistic judged over a window's frames (default: CheckConfig.tracking_residual_statistic)")
    ap.add_argument("--series", action="store_true", help="also store each motion's per-frame joint error and residual force")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    for name in ("lemo_phys", "trimesh"):
        logging.getLogger(name).setLevel(logging.WARNING)

    from lemo_phys.body import load_body_model
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import slice_motion
    from lemo_phys.physics.checks import CheckConfig
    from lemo_phys.physics.humanoid import build_humanoid
    from lemo_phys.physics.qpos import motion_to_qpos
    from lemo_phys.physics.scene import decompose_scene
    from lemo_phys.physics.tracking import TrackingControlConfig, track_motion

    over = json.loads(args.config)
    if args.controller == "mpc":
        from lemo_phys.physics.tracking_mpc import MpcTrackingConfig, track_motion_mpc

        nominal = replace(TrackingControlConfig(), **over.pop("nominal", {}))
        if "offset_parts" in over:
            over["offset_parts"] = tuple(over["offset_parts"])
        mcfg = replace(MpcTrackingConfig(nominal=nominal), **over)

        def track(world, qpos, fps, floor_z):
            return track_motion_mpc(world, qpos, fps, mcfg.with_floor_z(floor_z))
    else:
        tcfg = replace(TrackingControlConfig(), **over)

        def track(world, qpos, fps, floor_z):
            return track_motion(world, qpos, fps, replace(tcfg, floor_z_m=floor_z))
    ccfg = CheckConfig()
    max_err = args.max_error if args.max_error is not None else ccfg.max_tracking_error
    max_res = args.max_residual if args.max_residual is not None else ccfg.max_median_residual_force
    statistic = args.statistic or ccfg.tracking_residual_statistic
    kinds = [k for k in ROWS if k in args.kinds.split(",")]
    splits = set(args.split.split(","))
    clips = read_clips(args.clips, splits)
    if args.only:
        wanted = set(args.only.split(","))
        clips = [c for c in clips if c["clip"] in wanted or Path(c["file"]).stem in wanted]
    clips = clips[: args.limit] if args.limit else clips
    done = read_done(args.out)
    model = load_body_model("anny")
    rooms = bench_rooms()
    convex = {r.name: decompose_scene(r.mesh) for r in rooms}
    sdf_cache: dict = {}
    t_all = time.perf_counter()
    with args.out.open("a") as fh:
        for ci, clip in enumerate(clips):
            motion = read_amass(clip["file"])
            humanoid = None
            for wi, (a, b) in enumerate(windows_of(motion.n_frames, args.frames, args.windows)):
                key = f"{clip['clip']}[{a}:{b}]"
                if key in done:
                    continue
                t0 = time.perf_counter()
                seed = (ci * 7919 + wi) & 0xFFFFFFFF  # the seeds of bench_checks: the same placements
                try:
                    placed, room, _ = place(slice_motion(motion, a, b), model, rooms, seed, sdf_cache)
                except Exception as exc:  # noqa: BLE001 - a window that fits no room is recorded and skipped
                    rec = {"window": key, "clip": clip["clip"], "split": clip["split"], "skipped": f"{type(exc).__name__}: {exc}"}
                    fh.write(json.dumps(rec) + "\n")
                    continue
                if humanoid is None:
                    humanoid = build_humanoid(model, motion.betas)
                world = world_with_box(humanoid, convex[room.name], room, None)
                rng = np.random.default_rng(seed)
                rec = {"window": key, "clip": clip["clip"], "split": clip["split"], "room": room.name, "frames": b - a, "results": {}}
                for kind in kinds:
                    m = placed if kind == "clean" else corrupt(kind, placed, model, rng, room.floor_z)[0]
                    qpos = motion_to_qpos(humanoid, m, model)
                    res = track(world, qpos, m.fps, room.floor_z)
                    rec["results"][kind] = res.summary()
                    if args.series:  # the simulated trajectory, for statistics chosen later (1e9 after a fall)
                        rec.setdefault("qpos", {})[kind] = np.round(np.nan_to_num(res.qpos, nan=1e9), 5).tolist()
                    if args.series:
                        rec.setdefault("series", {})[kind] = {k: [None if not np.isfinite(x) else round(float(x), 4) for x in v]
                                                              for k, v in (("joint_error_m", res.joint_error_m), ("residual_force_m_g", res.residual_force_m_g),
                                                                           ("root_height_error_m", res.root_error_m[:, 2]),
                                                                           ("root_error_m", np.linalg.norm(res.root_error_m, axis=1)),
                                                                           ("support_height_error_m", res.support_height_error_m),
                                                                           ("support_slip_m_per_s", res.support_slip_m_per_s()),
                                                                           ("support_slip_03s_m_per_s", res.support_slip_m_per_s(True, 0.3)),
                                                                           ("contact_slip_m_per_s", res.contact_slip_m_per_s),
                                                                           ("contact_drift_03s_m_per_s", res.contact_drift_m_per_s(0.3)),
                                                                           ("planted_sole_slip_m_per_s", res.planted_sole_slip_m_per_s()),
                                                                           ("root_error_jump_m", res.root_error_jump_m()))}  # fmt: skip
                rec["seconds"] = time.perf_counter() - t0
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                done[key] = rec
                first = kinds[0]  # the first motion tracked (clean unless --kinds leaves it out)
                c = rec["results"][first]
                log.info("%s in %s: %s %s err %.3f m res %.3f m g (%.1f s)", key, room.name, first, "FELL" if c["fell"] else "up",
                         c["mean_joint_error_m"] or float("nan"), c["median_residual_force_m_g"] or float("nan"), rec["seconds"])  # fmt: skip
    print_table([r for r in done.values() if r.get("split") in splits], max_err, max_res, statistic)
    log.info("total %.0f s", time.perf_counter() - t_all)


if __name__ == "__main__":
    main()
