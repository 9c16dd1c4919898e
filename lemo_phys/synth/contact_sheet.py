"""Contact sheet of a recording: a row per frame with colour + keypoints, depth and mask.

Colour shows the BODY_25 keypoints from the keypoint files (dot colour from red, low
confidence, to green, high; limbs between keypoints both above 0.1); depth is colour-mapped
over the recording's own range (black = no return); the mask is white on black. Everything
is read back through :class:`~lemo_phys.io.prox.ProxRecording`, so the sheet shows what a
consumer of the files sees (un-mirrored images).
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from lemo_phys.errors import InputError, OptionError
from lemo_phys.io.prox import ProxRecording
from lemo_phys.io.body25 import BODY25_LIMBS
from lemo_phys.utils.atomic import atomic_path

log = logging.getLogger(__name__)

PANEL_WIDTH = 480
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _depth_rgb(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    scaled = np.clip((depth - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    bgr = cv2.applyColorMap((255 * (1.0 - scaled)).astype(np.uint8), cv2.COLORMAP_TURBO)
    bgr[depth <= 0] = 0
    return bgr[:, :, ::-1]


def _draw_keypoints(rgb: np.ndarray, body: np.ndarray, scale: float) -> None:
    pts = body[:, :2] * scale
    conf = body[:, 2]
    thickness = max(1, int(round(2 * rgb.shape[1] / PANEL_WIDTH)))
    for a, b in BODY25_LIMBS:
        if conf[a] > 0.1 and conf[b] > 0.1:
            cv2.line(rgb, tuple(int(v) for v in pts[a]), tuple(int(v) for v in pts[b]), (255, 255, 255), thickness, cv2.LINE_AA)
    for p, c in zip(pts, conf):
        if c > 0:
            colour = (int(255 * (1 - c)), int(255 * c), 40)
            cv2.circle(rgb, (int(p[0]), int(p[1])), thickness + 2, colour, -1, cv2.LINE_AA)


def _label(img: np.ndarray, text: str) -> None:
    cv2.putText(img, text, (8, 22), _FONT, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (8, 22), _FONT, 0.6, (255, 255, 255), 1, cv2.LINE_AA)


def contact_sheet_png(rec_root: str | Path, rec_name: str, out_png: str | Path, frames: int = 4, panel_width: int = PANEL_WIDTH) -> Path:
    """Write a PNG with ``frames`` evenly spaced frames of a recording (see the module docstring).

    Args:
        rec_root: the dataset folder holding ``recordings/<rec_name>``.
        rec_name: the recording.
        out_png: destination PNG (written atomically).
        frames: number of frames (rows).
        panel_width: width of each of the three panels, pixels.

    Returns:
        ``out_png``.
    """
    if frames < 1:
        raise OptionError(f"frames must be >= 1, got {frames}")
    rec = ProxRecording.open(rec_root, rec_name)
    idx = np.unique(np.linspace(0, rec.num_frames - 1, min(frames, rec.num_frames)).round().astype(int))
    depths = [rec.read_depth(int(i)) for i in idx]
    valid = np.concatenate([d[d > 0] for d in depths]) if any((d > 0).any() for d in depths) else np.array([0.5, 5.0])
    lo, hi = np.percentile(valid, [1, 99])
    rows = []
    for i, depth in zip(idx, depths):
        color = rec.read_color(int(i))
        scale = panel_width / color.shape[1]
        h = int(round(color.shape[0] * scale))
        col = cv2.resize(color, (panel_width, h), interpolation=cv2.INTER_AREA)
        try:
            _draw_keypoints(col, rec.read_keypoints(int(i)).body, scale)
        except InputError as exc:
            log.warning("frame %d: no keypoints drawn (%s)", i, exc)
        dep = _depth_rgb(depth, lo, hi)
        dep = cv2.resize(dep, (int(round(dep.shape[1] * h / dep.shape[0])), h), interpolation=cv2.INTER_NEAREST)
        mask = cv2.resize(rec.read_mask(int(i)).astype(np.uint8) * 255, (panel_width, h), interpolation=cv2.INTER_AREA)
        mask_rgb = np.repeat(mask[:, :, None], 3, axis=2)
        _label(col, f"{rec.frames[i]}")
        _label(dep, f"depth {lo:.1f}-{hi:.1f} m")
        _label(mask_rgb, "mask")
        gap = np.full((h, 4, 3), 255, np.uint8)
        rows.append(np.concatenate([col, gap, dep, gap, mask_rgb], axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 4), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    sheet = np.concatenate(rows, axis=0)
    title = np.full((30, width, 3), 255, np.uint8)
    cv2.putText(title, rec_name, (8, 21), _FONT, 0.65, (0, 0, 0), 1, cv2.LINE_AA)
    sheet = np.concatenate([title, sheet], axis=0)
    out_png = Path(out_png)
    with atomic_path(out_png, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(sheet[:, :, ::-1])):
            raise OSError(f"{out_png}: cv2.imwrite failed")
    return out_png


__all__ = ["contact_sheet_png"]
