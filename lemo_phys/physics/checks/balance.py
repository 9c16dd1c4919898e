"""Balance: in quasi-static frames, is the centre of mass over its support?

In quasi-static frames -- the centre of mass slower than ``quasi_static_speed`` horizontally
and accelerating less than ``quasi_static_acc`` (standing, slow weight shifts; a walking body
falls into its next step on purpose and is judged by the other checks) -- a body must keep its
centre of mass (projected on the ground) over the convex hull of its support points: active body-environment contacts and contact sites on the
surface. Farther out than ``balance_margin`` is unbalanced. Frames without support are left
to the floating check.
"""

from __future__ import annotations

import math

import numpy as np

from lemo_phys.physics.checks.config import CheckConfig
from lemo_phys.physics.checks.replay import Replay
from lemo_phys.physics.checks.result import CheckOutput, Criterion, Verdict


def hull_2d(pts: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (Andrew's monotone chain); collinear -> 2 extremes."""
    u = np.unique(np.round(pts, 9), axis=0)
    if len(u) <= 2:
        return u
    u = u[np.lexsort((u[:, 1], u[:, 0]))]

    def half(points: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for q in points:
            while len(out) >= 2 and (out[-1][0] - out[-2][0]) * (q[1] - out[-2][1]) - (out[-1][1] - out[-2][1]) * (q[0] - out[-2][0]) <= 1e-15:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(u), half(u[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if len(hull) >= 2 else u[[0, -1]]


def support_distance(point_xy: np.ndarray, support_xy: np.ndarray) -> float:
    """Signed distance (m) from a point to the convex hull of support points (negative inside).

    Args:
        point_xy: (2,) point.
        support_xy: (N, 2) support points, N >= 1 (1 point: distance to it; collinear
            points: distance to the segment between the extremes).
    """
    pts = np.asarray(support_xy, dtype=np.float64).reshape(-1, 2)
    p = np.asarray(point_xy, dtype=np.float64).reshape(2)
    if len(pts) == 0:
        return math.inf
    hull = hull_2d(pts)
    if len(hull) == 1:
        return float(np.linalg.norm(p - hull[0]))
    a, b = hull, np.roll(hull, -1, axis=0)
    ab = b - a
    tt = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0)
    d = float(np.min(np.linalg.norm(a + tt[:, None] * ab - p, axis=1)))
    if len(hull) >= 3:
        cross = ab[:, 0] * (p - a)[:, 1] - ab[:, 1] * (p - a)[:, 0]
        if np.all(cross >= 0):
            return -d
    return d


def evaluate(replay: Replay, cfg: CheckConfig) -> CheckOutput:
    """The balance verdict, series and summary of ``replay``."""
    T = replay.n_frames
    on_site = replay.site_height_m < cfg.contact_height
    from lemo_phys.physics.checks.replay import smooth_derivative

    com_vel = smooth_derivative(replay.com_m, replay.fps, cfg.smooth_window_s, 1)
    quasi = (np.linalg.norm(replay.com_acc_m_per_s2, axis=1) < cfg.quasi_static_acc) & (np.linalg.norm(com_vel[:, :2], axis=1) < cfg.quasi_static_speed)
    dist = np.full(T, np.nan)
    for t in range(T):
        pts = [replay.frames[t].points[:, :2]] if replay.frames[t].n else []
        if on_site.shape[1] and on_site[t].any():
            pts.append(replay.site_pos_m[t, on_site[t], :2])
        if pts:
            dist[t] = support_distance(replay.com_m[t, :2], np.concatenate(pts))
    judged = quasi & np.isfinite(dist)
    unbalanced = judged & (np.nan_to_num(dist, nan=-1.0) > cfg.balance_margin)
    n = int(judged.sum())
    ratio = float(unbalanced.sum()) / n if n else 0.0
    worst = float(np.nanmax(np.where(judged, dist, np.nan))) if n else 0.0
    criteria = (Criterion("quasi-static frames with the centre of mass outside the support", 100.0 * ratio, 100.0 * cfg.max_unbalanced_ratio, "%"),)
    fail = (f"the centre of mass is up to {100 * worst:.0f} cm outside the feet in {100 * ratio:.0f} % of the "
            f"{n} quasi-static frames: the body would tip over")  # fmt: skip
    ok = f"balanced in {n} quasi-static frames ({100 * ratio:.0f} % outside the support)" if n else "no quasi-static frame with support to judge"
    series = {"com_m": replay.com_m, "com_acc_m_per_s2": replay.com_acc_m_per_s2, "support_distance_m": dist, "quasi_static": quasi, "unbalanced": unbalanced}
    summary: dict[str, float | int | bool | None] = {"quasi_static_frames": n, "unbalanced_ratio": ratio, "max_support_distance_m": worst}
    return CheckOutput(Verdict.judge("balance", criteria, fail, ok), series, summary)
