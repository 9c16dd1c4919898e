#!/usr/bin/env python
"""Benchmark: does the robot perform the retargeted motion? (``lemo_phys.retarget.tracking``)

For every motion (an ingested clip ``CLIPS/**/*.npz`` on a flat floor, or ``--motion
NAME=MOTION.npz[@SCENE.ply]`` in its scene) and robot, it retargets the motion with the default
method, tracks the robot qpos in MuJoCo with the robot's own motors (``track_retarget``) ``--runs``
times, and reports per motion x robot: fell?, time-to-fall (s), mean joint error (rad), mean
retarget-site error (cm), share of frames with a motor at its limit, the most saturated joint's
share, what the reference itself needs (share of frames over a motor's torque limit, largest
unsupplied root force: :mod:`lemo_phys.retarget.tracking_demand`), the verdict as judged
(``judge=True``, whatever the default) and seconds per 100 simulated frames (up to a fall; median
of the runs). ``--corrupt`` adds the corrupted versions of each retargeted motion: the robot floated
3 cm and 10 cm (``float3``, ``float10``), a 10 cm and a 30 cm horizontal teleport at mid-clip
(``teleport10``, ``teleport30``) and the motion played 1.5x faster (``speed15``); ``--kinds`` picks
some. ``--demand-only`` computes only the reference's demand (no tracking; the fall and site
columns stay empty). Motions without contact labels get LEMO's foot-contact labels from the body
model (so the retarget plants the feet).

Prints a Markdown table (rows, then medians per robot and kind) and writes JSON (``--out``)::

    OMP_NUM_THREADS=1 MUJOCO_GL=egl .venv/bin/python scripts/bench_robot_tracking.py --clips /tmp/h3/clips/tune \\
        --robots g1 --corrupt --runs 3 --out /tmp/h3/track_tune.json

``--controller pd|mpc`` picks the controller (default ``mpc``, :mod:`lemo_phys.retarget.tracking_mpc`);
a ``--motion`` path ending in ``gt.npz`` is a synthetic recording's ground truth.
"""

from __future__ import annotations

import argparse
import ast
import logging
import os
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from lemo_phys.io.amass import read_amass  # noqa: E402
from lemo_phys.io.gt import motion_from_gt  # noqa: E402
from lemo_phys.retarget.pipeline import RetargetConfig, retarget_motion  # noqa: E402
from lemo_phys.retarget.robots import load_robot  # noqa: E402
from lemo_phys.retarget.tracking import RobotTrackingConfig, track_retarget  # noqa: E402
from lemo_phys.retarget.tracking_mpc import RobotMpcConfig  # noqa: E402
from lemo_phys.retarget.tracking_result import reference_demand  # noqa: E402
from lemo_phys.retarget.world import build_world  # noqa: E402
from lemo_phys.retarget.zmp_path import ZmpPathConfig  # noqa: E402
from lemo_phys.utils.atomic import write_json  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_retarget import with_contacts  # noqa: E402

log = logging.getLogger("bench_robot_tracking")


def speed_up(qpos: np.ndarray, factor: float) -> np.ndarray:
    """The robot qpos played ``factor`` times faster (linear interpolation; the root quaternion
    normalised after interpolation), fewer frames at the same frame rate."""
    T = len(qpos)
    t = np.arange(0.0, T - 1 + 1e-9, factor)
    i = np.minimum(np.floor(t).astype(int), T - 2)
    a = (t - i)[:, None]
    q0, q1 = qpos[i], qpos[i + 1].copy()
    flip = np.sum(q0[:, 3:7] * q1[:, 3:7], axis=1) < 0
    q1[flip, 3:7] *= -1.0
    out = (1.0 - a) * q0 + a * q1
    out[:, 3:7] /= np.linalg.norm(out[:, 3:7], axis=1, keepdims=True)
    return out


def corrupted(qpos: np.ndarray) -> dict[str, np.ndarray]:
    """Corrupted versions of a robot qpos: floated 3 cm and 10 cm, a 10 cm and a 30 cm sideways
    teleport at mid-clip, played 1.5x faster."""
    out = {}
    for cm in (3, 10):
        fl = qpos.copy()
        fl[:, 2] += cm / 100.0
        out[f"float{cm}"] = fl
    for cm in (10, 30):
        tp = qpos.copy()
        tp[len(tp) // 2 :, 1] += cm / 100.0
        out[f"teleport{cm}"] = tp
    out["speed15"] = speed_up(qpos, 1.5)
    return out


def parse_overrides(spec: str, controller: str) -> RobotTrackingConfig | RobotMpcConfig:
    """The controller's config with ``key=value`` overrides (``nominal.key=value``: the MPC's nominal options)."""
    base: RobotTrackingConfig | RobotMpcConfig = RobotTrackingConfig() if controller == "pd" else RobotMpcConfig()
    top, nom = {}, {}
    for kv in filter(None, spec.split(",")):
        k, v = (x.strip() for x in kv.split("=", 1))
        if k.startswith("nominal."):
            nom[k[8:]] = ast.literal_eval(v)
        else:
            top[k] = ast.literal_eval(v)
    if isinstance(base, RobotMpcConfig):
        return replace(base, nominal=replace(base.nominal, **nom), **top)
    return replace(base, **top, **nom)


def read_motion(path: Path):
    """A motion file, or a synthetic recording's ground truth (``.../gt.npz``)."""
    return motion_from_gt(path.parent) if path.name == "gt.npz" else read_amass(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=Path, nargs="*", default=[], help="folders of ingested clips (flat floor)")
    ap.add_argument("--motion", nargs="*", default=[], help="NAME=MOTION.npz[@SCENE.ply] (in its scene)")
    ap.add_argument("--robots", default="g1", help="comma-separated robots")
    ap.add_argument("--robot-path", type=Path, default=None)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--corrupt", action="store_true", help="also track the corrupted motions (float3, float10, teleport10, teleport30, speed15)")
    ap.add_argument("--demand-only", action="store_true", help="only the reference's torque / root-force demand, no tracking")
    ap.add_argument("--kinds", default="", help="comma-separated kinds to run (default: clean, and the corrupted ones with --corrupt)")
    ap.add_argument("--controller", choices=("pd", "mpc"), default="mpc", help="pd: track_robot; mpc: track_robot_mpc (default)")
    ap.add_argument("--config", default="", help="config overrides, e.g. 'kp_per_limit_per_rad=3' (pd), 'samples=32,nominal.kd_s=0.1' (mpc)")
    ap.add_argument("--no-zmp", action="store_true", help="retarget without the ZMP-feasible CoM pass (RetargetConfig.zmp.enabled=False)")
    ap.add_argument("--out", type=Path, default=Path("bench_robot_tracking.json"))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    tcfg = parse_overrides(args.config, args.controller)
    overrides = args.config
    items: list[tuple[str, Path, Path | None]] = []
    for d in args.clips:
        items += [(p.stem, p, None) for p in sorted(d.rglob("*.npz"))]
    for spec in args.motion:
        name, _, rest = spec.partition("=")
        path, _, scene = rest.partition("@")
        items.append((name, Path(path), Path(scene) if scene else None))
    if not items:
        print("no motions (--clips / --motion)", file=sys.stderr)
        return 2
    rows = []
    for robot_name in args.robots.split(","):
        robot = load_robot(robot_name, args.robot_path)
        for name, path, scene in items:
            motion = with_contacts(read_motion(path))
            world = build_world(robot, scene)
            rcfg = RetargetConfig(zmp=ZmpPathConfig(enabled=False)) if args.no_zmp else RetargetConfig()
            res = retarget_motion(motion, robot, scene, rcfg, world=world)
            kinds = {"clean": res.qpos}
            if args.corrupt:
                kinds.update(corrupted(res.qpos))
            if args.kinds:
                kinds = {k: v for k, v in kinds.items() if k in args.kinds.split(",")}
            for kind, q in kinds.items():
                rr = replace(res, qpos=q)
                if args.demand_only:
                    nominal = tcfg.nominal if isinstance(tcfg, RobotMpcConfig) else tcfg
                    t0 = time.perf_counter()
                    dm = reference_demand(world.model, q, res.fps, nominal).summary(nominal.max_reference_root_force_m_g)
                    s = {"frames": len(q), "fell": None, "time_to_fall_s": None, "mean_joint_error_rad": None, "mean_site_error_m": None, "saturated_frames_ratio": None,
                         "max_joint_saturation_ratio": None, "most_saturated_joint": None, "seconds_per_100_frames": 100.0 * (time.perf_counter() - t0) / len(q),
                         **{f"reference_{k}": v for k, v in dm.items()}}  # fmt: skip
                    rows.append({"motion": name, "robot": robot_name, "kind": kind, "controller": "demand", "scene": str(scene) if scene else None, "summary": s,
                                 "verdict": "fail" if (dm["over_limit_frames_ratio"] > nominal.max_reference_over_limit_frames_ratio
                                                       or dm["max_root_force_m_g"] > nominal.max_reference_root_force_m_g) else "pass (demand only)",
                                 "per_joint": {}, "zmp": res.zmp, "load_1min": os.getloadavg()[0]})  # fmt: skip
                    log.warning("%s %s %s: reference over limit %.2f, max root force %.2f m g", name, robot_name, kind, dm["over_limit_frames_ratio"], dm["max_root_force_m_g"])
                    continue
                runs = [track_retarget(rr, tcfg) for _ in range(args.runs)]
                secs = statistics.median(r.summary()["seconds_per_100_frames"] for r in runs)
                s = dict(runs[-1].summary(), seconds_per_100_frames=secs)
                judged = replace(runs[-1], config=replace(runs[-1].config, judge=True)).verdict()
                rows.append({"motion": name, "robot": robot_name, "kind": kind, "controller": args.controller, "scene": str(scene) if scene else None, "summary": s,
                             "verdict": judged.status, "verdict_default": runs[-1].verdict().status, "verdict_reason": judged.reason,
                             "per_joint": runs[-1].per_joint(), "zmp": res.zmp, "load_1min": os.getloadavg()[0]})  # fmt: skip
                log.warning("%s %s %s: fell %s at %s, site err %.1f cm, sat %.2f, ref over limit %.2f, ref root force %.2f m g, %s, %.1f s/100 frames", name, robot_name,
                            kind, s["fell"], s["time_to_fall_s"], 100 * (s["mean_site_error_m"] or 0), s["saturated_frames_ratio"], s["reference_over_limit_frames_ratio"],
                            s["reference_max_root_force_m_g"], judged.status, secs)  # fmt: skip
    machine = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(), "python": platform.python_version()}

    def fmt(x, scale=1.0, f="{:.2f}"):
        return "-" if x is None else f.format(x * scale)

    def yn(x):
        return "-" if x is None else ("yes" if x else "no")

    lines = ["| motion | robot | kind | frames | fell | time-to-fall s | joint err rad | site err cm | reference over limit % | reference max root force m g | "
             "controller sat. frames % | max joint sat. % (joint) | verdict (judged) | s/100 simulated frames |", "|" + "---|" * 14]  # fmt: skip
    for r in rows:
        s = r["summary"]
        lines.append(f"| {r['motion']} | {r['robot']} | {r['kind']} | {s['frames']} | {yn(s['fell'])} | {fmt(s['time_to_fall_s'])} | "
                     f"{fmt(s['mean_joint_error_rad'], 1, '{:.3f}')} | {fmt(s['mean_site_error_m'], 100, '{:.1f}')} | {fmt(s.get('reference_over_limit_frames_ratio'), 100, '{:.0f}')} | "
                     f"{fmt(s.get('reference_max_root_force_m_g'), 1, '{:.2f}')} | {fmt(s['saturated_frames_ratio'], 100, '{:.0f}')} | "
                     f"{fmt(s['max_joint_saturation_ratio'], 100, '{:.0f}')} ({s['most_saturated_joint'] or '-'}) | {r['verdict']} | {fmt(s['seconds_per_100_frames'], 1, '{:.1f}')} |")  # fmt: skip
    agg = {}
    for key in sorted({(r["robot"], r["kind"]) for r in rows}):
        rs = [r for r in rows if (r["robot"], r["kind"]) == key]
        med = lambda k: float(np.median([r["summary"].get(k) if r["summary"].get(k) is not None else np.nan for r in rs]))  # noqa: E731
        ttf = [r["summary"]["time_to_fall_s"] for r in rs if r["summary"]["fell"]]
        tracked = [r for r in rs if r["summary"]["fell"] is not None]
        a = {"n": len(rs), "fell_ratio": float(np.mean([bool(r["summary"]["fell"]) for r in tracked])) if tracked else None, "median_time_to_fall_s_of_falls": float(np.median(ttf)) if ttf else None,
             "mean_joint_error_rad": med("mean_joint_error_rad"), "mean_site_error_m": med("mean_site_error_m"),
             "reference_over_limit_frames_ratio": med("reference_over_limit_frames_ratio"), "reference_max_root_force_m_g": med("reference_max_root_force_m_g"),
             "saturated_frames_ratio": med("saturated_frames_ratio"), "max_joint_saturation_ratio": med("max_joint_saturation_ratio"),
             "pass_ratio": float(np.mean([r["verdict"].startswith("pass") for r in rs])), "seconds_per_100_frames": med("seconds_per_100_frames")}  # fmt: skip
        agg[f"{key[0]}/{key[1]}"] = a
        nan = lambda x: None if x is None or not np.isfinite(x) else x  # noqa: E731
        lines.append(f"| **median ({a['n']})** | **{key[0]}** | **{key[1]}** | | {fmt(a['fell_ratio'], 100, '{:.0f} % fell')} | {fmt(a['median_time_to_fall_s_of_falls'])} | "
                     f"{fmt(nan(a['mean_joint_error_rad']), 1, '{:.3f}')} | {fmt(nan(a['mean_site_error_m']), 100, '{:.1f}')} | "
                     f"{fmt(nan(a['reference_over_limit_frames_ratio']), 100, '{:.0f}')} | {fmt(nan(a['reference_max_root_force_m_g']), 1, '{:.2f}')} | "
                     f"{fmt(nan(a['saturated_frames_ratio']), 100, '{:.0f}')} | {fmt(nan(a['max_joint_saturation_ratio']), 100, '{:.0f}')} | "
                     f"{100 * a['pass_ratio']:.0f} % pass | {fmt(nan(a['seconds_per_100_frames']), 1, '{:.1f}')} |")  # fmt: skip
    table = "\n".join(lines)
    print(f"robot tracking ({args.controller}), {args.runs} runs each (seconds = median of runs), config overrides {overrides or 'none'}, machine: {machine}\n")
    print(table)
    write_json(args.out, {"runs": args.runs, "controller": args.controller, "config": tcfg.to_json(), "machine": machine, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                          "rows": rows, "aggregate": agg, "table_markdown": table})  # fmt: skip
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
