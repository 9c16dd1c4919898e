#!/usr/bin/env python
"""Calibrate the physics checks on known answers: clean clips and clips corrupted on purpose.

Every accepted clip of the chosen split(s) of an ingested clip folder (``lemo-phys ingest``;
val and test subjects in ``lemo_phys/mocap/splits.yaml``) is cut into up to ``--windows``
windows of ``--frames`` frames, each window placed in a suite scene (the demo room, else the
suite's primitive room, else a large primitive room for long runs; the placement search of
``lemo-phys synth``; a placement that puts the body more than 5 cm into furniture is retried with
another seed: the search keeps only the footprint clear), and checked clean and with one
corruption per check it should trip:

| corruption | what is done | check expected to flag it |
| --- | --- | --- |
| float +3 cm | whole body 3 cm up | floating |
| sink -3 cm | whole body 3 cm down | penetration |
| slide 0.15 m/s | whole body drifts sideways at 0.15 m/s (every stance foot slides) | skating |
| jitter 3 cm | white noise on the root position, 3 cm standard deviation per axis | ghost_force |
| speed 1.5x | played back 1.5 times faster (same frames, fps x 1.5) | ghost_force (none can for slow motion: see below) |
| furniture 20 cm | a 0.8 m-high box stands 20 cm into the body's path at the middle frame | penetration |
| teleport 10 cm | from the middle frame on, the body is 10 cm further along its heading | ghost_force (the burst no contact explains) |

The contact labels of a corrupted clip are recomputed from its own markers (LEMO's rule), as a
fit of that motion would label them. Prints the confusion table (rows: clean and each
corruption; columns: each check; cells: % of windows flagged) and writes every window's
numbers to ``--out`` (JSON lines, resumable: windows already in the file are skipped).

Choose thresholds on ``--split val``; report ``--split test``.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_checks.py --clips /tmp/ingest_vt --split val --out /tmp/checks_val.jsonl
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from collections import defaultdict
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger("bench_checks")

CORRUPTIONS: dict[str, str] = {
    "float +3 cm": "floating",
    "sink -3 cm": "penetration",
    "slide 0.15 m/s": "skating",
    "jitter 3 cm": "ghost_force",
    "speed 1.5x": "ghost_force",
    "furniture 20 cm": "penetration",
    "teleport 10 cm": "ghost_force",
}
JUDGED = ("penetration", "ghost_force", "skating", "floating", "balance")


def windows_of(n_frames: int, length: int, count: int) -> list[tuple[int, int]]:
    """Up to ``count`` evenly spread, non-overlapping windows of ``length`` frames."""
    if n_frames < length:
        return [(0, n_frames)] if n_frames >= 30 else []
    k = min(count, n_frames // length)
    starts = np.linspace(0, n_frames - length, k).round().astype(int)
    return [(int(s), int(s) + length) for s in starts]


def heading(joints: np.ndarray) -> np.ndarray:
    """(2,) unit mean horizontal direction of travel (facing when the body stays put)."""
    d = joints[-1, 0, :2] - joints[0, 0, :2]
    if np.linalg.norm(d) < 0.3:
        lr = joints[:, 1, :2] - joints[:, 2, :2]  # left hip - right hip
        lr = lr.mean(axis=0)
        d = np.array([lr[1], -lr[0]])
    return d / max(float(np.linalg.norm(d)), 1e-9)


def corrupt(kind: str, motion, model, rng: np.random.Generator, floor_z: float = 0.0):
    """``(motion, box)``: the corrupted motion (labels recomputed) and, for "furniture", the
    box to add ``(centre (3,), half sizes (3,), yaw rad)``."""
    from lemo_phys.io.motion import body_motion
    from lemo_phys.io.motion import motion_params

    p = motion_params(motion, model, dtype=torch.float64)
    T = p.num_frames
    fps = motion.fps
    j = np.asarray(motion.joints, dtype=np.float64)
    h = heading(j)
    lateral = np.array([-h[1], h[0], 0.0])
    tr = p.transl.clone()
    box = None
    if kind == "float +3 cm":
        tr[:, 2] += 0.03
    elif kind == "sink -3 cm":
        tr[:, 2] -= 0.03
    elif kind == "slide 0.15 m/s":
        tr += torch.as_tensor(np.arange(T)[:, None] / fps * 0.15 * lateral[None], dtype=tr.dtype)
    elif kind == "jitter 3 cm":
        tr += torch.as_tensor(rng.normal(0.0, 0.03, (T, 3)), dtype=tr.dtype)
    elif kind == "speed 1.5x":
        fps = fps * 1.5
    elif kind == "teleport 10 cm":
        tr[T // 2 :] += torch.as_tensor(np.array([h[0], h[1], 0.0]) * 0.10, dtype=tr.dtype)
    elif kind == "furniture 20 cm":
        t = T // 2
        rel = j[t] - j[t, 0]
        reach = float((rel @ lateral).max())  # how far the body reaches sideways at frame t
        half = np.array([0.3, 0.3, 0.4])
        centre = j[t, 0] + lateral * (reach - 0.20 + half[0])
        centre[2] = float(j[t, :, 2].min()) + half[2]
        box = (centre, half, math.atan2(lateral[1], lateral[0]))
    else:
        raise ValueError(kind)
    p.transl = tr
    out = body_motion(model, p.to(torch.float32), fps, floor_z=floor_z)
    return out, box


def world_with_box(humanoid, convex, scene, box):
    """Compiled humanoid + scene world with one extra box hull (``scene/hull_box``)."""
    import mujoco

    from lemo_phys.physics.world import build_world

    spec = build_world(humanoid, convex, visual_mesh=None if scene is None else scene.mesh, floor_z=0.0 if scene is None else scene.floor_z)
    if box is not None:
        centre, half, yaw = box
        spec.worldbody.add_geom(name="scene/hull_box_furniture", type=mujoco.mjtGeom.mjGEOM_BOX, pos=centre.tolist(), size=half.tolist(),
                                quat=[math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)], contype=1, conaffinity=1, group=3)  # fmt: skip
    return spec.compile()


#: placement tries per room before the next room
PLACEMENT_TRIES = 4


def furniture_depth(motion, model, room, sdf_cache: dict) -> float:
    """Deepest penetration (m) of the body mesh (every 10th vertex) into the room's objects other
    than its floor, by the scene SDF: a placement that puts the body into furniture is wrong."""
    from lemo_phys.scene.sdf import cached_sdf
    from lemo_phys.io.motion import motion_params
    from lemo_phys.body.model import pose_motion

    if room.name not in sdf_cache:
        sdf_cache[room.name] = cached_sdf(room.mesh, dim=128)
    field = sdf_cache[room.name]
    verts = pose_motion(model, motion_params(motion, model), all_vertices=True)[1][:, ::10]
    verts = verts[verts[..., 2] > room.floor_z + 0.05].reshape(-1, 3)  # above the floor: furniture only
    if not len(verts):
        return 0.0
    d = np.concatenate([field.query_numpy(verts[None, i : i + 4096])[0].reshape(-1) for i in range(0, len(verts), 4096)])
    return float(max(0.0, -d.min()))


def place(motion, model, rooms, seed: int, sdf_cache: dict | None = None, max_depth_m: float = 0.05):
    """The motion placed in the first room it fits in: ``(placed motion, room, tries)``.

    The placement search keeps the footprint clear of furniture, not the whole body: a placement
    whose body passes more than ``max_depth_m`` into a piece of furniture is tried again with
    another seed (floor contact never counts), :data:`PLACEMENT_TRIES` per room."""
    from lemo_phys.errors import InputError
    from lemo_phys.synth.placement import PlacementConfig, apply_placement, place_motion

    last: Exception | None = None
    for room in rooms:
        for k in range(PLACEMENT_TRIES):
            try:
                pl = place_motion(motion, room, model, PlacementConfig(strict_seat=True), seed=seed + 7 * k)
            except InputError as exc:
                last = exc
                break
            placed = apply_placement(motion, pl, model)
            if sdf_cache is None or furniture_depth(placed, model, room, sdf_cache) <= max_depth_m:
                return placed, room, k + 1
            last = InputError(f"every placement in {room.name} puts the body into furniture")
    raise last  # type: ignore[misc]


def read_clips(roots: list[Path], splits: set[str], limit: int | None = None) -> list[dict]:
    """The accepted clips of ``splits`` in the ingest folders ``roots`` (manifest, or the per-clip
    records of an ingest still running), with ``file`` made absolute; the first ``limit``."""
    clips = []
    for root in roots:
        if (root / "manifest.json").is_file():
            entries = json.loads((root / "manifest.json").read_text())["clips"]
        else:  # an ingest still running: its per-clip records
            entries = [json.loads(p.read_text()) for p in sorted((root / "records").rglob("*.json"))]
        clips += [dict(c, file=str(root / c["file"])) for c in entries
                  if c.get("accepted") and c.get("split") in splits and (root / c["file"]).is_file()]  # fmt: skip
    return clips[:limit] if limit else clips


def read_done(path: Path) -> dict[str, dict]:
    """Records already in the JSON-lines file ``path``, by window (a rerun resumes)."""
    done: dict[str, dict] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            if line.strip():
                rec = json.loads(line)
                done[rec["window"]] = rec
    return done


def bench_rooms() -> list:
    """The rooms windows are placed in: the suite's demo and primitive rooms and a large room."""
    from lemo_phys.scene.primitives import make_room
    from lemo_phys.synth.suite import suite_room

    return [suite_room("demo"), suite_room("primitive"), make_room(23, size=(14.0, 10.0), furniture=("sofa", "table", "chair", "bed"), name="room_23_large")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=Path, required=True, nargs="+", help="ingested clip folder(s) (manifest.json)")
    ap.add_argument("--split", default="val", help="val | test | val,test")
    ap.add_argument("--out", type=Path, required=True, help="JSON lines, one per window (resumable)")
    ap.add_argument("--frames", type=int, default=100, help="window length, frames (30 fps)")
    ap.add_argument("--windows", type=int, default=3, help="windows per clip")
    ap.add_argument("--limit", type=int, default=None, help="first N clips only")
    ap.add_argument("--config", default="{}", help="CheckConfig overrides as JSON, e.g. '{\"skate_speed\": 0.12}'")
    ap.add_argument("--rejudge", action="store_true", help="re-judge stored windows with --config (no replay; summary-level only)")
    ap.add_argument("--stats", action="store_true", help="also print quantiles (5/50/95 %%) of each judged metric per row")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    for name in ("lemo_phys", "trimesh"):
        logging.getLogger(name).setLevel(logging.WARNING)

    from lemo_phys.body import load_body_model
    from lemo_phys.io.amass import read_amass
    from lemo_phys.physics.checks import CheckConfig
    from lemo_phys.physics.humanoid import build_humanoid
    from lemo_phys.physics.human import HUMAN_CONTACT_SITES, claimed_contacts
    from lemo_phys.physics.qpos import motion_to_qpos
    from lemo_phys.physics.scene import decompose_scene
    from lemo_phys.physics.checks import check_motion
    from lemo_phys.io.motion import slice_motion

    overrides = json.loads(args.config)
    valid = {f.name for f in fields(CheckConfig)}
    bad = set(overrides) - valid
    if bad:
        raise SystemExit(f"unknown CheckConfig fields {sorted(bad)}; valid: {sorted(valid)}")
    cfg = replace(CheckConfig(), **overrides)
    splits = set(args.split.split(","))
    clips = read_clips(args.clips, splits, args.limit)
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
                seed = (ci * 7919 + wi) & 0xFFFFFFFF
                try:
                    placed, room, tries = place(slice_motion(motion, a, b), model, rooms, seed, sdf_cache)
                except Exception as exc:  # noqa: BLE001 - a window that fits no room is recorded and skipped
                    rec = {"window": key, "clip": clip["clip"], "split": clip["split"], "skipped": f"{type(exc).__name__}: {exc}"}
                    fh.write(json.dumps(rec) + "\n")
                    fh.flush()
                    continue
                if humanoid is None:
                    humanoid = build_humanoid(model, motion.betas)
                base = world_with_box(humanoid, convex[room.name], room, None)
                rng = np.random.default_rng(seed)
                rec = {"window": key, "clip": clip["clip"], "split": clip["split"], "room": room.name, "frames": b - a,
                       "placement_tries": tries, "results": {}}  # fmt: skip
                for kind in ("clean",) + tuple(CORRUPTIONS):
                    if kind == "clean":
                        m, box = placed, None
                    else:
                        m, box = corrupt(kind, placed, model, rng, room.floor_z)
                    world = base if box is None else world_with_box(humanoid, convex[room.name], room, box)
                    qpos = motion_to_qpos(humanoid, m, model)
                    res = check_motion(world, qpos, m.fps, cfg, contact_sites=HUMAN_CONTACT_SITES, claimed_contacts=claimed_contacts(m), name=kind)
                    slide = np.asarray(res.series["foot_slide_m_per_s"])[np.asarray(res.series["foot_in_contact"], bool)]
                    rec["results"][kind] = {
                        "passed": res.passed,
                        "not_judged": [k for k, v in res.verdicts.items() if v.status == "not judged"],
                        "slides": np.round(np.sort(slide), 3).tolist(),
                        "summary": {k: v for k, v in res.summary.items() if isinstance(v, (int, float)) and v is not None},
                        "reasons": {k: v.reason for k, v in res.verdicts.items() if v.status == "fail"},
                    }
                rec["seconds"] = time.perf_counter() - t0
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                done[key] = rec
                clean = rec["results"]["clean"]["passed"]
                log.info("%s in %s: clean %s (%.1f s)", key, room.name, "PASS" if all(clean.values()) else
                         "FAIL " + ",".join(k for k, v in clean.items() if not v), rec["seconds"])  # fmt: skip
    chosen = [r for r in done.values() if r.get("split") in splits]
    print_table(chosen, cfg if args.rejudge else None)
    if args.stats:
        print_stats(chosen)
    log.info("total %.0f s", time.perf_counter() - t_all)


def rejudge(summary: dict, cfg, slides: list[float] | None = None) -> dict[str, bool]:
    """Pass/fail per check from stored summary values with other thresholds (what can be
    re-judged without a replay: limits on ratios and medians, not the per-frame rules)."""
    s = summary
    slides = slides or []
    return {
        "penetration": s["mean_contact_penetration_m"] <= cfg.max_mean_penetration and s["max_penetration_m"] <= cfg.max_penetration,
        "ghost_force": s["median_ghost_force"] <= cfg.max_median_ghost_force and s["median_ghost_torque_m"] <= cfg.max_median_ghost_torque
        and s["peak_ghost_force"] <= cfg.max_peak_ghost_force,
        "skating": s["median_slide_speed_m_per_s"] <= cfg.max_median_slide
        and (float(np.mean(np.asarray(slides) > cfg.skate_speed)) if len(slides) else 0.0) <= cfg.max_skating_ratio,
        "floating": s["floating_ratio"] <= cfg.max_floating_ratio and s["unsupported_ratio"] <= cfg.max_unsupported_ratio,
        "balance": s["unbalanced_ratio"] <= cfg.max_unbalanced_ratio,
    }


STAT_KEYS = ("mean_contact_penetration_m", "max_penetration_m", "median_ghost_force", "median_ghost_torque_m", "peak_ghost_force",
             "skating_ratio", "median_slide_speed_m_per_s", "max_slip_m", "floating_ratio", "unsupported_ratio", "unbalanced_ratio")


def print_stats(records: list[dict]) -> None:
    """5th / 50th / 95th percentile of each judged metric, per row (for choosing thresholds)."""
    recs = [r for r in records if "results" in r]
    if not recs:
        return
    print("\n| metric | " + " | ".join(("clean",) + tuple(CORRUPTIONS)) + " |")
    print("|---|" + "---|" * (1 + len(CORRUPTIONS)))
    for key in STAT_KEYS:
        cells = []
        for row in ("clean",) + tuple(CORRUPTIONS):
            v = np.array([r["results"][row]["summary"].get(key, np.nan) for r in recs], dtype=float)
            q = np.nanpercentile(v, [5, 50, 95]) if np.isfinite(v).any() else [np.nan] * 3
            cells.append(" / ".join(f"{x:.3g}" for x in q))
        print(f"| {key} | " + " | ".join(cells) + " |")


def print_table(records: list[dict], cfg=None) -> None:
    """The confusion table: % of windows each check flags, per row (clean, corruptions)."""
    recs = [r for r in records if "results" in r]
    skipped = [r for r in records if "skipped" in r]
    if not recs:
        print("no windows checked")
        return
    rows = ("clean",) + tuple(CORRUPTIONS)
    flagged: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    judged: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    anyflag: dict[str, int] = defaultdict(int)
    for r in recs:
        for row in rows:
            res = r["results"][row]
            passed = rejudge(res["summary"], cfg, res.get("slides")) if cfg is not None else res["passed"]
            passed = {k: v for k, v in passed.items() if k not in res.get("not_judged", [])}
            for c in JUDGED:
                flagged[row][c] += int(not passed.get(c, True))
                judged[row][c] += int(c in passed)
            anyflag[row] += int(not all(passed.get(c, True) for c in JUDGED))
    n = len(recs)
    clips = len({r["clip"] for r in recs})
    print(f"\n{n} windows from {clips} clips ({len(skipped)} windows fit no room and were skipped); cells: % of the windows "
          "where the check was judged that it flags ('of k': judged on k windows only)\n")
    print("| motion | expected check | " + " | ".join(JUDGED) + " | any check |")
    print("|---|---|" + "---|" * (len(JUDGED) + 1))
    for row in rows:
        exp = CORRUPTIONS.get(row, "none (should pass)")
        cells = []
        for c in JUDGED:
            j = judged[row][c]
            v = 100.0 * flagged[row][c] / j if j else float("nan")
            text = f"{v:.0f}" + ("" if j == n else f" (of {j})")
            cells.append(f"**{text}**" if c == CORRUPTIONS.get(row) else text)
        print(f"| {row} | {exp} | " + " | ".join(cells) + f" | {100.0 * anyflag[row] / n:.0f} |")
    nj = {c: 100.0 * sum(c in r["results"]["clean"].get("not_judged", []) for r in recs) / n for c in JUDGED}
    print("\nnot judged on clean windows: " + ", ".join(f"{c} {v:.0f} %" for c, v in nj.items() if v))
    per_room = defaultdict(int)
    for r in recs:
        per_room[r["room"]] += 1
    print("\nwindows per room: " + ", ".join(f"{k} {v}" for k, v in sorted(per_room.items())))


if __name__ == "__main__":
    main()
