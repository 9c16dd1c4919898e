"""Per-stage metrics of a fit (``lemo-phys eval``): the LEMO Table-1 quantities and more.

:func:`evaluate_fit` reads the AMASS-style stage files of a fit folder (``stage1.npz``,
``stage2.npz``, ``stage3.npz``, or any ``*.npz`` named in ``EvalConfig.files``: keys trans,
root_orient, poses (axis-angle), betas, optionally joints, markers, contacts, vertices and
``frame_names``), recomputes what is missing (joints, markers, vertices) with the body model,
and scores each against the recording:

* keypoints of the recording (:class:`lemo_phys.io.prox.ProxRecording`) -> ``2DJE_px``;
* ground truth, when the recording is synthetic (``gt.npz``,
  :func:`lemo_phys.io.gt.load_gt`): ``2DJE_gt_px`` against the exact BODY_25
  projections, ``MPJPE_m``, ``MPJPE_occluded_m`` (joints the scene hides, ``joint_occluded``),
  ``PVE_m`` (all vertices);
* motion naturalness: ``PSKL_J_PA``/``PSKL_J_AP`` and ``PSKL_M_PA``/``PSKL_M_AP`` against the
  shipped real-mocap reference (:class:`lemo_phys.fit.metrics.PSKLReference`), ``skating_ratio``
  (LEMO's rule), ``foot_skating_ratio`` (per foot), ``ankles_crossed_ratio``, ``mean_accel_m_per_s2``;
* torso orientation against ground truth: ``facing_error_median_deg``, ``facing_wrong_frames`` and
  ``facing_wrong_ratio`` (frames facing more than ``EvalConfig.facing_wrong_deg`` = 60° wrong);
* the scene (an SDF: :class:`lemo_phys.scene.sdf.SceneSDF` or anything with
  ``query``/``query_numpy``): ``NonColl``.

With ground truth the ``gt`` row scores the ground-truth motion itself (what a perfect fit
gets on naturalness and scene metrics). Definitions: ``docs/metrics.md``. World frame z-up,
metres, seconds; rotations are axis-angle (quaternions, where any, wxyz).
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import torch

from lemo_phys.fit import metrics as M
from lemo_phys.body.model import BodyModel, pose_chunks, pose_motion
from lemo_phys.errors import InputError, InputFileError

if TYPE_CHECKING:
    from lemo_phys.io.camera import CameraIntrinsics

log = logging.getLogger(__name__)

#: column order of :func:`markdown_table` (value key, header, format)
TABLE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("2DJE_px", "2DJE px", "{:.2f}"),
    ("PSKL_M_PA", "PSKL-M (P,A)", "{:.3f}"),
    ("PSKL_M_AP", "PSKL-M (A,P)", "{:.3f}"),
    ("PSKL_J_PA", "PSKL-J (P,A)", "{:.3f}"),
    ("PSKL_J_AP", "PSKL-J (A,P)", "{:.3f}"),
    ("NonColl", "NonColl", "{:.4f}"),
    ("MPJPE_m", "MPJPE mm", "mm"),
    ("MPJPE_occluded_m", "occl. MPJPE mm", "mm"),
    ("PVE_m", "PVE mm", "mm"),
    ("2DJE_gt_px", "2DJE-GT px", "{:.2f}"),
    ("skating_ratio", "skating", "{:.3f}"),
    ("foot_skating_ratio", "skating/foot", "{:.3f}"),
    ("facing_wrong_frames", "facing >60° frames", "{:.0f}"),
    ("ankles_crossed_ratio", "ankles crossed", "{:.3f}"),
    ("mean_accel_m_per_s2", "accel m/s^2", "{:.2f}"),
    ("seconds", "s", "{:.1f}"),
)


@dataclass
class EvalConfig:
    """Settings of :func:`evaluate_fit`.

    Attributes:
        files: stage file names inside the fit folder (default: every ``stage*.npz``, sorted).
        include_gt: add a ``gt`` row scoring the ground-truth motion (synthetic recordings).
        conf_threshold: OpenPose confidence below which a keypoint is ignored by 2DJE.
        skating: the foot-skating rule (floor at z = 0 by default).
        foot_skating: the per-foot skating rule (:class:`lemo_phys.fit.metrics.FootSkatingConfig`).
        facing_wrong_deg: a frame faces wrong when its torso's horizontal facing direction is
            more than this many degrees from the ground truth's (``facing_wrong_frames``).
        pskl_reference: reference spectra file (default ``priors/pskl_reference_v1.npz``).
        chunk_frames: frames posed at once when vertices are recomputed (bounds memory).
    """

    files: tuple[str, ...] | None = None
    include_gt: bool = True
    conf_threshold: float = 0.1
    skating: M.SkatingConfig = field(default_factory=M.SkatingConfig)
    foot_skating: M.FootSkatingConfig = field(default_factory=M.FootSkatingConfig)
    facing_wrong_deg: float = 60.0
    pskl_reference: Path | None = None
    chunk_frames: int = 32


@dataclass
class RecordingTruth:
    """What a recording offers for scoring (any field may be None)."""

    frame_names: tuple[str, ...] | None = None
    keypoints: np.ndarray | None = None  # (T, 25, 3) OpenPose pixels + confidence
    camera: CameraIntrinsics | None = None  # the colour camera
    T_world_camera: np.ndarray | None = None  # (4, 4)
    gt: dict[str, Any] | None = None  # load_gt output
    fps: float | None = None


def _open_recording(recording: Path | None) -> RecordingTruth:
    """Keypoints, camera and (if present) ground truth of ``<root>/recordings/<rec>``."""
    truth = RecordingTruth()
    if recording is None:
        return truth
    recording = Path(recording)
    if not recording.is_dir():
        raise InputFileError(f"{recording}: recording folder not found (expected <root>/recordings/<name>)")
    from lemo_phys.io.gt import GT_FILE, load_gt

    if (recording / GT_FILE).is_file():
        truth.gt = load_gt(recording)
        truth.frame_names = tuple(str(n) for n in truth.gt["frame_names"])
        truth.T_world_camera = np.asarray(truth.gt["T_world_camera"], dtype=np.float64)
        truth.fps = float(truth.gt["mocap_frame_rate"])
    if recording.parent.name == "recordings":
        from lemo_phys.io.prox import ProxRecording

        try:
            rec = ProxRecording.open(recording.parent.parent, recording.name)
        except InputError as exc:
            if truth.gt is None:
                raise
            log.warning("%s: keypoints not readable (%s); 2DJE against OpenPose keypoints is skipped", recording, exc)
        else:
            truth.keypoints = rec.load_all_keypoints()
            truth.camera = rec.calibration.color
            truth.T_world_camera = np.asarray(rec.T_world_camera, dtype=np.float64)
            if truth.frame_names is None:
                truth.frame_names = tuple(rec.frames)
            elif tuple(rec.frames) != truth.frame_names:
                idx = {n: i for i, n in enumerate(rec.frames)}
                missing = [n for n in truth.frame_names if n not in idx]
                if missing:
                    raise InputFileError(f"{recording}: gt.npz frames {missing[:3]}... have no keypoint frames")
                truth.keypoints = truth.keypoints[[idx[n] for n in truth.frame_names]]
            truth.fps = truth.fps or rec.fps
    if truth.camera is None and truth.gt is not None:
        from lemo_phys.io.camera import CameraIntrinsics

        w, h = (int(v) for v in truth.gt["color_size"])
        truth.camera = CameraIntrinsics(np.asarray(truth.gt["K_color"]), np.zeros(5), w, h)
    return truth


def check_fit_matches_recording(fit_dir: Path, recording: Path | None, truth: RecordingTruth) -> None:
    """:class:`InputError` when ``recording`` is not the recording the fit in ``fit_dir`` was made from.

    Compares what ``fit.json`` states about the fit's inputs (``inputs``: frame count, first and
    last frame, ``cam2world``) with the recording given to ``eval``: a recording of the same name
    synthesised again, or with a moved camera, would otherwise be scored silently (MPJPE of
    hundreds of mm). Fits without ``inputs`` in ``fit.json`` (older versions) are not checked.
    """
    if recording is None:
        return
    import json

    try:
        inputs = json.loads((Path(fit_dir) / "fit.json").read_text(encoding="utf-8")).get("inputs")
    except (OSError, ValueError, AttributeError):
        return
    if not isinstance(inputs, dict):
        return
    made_from = inputs.get("recording_dir", "?")
    problems = []
    names = truth.frame_names
    if names is not None and "frames" in inputs and len(names) != int(inputs["frames"]):
        problems.append(f"the fit has {inputs['frames']} frames, the recording {len(names)}")
    elif names is not None and names and (inputs.get("first_frame"), inputs.get("last_frame")) != (names[0], names[-1]):
        problems.append(f"frames {inputs.get('first_frame')}..{inputs.get('last_frame')} vs {names[0]}..{names[-1]}")
    if truth.T_world_camera is not None and inputs.get("T_world_camera") is not None:
        diff = float(np.abs(np.asarray(inputs["T_world_camera"], dtype=np.float64) - truth.T_world_camera).max())
        if diff > 1e-6:
            problems.append(f"its camera (cam2world) differs by up to {diff:.3g}")
    if problems:
        raise InputFileError(f"--gt {recording}: not the recording this fit was made from ({'; '.join(problems)}; fit.json: {made_from}); "
                         "fit it again or give the recording it was made from")


def _frame_index(motion, truth: RecordingTruth, n_truth: int) -> np.ndarray:
    """Recording frame of every motion frame."""
    T = motion.n_frames
    names = motion.extras.get("frame_names") if motion.extras else None
    if names is not None and truth.frame_names is not None:
        idx = {n: i for i, n in enumerate(truth.frame_names)}
        missing = [str(n) for n in names if str(n) not in idx]
        if missing:
            raise InputFileError(f"{motion.source}: frames {missing[:3]} are not frames of the recording")
        return np.array([idx[str(n)] for n in names])
    if T != n_truth:
        raise InputFileError(
            f"{motion.source}: {T} frames but the recording has {n_truth}; store 'frame_names' in the fit file "
            "to say which recording frames it covers"
        )
    return np.arange(T)


def _posed(body: BodyModel, motion, chunk: int):
    """Joints ``(T, 22, 3)``, markers ``(T, 81, 3)`` and an iterator factory over vertex chunks."""
    from lemo_phys.io.motion import motion_params

    params = motion_params(motion, body)
    joints = motion.joints
    markers = motion.markers
    if markers is not None and motion.marker_names is not None and tuple(motion.marker_names) != tuple(body.marker_names):
        idx = {n: i for i, n in enumerate(motion.marker_names)}
        markers = markers[:, [idx[n] for n in body.marker_names]] if all(n in idx for n in body.marker_names) else None
    if joints is None or markers is None:
        js, _, ms = pose_motion(body, params, markers=body.marker_names, chunk=chunk)
        joints = js if joints is None else joints
        markers = ms if markers is None else markers

    stored = motion.extras.get("vertices") if motion.extras else None

    def vertex_chunks():
        if stored is None:
            for s, _, verts, _ in pose_chunks(body, params, all_vertices=True, chunk=chunk):
                yield s, verts
            return
        for s in range(0, params.num_frames, chunk):
            yield s, np.asarray(stored[s : s + chunk], dtype=np.float64)

    return np.asarray(joints, np.float64), np.asarray(markers, np.float64), vertex_chunks


def evaluate_motion(
    motion,
    body: BodyModel,
    truth: RecordingTruth,
    scene=None,
    reference: M.PSKLReference | None = None,
    config: EvalConfig | None = None,
    gt_motion=None,
) -> dict[str, float]:
    """Metrics of one :class:`lemo_phys.io.amass.AmassMotion` (see the module docstring).

    ``gt_motion`` (the recording's ground truth as an AmassMotion) enables PVE. Metrics whose
    inputs are missing are left out; a metric with nothing to average is NaN.
    """
    from lemo_phys.io.body25 import body25_vertex_order

    cfg = config or EvalConfig()
    gt = truth.gt
    n_truth = len(truth.frame_names) if truth.frame_names is not None else motion.n_frames
    fidx = _frame_index(motion, truth, n_truth)
    fps = float(motion.fps)
    joints, markers, vchunks = _posed(body, motion, cfg.chunk_frames)
    out: dict[str, float] = {"frames": float(motion.n_frames)}

    # vertices pass: BODY_25 points, non-collision, PVE
    kp_ids = body25_vertex_order(body) if body.name in ("anny", "smplx") else None
    kp_vertices = []
    free = []
    pve_sum, pve_n = 0.0, 0
    if gt_motion is not None:
        from lemo_phys.io.motion import motion_params

        gt_params = motion_params(gt_motion, body)  # posed chunk-wise at the frames fidx
    for s, verts in vchunks():
        if kp_ids is not None:
            kp_vertices.append(verts[:, kp_ids])
        if scene is not None:
            free.append(M.free_fraction(verts, scene))
        if gt_motion is not None:
            sel = torch.as_tensor(fidx[s : s + len(verts)])
            p = gt_params
            sub = type(p)(p.global_orient[sel], p.transl[sel], p.body_pose[sel], p.betas if p.betas.shape[0] == 1 else p.betas[sel])
            gv = pose_motion(body, sub, all_vertices=True, chunk=len(verts))[1]
            pve_sum += float(np.linalg.norm(verts - gv, axis=-1).mean(axis=1).sum())
            pve_n += len(verts)
    if scene is not None:
        out["NonColl"] = float(np.concatenate(free).mean())
    if pve_n:
        out["PVE_m"] = pve_sum / pve_n

    # 2D errors
    if truth.T_world_camera is not None and truth.camera is not None and kp_ids is not None:
        from lemo_phys.io.body25 import body25_points

        pts25 = body25_points(joints, np.concatenate(kp_vertices), body)
        if truth.keypoints is not None:
            out["2DJE_px"] = M.joint_error_2d(pts25, truth.T_world_camera, truth.camera, truth.keypoints[fidx],
                                              conf_threshold=cfg.conf_threshold)
        if gt is not None and "keypoints_gt" in gt:
            out["2DJE_gt_px"] = M.joint_error_2d(pts25, truth.T_world_camera, truth.camera, gt["keypoints_gt"][fidx])

    # 3D errors against ground truth
    if gt is not None:
        gt_joints = np.asarray(gt["joints"], np.float64)[fidx]
        out["MPJPE_m"] = M.mpjpe(joints, gt_joints)
        if "joint_occluded" in gt:
            out["MPJPE_occluded_m"] = M.occluded_mpjpe(joints, gt_joints, gt["joint_occluded"][fidx])
        facing = M.facing_error_deg(joints, gt_joints)
        out["facing_error_median_deg"] = float(np.nanmedian(facing)) if np.isfinite(facing).any() else float("nan")
        out["facing_wrong_frames"] = float(np.sum(facing > cfg.facing_wrong_deg))
        out["facing_wrong_ratio"] = float(np.mean(facing > cfg.facing_wrong_deg))

    # naturalness
    if reference is not None and motion.n_frames >= 3:
        if abs(fps - reference.config.fps) > 1e-6:
            log.warning("%s: %.3g fps, the PSKL reference is at %.3g fps; PSKL skipped", motion.source, fps, reference.config.fps)
        else:
            out["PSKL_J_PA"], out["PSKL_J_AP"] = M.pskl(joints, reference.joints, reference.config)
            out["PSKL_M_PA"], out["PSKL_M_AP"] = M.pskl(markers, reference.markers, reference.config)
    if motion.n_frames >= 2:
        out["skating_ratio"] = M.skating_ratio(markers, fps, cfg.skating, marker_names=body.marker_names)
        out["foot_skating_ratio"] = M.foot_skating_ratio(joints, fps, cfg.foot_skating)
    out["ankles_crossed_ratio"] = float(M.ankles_crossed(joints).mean())
    if motion.n_frames >= 3:
        out["mean_accel_m_per_s2"] = M.mean_acceleration(joints, fps)
    return out


def evaluate_fit(
    fit_dir: Path,
    recording: Path | None,
    scene,
    body: BodyModel,
    config: EvalConfig | None = None,
) -> dict[str, Any]:
    """Metrics of every stage file of ``fit_dir`` (see the module docstring).

    Args:
        fit_dir: folder with ``stage1.npz``, ``stage2.npz``, ``stage3.npz`` (or ``config.files``).
        recording: ``<root>/recordings/<rec>`` (keypoints, camera; ``gt.npz`` when synthetic), or None.
        scene: scene SDF for NonColl (``SceneSDF``, the fit's ``GroundPlane``), or None.
        body: the body model the fit used.

    Returns:
        ``{"fit_dir", "recording", "body_model", "stages": {name: {metric: value}}, "config"}``;
        values are floats (NaN when undefined), distances in metres, 2DJE in pixels.
    """
    import time

    from lemo_phys.io.amass import read_amass

    cfg = config or EvalConfig()
    fit_dir = Path(fit_dir)
    if not fit_dir.is_dir():
        raise InputFileError(f"{fit_dir}: fit folder not found")
    names = list(cfg.files) if cfg.files is not None else sorted(p.name for p in fit_dir.glob("stage*.npz"))
    if not names:
        raise InputFileError(f"{fit_dir}: no stage*.npz files; run `lemo-phys fit` first")
    truth = _open_recording(recording)
    check_fit_matches_recording(fit_dir, recording, truth)
    try:
        reference = M.PSKLReference.load(cfg.pskl_reference)
    except InputError as exc:
        log.warning("PSKL skipped: %s", exc)
        reference = None
    gt_motion = None
    if truth.gt is not None:
        gt_motion = read_amass(Path(recording) / "gt.npz")
    result: dict[str, Any] = {
        "fit_dir": str(fit_dir), "recording": str(recording) if recording is not None else None,
        "body_model": body.name, "stages": {},
        "config": {**asdict(cfg), "pskl_reference": str(cfg.pskl_reference or M.DEFAULT_PSKL_REFERENCE)},
        "pskl_reference": reference.info if reference is not None else None,
    }
    seconds = _stage_seconds(fit_dir)
    for name in names:
        path = fit_dir / name
        if not path.is_file():
            raise InputFileError(f"{path}: stage file not found")
        t0 = time.perf_counter()
        motion = read_amass(path)
        stage = Path(name).stem
        result["stages"][stage] = evaluate_motion(motion, body, truth, scene, reference, cfg, gt_motion)
        if name in seconds:
            result["stages"][stage]["seconds"] = seconds[name]
        log.info("evaluated %s (%d frames) in %.1f s", stage, motion.n_frames, time.perf_counter() - t0)
        log.debug("%s: %s", stage, result["stages"][stage])
    if cfg.include_gt and gt_motion is not None:
        result["stages"]["gt"] = evaluate_motion(gt_motion, body, truth, scene, reference, cfg, gt_motion)
    return result


def _stage_seconds(fit_dir: Path) -> dict[str, float]:
    """Stage file name -> fit seconds from ``fit_dir/fit.json`` (written by the fit), if present."""
    import json

    path = fit_dir / "fit.json"
    if not path.is_file():
        return {}
    try:
        record = json.loads(path.read_text())
        return {str(v["file"]): float(v["seconds"]) for v in record.get("stages", {}).values()
                if isinstance(v, dict) and "file" in v and "seconds" in v}
    except (ValueError, TypeError, AttributeError):
        log.warning("%s: unreadable, stage timings not reported", path)
        return {}


def write_metrics(metrics: Mapping[str, Any], path: str | Path) -> Path:
    """Write ``metrics`` as JSON atomically (NaN written as null)."""
    from lemo_phys.utils.atomic import write_json

    def clean(x):
        if isinstance(x, Mapping):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, (float, np.floating)):
            return None if not math.isfinite(float(x)) else float(x)
        if isinstance(x, (np.integer,)):
            return int(x)
        if isinstance(x, Path):
            return str(x)
        return x

    return write_json(path, clean(metrics))


def _fmt(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if fmt == "mm":
        return f"{1000 * float(value):.1f}"
    return fmt.format(float(value))


def markdown_table(rows: Mapping[str, Any] | Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    """A Table-1-shaped markdown table.

    Args:
        rows: the output of :func:`evaluate_fit` (one row per stage), or a sequence of row dicts
            with a ``"name"`` key and metric keys (e.g. one per method of a benchmark).
        columns: metric keys to show (default: those of :data:`TABLE_COLUMNS` present in any row).
    """
    if isinstance(rows, Mapping):
        if "stages" not in rows:
            raise TypeError("markdown_table needs evaluate_fit's output or a list of rows")
        items = [{"name": k, **v} for k, v in rows["stages"].items()]
    else:
        items = [dict(r) for r in rows]
    spec = {k: (h, f) for k, h, f in TABLE_COLUMNS}
    keys = list(columns) if columns is not None else [k for k, _, _ in TABLE_COLUMNS if any(k in r for r in items)]
    header = "| method | " + " | ".join(spec.get(k, (k, ""))[0] for k in keys) + " |"
    lines = [header, "|" + "---|" * (len(keys) + 1)]
    for r in items:
        cells = [_fmt(r.get(k), spec.get(k, (k, "{:.4g}"))[1]) for k in keys]
        lines.append(f"| {r.get('name', '')} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


__all__ = ["EvalConfig", "RecordingTruth", "TABLE_COLUMNS", "evaluate_fit", "evaluate_motion", "markdown_table", "write_metrics"]
