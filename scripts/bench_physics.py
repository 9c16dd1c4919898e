#!/usr/bin/env python
"""Benchmark the physics checks and the refinement on the synthetic suite.

For each recording of a PROX-layout suite (``--suite``, default ``/tmp/suite_real``):
the ground-truth motion (``gt.npz``, first ``--frames`` frames) gets seeded noise like a
per-frame fit (low-frequency pose noise ``--pose-noise`` rad, per-frame jitter
``--jitter`` rad, a root offset ``--root-noise`` m and a vertical shift ``--sink`` m), is
checked in its scene (MuJoCo world: humanoid + convex scene + floor), refined, and
re-checked. Prints and writes (``--out``, JSON) a before/after table: mean penetration,
median ghost force, skating, floating, the mean joint error to the ground truth before and
after, and timings (checks of 100 frames; refinement).

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_physics.py --recordings SynRoom02_cmu08_02 --frames 100
"""

from __future__ import annotations

import argparse
import logging
import time
import zlib
from pathlib import Path

import numpy as np
import torch

from lemo_phys.body import load_body_model
from lemo_phys.io.motion import body_motion
from lemo_phys.physics.checks import CheckConfig
from lemo_phys.physics.human import PipelineConfig, build_human_world, check_human_motion
from lemo_phys.io.gt import motion_from_gt
from lemo_phys.physics.refine import RefineConfig, motion_params, refine_motion
from lemo_phys.scene import load_scene
from lemo_phys.io.gt import load_gt
from lemo_phys.utils.atomic import write_json

log = logging.getLogger("bench_physics")
KEYS = ("mean_contact_penetration_m", "median_ghost_force", "skating_ratio", "median_slide_speed_m_per_s", "floating_ratio", "unsupported_ratio")


def noisy(gt, body, frames: int, args, seed: int):
    """Seeded fit-like noise on the first ``frames`` frames of the ground truth."""
    rng = np.random.default_rng(seed)
    p = motion_params(gt, body).slice(0, frames)
    T, J = p.body_pose.shape[:2]
    k = np.ones(5) / 5

    def lowfreq(shape, sigma):
        x = rng.normal(0, sigma, shape)
        return np.apply_along_axis(lambda v: np.convolve(v, k, mode="same"), 0, x)

    p.body_pose += torch.tensor(lowfreq((T, J * 3), args.pose_noise).reshape(T, J, 3) + rng.normal(0, args.jitter, (T, J, 3)), dtype=p.body_pose.dtype)
    p.transl += torch.tensor(lowfreq((T, 3), args.root_noise) + np.array([0.0, 0.0, -args.sink]), dtype=p.transl.dtype)
    clean = body_motion(body, motion_params(gt, body).slice(0, frames), gt.fps, gender=gt.gender)
    return body_motion(body, p, gt.fps, gender=gt.gender), clean


def joint_error(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a.joints) - np.asarray(b.joints), axis=-1).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", type=Path, default=Path("/tmp/suite_real"))
    ap.add_argument("--recordings", nargs="*", default=None, help="recording names (default: all in the suite)")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--pose-noise", type=float, default=0.04)
    ap.add_argument("--jitter", type=float, default=0.01)
    ap.add_argument("--root-noise", type=float, default=0.02)
    ap.add_argument("--sink", type=float, default=0.02)
    ap.add_argument("--iterations", type=int, default=RefineConfig.iterations)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(1)
    body = load_body_model("anny")
    names = args.recordings or sorted(p.name for p in (args.suite / "recordings").iterdir() if (p / "gt.npz").is_file())
    cfg = PipelineConfig(checks=CheckConfig(), simulate=False)
    rows = []
    for name in names:
        rec = args.suite / "recordings" / name
        gt_full = motion_from_gt(rec)
        scene = load_scene(args.suite / "scenes" / f"{load_gt(rec)['scene_name']}.ply")
        fit, clean = noisy(gt_full, body, min(args.frames, gt_full.n_frames), args, seed=zlib.crc32(name.encode()))
        t0 = time.perf_counter()
        world = build_human_world(body, fit.betas, scene.mesh, floor_z=scene.floor_z, cfg=cfg)
        t_world = time.perf_counter() - t0
        r_gt = check_human_motion(clean, scene.mesh, body=body, world=world, floor_z=scene.floor_z, cfg=cfg, name="gt")
        r_in = check_human_motion(fit, scene.mesh, body=body, world=world, floor_z=scene.floor_z, cfg=cfg, name="input")
        refined, info = refine_motion(fit, body, scene.mesh, cfg=RefineConfig(floor_z=scene.floor_z, iterations=args.iterations), progress=False)
        r_out = check_human_motion(refined, scene.mesh, body=body, world=world, floor_z=scene.floor_z, cfg=cfg, name="refined")
        row = {
            "recording": name,
            "frames": fit.n_frames,
            "seconds_world": t_world,
            "seconds_checks": r_in.summary["seconds_total"],
            "seconds_checks_per_100_frames": 100.0 * r_in.summary["seconds_total"] / fit.n_frames,
            "seconds_refine": info["seconds"],
            "joint_error_before_m": joint_error(fit, clean),
            "joint_error_after_m": joint_error(refined, clean),
            "refine_terms_before": info["terms_before"],
            "refine_terms_after": info["terms_after"],
            "gt": {k: r_gt.summary[k] for k in KEYS},
            "before": {k: r_in.summary[k] for k in KEYS},
            "after": {k: r_out.summary[k] for k in KEYS},
        }
        rows.append(row)
        print(
            f"{name}: pen {1000 * row['before']['mean_penetration_m']:.1f} -> {1000 * row['after']['mean_penetration_m']:.1f} mm, "
            f"ghost {row['before']['median_ghost_force']:.3f} -> {row['after']['median_ghost_force']:.3f} mg (gt {row['gt']['median_ghost_force']:.3f}), "
            f"skate {row['before']['skating_ratio']:.2f} -> {row['after']['skating_ratio']:.2f}, "
            f"float {row['before']['floating_ratio']:.2f} -> {row['after']['floating_ratio']:.2f}, "
            f"joint err {1000 * row['joint_error_before_m']:.1f} -> {1000 * row['joint_error_after_m']:.1f} mm, "
            f"checks {row['seconds_checks_per_100_frames']:.2f} s/100 frames, refine {row['seconds_refine']:.0f} s",
            flush=True,
        )
        log.info("refinement terms before %s after %s", info["terms_before"], info["terms_after"])
    if args.out:
        write_json(args.out, {"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows})


if __name__ == "__main__":
    main()
