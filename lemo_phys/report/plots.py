"""Time-series plots of physics-check results as inline SVG strings (matplotlib, Agg).

Each plot overlays every motion given (stage1/stage2/stage3/refined ...) so they can be
compared; x axis time in seconds.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PlotSpec:
    """One plot: a title, a y label and how to get a (T,) series from a result's series dict."""

    key: str
    title: str
    ylabel: str
    extract: Callable[[Mapping[str, np.ndarray]], np.ndarray | None]
    threshold: Callable[[Mapping[str, object]], float | None] = lambda thr: None


def _skate_speed(s: Mapping[str, np.ndarray]) -> np.ndarray | None:
    if "site_speed_ms" not in s or np.asarray(s["site_speed_ms"]).ndim != 2 or np.asarray(s["site_speed_ms"]).shape[1] == 0:
        return None
    speed = np.asarray(s["site_speed_ms"], dtype=float)
    contact = np.asarray(s["site_in_contact"], dtype=bool)
    out = np.where(contact, speed, 0.0).max(axis=1)
    return out


PLOTS: tuple[PlotSpec, ...] = (
    PlotSpec("penetration", "Penetration (max depth per frame)", "depth [mm]",
             lambda s: 1000.0 * np.asarray(s["penetration_max_m"], dtype=float),
             lambda thr: 1000.0 * float(thr["max_mean_penetration"])),
    PlotSpec("ghost_force", "Ghost force (root force no contact explains)", "residual / body weight",
             lambda s: np.asarray(s["ghost_force"], dtype=float), lambda thr: float(thr["max_median_ghost_force"])),
    PlotSpec("contact_force", "Contact normal force (friction-cone QP)", "sum normal force / body weight",
             lambda s: np.asarray(s["contact_normal_force"], dtype=float)),
    PlotSpec("skating", "Foot sliding speed while in contact (max over contact sites)", "speed [m/s]",
             _skate_speed, lambda thr: float(thr["skate_speed"])),
    PlotSpec("support", "COM distance outside the support polygon (quasi-static frames)", "distance [m]",
             lambda s: np.where(np.asarray(s["quasi_static"], bool), np.asarray(s["support_distance_m"], float), np.nan),
             lambda thr: float(thr["balance_margin"])),
    PlotSpec("tracking", "PD-tracking simulation error", "mean joint error [m]",
             lambda s: np.asarray(s["tracking_error_m"], dtype=float) if "tracking_error_m" in s else None,
             lambda thr: float(thr["max_tracking_error"])),
)


def plot_svg(spec: PlotSpec, runs: Mapping[str, tuple[np.ndarray, Mapping[str, np.ndarray], Mapping[str, object]]]) -> str | None:
    """SVG text of one plot; ``runs[name] = (time_s, series, thresholds)``. None if no run has the series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = []
    thr = None
    for name, (time_s, series, thresholds) in runs.items():
        y = spec.extract(series)
        if y is None:
            continue
        lines.append((name, np.asarray(time_s, float), y))
        thr = spec.threshold(thresholds)
    if not lines:
        return None
    fig, ax = plt.subplots(figsize=(7.5, 2.6), dpi=96)
    try:
        for name, x, y in lines:
            ax.plot(x, y, lw=1.3, label=name)
        if thr is not None:
            ax.axhline(thr, color="k", ls="--", lw=0.8, label="threshold")
        ax.set_title(spec.title, fontsize=10)
        ax.set_xlabel("time [s]", fontsize=8)
        ax.set_ylabel(spec.ylabel, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        fig.tight_layout()
        buf = io.StringIO()
        fig.savefig(buf, format="svg")
    finally:
        plt.close(fig)
    text = buf.getvalue()
    return text[text.find("<svg"):]
