"""The ground truth of a synthetic PROX-layout recording: ``<recording>/gt.npz``.

Written by :mod:`lemo_phys.synth.recording`, read by evaluation and the physics report.
``gt.npz`` is an AMASS-style motion file readable by :func:`lemo_phys.io.amass.read_amass`
(``trans``, ``root_orient``, ``poses``, ``betas``, ``body_model``, ``joints (T, 22, 3)``,
``markers (T, 81, 3)``, ``contacts (T, 4)`` LEMO foot contacts, ``conventions``), all in the
world frame after placement, plus:

=============================  ==========================================================
key                            content
=============================  ==========================================================
``marker_occluded``            ``(T, 81)`` bool, True = the scene hides the marker (LEMO's
                               0.1 m rule, colour camera)
``joint_occluded``             ``(T, 22)`` bool, same for the canonical joints
``marker_in_view``,            ``(T, 81)`` / ``(T, 22)`` bool: in front of the colour camera
``joint_in_view``              and inside its image
``keypoints_gt``               ``(T, 25, 2)`` exact BODY_25 pixels (colour image, NaN behind
                               the camera); ``keypoint_occluded``, ``keypoint_in_view``
                               ``(T, 25)``; ``keypoint_swapped (T,)`` L/R swap applied
``keypoint_points``            ``(T, 25, 3)`` world positions of the BODY_25 keypoints
``K_color``, ``K_depth``       ``(3, 3)`` intrinsics; ``color_size``/``depth_size`` (w, h)
``T_world_camera``             ``(4, 4)`` colour camera -> world; ``T_color_depth`` (4, 4)
``person_pixels``              ``(T,)`` mask pixels; ``depth_person_pixels`` ``(T,)``
``frame_names``                ``(T,)`` PROX frame names
``vertex_occluded_bits``       optional ``(T, ceil(V / 8))`` uint8, ``np.packbits`` of the
                               per-vertex occlusion flags (``vertex_occlusion=True``);
                               :func:`vertex_occlusion` unpacks them
``placement_json``, ...        JSON strings: placement, camera (with the achieved
                               occlusion), noise, render settings, source clip, seed
=============================  ==========================================================

Vertices are not stored; :func:`gt_vertices` recomputes them from the parameters.
Same inputs and seed give byte-identical files.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from lemo_phys.body.model import BodyModel, pose_motion
from lemo_phys.errors import InputFileError
from lemo_phys.io.amass import AmassMotion, read_amass
from lemo_phys.io.motion import motion_params
from lemo_phys.utils import atomic

GT_FILE = "gt.npz"
GT_VERSION = 1


def write_npz_deterministic(path: str | Path, arrays: Mapping[str, Any]) -> Path:
    """Atomically write a compressed ``.npz`` whose bytes depend only on ``arrays``
    (fixed zip timestamps, sorted keys), so equal inputs give identical files."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in sorted(arrays):
            arr = np.asanyarray(arrays[key])
            if arr.dtype.kind == "O":
                raise ValueError(f"npz key {key!r} holds Python objects")
            data = io.BytesIO()
            np.lib.format.write_array(data, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, data.getvalue())
    return atomic.write_bytes(path, buf.getvalue())


def json_str(obj: Any) -> np.ndarray:
    return np.array(json.dumps(obj, sort_keys=True, default=atomic.json_default))


def load_gt(rec_dir: str | Path) -> dict[str, Any]:
    """The arrays of ``<rec_dir>/gt.npz`` (JSON-string keys decoded into Python objects)."""
    path = Path(rec_dir) / GT_FILE
    if not path.is_file():
        raise InputFileError(f"{path}: ground-truth file not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            out: dict[str, Any] = {k: data[k] for k in data.files}
        for key in list(out):
            if key.endswith("_json") or key == "conventions":
                out[key] = json.loads(str(out[key]))
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise InputFileError(f"{path}: truncated or corrupt ground-truth file ({type(exc).__name__}: {exc}); synthesise the recording again") from None
    return out


def vertex_occlusion(gt: dict[str, Any]) -> np.ndarray:
    """``(T, V)`` bool per-vertex occlusion flags from :func:`load_gt` output (if stored)."""
    if "vertex_occluded_bits" not in gt:
        raise InputFileError("this recording's gt.npz has no per-vertex occlusion (synthesise with vertex_occlusion=True)")
    n = int(gt["vertex_count"])
    return np.unpackbits(gt["vertex_occluded_bits"], axis=1, count=n).astype(bool)


def gt_vertices(rec_dir: str | Path, frames: slice | None = None, body_model: BodyModel | None = None) -> np.ndarray:
    """``(T', V, 3)`` world vertices (metres) of the ground-truth body, recomputed from ``gt.npz``."""
    motion = read_amass(Path(rec_dir) / GT_FILE)
    if body_model is None:
        from lemo_phys.body import load_body_model

        body_model = load_body_model(motion.body_model)
    params = motion_params(motion, body_model)
    if frames is not None:
        start, stop, step = frames.indices(params.num_frames)
        if step != 1:
            raise ValueError("gt_vertices frames must be a contiguous slice")
        params = params.slice(start, stop)
    return pose_motion(body_model, params, all_vertices=True)[1]


def motion_from_gt(rec_dir: str | Path) -> AmassMotion:
    """The ground-truth motion of a synthetic PROX-layout recording (``gt.npz``)."""
    gt = load_gt(rec_dir)
    return AmassMotion(
        trans=gt["trans"], root_orient=gt["root_orient"], poses=gt["poses"], betas=gt["betas"],
        fps=float(gt["mocap_frame_rate"]), gender=str(gt["gender"]), body_model=str(gt["body_model"]),
        joint_names=tuple(gt["joint_names"]), markers=gt["markers"], marker_names=tuple(gt["marker_names"]),
        joints=gt["joints"], joint_positions_names=tuple(gt["joint_positions_names"]),
        contacts=gt["contacts"], contact_names=tuple(gt["contact_names"]), source=f"{rec_dir}/gt.npz",
    )
