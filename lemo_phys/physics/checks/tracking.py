"""Tracking in simulation: can the simulated body perform the motion, and with how much help?

Runs the tracking controller of :mod:`lemo_phys.physics.tracking` (inverse-dynamics
feed-forward with friction-cone contact forces, PD feedback on the joints, a residual root
wrench whose size is measured) and reports the mean joint error, the median residual root
force (body weights) and the time of a fall. Judged when ``CheckConfig.judge_tracking``: pass =
tracked to the end without a fall, mean joint error <= ``max_tracking_error`` and the residual's
``tracking_residual_statistic`` (median, mean or 90th percentile over the frames) <=
``max_median_residual_force``; otherwise reported, not judged (the calibration in
``docs/tracking.md`` says why the default is not judged).

The controller's :class:`~lemo_phys.physics.tracking.TrackingResult` (the simulated
trajectory ``qpos (T, nq)``, root quaternion wxyz) travels in the details under
``"_simulation"``; :func:`lemo_phys.physics.checks.check_motion` moves it to
:attr:`CheckResult.simulation <lemo_phys.physics.checks.result.CheckResult>` (not in JSON).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from lemo_phys.physics.checks.config import CheckConfig
from lemo_phys.physics.checks.result import CheckOutput, Criterion, Verdict
from lemo_phys.physics.checks.tracking_rule import failure_reason, median_criteria, support_criteria

if TYPE_CHECKING:
    from lemo_phys.physics.tracking import TrackingResult

NOT_JUDGED = ("not judged: the feed-forward controller needs as much residual root force on clean motion capture as on corrupted "
              "motion; with the MPC the calibrated rule flags floating and teleporting motion, and a stance foot that slides "
              "0.15 m/s where the simulated feet hold (idles, some walks), but not a sliding walk whose simulated feet slip "
              "themselves, and it does not flag a motion played 1.5x fast, which a body can perform (docs/tracking.md, round 6), "
              "so a pass is no verdict on the motion")  # fmt: skip
#: what a judged pass does and does not rule out (docs/tracking.md, round 6)
JUDGED_SCOPE = ("the check sees floating, one-frame jumps and stance feet that glide where the simulated ones hold; not a slide the "
                "simulated walk's own slipping feet hide, nor a faster playback a body can perform")  # fmt: skip


def _residual(s: dict, stat: str) -> float:
    """The residual statistic ``stat`` ("median", "mean", "p90") of a tracking summary, m g (NaN: none)."""
    v = s[{"median": "median_residual_force_m_g", "mean": "mean_residual_force_m_g", "p90": "p90_residual_force_m_g"}[stat]]
    return float("nan") if v is None else float(v)


def _criteria(res: TrackingResult, T: int, fps: float, cfg: CheckConfig) -> tuple[Criterion, ...]:
    """The criteria of one tracking of a ``T``-frame motion: fall, mean joint error, residual, then
    :func:`~lemo_phys.physics.checks.tracking_rule.support_criteria`."""
    s = res.summary()
    mean_err = float("nan") if s["mean_joint_error_m"] is None else float(s["mean_joint_error_m"])
    fall = res.time_to_fall_s
    duration = (T - 1) / float(fps)
    stat = cfg.tracking_residual_statistic
    return (
        Criterion("share of the motion lost to a fall", 100.0 * (1.0 - fall / duration) if fall is not None else 0.0, 0.0, "% of its duration"),
        Criterion("mean joint error of the simulated body", 1000.0 * mean_err, 1000.0 * cfg.max_tracking_error, "mm"),
        Criterion(f"{stat} residual root force", _residual(s, stat), cfg.max_median_residual_force, "m g"),
    ) + support_criteria(s, cfg)


def evaluate(model: mujoco.MjModel, qpos: np.ndarray, fps: float, cfg: CheckConfig, tracking_config=None,
             result: TrackingResult | None = None) -> CheckOutput:  # fmt: skip
    """Track ``qpos`` in simulation and judge (or report) it.

    ``result``: a tracking of this ``qpos`` already run (e.g. by the refinement against the
    simulation), judged instead of tracking again.

    The controller is ``cfg.tracking_controller`` ("feedforward": :mod:`lemo_phys.physics.tracking`,
    "mpc": :mod:`lemo_phys.physics.tracking_mpc`), or the one ``tracking_config`` belongs to.
    ``tracking_config``: a :class:`lemo_phys.physics.tracking.TrackingControlConfig`, a
    :class:`lemo_phys.physics.tracking_mpc.MpcTrackingConfig`, or the PD tracker's
    :class:`lemo_phys.physics.simulate.TrackingConfig` (its ``floor_z`` is used), or None.
    """
    from lemo_phys.physics.tracking import TrackingControlConfig, track_motion
    from lemo_phys.physics.tracking_mpc import MpcTrackingConfig, MpcTrackingResult, track_motion_mpc

    tc: TrackingControlConfig | MpcTrackingConfig
    if isinstance(tracking_config, MpcTrackingConfig):
        tc = tracking_config
    elif isinstance(tracking_config, TrackingControlConfig):  # with "mpc": the MPC's nominal controller
        tc = MpcTrackingConfig(nominal=tracking_config) if cfg.tracking_controller == "mpc" else tracking_config
    else:
        floor = float(getattr(tracking_config, "floor_z", 0.0)) if tracking_config is not None else 0.0
        tc = MpcTrackingConfig().with_floor_z(floor) if cfg.tracking_controller == "mpc" else TrackingControlConfig(floor_z_m=floor)
    if result is not None:
        if result.n_frames != qpos.shape[0]:
            raise ValueError(f"the given tracking has {result.n_frames} frames, the motion {qpos.shape[0]}")
        res = result
    else:
        res = track_motion_mpc(model, qpos, fps, tc) if isinstance(tc, MpcTrackingConfig) else track_motion(model, qpos, fps, replace(tc))
    runs = [res]
    if isinstance(tc, MpcTrackingConfig):  # more draws of the MPC's sampling noise (the feed-forward controller repeats itself)
        base = res.mpc_config if isinstance(res, MpcTrackingResult) else tc
        runs += [track_motion_mpc(model, qpos, fps, replace(base, seed=base.seed + i)) for i in range(1, cfg.tracking_seeds)]
    T = qpos.shape[0]
    err = np.full(T, np.nan)
    err[: min(T, res.n_frames)] = res.joint_error_m[:T]
    resid = np.full(T, np.nan)
    resid[: min(T, res.n_frames)] = res.residual_force_m_g[:T]
    s = res.summary()
    mean_err = float("nan") if s["mean_joint_error_m"] is None else float(s["mean_joint_error_m"])
    med_res = float("nan") if s["median_residual_force_m_g"] is None else float(s["median_residual_force_m_g"])
    stat = cfg.tracking_residual_statistic
    judged_res = _residual(s, stat)
    fall = res.time_to_fall_s
    per_run = [_criteria(r, T, fps, cfg) for r in runs]
    criteria, which = median_criteria(per_run) if len(runs) > 1 else (per_run[0], [0] * len(per_run[0]))
    if cfg.judge_tracking:
        fr = runs[which[0]]  # the run the fall criterion was judged on
        err_c, res_c = criteria[1].value / 1000.0, criteria[2].value
        if not criteria[0].passed:
            fail = f"the simulated body falls at {fr.time_to_fall_s:.2f} s ({fr.fall_reason})"
        elif not criteria[1].passed:
            fail = f"the simulated body stays {100 * err_c:.1f} cm (mean) from the motion"
        elif not criteria[2].passed:
            fail = f"the simulated body needs a root force of {res_c:.2f} body weights ({stat}) no contact supplies"
        else:
            fail = failure_reason(criteria[3:]) or ""
        over = f" (median of {len(runs)} MPC runs)" if len(runs) > 1 else ""
        ok = f"tracked to the end{over} ({100 * err_c:.1f} cm mean joint error, residual {res_c:.3f} m g {stat}); {JUDGED_SCOPE}"
        if fail and len(runs) > 1:
            fail += f" (median of {len(runs)} MPC runs)"
        verdict = Verdict.judge("tracking", criteria, fail, ok)
    else:
        fell = f"the simulated body falls at {fall:.2f} s ({res.fall_reason})" if fall is not None else ""
        verdict = Verdict("tracking", "not judged", criteria, NOT_JUDGED + ("; " + fell if fell else ""))
    summary: dict[str, float | int | bool | None] = {
        "mean_tracking_error_m": mean_err,
        "median_residual_force_m_g": med_res,
        "judged_residual_force_m_g": judged_res,
        "time_to_fall_s": fall,
        "tracking_fell": bool(res.fell),
        "seconds_tracking": float(sum(r.seconds for r in runs)),
        "tracking_runs": len(runs),
    }
    details = {"tracking": {"fell": bool(res.fell), "fall_frame": res.fall_frame, "time_to_fall_s": fall, "fall_reason": res.fall_reason,
                            "per_part_torque": res.per_part(), "config": tc.to_json(),
                            "controller": "mpc" if isinstance(tc, MpcTrackingConfig) else "feedforward",
                            "runs": [{"seed": getattr(getattr(r, "mpc_config", None), "seed", None), "fell": bool(r.fell),
                                      "mean_joint_error_m": r.summary()["mean_joint_error_m"]} for r in runs] if len(runs) > 1 else None,
                            "judged_on_run": dict(zip((c.label for c in criteria), which)) if len(runs) > 1 else None},
               "_simulation": res}  # fmt: skip
    return CheckOutput(verdict, {"tracking_error_m": err, "tracking_residual_force_m_g": resid}, summary, details)  # type: ignore[arg-type]
