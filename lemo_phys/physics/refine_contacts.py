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

A closed gap, or any enforced toe contact, can still leave the body standing on its toes: the fit
enforces the patches it is given, and the input's plantar-flexed ankles keep the heel up, so the
balance check's support shrinks to a strip under the toes, in front of the centre of mass.
:func:`flat_foot_contacts` enforces a foot's heel and toe together (flat-foot stance) where one of
them is enforced and the whole foot is still.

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


#: (heel, toe) patch columns of the left and right foot in LEMO order
FOOT_PATCH_PAIRS: tuple[tuple[int, int], ...] = ((0, 2), (1, 3))


def foot_speed(centroid_m: np.ndarray, fps: float, smooth_s: float) -> np.ndarray:
    """``(T, 2)`` horizontal speed of the left and right foot, m/s: the faster of its heel and toe
    patch centroids (``centroid_m (T, 4, 3)``, LEMO order), each differentiated by a
    Savitzky-Golay filter over ``smooth_s`` (quadratic; a central difference when the clip is
    shorter than the window), so that a foot rolling onto its toe (heel moving, toe still) counts
    as moving."""
    from scipy.signal import savgol_filter

    cent = np.asarray(centroid_m, np.float64)
    if cent.ndim != 3 or cent.shape[1:] != (4, 3):
        raise ValueError(f"centroid_m must be (T, 4, 3), got shape {cent.shape}")
    T = cent.shape[0]
    w = max(3, int(round(smooth_s * fps)) | 1)
    xy = cent[..., :2]
    if w <= T:
        v = savgol_filter(xy, w, 2, deriv=1, delta=1.0 / fps, axis=0)
    else:
        v = np.gradient(xy, 1.0 / fps, axis=0) if T >= 2 else np.zeros_like(xy)
    speed = np.linalg.norm(v, axis=-1)  # (T, 4)
    return np.stack([np.maximum(speed[:, h], speed[:, t]) for h, t in FOOT_PATCH_PAIRS], axis=1)


def flat_foot_frames(contacts: np.ndarray, centroid_m: np.ndarray, fps: float, *, max_speed_m_per_s: float, smooth_s: float = 0.3) -> np.ndarray:
    """``(T, 2)`` bool, left/right foot: frames of flat-foot stance -- the foot's heel or toe
    patch enforced in ``contacts (T, 4)`` (LEMO order) and the foot still, :func:`foot_speed` of
    ``centroid_m (T, 4, 3)`` (the motion whose stance is judged, e.g. the input) below
    ``max_speed_m_per_s``."""
    c = np.asarray(contacts, bool)
    if c.ndim != 2 or c.shape[1] != 4:
        raise ValueError(f"contacts must be (T, 4), got shape {c.shape}")
    if np.asarray(centroid_m).shape[0] != c.shape[0]:
        raise ValueError(f"centroid_m has {np.asarray(centroid_m).shape[0]} frames, contacts {c.shape[0]}")
    still = foot_speed(centroid_m, fps, smooth_s) < max_speed_m_per_s
    return np.stack([still[:, f] & (c[:, h] | c[:, t]) for f, (h, t) in enumerate(FOOT_PATCH_PAIRS)], axis=1)


def flat_foot_contacts(contacts: np.ndarray, centroid_m: np.ndarray, fps: float, *, max_speed_m_per_s: float, smooth_s: float = 0.3) -> np.ndarray:
    """``contacts (T, 4)`` (LEMO order) with flat-foot stance: in every frame of
    :func:`flat_foot_frames` both of that foot's patches (heel and toe) are enforced. A foot that
    moves (a swing, a heel rising as the foot rolls onto its toe) keeps its contacts as given.

    Returns:
        ``(T, 4)`` bool, a new array (``contacts`` is not changed).
    """
    c = np.asarray(contacts, bool).copy()
    flat = flat_foot_frames(c, centroid_m, fps, max_speed_m_per_s=max_speed_m_per_s, smooth_s=smooth_s)
    for f, (h, t) in enumerate(FOOT_PATCH_PAIRS):
        c[flat[:, f], h] = True
        c[flat[:, f], t] = True
    return c


def flat_patch_mask(flat_feet: np.ndarray) -> np.ndarray:
    """``(T, 4)`` bool (LEMO patch order) from ``flat_feet (T, 2)`` (left/right foot)."""
    f = np.asarray(flat_feet, bool)
    out = np.zeros((f.shape[0], 4), bool)
    for k, (h, t) in enumerate(FOOT_PATCH_PAIRS):
        out[:, h] = f[:, k]
        out[:, t] = f[:, k]
    return out
