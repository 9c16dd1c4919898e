"""Fitted bodies drawn over the recording's colour frames: one row per stage, one column
per frame (a PNG contact sheet), to see at a glance how each stage matches the images.

The body is drawn as its projected skeleton (canonical joints) over a sparse cloud of
projected surface vertices, coloured by stage; the OpenPose keypoints are drawn as small
white dots.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from lemo_phys.body.model import CANONICAL_PARENTS, BodyModel
from lemo_phys.errors import InputFileError
from lemo_phys.utils.atomic import write_bytes

#: BGR colour per stage row
STAGE_COLOURS: tuple[tuple[int, int, int], ...] = ((60, 60, 230), (40, 180, 240), (70, 200, 70), (230, 120, 40), (200, 80, 200))


def _motion_rows(motion, frames: Sequence[str], path: str | Path) -> np.ndarray:
    """Motion row of each recording frame (-1: not in the motion). A motion with the
    recording's frame count is row-aligned; a shorter one needs its ``frame_names``."""
    T = len(frames)
    names = motion.extras.get("frame_names") if motion.extras else None
    if names is not None:
        where = {str(n): k for k, n in enumerate(names)}
        rows = np.array([where.get(f, -1) for f in frames])
        if (rows >= 0).any():
            return rows
    if motion.n_frames != T:
        raise InputFileError(f"{path}: {motion.n_frames} frames, the recording has {T} (and no frame names to match them)")
    return np.arange(T)


def overlay_sheet_png(
    rec: str | Path,
    motions: Mapping[str, str | Path],
    out_png: str | Path,
    model: BodyModel,
    frames: Sequence[int] | int = 4,
    panel_width: int = 200,
    vertex_stride: int = 20,
) -> Path:
    """Write the sheet.

    Args:
        rec: recording folder ``<root>/recordings/<name>``.
        motions: row label -> AMASS-style npz (e.g. ``{"stage 1": ".../stage1.npz"}``), world
            frame; several fits of the recording (e.g. from other inputs) are rows like the
            stages. Motions are matched to the recording's frames by their ``frame_names``
            (frames a motion lacks show the image only), else row by row.
        out_png: output file.
        model: the body model of the motions.
        frames: frame indices, or how many evenly spaced frames.
        panel_width: width of each panel, pixels.
        vertex_stride: every n-th vertex is drawn.
    """
    from lemo_phys.fit.body_points import CameraProjector
    from lemo_phys.fit.observations import split_recording_path
    from lemo_phys.io.amass import read_amass
    from lemo_phys.io.prox import ProxRecording
    from lemo_phys.io.motion import motion_params

    if not motions:
        raise ValueError("overlay sheet needs at least one motion")
    root, name = split_recording_path(rec)
    recording = ProxRecording.open(root, name)
    T = recording.num_frames
    idx = list(np.linspace(0, T - 1, frames).round().astype(int)) if isinstance(frames, int) else list(frames)
    projector = CameraProjector(recording.calibration.color, recording.T_world_camera)
    keypoints = recording.load_all_keypoints()
    images = [recording.read_color(i) for i in idx]
    h0, w0 = images[0].shape[:2]
    # crop every panel to the person: a box of fixed size (3:4, from the largest keypoint box of
    # the shown frames) centred on that frame's keypoints
    boxes = []
    for i in idx:
        k = keypoints[i][keypoints[i][:, 2] > 0]
        boxes.append((k[:, 0].min(), k[:, 1].min(), k[:, 0].max(), k[:, 1].max()) if len(k) else (0, 0, w0, h0))
    boxes_a = np.asarray(boxes, dtype=np.float64)
    bh = min(h0, 1.3 * max((boxes_a[:, 3] - boxes_a[:, 1]).max(), 1.33 * (boxes_a[:, 2] - boxes_a[:, 0]).max()) + 40)
    bw = min(w0, 0.75 * bh)
    offsets = []
    crops = []
    for im, (a, b, c, d) in zip(images, boxes_a):
        x0 = int(np.clip((a + c) / 2 - bw / 2, 0, w0 - bw))
        y0 = int(np.clip((b + d) / 2 - bh / 2, 0, h0 - bh))
        offsets.append(np.array([x0, y0], dtype=np.float64))
        crops.append(im[y0 : y0 + int(bh), x0 : x0 + int(bw)])
    images = crops
    scale = panel_width / int(bw)
    ph = int(round(int(bh) * scale))
    ids = torch.arange(0, model.num_vertices, vertex_stride)
    rows = []
    for r, (label, path) in enumerate(motions.items()):
        motion = read_amass(path)
        row_of = _motion_rows(motion, recording.frames, path)
        params = motion_params(motion, model)
        colour = STAGE_COLOURS[r % len(STAGE_COLOURS)]
        panels = []
        with torch.no_grad():
            for k, i in enumerate(idx):
                img = cv2.resize(cv2.cvtColor(images[k], cv2.COLOR_RGB2BGR), (panel_width, ph), interpolation=cv2.INTER_AREA)
                offset = offsets[k]
                m = row_of[i]
                if m < 0:  # a frame this motion does not have (e.g. no person detected there)
                    cv2.putText(img, "not fitted", (6, 34), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
                    uv_v = uv_j = np.zeros((0, 2))
                else:
                    out = model(params.slice(m, m + 1), vertex_ids=ids)
                    uv_v = (projector.project(out.vertices[0]).numpy() - offset) * scale
                    uv_j = (projector.project(out.joints[0]).numpy() - offset) * scale
                for u, v in uv_v[np.isfinite(uv_v).all(1)]:
                    cv2.circle(img, (int(u), int(v)), 1, colour, -1, cv2.LINE_AA)
                for j, p in enumerate(CANONICAL_PARENTS if len(uv_j) else ()):
                    if p >= 0 and np.isfinite(uv_j[[j, p]]).all():
                        cv2.line(img, tuple(int(x) for x in uv_j[j]), tuple(int(x) for x in uv_j[p]), (255, 255, 255), 2, cv2.LINE_AA)
                        cv2.line(img, tuple(int(x) for x in uv_j[j]), tuple(int(x) for x in uv_j[p]), colour, 1, cv2.LINE_AA)
                for u, v, c in keypoints[i]:
                    if c > 0:
                        cv2.circle(img, (int((u - offset[0]) * scale), int((v - offset[1]) * scale)), 2, (255, 255, 255), -1, cv2.LINE_AA)
                cv2.putText(img, f"{label}  frame {i}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
                cv2.putText(img, f"{label}  frame {i}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
                panels.append(img)
        rows.append(np.concatenate(panels, axis=1))
    sheet = np.concatenate(rows, axis=0)
    ok, buf = cv2.imencode(".png", sheet)
    if not ok:  # pragma: no cover - cv2 failure
        raise RuntimeError(f"could not encode {out_png}")
    return write_bytes(out_png, buf.tobytes())
