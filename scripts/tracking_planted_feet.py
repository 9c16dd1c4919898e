#!/usr/bin/env python
"""Do the MPC's simulated feet plant where the reference's do? (``docs/tracking.md`` "Round 8")

Tracks windows of ``scripts/bench_tracking.py`` (same clips, windows, placements and corruptions)
with a variant of the humanoid's sole contact (``HumanoidConfig`` fields) and of the MPC
(``MpcTrackingConfig`` fields, the nominal controller's as ``"nominal": {...}``), and reports per
foot, over the frame pairs where the reference's foot is in stance (a sole point within 3 cm of
the floor at both frames and slower than 0.3 m/s):

* ``planted``: share where a simulated sole point of the foot is within 2 cm of the floor at both
  frames and slower than 0.1 m/s; ``ref_still``: the same for the reference's sole points;
* ``speed_med``: median speed of the slowest simulated sole point, m/s;
* ``pen_mm``: median penetration of the deepest simulated sole point where it is within 2 cm, mm;

and per tracking the root ``bounce_cm`` (std of the root height minus its 5-frame running mean),
the median total vertical contact force and its median frame-to-frame change (body weights), the
joint error, the stance glide and stance time. One JSON line per tracking (``--out``, appended).

    OMP_NUM_THREADS=1 .venv/bin/python scripts/tracking_planted_feet.py --clips /tmp/h4/ingest_tune --split train,val \\
        --only 02_01,02_02,humanoid3d_walk --kinds "clean,slide 0.15 m/s" --variant '{"mpc": {"samples": 256, "seed": 1}}' --out /tmp/x.jsonl

``"kd_s_parts": {"ankle": 0.01, "foot": 0.01}`` in the variant (top level) gives those body parts
(names without ``left_``/``right_``) their own joint damping ratio, s x kp, in place of the nominal
``joint_kd_s`` (a scratch lever: it wraps the tracker's gain table in this process only).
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
from bench_checks import bench_rooms, corrupt, place, read_clips, windows_of, world_with_box  # noqa: E402


def plant_stats(sim: np.ndarray, ref: np.ndarray, floor_z: float, fps: float) -> dict[str, dict[str, float | int | None]]:
    """Per foot (``L``: sole points 0-2, ``R``: 3-5 of ``(T, 6, 3)`` simulated / reference sole
    points, world m), the statistics of the module docstring; frames after a fall (NaN) are cut."""
    finite = np.isfinite(sim).all(axis=(1, 2))
    T = len(sim) if finite.all() else int(np.argmin(finite))
    sim, ref = sim[:T], ref[:T]
    v_ref = np.linalg.norm(np.diff(ref[..., :2], axis=0), axis=-1) * fps
    v_sim = np.linalg.norm(np.diff(sim[..., :2], axis=0), axis=-1) * fps
    ref_down = (ref[1:, :, 2] - floor_z < 0.03) & (ref[:-1, :, 2] - floor_z < 0.03) & (v_ref < 0.3)
    sim_down = (sim[1:, :, 2] - floor_z < 0.02) & (sim[:-1, :, 2] - floor_z < 0.02)
    pen = np.maximum(0.0, floor_z - sim[1:, :, 2])
    out: dict[str, dict[str, float | int | None]] = {}
    for side, ks in (("L", [0, 1, 2]), ("R", [3, 4, 5])):
        stance = ref_down[:, ks].any(1)
        down = sim_down[:, ks].any(1)
        planted = (sim_down[:, ks] & (v_sim[:, ks] < 0.1)).any(1)
        still = (v_ref[:, ks] < 0.1).any(1)
        n = int(stance.sum())
        out[side] = {
            "ref_stance_frames": n,
            "contact": float(down[stance].mean()) if n else None,
            "planted": float(planted[stance].mean()) if n else None,
            "ref_still": float(still[stance].mean()) if n else None,
            "speed_med": float(np.median(v_sim[:, ks].min(1)[stance])) if n else None,
            "pen_mm": float(1000 * np.median(pen[:, ks].max(1)[stance & down])) if (stance & down).any() else None,
        }
    return out


def _per_part_damping(kd_s: dict[str, float]) -> None:
    """Wrap the tracker's per-dof gains so that the parts in ``kd_s`` (``ankle``, ``foot``, ...; both
    sides) get ``kd = kd_s[part] * kp`` instead of ``joint_kd_s * kp`` (this process only)."""
    from lemo_phys.physics import tracking

    orig = tracking._Actuated.gains

    def gains(self, model, cfg):  # type: ignore[no-untyped-def]
        kp, kd = orig(self, model, cfg)
        kd = kd.copy()
        for cols, part, _ in self.groups:
            base = self.part_names[part].removeprefix("left_").removeprefix("right_")
            if base in kd_s:
                kd[cols] = kd_s[base] * kp[cols]
        return kp, kd

    tracking._Actuated.gains = gains  # type: ignore[method-assign]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=Path, required=True, nargs="+", help="ingested clip folder(s) (manifest.json)")
    ap.add_argument("--split", default="train,val", help="train | val | test | comma-separated")
    ap.add_argument("--only", default=None, help="these clips only (comma-separated names or file stems)")
    ap.add_argument("--kinds", default="clean", help="clean and/or corruptions of bench_tracking, comma-separated")
    ap.add_argument("--variant", default="{}", help='JSON: {"name": ..., "hum": {HumanoidConfig fields}, "mpc": {MpcTrackingConfig fields}}')
    ap.add_argument("--frames", type=int, default=100, help="window length, frames")
    ap.add_argument("--out", type=Path, required=True, help="JSON lines, appended")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    for name in ("lemo_phys", "trimesh"):
        logging.getLogger(name).setLevel(logging.WARNING)

    from lemo_phys.body import load_body_model
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import slice_motion
    from lemo_phys.physics.humanoid import HumanoidConfig, build_humanoid
    from lemo_phys.physics.qpos import motion_to_qpos
    from lemo_phys.physics.scene import decompose_scene
    from lemo_phys.physics.tracking import TrackingControlConfig
    from lemo_phys.physics.tracking_mpc import MpcTrackingConfig, track_motion_mpc

    var = json.loads(args.variant)
    hcfg = HumanoidConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in var.get("hum", {}).items()})
    over = dict(var.get("mpc", {}))
    nominal = replace(TrackingControlConfig(), **over.pop("nominal", {}))
    if "offset_parts" in over:
        over["offset_parts"] = tuple(over["offset_parts"])
    mcfg = replace(MpcTrackingConfig(nominal=nominal), **over)
    if var.get("kd_s_parts"):
        _per_part_damping({str(k): float(v) for k, v in var["kd_s_parts"].items()})
    kinds = args.kinds.split(",")
    wanted = set(args.only.split(",")) if args.only else None
    model = load_body_model("anny")
    rooms = bench_rooms()
    convex = {r.name: decompose_scene(r.mesh) for r in rooms}
    sdf: dict = {}
    clips = read_clips(args.clips, set(args.split.split(",")))
    with args.out.open("a") as fh:
        for ci, clip in enumerate(clips):  # ci: the clip's index as in bench_tracking (same placement seeds)
            if wanted and not ({clip["clip"], Path(clip["file"]).stem, clip["clip"].split("/")[-1]} & wanted):
                continue
            motion = read_amass(clip["file"])
            for wi, (a, b) in enumerate(windows_of(motion.n_frames, args.frames, 1)):
                seed = (ci * 7919 + wi) & 0xFFFFFFFF
                placed, room, _ = place(slice_motion(motion, a, b), model, rooms, seed, sdf)
                hum = build_humanoid(model, motion.betas, hcfg)
                world = world_with_box(hum, convex[room.name], room, None)
                rng = np.random.default_rng(seed)
                for kind in kinds:
                    m = placed if kind == "clean" else corrupt(kind, placed, model, rng, room.floor_z)[0]
                    t0 = time.perf_counter()
                    r = track_motion_mpc(world, motion_to_qpos(hum, m, model), m.fps, mcfg.with_floor_z(room.floor_z))
                    s = r.summary()
                    z = r.qpos[:, 2][np.isfinite(r.qpos[:, 2])]
                    fz = np.asarray(r.contact_force_n)[:, 2] / (r.mass_kg * 9.81)
                    fz = fz[np.isfinite(fz)]
                    rec = {"variant": var.get("name"), "window": f"{clip['clip']}[{a}:{b}]", "kind": kind, "fell": s["fell"],
                           "err_cm": 100 * (s["mean_joint_error_m"] or np.nan), "glide": s.get("stance_glide_m_per_s"),
                           "stance_s": s.get("stance_seconds"), "s100": s["seconds_per_100_frames"],
                           "bounce_cm": float(100 * np.std(z[2:-2] - np.convolve(z, np.ones(5) / 5, "valid"))) if len(z) > 8 else None,
                           "force_med_mg": float(np.median(fz)) if len(fz) else None,
                           "force_change_mg": float(np.median(np.abs(np.diff(fz)))) if len(fz) > 1 else None,
                           "plant": plant_stats(r.sole_pos_m, r.ref_sole_pos_m, room.floor_z, m.fps), "summary": s}  # fmt: skip
                    fh.write(json.dumps(rec) + "\n")
                    fh.flush()
                    p = rec["plant"]
                    print(f"{rec['window']} {kind}: err {rec['err_cm']:.1f} cm, planted L {p['L']['planted']} R {p['R']['planted']} "
                          f"(reference still {p['L']['ref_still']} / {p['R']['ref_still']}), force change {rec['force_change_mg']} m g, "
                          f"stance {rec['stance_s']} s, glide {rec['glide']} ({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
