#!/usr/bin/env python
"""Rerun Stage 3 alone (or the flip repair and Stages 2-3) from a benchmark's saved stages, with other settings.

    python scripts/sweep_stage3.py --suite SUITE_ROOT --bench BENCH_DIR --out DIR \\
        [--hold-distance 0.03 | --no-hold] [--dct-floor 6e5] [--infill 2000] [--window-hidden-fraction 0.1] ...
    python scripts/sweep_stage3.py --suite SUITE_ROOT --bench BENCH_DIR --out DIR --from-stage1 [--flip-sign-by ...]

``BENCH_DIR`` is a ``scripts/bench_fit.py`` output (``BENCH_DIR/REC/ours/stage{1,2}.npz``). Per
recording, Stages 1 and 2 are copied into ``DIR/REC`` and Stage 3 is fitted with the given
settings (the rest are :class:`lemo_phys.fit.pipeline.FitConfig`'s defaults), then evaluated
against ``gt.npz``. With ``--from-stage1`` only Stage 1 is taken from ``BENCH_DIR``
(``fit_recording(stage1_from=...)``): the flip repair runs again with the given settings, then
Stages 2 and 3 are fitted. ``BENCH_DIR`` may also be a sweep's ``DIR`` (``DIR/REC/stage*.npz``): a
Stage-3 sweep from a ``--from-stage1`` sweep then needs ``--stage1-from`` naming the benchmark that sweep
started from (its Stage 1 is part of the resume keys, so the copied Stages 1-2 are resumed, not refitted).
Prints one markdown row of means over the recordings -- MPJPE and
occluded MPJPE (mm), skating (LEMO's rule and per foot), NonColl, frames facing > 60° wrong
(sum), and set-level PSKL-J (P,A) as in ``bench_fit.py`` -- and writes ``DIR/sweep.json``. This
is how the Stage-3 tables in docs/fit.md were measured; ``scripts/bench_fit.py --fits DIR``
then tabulates ``DIR`` per recording.
"""

from __future__ import annotations

import argparse
import logging
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch


#: per-recording metrics averaged over recordings (facing_wrong_frames: summed)
KEYS = ("MPJPE_m", "MPJPE_occluded_m", "skating_ratio", "foot_skating_ratio", "NonColl", "facing_wrong_frames")


def main() -> None:
    from lemo_phys.fit.pipeline import FitConfig

    base = FitConfig()
    w3 = base.stage3.weights
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", type=Path, required=True)
    ap.add_argument("--bench", type=Path, required=True, help="bench_fit.py output with REC/ours/stage2.npz")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--recordings", default=None, help="comma-separated names (default: all in BENCH_DIR)")
    ap.add_argument("--hold-distance", type=float, default=base.stage3_infill.hold_distance_m, help="m")
    ap.add_argument("--no-hold", action="store_true", help="hold_distance_m = None (LEMO's E_fric set)")
    ap.add_argument("--dct-floor", type=float, default=base.stage3.high_frequency_floor)
    ap.add_argument("--acceleration-floor", type=float, default=base.stage3.latent_acceleration)
    ap.add_argument("--infill", type=float, default=w3.infill)
    ap.add_argument("--infill-contact", type=float, default=w3.infill_contact)
    ap.add_argument("--fric-tangent", type=float, default=w3.fric_tangent)
    ap.add_argument("--fric-normal", type=float, default=w3.fric_normal)
    ap.add_argument("--depth-anchor", type=float, default=w3.depth_anchor, help="Stage 3's depth_anchor weight (pelvis camera depth)")
    ap.add_argument("--smooth-weight", type=float, default=None,
                    help="Stage 3's E_smooth weight (TemporalConfig.smooth_weight; default: the latent prior's, 2e3)")
    ap.add_argument("--joints-weight", type=float, default=w3.joints, help="Stage 3's E_J weight (all keypoints)")
    ap.add_argument("--contact-speed", type=float, default=base.stage3_infill.contact_speed_m_per_s, help="m/s")
    ap.add_argument("--window-hidden-fraction", type=float, default=base.stage3_infill.window_hidden_fraction)
    ap.add_argument("--per-frame-visibility", action="store_true", help="window_hidden_fraction = None (LEMO)")
    ap.add_argument("--occluded-keypoint-weight", type=float, default=base.stage3_infill.occluded_keypoint_weight)
    ap.add_argument("--reliability-scale", type=float, default=base.stage3_infill.reliability_scale_m,
                    help="m: Stage3InfillConfig.reliability_scale_m (E_infill factor from the infiller's probe error)")
    ap.add_argument("--no-reliability", action="store_true", help="reliability_scale_m = None (E_infill factor 1, LEMO)")
    ap.add_argument("--reliability-power", type=float, default=base.stage3_infill.reliability_power)
    ap.add_argument("--clearance", type=float, default=base.stage3_infill.clearance_m, help="m: Stage3InfillConfig.clearance_m")
    ap.add_argument("--no-clearance", action="store_true", help="clearance_m = None (no swing-foot clearance term)")
    ap.add_argument("--clearance-weight", type=float, default=w3.clearance)
    ap.add_argument("--end-stretch", default=base.stage3_infill.end_stretch, choices=("estimate", "observed"),
                    help="Stage3InfillConfig.end_stretch (default: the config's; see --no-end-stretch)")
    ap.add_argument("--no-end-stretch", action="store_true", help="end_stretch = None (end stretches hidden like any other frame)")
    ap.add_argument("--leg-completion", default=base.stage3_infill.leg_completion, choices=("side", "both"),
                    help="Stage3InfillConfig.leg_completion (default: the config's; see --no-leg-completion)")
    ap.add_argument("--no-leg-completion", action="store_true", help="leg_completion = None (the depth test's mask)")
    ap.add_argument("--foot-gate-speed", type=float, default=base.stage3_infill.foot_gate_speed_m_per_s,
                    help="m/s: Stage3InfillConfig.foot_gate_speed_m_per_s (per-foot gate on E_infill; default: the config's)")
    ap.add_argument("--no-foot-gate", action="store_true", help="foot_gate_speed_m_per_s = None (no per-foot gate)")
    ap.add_argument("--foot-gate-weight", type=float, default=base.stage3_infill.foot_gate_weight)
    ap.add_argument("--foot-gate-markers", default=base.stage3_infill.foot_gate_markers, choices=("leg", "foot"))
    ap.add_argument("--depth-exclude-radius", type=float, default=base.stage3_infill.depth_exclude_radius_m,
                    help="m: Stage3InfillConfig.depth_exclude_radius_m (E_D leaves the vertices near E_infill's markers; default: the config's)")
    ap.add_argument("--no-depth-exclude", action="store_true", help="depth_exclude_radius_m = None")
    ap.add_argument("--infiller", default=base.stage3_infill.infiller, help="infiller weights (default: the shipped)")
    ap.add_argument("--swing-speed", type=float, default=base.stage3_infill.swing_speed_m_per_s, help="m/s")
    ap.add_argument("--from-stage1", action="store_true", help="take only Stage 1 from BENCH_DIR; rerun the flip repair and Stages 2-3")
    ap.add_argument("--stage1-from", type=Path, default=None,
                    help="the bench_fit.py output whose REC/ours/stage1.npz the copied stages started from (fit_recording(stage1_from=))")
    ap.add_argument("--flip-sign-by", default=base.flips.sign_by, choices=("frame count", "walking direction"))
    ap.add_argument("--no-fill-start", action="store_true", help="FlipConfig.fill_temporal_start = False")
    ap.add_argument("--flip-energy-tolerance", type=float, default=base.flips.energy_tolerance)
    ap.add_argument("--temporal-depth", type=float, default=None,
                    help="E_D's weight (the point-cloud depth term) in the own weights of the stages --temporal-depth-stages names, "
                         "replacing FitConfig's (TemporalConfig.openpose_depth_weight: Stage 2 1e6, Stage 3 1e6); 0 = no E_D "
                         "there for OpenPose inputs (BlazePose inputs then add TemporalConfig.blazepose_depth_weight)")
    ap.add_argument("--temporal-depth-stages", default="2,3", choices=("2", "3", "2,3"),
                    help="the stages --temporal-depth sets (the others keep FitConfig's)")
    ap.add_argument("--rekey-saved", action="store_true",
                    help="the copied Stages 1-2 count as this code's (their fit_key is rewritten to today's), so only Stage 3 "
                         "is fitted: for a BENCH_DIR fitted before a change that left the fits unchanged but changed the "
                         "configuration keys (check once that a default run reproduces BENCH_DIR's Stage 3)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)

    from lemo_phys.body import load_body_model
    from lemo_phys.errors import InputError
    from lemo_phys.fit.evaluate import EvalConfig, evaluate_fit
    from lemo_phys.fit.pipeline import fit_recording
    from lemo_phys.fit.scene_field import load_scene_field
    from lemo_phys.fit.metrics import PSKLReference, pskl
    from lemo_phys.utils.atomic import write_json

    need = "stage1.npz" if args.from_stage1 else "stage2.npz"

    def saved(name: str, file: str, bench: Path = args.bench) -> Path:
        return bench / name / "ours" / file if (bench / name / "ours").is_dir() else bench / name / file

    names = args.recordings.split(",") if args.recordings else sorted(
        {p.parent.parent.name for p in args.bench.glob(f"*/ours/{need}")} | {p.parent.name for p in args.bench.glob(f"*/{need}")})
    if not names:
        raise SystemExit(f"no REC/ours/{need} under {args.bench}: run scripts/bench_fit.py first")
    depth_stages = {int(s) for s in args.temporal_depth_stages.split(",")} if args.temporal_depth is not None else set()
    depth2 = args.temporal_depth if 2 in depth_stages else base.stage2.weights.depth
    depth3 = args.temporal_depth if 3 in depth_stages else w3.depth
    if args.temporal_depth is not None and not (np.isfinite(args.temporal_depth) and args.temporal_depth >= 0):
        raise SystemExit(f"--temporal-depth must be a finite number >= 0, got {args.temporal_depth!r}")
    cfg = replace(
        base,
        stage2=replace(base.stage2, weights=base.stage2.weights.scaled(depth=depth2),
                       openpose_depth_weight=0.0 if 2 in depth_stages else base.stage2.openpose_depth_weight),
        stage3=replace(base.stage3, high_frequency_floor=args.dct_floor, latent_acceleration=args.acceleration_floor,
                       openpose_depth_weight=0.0 if 3 in depth_stages else base.stage3.openpose_depth_weight,
                       smooth_weight=args.smooth_weight if args.smooth_weight is not None else base.stage3.smooth_weight,
                       weights=w3.scaled(infill=args.infill, infill_contact=args.infill_contact, fric_tangent=args.fric_tangent,
                                         fric_normal=args.fric_normal, depth_anchor=args.depth_anchor, joints=args.joints_weight,
                                         clearance=args.clearance_weight, depth=depth3)),
        stage3_infill=replace(base.stage3_infill, hold_distance_m=None if args.no_hold else args.hold_distance,
                              contact_speed_m_per_s=args.contact_speed, occluded_keypoint_weight=args.occluded_keypoint_weight,
                              window_hidden_fraction=None if args.per_frame_visibility else args.window_hidden_fraction,
                              reliability_scale_m=None if args.no_reliability else args.reliability_scale,
                              reliability_power=args.reliability_power,
                              clearance_m=None if args.no_clearance else args.clearance, swing_speed_m_per_s=args.swing_speed,
                              end_stretch=None if args.no_end_stretch else args.end_stretch,
                              leg_completion=None if args.no_leg_completion else args.leg_completion,
                              foot_gate_speed_m_per_s=None if args.no_foot_gate else args.foot_gate_speed,
                              foot_gate_weight=args.foot_gate_weight, foot_gate_markers=args.foot_gate_markers,
                              depth_exclude_radius_m=None if args.no_depth_exclude else args.depth_exclude_radius,
                              infiller=args.infiller),
        flips=replace(base.flips, sign_by=args.flip_sign_by, energy_tolerance=args.flip_energy_tolerance,
                      fill_temporal_start=not args.no_fill_start),
    )  # fmt: skip
    model = load_body_model("anny")
    reference = PSKLReference.load()

    def rekey(path: Path, rec: Path, scene: Path, stage: int) -> None:
        from lemo_phys.fit.observations import load_observations
        from lemo_phys.fit.pipeline import _input_key, observation_digest
        from lemo_phys.utils.atomic import write_npz

        inputs = observation_digest(load_observations(rec, cfg.observations))
        if args.stage1_from is not None:
            from lemo_phys.fit.pipeline import _file_digest
            from lemo_phys.utils.hashing import hash_arrays

            inputs = hash_arrays([], inputs, "stage1_from", _file_digest(saved(rec.name, "stage1.npz", args.stage1_from)))
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        arrays["fit_key"] = np.array(_input_key(cfg.key(stage, model.name, str(scene.resolve())), inputs))
        write_npz(path, arrays)

    per, joints = {}, []
    for name in names:
        rec = args.suite / "recordings" / name
        scene = args.suite / "scenes" / f"{name.split('_')[0]}.ply"
        if not (rec / "gt.npz").is_file() or not scene.is_file():
            raise SystemExit(f"{name}: {rec / 'gt.npz'} or {scene} missing: --suite must be the suite --bench was run on")
        out = args.out / name  # the layout of bench_fit.py's --fits
        out.mkdir(parents=True, exist_ok=True)
        start = saved(name, "stage1.npz", args.stage1_from) if args.stage1_from is not None else None
        if args.from_stage1:
            start = start or saved(name, "stage1.npz")
        else:
            for s in (1, 2):
                if not (out / f"stage{s}.npz").exists():
                    shutil.copy(saved(name, f"stage{s}.npz"), out / f"stage{s}.npz")
                    if args.rekey_saved:
                        rekey(out / f"stage{s}.npz", rec, scene, s)
        sdf = load_scene_field(scene)
        try:
            fit_recording(rec, out, scene, config=cfg, model=model, scene_field=sdf, stage1_from=start)
        except InputError as e:
            raise SystemExit(f"{name}: {e}") from None
        ev = evaluate_fit(out, rec, sdf, model, EvalConfig(files=("stage3.npz",)))
        per[name] = ev["stages"]["stage3"]
        print(f"{name}: " + ", ".join(f"{k} {per[name].get(k, float('nan')):.4g}" for k in KEYS), flush=True)
        joints.append(np.load(out / "stage3.npz")["joints"])
    mean = {k: float(np.nanmean([per[n].get(k, np.nan) for n in names])) for k in KEYS}
    mean["facing_wrong_frames"] = float(np.nansum([per[n].get("facing_wrong_frames", np.nan) for n in names]))
    mean["PSKL_J_PA"], mean["PSKL_J_AP"] = pskl(joints, reference.joints, reference.config)
    settings = {k: v for k, v in vars(args).items() if k not in ("suite", "bench", "out", "recordings", "threads", "stage1_from")}
    write_json(args.out / "sweep.json", {"settings": settings, "recordings": names, "mean": mean, "per_recording": per})
    print("| settings | MPJPE mm | occl. MPJPE mm | skating | skating/foot | NonColl | facing >60° frames | PSKL-J (P,A) |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {settings} | {1000 * mean['MPJPE_m']:.1f} | {1000 * mean['MPJPE_occluded_m']:.1f} | "
          f"{mean['skating_ratio']:.4f} | {mean['foot_skating_ratio']:.4f} | {mean['NonColl']:.4f} | "
          f"{mean['facing_wrong_frames']:.0f} | {mean['PSKL_J_PA']:.3f} |")  # fmt: skip


if __name__ == "__main__":
    main()
