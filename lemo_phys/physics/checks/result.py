"""The result types of the physics checks: a criterion, a check's verdict, a motion's result.

A :class:`Verdict` is what a reader needs to decide: pass, fail or not judged, the measured
values next to their thresholds in display units, and one line in words saying why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import mujoco
import numpy as np

from lemo_phys.physics.checks.config import CONVENTIONS

Status = Literal["pass", "fail", "not judged"]
JSONValue = float | int | bool | str | None | list | dict


@dataclass(frozen=True)
class Criterion:
    """One measured value against one threshold, in display units.

    Attributes:
        label: what is measured, in words ("mean of the per-frame deepest penetration").
        value: the measured value, in ``unit``.
        limit: the threshold, in ``unit``.
        unit: display unit ("mm", "% of frames", "m g", ...).
        passed: ``value <= limit``.
    """

    label: str
    value: float
    limit: float
    unit: str

    @property
    def passed(self) -> bool:
        return bool(math.isfinite(self.value) and self.value <= self.limit)

    def to_json(self) -> dict[str, JSONValue]:
        return {"label": self.label, "value": _finite(self.value), "limit": _finite(self.limit), "unit": self.unit, "passed": self.passed}


@dataclass(frozen=True)
class Verdict:
    """The outcome of one check.

    Attributes:
        check: the check's name (:data:`lemo_phys.physics.checks.config.CHECK_NAMES`).
        status: "pass", "fail" or "not judged".
        criteria: the values judged, each with its threshold.
        reason: one line in words: why it failed (or what passed, or why it is not judged).
    """

    check: str
    status: Status
    criteria: tuple[Criterion, ...]
    reason: str

    @staticmethod
    def judge(check: str, criteria: tuple[Criterion, ...], fail_reason: str, pass_reason: str) -> "Verdict":
        """``pass`` when every criterion passes, else ``fail`` with ``fail_reason``."""
        ok = all(c.passed for c in criteria)
        return Verdict(check, "pass" if ok else "fail", criteria, pass_reason if ok else fail_reason)

    @property
    def passed(self) -> bool | None:
        """True/False, or None when not judged."""
        return None if self.status == "not judged" else self.status == "pass"

    def to_json(self) -> dict[str, JSONValue]:
        return {"check": self.check, "status": self.status, "reason": self.reason, "criteria": [c.to_json() for c in self.criteria]}


@dataclass
class CheckOutput:
    """What one check module returns: its verdict and the series/summary/details it adds."""

    verdict: Verdict
    series: dict[str, np.ndarray] = field(default_factory=dict)
    summary: dict[str, float | int | bool | None] = field(default_factory=dict)
    details: dict[str, JSONValue] = field(default_factory=dict)


#: per-frame series of :class:`CheckResult` (T = frames, K = contact sites, F = feet) and units
SERIES_DOC: dict[str, str] = {
    "time_s": "(T,) s",
    "penetration_max_m": "(T,) deepest robot-environment penetration, m (0 = none)",
    "penetration_mean_m": "(T,) mean depth over penetrating contacts, m",
    "n_penetrating": "(T,) penetrating contacts",
    "n_active_contacts": "(T,) robot-environment contacts closer than contact_margin",
    "required_root_force": "(T,) |root force the environment must supply| / (m g)",
    "ghost_force": "(T,) |root force no admissible contact force explains| / (m g)",
    "ghost_force_raw": "(T,) ghost force from unsmoothed accelerations / (m g)",
    "ghost_force_sustained": "(T,) unsmoothed ghost force held over peak_window_s (rolling minimum) / (m g)",
    "ghost_torque_n_m": "(T,) |root torque residual|, N m (root frame, about the root origin)",
    "contact_normal_force": "(T,) sum of QP normal forces / (m g)",
    "contact_force_xyz": "(T, 3) sum of QP contact forces / (m g), world",
    "ls_negative_normal": "(T,) least-squares contact forces: sum of negative normal parts / (m g)",
    "ls_cone_violation": "(T,) least-squares contact forces: tangential excess over mu * normal / (m g)",
    "site_height_m": "(T, K) contact-site height above the environment, m (inf: nothing below)",
    "site_speed_m_per_s": "(T, K) horizontal contact-site speed, m/s",
    "site_in_contact": "(T, K) bool: site height < contact_height",
    "foot_height_m": "(T, F) lowest contact site of each foot above the environment, m",
    "foot_in_contact": "(T, F) bool: foot on the surface (runs >= min_contact_s, ends trimmed)",
    "foot_slide_m_per_s": "(T, F) speed of the foot's slowest on-surface site, m/s (NaN: not in contact)",
    "skating": "(T, F) bool: in contact and sliding faster than skate_speed",
    "foot_slip_m": "(T, F) distance slid in contact within slip_window_s around each frame, m",
    "foot_claimed": "(T, F) bool: foot claimed in contact (or standing still without claims)",
    "floating": "(T, F) bool: claimed/standing but higher than float_height",
    "unsupported": "(T,) bool: no support and not falling",
    "com_m": "(T, 3) centre of mass, world, m",
    "com_acc_m_per_s2": "(T, 3) COM acceleration (Savitzky-Golay), m/s^2",
    "support_distance_m": "(T,) COM (xy) distance outside the support polygon, m (negative inside; NaN: no support)",
    "quasi_static": "(T,) bool: |COM acceleration| < quasi_static_acc and horizontal COM speed < quasi_static_speed",
    "unbalanced": "(T,) bool: quasi-static and COM outside the support by > balance_margin",
    "self_penetration_max_m": "(T,) deepest robot-robot penetration, m (cfg.self_penetration)",
    "tracking_error_m": "(T,) simulated tracking: mean joint position error, m (NaN after a fall)",
    "tracking_residual_force_m_g": "(T,) simulated tracking: |residual root force| / (m g) (NaN after a fall)",
}


@dataclass
class CheckResult:
    """Outcome of :func:`lemo_phys.physics.checks.check_motion` for one motion.

    Attributes:
        name: label (e.g. "stage3", "refined").
        fps: frames per second of the motion.
        series: per-frame arrays (first axis T), described in :data:`SERIES_DOC`.
        summary: scalar metrics (units in the key names: ``_m`` metres, ``_m_per_s``, ...).
        passed: pass/fail per judged check (a check "not judged" is absent).
        thresholds: the :class:`~lemo_phys.physics.checks.config.CheckConfig` used.
        details: per-part/per-object tables, solver info.
        verdicts: per check (judged or not), in :data:`CHECK_NAMES` order.
        contacts: per-frame active contacts (points, QP forces, normals, dist, body ids), not in JSON.
        model, qpos: the checked model and trajectory (for rendering), not in JSON.
        simulation: the tracking check's :class:`lemo_phys.physics.tracking.TrackingResult`
            (``simulation.qpos``: the ``(T, nq)`` trajectory the simulated body performed, root
            quaternion wxyz, NaN after a stop at a fall; ``simulation.config``: the controller's
            settings), or None when the motion was not simulated; not in JSON.
    """

    name: str
    fps: float
    series: dict[str, np.ndarray]
    summary: dict[str, float | int | bool | None]
    passed: dict[str, bool]
    thresholds: dict[str, float | int | bool | str]
    details: dict[str, JSONValue] = field(default_factory=dict)
    verdicts: dict[str, Verdict] = field(default_factory=dict)
    contacts: list[dict[str, np.ndarray]] = field(default_factory=list, repr=False)
    model: mujoco.MjModel | None = field(default=None, repr=False)
    qpos: np.ndarray | None = field(default=None, repr=False)
    simulation: Any = field(default=None, repr=False)

    @property
    def n_frames(self) -> int:
        return int(next(iter(self.series.values())).shape[0]) if self.series else 0

    @property
    def ok(self) -> bool:
        """Every judged check passed."""
        return all(self.passed.values())

    def failures(self) -> list[Verdict]:
        return [v for v in self.verdicts.values() if v.status == "fail"]

    def headline(self) -> str:
        """One line: plausible or not, and the failed checks' reasons."""
        fails = self.failures()
        if not fails:
            judged = [v.check for v in self.verdicts.values() if v.status == "pass"]
            return f"{self.name}: physically plausible ({', '.join(judged)} pass)"
        return f"{self.name}: NOT physically plausible: " + "; ".join(f"{v.check}: {v.reason}" for v in fails)

    def to_json(self, include_series: bool = True) -> dict[str, JSONValue]:
        """JSON-ready dict (NaN/inf -> None); series as nested lists."""
        out: dict[str, JSONValue] = {
            "name": self.name,
            "fps": self.fps,
            "n_frames": self.n_frames,
            "conventions": CONVENTIONS,
            "thresholds": self.thresholds,
            "passed": {k: bool(v) for k, v in self.passed.items()},
            "ok": self.ok,
            "headline": self.headline(),
            "verdicts": {k: v.to_json() for k, v in self.verdicts.items()},
            "summary": jsonable(self.summary),
            "details": jsonable(self.details),
        }
        if include_series:
            out["series"] = {k: jsonable(np.asarray(v)) for k, v in self.series.items()}
            out["series_doc"] = {k: SERIES_DOC.get(k, "") for k in self.series}
        return out


def _finite(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def jsonable(obj: object) -> JSONValue:
    """``obj`` with numpy values made plain and NaN/inf made None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        if obj.dtype == np.bool_ or obj.dtype.kind in "iu":
            return obj.tolist()
        arr = obj.astype(np.float64)
        return jsonable(arr.tolist()) if arr.ndim else jsonable(float(arr))
    if isinstance(obj, (np.floating, float)):
        return _finite(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (Criterion, Verdict)):
        return obj.to_json()
    return obj  # type: ignore[return-value]
