"""Tracking in simulation: can the simulated body perform the motion with joint torques?

Runs the PD-tracking simulation (:func:`lemo_phys.physics.simulate.simulate_tracking`,
no root forces) and reports the tracking error and the time of a fall. It is **not judged**:
plain PD tracking from the first frame falls within a second on clean motion capture too,
so a fall says nothing about the motion yet. The series and numbers are reported for
inspection.
"""

from __future__ import annotations

import mujoco
import numpy as np

from lemo_phys.physics.checks.config import CheckConfig
from lemo_phys.physics.checks.result import CheckOutput, Criterion, Verdict
from lemo_phys.physics.simulate import TrackingConfig

NOT_JUDGED = "not judged: PD tracking without root forces falls on clean motion capture too, so a fall is no evidence against the motion"


def evaluate(model: mujoco.MjModel, qpos: np.ndarray, fps: float, cfg: CheckConfig, tracking_config: TrackingConfig | None = None) -> CheckOutput:
    """Simulate PD tracking of ``qpos`` and report it (status "not judged")."""
    from lemo_phys.physics.simulate import simulate_tracking

    tc = tracking_config if tracking_config is not None else TrackingConfig(progress=False)
    res = simulate_tracking(model, qpos, fps, config=tc)
    err = np.asarray(res.joint_error, dtype=np.float64)
    T = qpos.shape[0]
    full = np.full(T, np.nan)
    full[: min(T, err.shape[0])] = err[:T]
    mean_err = float(np.nanmean(full)) if np.isfinite(full).any() else float("nan")
    fall = None if not res.fell or res.time_to_fall is None else float(res.time_to_fall)
    criteria = (Criterion("mean tracking error", 1000.0 * mean_err, 1000.0 * cfg.max_tracking_error, "mm"),)
    fell = f"; the simulated body falls at {fall:.2f} s" if fall is not None else ""
    verdict = Verdict("tracking", "not judged", criteria, NOT_JUDGED + fell)
    summary: dict[str, float | int | bool | None] = {
        "mean_tracking_error_m": mean_err,
        "time_to_fall_s": fall,
        "tracking_fell": bool(res.fell),
        "seconds_tracking": float(res.seconds),
    }
    details = {"tracking": {"fell": bool(res.fell), "fall_frame": res.fall_frame, "time_to_fall_s": fall}}
    return CheckOutput(verdict, {"tracking_error_m": full}, summary, details)  # type: ignore[arg-type]
