#!/usr/bin/env python
"""Benchmark: retargeting motions to a robot, ours vs the GMR-like baseline (and variants).

Motions: every recording ``SUITE/recordings/<name>/gt.npz`` (world-frame motion in the scene
``SUITE/scenes/<scene>.ply``; ``--suite``, skipped when absent), ingested clips ``--clips DIR``
(flat floor; LEMO's foot-contact labels from the body model when a clip has none) and
``--motion NAME=MOTION.npz[@SCENE.ply]``. Methods: ``ours`` = contact- and scene-aware IK with
the trajectory smoother (:mod:`lemo_phys.retarget.smoothing`); ``gaussian`` = the same IK with
the earlier Gaussian smoothing + per-frame foot refinement; ``baseline`` = plain per-frame IK,
same scaling and solver, no contact/scene handling, no smoothing; plus ``--variant
NAME=KEY=VALUE;KEY=VALUE`` (dotted :class:`RetargetConfig` fields, e.g.
``w3=trajectory.jerk_weight=3``). Each is retargeted ``--runs`` times; reported: the median IK
throughput (frames/s, IK + smoothing) plus the robot checks (:mod:`lemo_phys.retarget.checks`):
joint-limit violations, foot sliding during labelled contact (m/s), robot-scene penetration (m),
floating ratio, jitter (mean |jerk| of the retarget points, m/s^3), self-collision frames and
depth, and the mean end-effector error after scaling per retarget point.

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
from dataclasses import fields, is_dataclass, replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from lemo_phys.io.amass import AmassMotion, read_amass  # noqa: E402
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
    ("self_collision_frames", "self-coll. frames", 1.0, "{:.0f}"),
    ("self_collision_max_depth_m", "self-coll. max cm", 100.0, "{:.1f}"),
    ("ee_error_mean_m", "EE err cm", 100.0, "{:.1f}"),
)


def with_overrides(cfg, spec: str):
    """``cfg`` with dotted-field overrides ``"a.b=1;c=2"`` (values parsed as Python literals)."""
    import ast

    for kv in filter(None, (x.strip() for x in spec.split(";"))):
        key, _, value = kv.partition("=")
        path = key.strip().split(".")

        def put(obj, names, val):
            if not is_dataclass(obj) or names[0] not in {f.name for f in fields(obj)}:
                raise SystemExit(f"unknown config field {key!r}")
            if len(names) == 1:
                return replace(obj, **{names[0]: val})
            return replace(obj, **{names[0]: put(getattr(obj, names[0]), names[1:], val)})

        cfg = put(cfg, path, ast.literal_eval(value.strip()))
    return cfg


def with_contacts(motion: AmassMotion) -> AmassMotion:
    """The motion with joints and LEMO's foot-contact labels from its body model when it has none."""
    if motion.contacts is not None and motion.joints is not None:
        return motion
    from lemo_phys.body import load_body_model
    from lemo_phys.io.motion import body_motion, motion_params

    body = load_body_model(motion.body_model or "anny")
    full = body_motion(body, motion_params(motion, body), fps=motion.fps)
    return replace(motion, joints=full.joints, joint_positions_names=full.joint_positions_names, contacts=full.contacts,
                   contact_names=full.contact_names)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", type=Path, default=None, help="synthetic suite (default /tmp/suite_real when no --clips/--motion)")
    ap.add_argument("--robot", default="g1")
    ap.add_argument("--robot-path", type=Path, default=None)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--recordings", nargs="*", default=None, help="suite recording names (default: all)")
    ap.add_argument("--clips", type=Path, nargs="*", default=[], help="folders of ingested clips (flat floor)")
    ap.add_argument("--motion", nargs="*", default=[], help="NAME=MOTION.npz[@SCENE.ply] (in its scene)")
    ap.add_argument("--methods", default="ours,gaussian,baseline", help="comma-separated: ours, gaussian, baseline")
    ap.add_argument("--variant", nargs="*", default=[], help="NAME=KEY=VALUE;KEY=VALUE (dotted RetargetConfig fields)")
    ap.add_argument("--out", type=Path, default=Path("bench_retarget.json"))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    items: list[tuple[str, Path, Path | None, float | None]] = []
    if args.suite is None and not args.clips and not args.motion:
        args.suite = Path("/tmp/suite_real")
    if args.suite is not None and (args.suite / "recordings").is_dir():
        for rec in sorted(p.parent for p in (args.suite / "recordings").glob("*/gt.npz")):
            if args.recordings is None or rec.name in args.recordings:
                gt = np.load(rec / "gt.npz")
                items.append((rec.name, rec / "gt.npz", args.suite / "scenes" / f"{gt['scene_name']}.ply", float(np.asarray(gt["contacts"]).mean())))
    for d in args.clips:
        items += [(p.stem, p, None, None) for p in sorted(d.rglob("*.npz"))]
    for spec in args.motion:
        name, _, rest = spec.partition("=")
        path, _, scene = rest.partition("@")
        items.append((name, Path(path), Path(scene) if scene else None, None))
    if not items:
        print(f"no motions (no {args.suite}/recordings, --clips or --motion)", file=sys.stderr)
        return 2
    robot = load_robot(args.robot, args.robot_path)
    known = {"ours": RetargetConfig(), "gaussian": RetargetConfig(smoother="gaussian"), "baseline": RetargetConfig.baseline()}
    methods = {m: known[m] for m in args.methods.split(",") if m}
    for spec in args.variant:
        name, _, over = spec.partition("=")
        methods[name] = with_overrides(RetargetConfig(), over)
    rows = []
    for name, path, scene, contact_ratio in items:
        motion = with_contacts(read_amass(path))
        if contact_ratio is None:
            contact_ratio = float(np.asarray(motion.contacts).mean())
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
                "recording": name, "scene": str(scene) if scene else None, "method": method, "frames": s["frames"],
                "contact_ratio": contact_ratio, "summary": s,
                "per_point_error_m": checks["per_point_error_m"], "ik_fps_runs": [r[0] for r in runs],
            })
            log.warning("%s %s: %s", name, method, {k: round(s[k], 4) for k, *_ in METRICS})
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
    first = next(iter(methods))
    print(f"\nmean end-effector error after scaling per point (cm), {first}:")
    print(", ".join(f"{k} {100 * v:.1f}" for k, v in agg[first]["ee_error_per_point_m"].items()))
    write_json(args.out, {"robot": robot.config.name, "runs": args.runs, "machine": machine, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "methods": {m: repr(c) for m, c in methods.items()}, "rows": rows, "aggregate": agg, "walks_mean": walk, "table_markdown": table})
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
