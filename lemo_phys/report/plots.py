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
    #: threshold lines ``[(value in the plot's unit, label)]`` from a result's thresholds
    threshold: Callable[[Mapping[str, object]], list[tuple[float, str]]] = lambda thr: []


def _foot_slide(s: Mapping[str, np.ndarray]) -> np.ndarray | None:
    slide = np.asarray(s.get("foot_slide_m_per_s", np.zeros((0, 0))), dtype=float)
    if slide.ndim != 2 or slide.shape[1] == 0:
        return None
    with np.errstate(all="ignore"):
        return np.where(np.isfinite(slide).any(axis=1), np.nanmax(np.where(np.isfinite(slide), slide, -np.inf), axis=1), np.nan)


def _thr(key: str, label: str, scale: float = 1.0) -> Callable[[Mapping[str, object]], list[tuple[float, str]]]:
    return lambda thr: [(scale * float(thr[key]), label)] if key in thr else []


PLOTS: tuple[PlotSpec, ...] = (
    PlotSpec("penetration", "Penetration (deepest per frame)", "depth [mm]",
             lambda s: 1000.0 * np.asarray(s["penetration_max_m"], dtype=float),
             lambda thr: [(1000.0 * float(thr["max_penetration"]), "limit on the deepest frame"),
                          (1000.0 * float(thr["max_mean_penetration"]), "limit on the mean over frames")]),
    PlotSpec("ghost_force", "Ghost force (root force no contact explains)", "residual / body weight",
             lambda s: np.asarray(s["ghost_force"], dtype=float),
             lambda thr: [(float(thr["max_median_ghost_force"]), "limit on the median"),
                          (float(thr["max_peak_ghost_force"]), f"limit on a peak held {1000 * float(thr['peak_window_s']):.0f} ms")]),
    PlotSpec("contact_force", "Contact normal force (friction-cone QP)", "sum normal force / body weight",
             lambda s: np.asarray(s["contact_normal_force"], dtype=float)),
    PlotSpec("skating", "Foot slide speed while on the surface (fastest foot)", "speed [cm/s]",
             lambda s: None if _foot_slide(s) is None else 100.0 * _foot_slide(s), _thr("skate_speed", "skating above", 100.0)),
    PlotSpec("floating", "Lowest contact site of each foot above the surface", "height [mm]",
             lambda s: None if "foot_height_m" not in s or np.asarray(s["foot_height_m"]).shape[1] == 0
             else 1000.0 * np.clip(np.asarray(s["foot_height_m"], float).min(axis=1), -1.0, 1.0),
             _thr("float_height", "a weight-bearing foot floats above", 1000.0)),
    PlotSpec("support", "Centre of mass outside the support polygon (quasi-static frames)", "distance [cm]",
             lambda s: 100.0 * np.where(np.asarray(s["quasi_static"], bool), np.asarray(s["support_distance_m"], float), np.nan),
             _thr("balance_margin", "unbalanced above", 100.0)),
    PlotSpec("tracking", "PD-tracking simulation error (reported, not judged)", "mean joint error [m]",
             lambda s: np.asarray(s["tracking_error_m"], dtype=float) if "tracking_error_m" in s else None),
)


def plot_svg(spec: PlotSpec, runs: Mapping[str, tuple[np.ndarray, Mapping[str, np.ndarray], Mapping[str, object]]]) -> str | None:
    """SVG text of one plot; ``runs[name] = (time_s, series, thresholds)``. None if no run has the series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = []
    thr: list[tuple[float, str]] = []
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
        for (value, label), ls in zip(thr, ("--", ":", "-.")):
            ax.axhline(value, color="k", ls=ls, lw=0.8, label=label)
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
