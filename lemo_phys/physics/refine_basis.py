"""Low-pass bases for the refinement's update: a change of the motion that cannot add fast motion.

The refinement fits an *update* ``delta (T, D)`` of the body parameters (root translation, root
orientation, joint rotations) to a start motion. Per frame (``"frame"``) every frame moves freely,
and Adam's per-element steps put frame-to-frame jitter (10-15 Hz at 30 fps) into the result. Here
the update is restricted to the span of a smooth basis ``B (T, K)``:

* ``"dct"``: the DCT-II cosines ``cos(pi k (t + 1/2) / T)`` whose frequency ``k fps / (2 T)`` is at
  most ``cutoff_hz`` (an ideal low-pass of the even extension; each cosine has zero slope at the
  clip's ends, so the update cannot change the start and end velocity much);
* ``"bspline"``: uniform cubic B-splines with a knot every ``knot_frames`` frames, knots extended
  past both ends (every cubic polynomial is in the span, at the ends too); its response falls to
  a few per cent above about ``fps / (2 knot_frames)`` Hz.

:func:`update_projection` gives the orthogonal projection ``P = Q Q^T`` onto the span (``Q`` an
orthonormal basis of ``B``'s columns). The fit keeps free per-frame variables ``z`` and uses
``delta = P z``: the step sizes of Adam stay those of the per-frame fit, while the update itself
lies in the span (a component above the cutoff is projected out).
"""

from __future__ import annotations

import math

import numpy as np

from lemo_phys.errors import ConfigError

#: parameterisations of the update: per frame, DCT up to a cutoff, cubic B-spline knots
UPDATE_BASES: tuple[str, ...] = ("frame", "dct", "bspline")


def dct_basis(n_frames: int, fps: float, cutoff_hz: float) -> np.ndarray:
    """``(T, K)`` orthonormal DCT-II columns of frequency ``k fps / (2 T) <= cutoff_hz`` (k = 0 is
    the constant; at least the constant is kept)."""
    if n_frames < 1 or fps <= 0 or not (cutoff_hz >= 0 and math.isfinite(cutoff_hz)):
        raise ValueError(f"dct_basis needs n_frames >= 1, fps > 0, cutoff_hz >= 0; got {n_frames}, {fps}, {cutoff_hz}")
    k_max = min(n_frames - 1, int(math.floor(2.0 * n_frames * cutoff_hz / fps + 1e-9)))
    t = np.arange(n_frames, dtype=np.float64)
    k = np.arange(k_max + 1, dtype=np.float64)
    B = np.cos(np.pi * k[None, :] * (t[:, None] + 0.5) / n_frames)
    B[:, 0] *= 1.0 / math.sqrt(n_frames)
    B[:, 1:] *= math.sqrt(2.0 / n_frames)
    return B


def _cubic_bspline(u: np.ndarray) -> np.ndarray:
    """The uniform cubic B-spline kernel (support ``|u| < 2``, knot spacing 1)."""
    a = np.abs(u)
    out = np.zeros_like(a)
    m1 = a < 1
    m2 = (a >= 1) & (a < 2)
    out[m1] = 2.0 / 3.0 - a[m1] ** 2 + 0.5 * a[m1] ** 3
    out[m2] = (2.0 - a[m2]) ** 3 / 6.0
    return out


def bspline_basis(n_frames: int, knot_frames: float) -> np.ndarray:
    """``(T, K)`` uniform cubic B-splines with knots every ``knot_frames`` frames, centred from one
    spacing before frame 0 to one past frame ``T - 1`` (so each frame is covered by four splines
    and cubics are reproduced up to the ends); columns that are zero on every frame are dropped."""
    if n_frames < 1 or not (knot_frames > 0 and math.isfinite(knot_frames)):
        raise ValueError(f"bspline_basis needs n_frames >= 1 and knot_frames > 0; got {n_frames}, {knot_frames}")
    t = np.arange(n_frames, dtype=np.float64)
    n_knots = int(math.ceil((n_frames - 1) / knot_frames)) + 3
    centres = (np.arange(n_knots, dtype=np.float64) - 1.0) * knot_frames
    B = _cubic_bspline((t[:, None] - centres[None, :]) / knot_frames)
    return B[:, np.abs(B).max(axis=0) > 1e-12]


def update_basis(n_frames: int, fps: float, kind: str, cutoff_hz: float, knot_frames: float) -> np.ndarray | None:
    """The basis of ``kind`` (:data:`UPDATE_BASES`) for ``n_frames`` frames; None for ``"frame"``
    (the identity: every frame free)."""
    if kind not in UPDATE_BASES:
        raise ConfigError(f"update basis must be one of {', '.join(UPDATE_BASES)}, got {kind!r}")
    if kind == "frame":
        return None
    if kind == "dct":
        if not (cutoff_hz > 0 and math.isfinite(cutoff_hz)):
            raise ConfigError(f"the DCT update needs a cutoff > 0 Hz, got {cutoff_hz!r}")
        return dct_basis(n_frames, fps, cutoff_hz)
    if not (knot_frames >= 1 and math.isfinite(knot_frames)):
        raise ConfigError(f"the B-spline update needs a knot spacing >= 1 frame, got {knot_frames!r}")
    return bspline_basis(n_frames, knot_frames)


def projection(basis: np.ndarray) -> np.ndarray:
    """``(T, T)`` orthogonal projection onto the column span of ``basis (T, K)``."""
    Q, R = np.linalg.qr(np.asarray(basis, np.float64))
    keep = np.abs(np.diag(R)) > 1e-10 * max(1.0, float(np.abs(R).max()))
    Q = Q[:, keep]
    return Q @ Q.T


def update_projection(n_frames: int, fps: float, kind: str, cutoff_hz: float, knot_frames: float) -> np.ndarray | None:
    """``P (T, T)`` of :func:`projection` for :func:`update_basis`; None for ``"frame"``."""
    B = update_basis(n_frames, fps, kind, cutoff_hz, knot_frames)
    return None if B is None else projection(B)
