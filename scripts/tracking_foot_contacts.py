#!/usr/bin/env python
"""How the MPC's simulated stance feet touch the floor, per physics step (``docs/tracking.md`` "Round 9").

Tracks one window of ``scripts/bench_tracking.py`` (same clips, window, placement; clean) with a
variant of the MPC (``MpcTrackingConfig`` fields, the nominal controller's as ``"nominal": {...}``)
and logs every physics step, per foot, over the reference's still-stance frames (a sole point
within 3 cm of the floor at both frames and slower than 0.1 m/s):

* MuJoCo's normal and tangential contact force on the foot (its subtree's geoms), body weights;
* the contact points' slip speed (the foot's material velocity at each contact, tangential,
  weighted by the normal force), m/s; the heel site's horizontal speed, m/s;
* the number of loaded contacts of the foot body's own geom (``body/<side>_ankle/box``) and that
  box's tilt from level, degrees;

and the reference's own sole-box tilt in its still stance (kinematics only). "Loaded": normal
force > 0.2 body weights. ``--reference-only`` skips the tracking and prints the reference's
sole-box tilt for every window of the split(s).

    OMP_NUM_THREADS=1 .venv/bin/python scripts/tracking_foot_contacts.py --clips /tmp/h4/ingest_tune --split train,val --only 02_01 \\
        --variant '{"noslip_iterations": 10}'
    OMP_NUM_THREADS=1 .venv/bin/python scripts/tracking_foot_contacts.py --clips /tmp/h4/ingest_tune --split train,val --reference-only
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_checks import bench_rooms, place, read_clips, windows_of, world_with_box  # noqa: E402

BOXES = ("body/left_ankle/box", "body/right_ankle/box")


def box_tilt_deg(d: mujoco.MjData, geoms: list[int]) -> list[float]:
    """Tilt of each box geom's z axis from the world's, degrees."""
    return [float(np.degrees(np.arccos(np.clip(d.geom_xmat[g][8], -1.0, 1.0)))) for g in geoms]


def still_stance(sole: np.ndarray, floor_z: float, fps: float) -> np.ndarray:
    """``(T - 1, 2)`` frame pairs where a sole point of the left (sites 0-2) / right (3-5) foot is
    within 3 cm of the floor at both frames and slower than 0.1 m/s."""
    v = np.linalg.norm(np.diff(sole[..., :2], axis=0), axis=-1) * fps
    down = (sole[1:, :, 2] - floor_z < 0.03) & (sole[:-1, :, 2] - floor_z < 0.03) & (v < 0.1)
    return np.stack([down[:, :3].any(1), down[:, 3:].any(1)], axis=1)


def reference_tilt(world: mujoco.MjModel, qref: np.ndarray) -> np.ndarray:
    """``(T, 2)`` the reference's sole-box tilt per frame, degrees."""
    d = mujoco.MjData(world)
    geoms = [world.geom(n).id for n in BOXES]
    out = np.empty((len(qref), 2))
    for t, q in enumerate(qref):
        d.qpos[: len(q)] = q
        mujoco.mj_kinematics(world, d)
        out[t] = box_tilt_deg(d, geoms)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=Path, required=True, nargs="+", help="ingested clip folder(s) (manifest.json)")
    ap.add_argument("--split", default="train,val", help="train | val | test | comma-separated")
    ap.add_argument("--only", default=None, help="this clip only (a name or file stem); required unless --reference-only")
    ap.add_argument("--variant", default="{}", help='JSON: MpcTrackingConfig fields, the nominal controller\'s as "nominal": {...}')
    ap.add_argument("--frames", type=int, default=100, help="window length, frames")
    ap.add_argument("--reference-only", action="store_true", help="only the reference's sole-box tilt, every window")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    from lemo_phys.body import load_body_model
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.motion import slice_motion
    from lemo_phys.physics.humanoid import build_humanoid
    from lemo_phys.physics.qpos import motion_to_qpos
    from lemo_phys.physics.scene import decompose_scene
    from lemo_phys.physics.tracking import TrackingControlConfig, TrackingRecorder
    import lemo_phys.physics.tracking_mpc as tm
    from lemo_phys.physics.tracking_balance import StanceLegs

    if not args.reference_only and not args.only:
        ap.error("--only is required unless --reference-only")
    log: list[list[float]] = []

    class Recorder(TrackingRecorder):
        """The MPC's recorder plus the per-step foot contact log (module doc)."""

        def __init__(self, s, cfg) -> None:
            super().__init__(s, cfg)
            self.legs = StanceLegs(s.m, s.info.env_geom)
            self.heel = [s.m.site("contact/l_heel").id, s.m.site("contact/r_heel").id]
            self.boxes = [s.m.geom(n).id for n in BOXES]
            self.f6, self.jac = np.zeros(6), np.zeros((3, s.m.nv))

        def step(self, data, w, tj, tj_applied, step_sat) -> None:
            super().step(data, w, tj, tj_applied, step_sat)
            m, env = self.s.m, self.s.info.env_geom
            fn, ft, slip, n_box = np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
            for i in range(data.ncon):
                c = data.contact[i]
                if c.efc_address < 0:
                    continue
                g1, g2 = int(c.geom[0]), int(c.geom[1])
                foot = self.legs.foot_of_geom[g1] if env[g2] else self.legs.foot_of_geom[g2] if env[g1] else -1
                if foot < 0:
                    continue
                mujoco.mj_contactForce(m, data, i, self.f6)
                fn[foot] += self.f6[0]
                ft[foot] += np.hypot(self.f6[1], self.f6[2])
                g = g2 if env[g1] else g1
                mujoco.mj_jac(m, data, self.jac, None, c.pos, int(m.geom_bodyid[g]))
                v = self.jac @ data.qvel
                nrm = np.asarray(c.frame[:3])
                slip[foot] += self.f6[0] * np.linalg.norm(v - (v @ nrm) * nrm)
                if g in self.boxes and self.f6[0] > 1e-6:
                    n_box[foot] += 1
            heel_v = []
            for h in self.heel:
                mujoco.mj_jacSite(m, data, self.jac, None, h)
                heel_v.append(float(np.linalg.norm((self.jac @ data.qvel)[:2])))
            log.append([*fn, *ft, *heel_v, *(slip / np.maximum(fn, 1e-9)), *n_box, *box_tilt_deg(data, self.boxes)])

    tm.TrackingRecorder = Recorder  # the MPC builds its recorder by this name
    model = load_body_model("anny")
    rooms = bench_rooms()
    convex = {r.name: decompose_scene(r.mesh) for r in rooms}
    clips = read_clips(args.clips, set(args.split.split(",")))
    if args.reference_only:
        print("| window | reference still-stance frames L / R | sole-box tilt from level, median (p90) deg, L / R |")
        print("|---|---|---|")
    for ci, clip in enumerate(clips):
        if args.only and not ({clip["clip"], Path(clip["file"]).stem, clip["clip"].split("/")[-1]} & {args.only}):
            continue
        motion = read_amass(clip["file"])
        for wi, (a, b) in enumerate(windows_of(motion.n_frames, args.frames, 1)):
            seed = (ci * 7919 + wi) & 0xFFFFFFFF  # bench_tracking's placement seed
            placed, room, _ = place(slice_motion(motion, a, b), model, rooms, seed, {})
            hum = build_humanoid(model, motion.betas)
            world = world_with_box(hum, convex[room.name], room, None)
            qref = motion_to_qpos(hum, placed, model)
            ref_tilt = reference_tilt(world, qref)
            if args.reference_only:
                d = mujoco.MjData(world)
                soles = np.array([i for i in range(world.nsite) if world.site(i).name.startswith("contact/")])
                sole = np.empty((len(qref), len(soles), 3))
                for t, q in enumerate(qref):
                    d.qpos[: len(q)] = q
                    mujoco.mj_kinematics(world, d)
                    sole[t] = d.site_xpos[soles]
                st = still_stance(sole, room.floor_z, placed.fps)
                cells = [f"{np.median(ref_tilt[1:][st[:, s], s]):.1f} ({np.percentile(ref_tilt[1:][st[:, s], s], 90):.1f})" if st[:, s].any() else "–"
                         for s in range(2)]  # fmt: skip
                print(f"| {clip['clip']}[{a}:{b}] | {st[:, 0].sum()} / {st[:, 1].sum()} | {cells[0]} / {cells[1]} |", flush=True)
                continue
            over = json.loads(args.variant)
            nominal = replace(TrackingControlConfig(), **over.pop("nominal", {}))
            if "offset_parts" in over:
                over["offset_parts"] = tuple(over["offset_parts"])
            mc = replace(tm.MpcTrackingConfig(nominal=nominal), **over).with_floor_z(room.floor_z)
            log.clear()
            r = tm.track_motion_mpc(world, qref, placed.fps, mc)
            S, mg = r.n_substeps, r.mass_kg * 9.81
            n = len(log) // S
            L = np.asarray(log[: n * S]).reshape(n, S, -1)
            st = still_stance(r.ref_sole_pos_m, room.floor_z, placed.fps)[:n]
            print(f"{clip['clip']}[{a}:{b}] {args.variant}: joint error {100 * np.nanmean(r.joint_error_m):.1f} cm")
            for s, name in enumerate(("left", "right")):
                f_n = L[:, :, s][st[:, s]].ravel() / mg
                f_t = L[:, :, 2 + s][st[:, s]].ravel() / mg
                heel, slip = L[:, :, 4 + s][st[:, s]].ravel(), L[:, :, 6 + s][st[:, s]].ravel()
                nbox, tilt = L[:, :, 8 + s][st[:, s]].ravel(), L[:, :, 10 + s][st[:, s]].ravel()
                ld = f_n > 0.2
                if not ld.any():
                    print(f"  {name}: no loaded stance step")
                    continue
                print(f"  {name}: stance frames {st[:, s].sum()}, normal force median {np.median(f_n):.2f} m g, unloaded (< 0.05 m g) "
                      f"{100 * np.mean(f_n < 0.05):.0f} %; loaded: heel speed {np.median(heel[ld]):.2f} m/s, contact slip "
                      f"{np.median(slip[ld]):.2f} m/s, tangential / normal {np.median(f_t[ld] / f_n[ld]):.2f}, box contacts 1 / 2+ "
                      f"{100 * np.mean(nbox[ld] == 1):.0f} / {100 * np.mean(nbox[ld] >= 2):.0f} %, box tilt {np.median(tilt[ld]):.1f} deg "
                      f"(reference's in its still stance {np.median(ref_tilt[1:n + 1][st[:, s], s]):.1f})")  # fmt: skip


if __name__ == "__main__":
    main()
