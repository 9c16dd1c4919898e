"""Contact-set continuity for the refinement: short gaps in a foot patch's enforced contact closed.

The refinement (:mod:`lemo_phys.physics.refine_sim`) enforces the foot contacts that the simulated
body and the input's labels agree on (``contacts="either"``: their union). Where both miss a few
frames of a planted foot -- a standing body whose input jitters faster than the contact rule's speed
limit, or hovers above the simulated contact height -- nothing holds that foot on the surface, and
the joint term pulls it to the input's height: the whole body can rise off the floor for those
frames and the ghost-force check sees a burst of about one body weight there (no contact near the
body). :func:`fill_contact_gaps` closes such a gap when the patch is in contact on both sides of
it and the *input* patch neither travels nor rises during it, i.e. when the foot did not take a
step: a swing foot travels tens of centimetres, a foot lifted in place rises.

Conventions: world z-up, metres, seconds; patches in LEMO order (L heel, R heel, L toe, R toe).
"""

from __future__ import annotations

import numpy as np


def contact_gaps(contacts: np.ndarray) -> list[tuple[int, int, int]]:
    """Interior gaps of each column of ``contacts (T, P)`` (bool): ``(patch, start, stop)`` with
    frames ``start .. stop - 1`` False and frames ``start - 1`` and ``stop`` True (a run of False at
    either end of the clip is not a gap: the foot may have been lifted before or after it)."""
    c = np.asarray(contacts, bool)
    if c.ndim != 2:
        raise ValueError(f"contacts must be (T, P), got shape {c.shape}")
    out: list[tuple[int, int, int]] = []
    for p in range(c.shape[1]):
        d = np.diff(c[:, p].astype(np.int8))
        starts = np.flatnonzero(d == -1) + 1  # first False after a True
        stops = np.flatnonzero(d == 1) + 1  # first True after a False
        for s in starts:
            after = stops[stops > s]
            if after.size:
                out.append((p, int(s), int(after[0])))
    return out


def fill_contact_gaps(contacts: np.ndarray, centroid_m: np.ndarray, low_m: np.ndarray, fps: float, *, max_gap_s: float,
                      max_travel_m: float, max_rise_m: float) -> np.ndarray:  # fmt: skip
    """``contacts (T, P)`` with the short gaps of a planted patch closed.

    A gap (:func:`contact_gaps`) of a patch is closed when it lasts at most ``max_gap_s``, the
    patch centroid's horizontal position (``centroid_m (T, P, 3)``) stays within ``max_travel_m``
    of where it was in the contact frame before the gap, over the gap and the contact frame after
    it, and the patch's lowest point (``low_m (T, P)``, its distance to the surface) rises during
    the gap at most ``max_rise_m`` above the higher of the two contact frames around it.

    Returns:
        ``(T, P)`` bool, a new array (``contacts`` is not changed).
    """
    c = np.asarray(contacts, bool).copy()
    cent = np.asarray(centroid_m, np.float64)
    low = np.asarray(low_m, np.float64)
    T, P = c.shape
    if cent.shape != (T, P, 3) or low.shape != (T, P):
        raise ValueError(f"centroid_m must be (T, P, 3) and low_m (T, P) for contacts {c.shape}, got {cent.shape} and {low.shape}")
    max_frames = max_gap_s * fps
    for p, s, e in contact_gaps(c):
        if e - s > max_frames:
            continue
        xy = cent[s - 1 : e + 1, p, :2]
        travel = float(np.linalg.norm(xy - xy[0], axis=-1).max())
        rise = float(low[s:e, p].max() - max(low[s - 1, p], low[e, p]))
        if travel <= max_travel_m and rise <= max_rise_m:
            c[s:e, p] = True
    return c
