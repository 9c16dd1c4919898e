"""Foot skating: does a foot slide while it is on the surface?

Per foot (its contact sites, e.g. ``contact/l_heel`` and ``contact/l_toe``): the foot is on
the surface in a frame when one of its sites is lower than ``contact_height`` above the
environment and it moves slower than ``max_contact_speed``, in runs of at least
``min_contact_s`` with the touch-down and lift-off frames cut (a swinging foot that passes
close to the floor is not standing on it). A foot in
contact slides at the speed of its slowest on-surface site: a foot rolling from heel to toe
keeps one site still, a skating foot moves them all. Judged on the median slide speed of
the feet in contact (steady sliding) and on the share of contact foot-frames sliding faster
than ``skate_speed`` (gross skating); the longest slip within ``slip_window_s`` is reported. A motion with
no foot on the surface for ``min_contact_s`` is not judged (a run's foot touches down for
6-7 frames at 30 fps, too short to tell sliding from the landing transient).
Geometric contact only: a fit's claimed contacts do not change what the feet do.
"""

from __future__ import annotations

import numpy as np

from lemo_phys.physics.checks.config import CheckConfig
from lemo_phys.physics.checks.replay import Replay, contact_runs
from lemo_phys.physics.checks.result import CheckOutput, Criterion, Verdict


def evaluate(replay: Replay, cfg: CheckConfig) -> CheckOutput:
    """The skating verdict, series and summary of ``replay``."""
    T = replay.n_frames
    on_site = replay.site_height_m < cfg.contact_height
    names = list(replay.feet)
    F = len(names)
    contact = np.zeros((T, F), bool)
    slide = np.full((T, F), np.nan)
    for f, idx in enumerate(replay.feet.values()):
        speed = np.where(on_site[:, idx], replay.site_speed_m_per_s[:, idx], np.inf).min(axis=1)
        raw = on_site[:, idx].any(axis=1) & (speed <= cfg.max_contact_speed)
        contact[:, f] = contact_runs(raw[:, None], max(2, int(round(cfg.min_contact_s * replay.fps))))[:, 0]
        slide[:, f] = np.where(contact[:, f], speed, np.nan)
    skating = contact & (np.nan_to_num(slide, nan=0.0) > cfg.skate_speed)
    n_contact = int(contact.sum())
    ratio = float(skating.sum()) / n_contact if n_contact else 0.0
    sl = slide[contact]
    w = max(1, int(round(cfg.slip_window_s * replay.fps)))
    step = np.where(contact, np.nan_to_num(slide, nan=0.0, posinf=0.0), 0.0) / replay.fps  # metres per frame
    slip = np.stack([np.convolve(step[:, f], np.ones(w), mode="same") for f in range(F)], axis=1) if F else np.zeros((T, 0))
    max_slip = float(slip.max()) if slip.size else 0.0
    med = float(np.median(sl)) if sl.size else 0.0
    criteria = (
        Criterion("median slide speed of feet in contact", 100.0 * med, 100.0 * cfg.max_median_slide, "cm/s"),
        Criterion(f"foot-frames in contact sliding faster than {100 * cfg.skate_speed:.0f} cm/s", 100.0 * ratio, 100.0 * cfg.max_skating_ratio, "%"),
    )  # the longest slip is reported (summary max_slip_m), not judged: clean mocap slips 20-40 cm at touch-down
    if n_contact == 0:
        reason = "no foot is on the surface (nothing to slide)"
    elif med > cfg.max_median_slide:
        worst = names[int(np.argmax(np.nansum(np.where(contact, slide, 0.0), axis=0)))] if F else ""
        reason = f"feet in contact slide at a median {100 * med:.0f} cm/s (most on the {worst} foot): they skate over the surface"
    else:
        worst = names[int(np.argmax(skating.sum(axis=0)))] if F else ""
        reason = (f"feet slide faster than {100 * cfg.skate_speed:.0f} cm/s in {100 * ratio:.0f} % of contact frames "
                  f"(median {100 * float(np.median(sl)):.1f} cm/s; most on the {worst} foot)")  # fmt: skip
    ok = f"feet stay put in contact (median slide {100 * med:.1f} cm/s, {100 * ratio:.0f} % of contact frames faster than {100 * cfg.skate_speed:.0f} cm/s)"
    series = {
        "site_height_m": replay.site_height_m,
        "site_speed_m_per_s": replay.site_speed_m_per_s,
        "site_in_contact": on_site,
        "foot_in_contact": contact,
        "foot_slide_m_per_s": slide,
        "skating": skating,
        "foot_slip_m": slip,
    }
    summary: dict[str, float | int | bool | None] = {
        "skating_ratio": ratio,
        "mean_slide_speed_m_per_s": float(sl.mean()) if sl.size else 0.0,
        "median_slide_speed_m_per_s": float(np.median(sl)) if sl.size else 0.0,
        "contact_foot_frames": n_contact,
        "max_slip_m": max_slip,
    }
    if n_contact == 0:
        verdict = Verdict("skating", "not judged", criteria, f"not judged: no foot stays on the surface for {1000 * cfg.min_contact_s:.0f} ms")
    else:
        verdict = Verdict.judge("skating", criteria, reason, ok)
    return CheckOutput(verdict, series, summary, {"feet": names})
