"""The tracking check's criteria beyond the mean joint error and the residual statistic.

A simulated body stands on the floor and its planted feet do not slide, so a reference whose
support foot hovers or glides shows up in how the simulated support foot differs from the
reference's, even when the dead-band residual (``docs/tracking.md``) lets the body follow at no
cost. From a tracking summary (:meth:`lemo_phys.physics.tracking.TrackingResult.summary`):

* **sink**: ``-mean_support_height_error_m``, how far (mean over the frames) the simulated support
  foot stands below the reference's, m; limit ``CheckConfig.max_tracking_support_sink``;
* **slip**: ``median_support_slip_m_per_s``, the median speed at which the reference's support
  foot moves away from the simulated one while the support side stays the same, m/s; limit
  ``CheckConfig.max_tracking_support_slip``;
* **root error**: ``max_root_error_m``, the largest root position error, m; limit
  ``CheckConfig.max_tracking_root_error``;
* **root jump**: ``max_root_error_jump_m``, the largest frame-to-frame change of the root error
  vector (the motion's root moves in one frame where the simulated body cannot), m; limit
  ``CheckConfig.max_tracking_root_jump``;
* **contact drift**: ``median_contact_drift_1s_m_per_s``, how fast the simulated body's contact
  points slide, sustained over 1 s (a body the dead-band residual drags along a sliding motion
  drags its feet), m/s; limit ``CheckConfig.max_tracking_contact_drift``;
* **residual peak**: ``max_residual_force_03s_m_g``, the largest residual root force averaged
  over 0.3 s, body weights; limit ``CheckConfig.max_tracking_residual_peak``;
* **stance gap**: ``stance_gap_rate_m_per_s``, how fast the reference's planted soles move away
  from the simulated planted ones over each stance (duration-weighted mean,
  :meth:`lemo_phys.physics.tracking.TrackingResult.stance_gap_rate_m_per_s`), m/s; limit
  ``CheckConfig.max_tracking_stance_gap`` plus ``tracking_stance_gap_allowance_m`` over the
  summary's ``stance_seconds``;
* **stance glide**: ``stance_glide_m_per_s``, how fast the reference's planted soles glide in one
  direction over the simulated planted ones (the stances' gap changes summed as vectors, over
  their summed duration, :meth:`lemo_phys.physics.tracking.TrackingResult.stance_glide_m_per_s`),
  m/s; limit ``CheckConfig.max_tracking_stance_glide`` plus ``tracking_stance_glide_allowance_m``
  over ``stance_seconds``.

Over several MPC runs of one motion (``CheckConfig.tracking_seeds``), :func:`median_criteria`
judges each criterion on its median run.

A limit of ``inf`` leaves its criterion out. The limits and their calibration: ``CheckConfig``
and ``docs/tracking.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from lemo_phys.physics.checks.config import CheckConfig
from lemo_phys.physics.checks.result import Criterion

#: The limits of the MPC tracker's rule chosen on the tuning set of ``scripts/bench_tracking.py``
#: (train + val walks and idles, MPC seeds 0-3; ``docs/tracking.md`` "Round 5" to "Round 7"): mean
#: joint error <= 9 cm, median residual <= 0.062 m g, support-foot sink <= 0.5 cm, root jump <= 6 cm
#: (1.2 x the largest clean tuning value; the sink halfway to the smallest walk float), stance glide
#: <= 0.04 m/s + 0.095 m / stance time (0.04: twice the largest clean idle over the four seeds, 0.020,
#: below the slid idles' 0.068-0.124; 0.095 m: the least allowance that passes every clean tuning walk
#: of the four seeds with a 1.2 x margin). The stance glide replaces round 6's stance gap, whose sum of
#: per-stance lengths grows with the number of stances the simulated feet's chatter cuts, which moves
#: with the MPC's seed. It is not the default (``docs/tracking.md`` "Round 7" says why);
#: ``CheckConfig(judge_tracking=True, tracking_controller="mpc", **MPC_RULE_LIMITS)`` applies it.
MPC_RULE_LIMITS: dict[str, float | str] = {
    "max_tracking_error": 0.09,
    "max_median_residual_force": 0.062,
    "tracking_residual_statistic": "median",
    "max_tracking_support_sink": 0.005,
    "max_tracking_root_jump": 0.06,
    "max_tracking_stance_glide": 0.04,
    "tracking_stance_glide_allowance_m": 0.095,
}

#: the criteria whose limit grows by an allowance (m) over the summary's ``stance_seconds``
_ALLOWANCES = {"max_tracking_stance_gap": "tracking_stance_gap_allowance_m", "max_tracking_stance_glide": "tracking_stance_glide_allowance_m"}

#: summary key, criterion label, limit field, display scale, display unit, failure text
_RULES = (
    ("mean_support_height_error_m", "simulated support foot below the motion's (mean)", "max_tracking_support_sink", -1000.0, "mm",
     "the motion's support foot hovers: the simulated foot stands {v:.0f} mm lower (mean)"),
    ("median_support_slip_m_per_s", "speed of the motion's support foot over the planted simulated one (median)", "max_tracking_support_slip",
     100.0, "cm/s", "the motion's support foot slides at {v:.0f} cm/s (median) where the simulated one holds"),
    ("max_root_error_m", "largest root position error of the simulated body", "max_tracking_root_error", 1000.0, "mm",
     "the simulated body cannot follow the motion's root: {v:.0f} mm off at worst"),
    ("max_root_error_jump_m", "largest change of the root error in one frame", "max_tracking_root_jump", 1000.0, "mm",
     "the motion's root jumps {v:.0f} mm in one frame more than the simulated body moves"),
    ("median_contact_drift_1s_m_per_s", "sustained slip of the simulated body's contacts (median over 1 s)", "max_tracking_contact_drift",
     100.0, "cm/s", "the simulated body is dragged along: its contacts slide at {v:.0f} cm/s (median over 1 s)"),
    ("max_residual_force_03s_m_g", "largest residual root force over 0.3 s", "max_tracking_residual_peak", 1.0, "m g",
     "the simulated body needs a root force of {v:.2f} body weights over 0.3 s that no contact supplies"),
    ("stance_gap_rate_m_per_s", "speed of the motion's planted soles away from the planted simulated ones (mean over stances)",
     "max_tracking_stance_gap", 100.0, "cm/s", "the motion's planted foot glides at {v:.0f} cm/s where the simulated one holds"),
    ("stance_glide_m_per_s", "speed of the motion's planted soles in one direction over the planted simulated ones (over all stances)",
     "max_tracking_stance_glide", 100.0, "cm/s", "the motion's planted foot glides at {v:.0f} cm/s in one direction where the simulated one holds"),
)  # fmt: skip


def support_criteria(summary: dict, cfg: CheckConfig) -> tuple[Criterion, ...]:
    """The criteria of ``summary`` whose limits in ``cfg`` are finite (display units; a missing
    statistic is NaN and fails); the stance gap and the stance glide only where the simulated soles
    stood planted (else they are left out), against ``max_tracking_stance_gap +
    tracking_stance_gap_allowance_m / stance_seconds`` (the glide's likewise)."""
    out = []
    for key, label, limit_field, scale, unit, _ in _RULES:
        limit = float(getattr(cfg, limit_field))
        if not math.isfinite(limit):
            continue
        v = summary.get(key)
        if limit_field in _ALLOWANCES:
            stance_s = float(summary.get("stance_seconds") or 0.0)
            if v is None or stance_s <= 0.0:
                continue  # no stance to compare
            limit += float(getattr(cfg, _ALLOWANCES[limit_field])) / stance_s
        out.append(Criterion(label, float("nan") if v is None else scale * float(v), abs(scale) * limit, unit))
    return tuple(out)


def failure_reason(criteria: tuple[Criterion, ...]) -> str | None:
    """In words, the first of :func:`support_criteria`'s criteria that fails, or None."""
    texts = {label: text for _, label, _, _, _, text in _RULES}
    for c in criteria:
        if c.label in texts and not c.passed:
            return texts[c.label].format(v=c.value) if math.isfinite(c.value) else f"{c.label}: not measured"
    return None


def median_criteria(runs: Sequence[tuple[Criterion, ...]]) -> tuple[tuple[Criterion, ...], list[int]]:
    """Judge each criterion on its median run of several trackings of one motion.

    ``runs``: per run (e.g. the MPC with sampling seeds ``seed``, ``seed + 1``, ...), its criteria.
    Per label (in the order of first appearance), the runs that have that criterion are ranked by
    how far the value lies beyond the limit (``value - limit``, NaN last); the criterion of the run
    at rank ``(n - 1) // 2`` (the median for odd ``n``, the lower of the two middle ones for even
    ``n``) is taken, value and limit as that run had them. A criterion therefore passes when more
    than half of the runs pass it (odd ``n``), at least half for even ``n``; with one run it is that
    run's criterion. A criterion some runs lack (a stance-gap limit without a stance) is judged
    over the runs that have it.

    Returns:
        ``(criteria, runs)``: the chosen criteria and, per criterion, the index of the run it came from.
    """
    if not runs:
        raise ValueError("median_criteria needs at least one run")
    labels: list[str] = []
    by_label: dict[str, list[tuple[float, int, Criterion]]] = {}
    for i, crits in enumerate(runs):
        for c in crits:
            if c.label not in by_label:
                labels.append(c.label)
                by_label[c.label] = []
            excess = c.value - c.limit if math.isfinite(c.value) else math.inf
            by_label[c.label].append((excess, i, c))
    out, which = [], []
    for label in labels:
        ranked = sorted(by_label[label], key=lambda x: (x[0], x[1]))
        _, i, c = ranked[(len(ranked) - 1) // 2]
        out.append(c)
        which.append(i)
    return tuple(out), which
