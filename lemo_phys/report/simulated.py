"""The simulated body in the report: what the tracking controller made of a motion, drawn beside it.

A :class:`~lemo_phys.physics.checks.CheckResult` whose tracking check ran carries the
controller's :class:`~lemo_phys.physics.tracking.TrackingResult` (``result.simulation``: the
trajectory the simulated body performed, ``qpos (T, nq)``, root quaternion wxyz, NaN after a
stop at a fall). This module draws it for the physics report:

* :func:`simulated_qpos`: that trajectory in the checked model's layout, frames after a fall
  held at the last simulated frame (and which frames those are);
* :func:`render_simulated`: the simulated body at given frames (MuJoCo offscreen, the
  kinematic motion as a translucent grey ghost at the same frame), to sit under the kinematic strip;
* :func:`animation_bytes`: a short animated image (WebP, else GIF) of kinematic | simulated side by side;
* :func:`tracking_facts`: the tracking numbers a reader wants next to the pictures
  (controller, judged or not, joint error, residual root force, time of a fall).

World z-up, metres, seconds.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from lemo_phys.report.frames import render_frames

if TYPE_CHECKING:
    from lemo_phys.physics.checks import CheckResult

log = logging.getLogger(__name__)

#: most pictures in an animation (the frame stride grows to stay under it; each costs two renders)
MAX_ANIMATION_FRAMES = 32


def has_simulation(r: CheckResult) -> bool:
    """True when ``r`` holds a simulated trajectory with at least one finite frame."""
    sim = getattr(r, "simulation", None)
    q = getattr(sim, "qpos", None)
    return r.model is not None and r.qpos is not None and q is not None and bool(np.isfinite(np.asarray(q)).all(axis=1).any())


def simulated_qpos(r: CheckResult) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos (T, nq), held (T,) bool)``: the simulated trajectory in ``r.model``'s layout.

    Columns the simulation does not hold (anything after the humanoid's) come from the
    kinematic ``r.qpos``; a frame the simulation did not reach (NaN after a fall) is the last
    simulated frame, marked in ``held``.
    """
    kin = np.asarray(r.qpos, dtype=np.float64)
    sim = np.asarray(r.simulation.qpos, dtype=np.float64)
    T, nq = kin.shape
    n = min(T, sim.shape[0])
    out = kin.copy()
    k = min(nq, sim.shape[1])
    out[:n, :k] = sim[:n, :k]
    ok = np.isfinite(out).all(axis=1)
    ok[n:] = False
    if not ok.any():
        raise ValueError("the simulation holds no finite frame")
    held = ~ok
    last = np.maximum.accumulate(np.where(ok, np.arange(T), -1))
    first = int(np.argmax(ok))
    last[last < 0] = first
    return out[last], held


def render_simulated(r: CheckResult, frames: Sequence[int], *, width: int = 320, height: int = 320) -> tuple[list[np.ndarray], list[str]]:
    """The simulated body at ``frames`` with the kinematic motion as a ghost, and one label per image."""
    q, held = simulated_qpos(r)
    images = render_frames(r.model, q, frames, None, width=width, height=height, ghost_qpos=r.qpos)
    fall = getattr(r.simulation, "time_to_fall_s", None)
    labels = []
    for f in frames:
        t = f / r.fps
        if held[f]:
            labels.append(f"sim t={t:.2f}s: fell at {fall:.2f}s" if fall is not None else f"sim t={t:.2f}s: not simulated")
        else:
            labels.append(f"simulated t={t:.2f}s (#{f})")
    return images, labels


def animation_bytes(r: CheckResult, *, size_px: int = 200, max_frames: int | None = None) -> tuple[bytes, str]:
    """An animated image of the kinematic motion (left) and the simulated body with the
    kinematic ghost (right), every ``stride``-th frame in real time, at most ``max_frames``
    pictures (None: :data:`MAX_ANIMATION_FRAMES`); ``(bytes, mime)``: animated WebP when
    Pillow writes it, else GIF."""
    from PIL import Image, ImageDraw

    max_frames = MAX_ANIMATION_FRAMES if max_frames is None else max(1, int(max_frames))
    T = r.n_frames
    stride = max(1, int(np.ceil(T / max_frames)))
    frames = list(range(0, T, stride))
    kin = render_frames(r.model, r.qpos, frames, None, width=size_px, height=size_px)
    sim, _ = render_simulated(r, frames, width=size_px, height=size_px)
    pictures = []
    for f, a, b in zip(frames, kin, sim):
        img = Image.fromarray(np.concatenate([a, b], axis=1))
        draw = ImageDraw.Draw(img)
        for x, text in ((0, "kinematic"), (size_px, "simulated")):
            draw.rectangle([x + 2, 2, x + 8 + 6 * len(text), 16], fill=(255, 255, 255))
            draw.text((x + 5, 3), text, fill=(0, 0, 0))
        draw.text((5, size_px - 14), f"t={f / r.fps:.2f}s", fill=(0, 0, 0))
        pictures.append(img)
    duration_msec = int(round(1000.0 * stride / r.fps))
    for fmt, mime, opts in (("WEBP", "image/webp", {"quality": 70, "method": 4}), ("GIF", "image/gif", {"optimize": True})):
        buf = io.BytesIO()
        try:
            pictures[0].save(buf, format=fmt, save_all=True, append_images=pictures[1:], duration=duration_msec, loop=0, **opts)
        except (OSError, ValueError, KeyError) as exc:  # this Pillow has no (animated) WebP writer
            log.info("no animated %s (%s); trying the next format", fmt, exc)
            continue
        return buf.getvalue(), mime
    raise RuntimeError("Pillow writes neither animated WebP nor GIF")


def tracking_facts(r: CheckResult) -> dict[str, Any]:
    """The tracking numbers of ``r`` (display units in the keys): controller, status, joint
    error, residual, fall, time; values None where the check did not run."""
    det = r.details.get("tracking", {}) if isinstance(r.details.get("tracking"), dict) else {}
    v = r.verdicts.get("tracking")
    s = r.summary
    sim = getattr(r, "simulation", None)
    return {
        "controller": det.get("controller"),
        "status": None if v is None else v.status,
        "mean_joint_error_mm": None if s.get("mean_tracking_error_m") is None else 1000.0 * float(s["mean_tracking_error_m"]),
        "median_residual_force_m_g": s.get("median_residual_force_m_g"),
        "time_to_fall_s": s.get("time_to_fall_s"),
        "fall_reason": det.get("fall_reason"),
        "frames_simulated": None if sim is None else int(sim.valid_frames()),
        "seconds": s.get("seconds_tracking"),
    }


__all__ = ["MAX_ANIMATION_FRAMES", "animation_bytes", "has_simulation", "render_simulated", "simulated_qpos", "tracking_facts"]
