"""Ghost force: does the motion need a force no contact can give?

Inverse dynamics of the replay gives the root wrench the environment must supply; the
active contacts (within ``contact_margin``) get forces inside linearised friction cones
(:mod:`lemo_phys.physics.contact_qp`, one small QP per frame). What the cones cannot
supply, divided by body weight, is the ghost force. Judged on its median over frames (a
motion that floats, hangs or slides needs it all the time), on the median ghost torque
(a lever arm in metres), and on its sustained peak: the largest value held for
``peak_window_s`` (a teleport or a jerk needs a burst no contact explains).

The accelerations are smoothed over ``smooth_window_s``, so a frame's force may be explained
by the contacts of any frame within that window (:func:`.replay.pooled_contacts`); frames of a
ballistic flight phase (:func:`.replay.support_phases`) need no contact force and count zero.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import minimum_filter1d

from lemo_phys.physics.checks.config import CheckConfig
from lemo_phys.physics.checks.replay import Replay, object_name, odd_window, pooled_contacts, support_phases
from lemo_phys.physics.checks.result import CheckOutput, Criterion, Verdict
from lemo_phys.physics.contact_qp import solve_contact_forces

import mujoco


def evaluate(replay: Replay, cfg: CheckConfig, model: mujoco.MjModel) -> CheckOutput:
    """The ghost-force verdict, series and summary of ``replay``; also the per-frame QP
    contact forces (``details["_contacts"]``, not serialised)."""
    weight = replay.weight_n
    T = replay.n_frames
    frames = pooled_contacts(replay.frames, odd_window(cfg.smooth_window_s, replay.fps, T), cfg.max_contacts_per_pair, cfg.max_contacts_qp)
    sol = solve_contact_forces(frames, replay.root_wrench, mu=cfg.mu, facets=cfg.cone_facets, weight=weight,
                               reg=cfg.qp_reg, solver=cfg.qp_solver)  # fmt: skip
    supported, ballistic = support_phases(replay, cfg)
    flight = ~supported & ballistic
    ghost = np.where(flight, 0.0, np.linalg.norm(sol.residual[:, :3], axis=1) / weight)
    torque = np.where(flight, 0.0, np.linalg.norm(sol.residual[:, 3:], axis=1))
    # peak: unsmoothed accelerations, contacts of the neighbouring frames (a central difference spans them)
    raw_frames = pooled_contacts(replay.frames, 3, cfg.max_contacts_per_pair, cfg.max_contacts_qp)
    sol_raw = solve_contact_forces(raw_frames, replay.root_wrench_raw, mu=cfg.mu, facets=cfg.cone_facets, weight=weight,
                                   reg=cfg.qp_reg, solver=cfg.qp_solver)  # fmt: skip
    ghost_raw = np.where(flight, 0.0, np.linalg.norm(sol_raw.residual[:, :3], axis=1) / weight)
    w = max(1, int(round(cfg.peak_window_s * replay.fps)))
    sustained = minimum_filter1d(ghost_raw, size=w, mode="nearest") if w > 1 else ghost_raw
    normal_total = np.zeros(T)
    force_total = np.zeros((T, 3))
    by_part: dict[str, np.ndarray] = {}
    records: list[dict[str, np.ndarray]] = []
    for t, (fr, f) in enumerate(zip(frames, sol.forces)):
        if fr.n:
            fn = np.einsum("ci,ci->c", f, fr.normals)
            normal_total[t] = fn.sum() / weight
            force_total[t] = f.sum(axis=0) / weight
            for body in np.unique(fr.part):
                key = object_name(model, mujoco.mjtObj.mjOBJ_BODY, body)
                by_part.setdefault(key, np.zeros(T))[t] = fn[fr.part == body].sum() / weight
        records.append({"points": fr.points, "forces": f, "normals": fr.normals, "dist": fr.dist, "body": fr.part})
    med, med_t = float(np.median(ghost)), float(np.median(torque)) / weight
    peak, t_peak = float(sustained.max()), int(np.argmax(sustained))
    criteria = (
        Criterion("median ghost force", med, cfg.max_median_ghost_force, "m g"),
        Criterion("median ghost torque", med_t, cfg.max_median_ghost_torque, "m g · m"),
        Criterion(f"peak ghost force (unsmoothed) held {1000 * cfg.peak_window_s:.0f} ms", peak, cfg.max_peak_ghost_force, "m g"),
    )
    no_contact = float((replay.n_active == 0).mean())
    if not criteria[0].passed:
        why = "no contact is near the body" if no_contact > 0.5 else "the contacts cannot push or hold it that way"
        fail = f"a force of {med:.2f} body weights (median) acts on the body that nothing in the scene supplies ({why} in {100 * no_contact:.0f} % of frames)"
    elif not criteria[1].passed:
        fail = f"an unexplained torque of {med_t:.2f} m g · m (median): the contacts cannot hold the body's rotation"
    else:
        fail = f"a burst of {peak:.1f} body weights no contact explains at t = {t_peak / replay.fps:.2f} s (frame {t_peak}): a jump in the motion"
    ok = f"contacts explain the motion's forces (median residual {med:.2f} m g, peak {peak:.2f} m g)"
    series = {
        "required_root_force": np.linalg.norm(replay.root_wrench[:, :3], axis=1) / weight,
        "ghost_force": ghost,
        "ghost_force_raw": ghost_raw,
        "ghost_force_sustained": sustained,
        "ghost_torque_n_m": torque,
        "contact_normal_force": normal_total,
        "contact_force_xyz": force_total,
        "ls_negative_normal": sol.ls_negative_normal / weight,
        "ls_cone_violation": sol.ls_cone_violation / weight,
    }
    summary: dict[str, float | int | bool | None] = {
        "median_ghost_force": med,
        "mean_ghost_force": float(ghost.mean()),
        "p95_ghost_force": float(np.percentile(ghost, 95)),
        "peak_ghost_force": peak,
        "median_ghost_torque_n_m": float(np.median(torque)),
        "median_ghost_torque_m": med_t,
        "median_required_root_force": float(np.median(series["required_root_force"])),
        "mean_ls_negative_normal": float(np.mean(sol.ls_negative_normal) / weight),
        "mean_ls_cone_violation": float(np.mean(sol.ls_cone_violation) / weight),
        "no_contact_frames_ratio": no_contact,
    }
    status = str(sol.qp_status)
    details = {
        "normal_force_by_part": by_part,
        "qp": {"solver": sol.solver, "status": status, "mu": cfg.mu, "facets": cfg.cone_facets},
        "_contacts": records,
    }
    return CheckOutput(Verdict.judge("ghost_force", criteria, fail, ok), series, summary, details)  # type: ignore[arg-type]
