#!/usr/bin/env python
"""Is a motion played faster physically performable? Inverse dynamics of the reference, clean vs sped up.

For the windows of ``scripts/bench_tracking.py`` (same clips, windows, placements and
corruption), clean and played ``--speed`` times faster: the reference's inverse dynamics with the
friction-cone contact forces of the tracker's feed-forward
(:func:`lemo_phys.physics.tracking.reference_feedforward`, via ``prepare_tracking``):

* the **ghost force**: the root force no friction-cone contact force supplies, body weights
  (median and 95th percentile over frames): what no joint torque can produce;
* per body part (left/right pooled; a ball joint's torque is the norm of its 3-D torque) the
  95th-percentile and peak |joint torque| the motion needs, N m, and the peak against the
  tracker's per-part limit (:data:`lemo_phys.physics.tracking.DEFAULT_TORQUE_LIMITS_N_M`, or
  ``--limits`` as JSON) and per kg of body mass (N m/kg, comparable with gait-lab joint moments).

Prints one table per kind and writes every window's numbers to ``--out`` (JSON lines).

    OMP_NUM_THREADS=1 .venv/bin/python scripts/tracking_speed_feasibility.py --clips /tmp/h4/ingest_tune --split train,val --out /tmp/speed_tune.jsonl
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_checks import bench_rooms, corrupt, place, read_clips, windows_of, world_with_box  # noqa: E402

log = logging.getLogger("tracking_speed_feasibility")

#: parts reported (left/right pooled)
PARTS = ("hip", "knee", "ankle", "foot", "spine1", "spine2", "spine3", "neck", "shoulder", "elbow")


def part_torques(setup) -> dict[str, np.ndarray]:
    """Per pooled part: ``(T, n_joints)`` |joint torque| of the feed-forward (N m; ball joints by norm)."""
    act = setup.act
    tau = setup.tau_ff[:, act.dofs]
    out: dict[str, list[np.ndarray]] = {}
    for cols, pi, _ in act.groups:
        base = act.part_names[pi].removeprefix("left_").removeprefix("right_")
        out.setdefault(base, []).append(np.linalg.norm(tau[:, cols], axis=1))
    return {k: np.stack(v, axis=1) for k, v in out.items()}


def window_numbers(world, qpos: np.ndarray, fps: float, cfg) -> dict:
    """The ghost force and per-part torques of one reference (module doc)."""
    from lemo_phys.physics.tracking import check_tracking_inputs, prepare_tracking

    q = check_tracking_inputs(world, qpos, fps)
    s = prepare_tracking(world, q, fps, cfg, 1.0 / 150.0)
    ghost = np.linalg.norm(s.tau_ff[:, :3], axis=1) / s.weight
    rec = {"mass_kg": float(s.info.mass_kg), "median_ghost_force_m_g": float(np.median(ghost)),
           "p95_ghost_force_m_g": float(np.percentile(ghost, 95)), "parts": {}}  # fmt: skip
    limits = dict(zip([p.removeprefix("left_").removeprefix("right_") for p in s.act.part_names], s.act.part_limit))
    for part, tq in part_torques(s).items():
        rec["parts"][part] = {"p95_n_m": float(np.percentile(tq, 95)), "peak_n_m": float(tq.max()), "limit_n_m": float(limits[part])}
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=Path, required=True, nargs="+")
    ap.add_argument("--split", default="val")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--windows", type=int, default=1)
    ap.add_argument("--kinds", default="clean,speed 1.5x")
    ap.add_argument("--limits", default="{}", help="per-part torque limits as JSON, N m (default: the tracker's)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    for name in ("lemo_phys", "trimesh"):
        logging.getLogger(name).setLevel(logging.WARNING)

    from types import MappingProxyType

    from lemo_phys.body import load_body_model
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import slice_motion
    from lemo_phys.physics.humanoid import build_humanoid
    from lemo_phys.physics.qpos import motion_to_qpos
    from lemo_phys.physics.scene import decompose_scene
    from lemo_phys.physics.tracking import DEFAULT_TORQUE_LIMITS_N_M, TrackingControlConfig

    cfg = TrackingControlConfig(torque_limits_n_m=MappingProxyType({**DEFAULT_TORQUE_LIMITS_N_M, **json.loads(args.limits)}))
    kinds = args.kinds.split(",")
    clips = read_clips(args.clips, set(args.split.split(",")))
    model = load_body_model("anny")
    rooms = bench_rooms()
    convex = {r.name: decompose_scene(r.mesh) for r in rooms}
    sdf_cache: dict = {}
    recs = []
    with args.out.open("w") as fh:
        for ci, clip in enumerate(clips):
            motion = read_amass(clip["file"])
            humanoid = build_humanoid(model, motion.betas)
            for wi, (a, b) in enumerate(windows_of(motion.n_frames, args.frames, args.windows)):
                seed = (ci * 7919 + wi) & 0xFFFFFFFF  # bench_checks' / bench_tracking's seeds: the same placements
                try:
                    placed, room, _ = place(slice_motion(motion, a, b), model, rooms, seed, sdf_cache)
                except Exception as exc:  # noqa: BLE001 - a window that fits no room is skipped, as the benches do
                    log.info("%s skipped: %s", clip["clip"], exc)
                    continue
                world = world_with_box(humanoid, convex[room.name], room, None)
                rng = np.random.default_rng(seed)
                rec = {"window": f"{clip['clip']}[{a}:{b}]", "split": clip["split"], "results": {}}
                for kind in kinds:
                    m = placed if kind == "clean" else corrupt(kind, placed, model, rng, room.floor_z)[0]
                    c = replace(cfg, floor_z_m=room.floor_z)
                    rec["results"][kind] = window_numbers(world, motion_to_qpos(humanoid, m, model), m.fps, c)
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                recs.append(rec)
                log.info("%s done", rec["window"])
    for kind in kinds:
        print(f"\n{kind}: per window ghost force median / p95 (m g); per part peak |torque| N m (peak / limit)")
        parts = [p for p in PARTS if p in recs[0]["results"][kind]["parts"]] if recs else []
        print("| window | ghost median | ghost p95 | " + " | ".join(parts) + " |")
        print("|---|---|---|" + "---|" * len(parts))
        for r in recs:
            x = r["results"][kind]
            cells = [f"{x['parts'][p]['peak_n_m']:.0f} ({x['parts'][p]['peak_n_m'] / x['parts'][p]['limit_n_m']:.2f})" for p in parts]
            print(f"| {r['window']} | {x['median_ghost_force_m_g']:.3f} | {x['p95_ghost_force_m_g']:.3f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
