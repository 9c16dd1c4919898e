"""Fit-quality metrics of LEMO's evaluation (Zhang et al., ICCV 2021, Sec. 4) -- vectorised numpy.

Definitions and thresholds are documented in ``docs/metrics.md``. Conventions: world frame
z-up, metres, seconds; ``T_world_camera (4, 4)`` maps colour-camera points (OpenCV axes: x
right, y down, z forward) to world points; pixels ``(u, v)`` with the centre of the top-left
pixel at ``(0, 0)``. No rotations are used here (lemo-phys' quaternion order is wxyz).

* :func:`joint_error_2d` -- 2DJE, pixels.
* :func:`mpjpe`, :func:`occluded_mpjpe`, :func:`pve` -- metres, world frame, no alignment.
* :func:`power_spectrum`, :func:`pskl`, :class:`PSKLReference` -- PSKL-J / PSKL-M.
* :func:`skating_ratio` -- LEMO's foot-skating ratio (heel markers); :func:`foot_skating_ratio` -- per foot.
* :func:`facing_error_deg`, :func:`ankles_crossed` -- torso facing against ground truth, crossed ankles.
* :func:`non_collision` -- fraction of body vertices with scene SDF >= 0.
* :func:`mean_acceleration` -- m/s^2.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from lemo_phys.errors import InputFileError, MissingModelFilesError, OptionError
from lemo_phys.io.camera import project_world_points  # (re-exported: the 2DJE projection)
from lemo_phys.paths import PRIORS_DIR

log = logging.getLogger(__name__)

DEFAULT_PSKL_REFERENCE = PRIORS_DIR / "pskl_reference_v1.npz"
#: BODY_25 keypoints left out of 2DJE by default: LEMO (following SMPLify-X) excludes the
#: neck and both hips, whose OpenPose and body-model definitions differ.
BODY25_2DJE_EXCLUDED: tuple[str, ...] = ("Neck", "RHip", "LHip")


def _as_points(x: ArrayLike, name: str, last: int = 3, ndim: int = 3) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != ndim or a.shape[-1] != last:
        shape = "(T, N, %d)" % last if ndim == 3 else f"(..., {last})"
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


def _same_shape(a: np.ndarray, b: np.ndarray, what: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{what}: prediction has shape {a.shape}, ground truth {b.shape}; they must match")


# --------------------------------------------------------------------------- 3D errors
def mpjpe(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean per-joint position error, metres, in the world frame (no Procrustes, no root alignment).

    Args:
        pred: ``(T, J, 3)`` metres.
        gt: ``(T, J, 3)`` metres.
        mask: optional ``(T, J)`` bool, True = include this joint in this frame.

    Returns:
        Mean Euclidean distance over the included entries; NaN if none are included.
    """
    p, g = _as_points(pred, "pred"), _as_points(gt, "gt")
    _same_shape(p, g, "mpjpe")
    err = np.linalg.norm(p - g, axis=-1)  # (T, J)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != err.shape:
            raise ValueError(f"mpjpe mask must have shape {err.shape}, got {m.shape}")
        return float(err[m].mean()) if m.any() else float("nan")
    return float(err.mean())


def occluded_mpjpe(pred: np.ndarray, gt: np.ndarray, joint_occluded: np.ndarray) -> float:
    """MPJPE (metres) over the joints the scene hides (``gt.npz`` ``joint_occluded (T, J)``);
    NaN when no joint is occluded."""
    return mpjpe(pred, gt, mask=np.asarray(joint_occluded, dtype=bool))


def pve(pred_vertices: np.ndarray, gt_vertices: np.ndarray) -> float:
    """Per-vertex error, metres: mean distance of ``(T, V, 3)`` vertices to the ground truth's."""
    p, g = _as_points(pred_vertices, "pred_vertices"), _as_points(gt_vertices, "gt_vertices")
    _same_shape(p, g, "pve")
    return float(np.linalg.norm(p - g, axis=-1).mean())


# --------------------------------------------------------------------------- 2D error
def body25_joint_index(mapping: Mapping[str, str] | None = None) -> np.ndarray:
    """``(25,)`` canonical-joint index of each BODY_25 keypoint (-1 = no joint) for ``mapping``
    (BODY_25 name -> canonical joint name; default :data:`lemo_phys.io.body25.BODY25_JOINTS`)."""
    from lemo_phys.body.model import CANONICAL_JOINTS
    from lemo_phys.io.keypoints import BODY25_NAMES
    from lemo_phys.io.body25 import BODY25_JOINTS

    mapping = BODY25_JOINTS if mapping is None else mapping
    bad = [k for k, v in mapping.items() if k not in BODY25_NAMES or v not in CANONICAL_JOINTS]
    if bad:
        raise OptionError(f"BODY_25 mapping has unknown keypoints/joints: {bad}")
    return np.array([CANONICAL_JOINTS.index(mapping[n]) if n in mapping else -1 for n in BODY25_NAMES])


def joint_error_2d(
    points_world: np.ndarray,
    T_world_camera: np.ndarray,
    camera,
    keypoints: np.ndarray,
    mapping: Mapping[str, str] | None = None,
    conf_threshold: float = 0.1,
    exclude: Sequence[str] = BODY25_2DJE_EXCLUDED,
    per_frame: bool = False,
) -> float | np.ndarray:
    """2D joint error (2DJE), pixels: mean distance between projected body points and BODY_25 keypoints.

    Args:
        points_world: ``(T, 25, 3)`` BODY_25 points of the body (joints + keypoint vertices,
            :func:`lemo_phys.io.body25.body25_points`), or ``(T, 22, 3)`` canonical joints,
            in which case only the BODY_25 keypoints in ``mapping`` are compared.
        T_world_camera: ``(4, 4)`` colour camera -> world.
        camera: colour :class:`~lemo_phys.io.camera.CameraIntrinsics`.
        keypoints: ``(T, 25, 3)`` OpenPose pixels + confidence, or ``(T, 25, 2)`` exact
            projections (``gt.npz`` ``keypoints_gt``; NaN = none).
        mapping: BODY_25 name -> canonical joint (default: ``BODY25_JOINTS``, 14 joints).
        conf_threshold: keypoints with confidence below this are ignored.
        exclude: BODY_25 names never compared (default: neck and hips, as LEMO).
        per_frame: return ``(T,)`` per-frame means (NaN where nothing is compared) instead.

    Returns:
        The mean over all compared (frame, keypoint) pairs, pixels; NaN if there are none.
    """
    from lemo_phys.io.keypoints import BODY25_NAMES

    pts = _as_points(points_world, "points_world")
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1] != 25 or kp.shape[2] not in (2, 3):
        raise ValueError(f"keypoints must have shape (T, 25, 3) (pixels + confidence) or (T, 25, 2), got {kp.shape}")
    if kp.shape[0] != pts.shape[0]:
        raise ValueError(f"{pts.shape[0]} frames of body points but {kp.shape[0]} frames of keypoints")
    if pts.shape[1] == 25:
        sel = np.arange(25)
        src = np.arange(25)
    elif pts.shape[1] == 22:
        idx = body25_joint_index(mapping)
        sel = np.flatnonzero(idx >= 0)
        src = idx[sel]
    else:
        raise ValueError(f"points_world must hold 25 BODY_25 points or 22 canonical joints, got {pts.shape[1]}")
    keep = np.array([BODY25_NAMES[s] not in set(exclude) for s in sel])
    sel, src = sel[keep], src[keep]
    uv = project_world_points(pts[:, src], T_world_camera, camera)  # (T, n, 2)
    target = kp[:, sel, :2]
    valid = np.isfinite(target).all(-1) & np.isfinite(uv).all(-1)
    if kp.shape[2] == 3:
        valid &= kp[:, sel, 2] >= conf_threshold
    err = np.where(valid, np.linalg.norm(np.nan_to_num(uv - target), axis=-1), 0.0)
    if per_frame:
        n = valid.sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, err.sum(1) / np.maximum(n, 1), np.nan)
    return float(err.sum() / valid.sum()) if valid.any() else float("nan")


# --------------------------------------------------------------------------- kinematics
def acceleration(x: np.ndarray, fps: float) -> np.ndarray:
    """``(T-2, ...)`` central second differences ``(x[t+1] - 2 x[t] + x[t-1]) * fps^2`` of ``x (T, ...)``
    (metres -> m/s^2)."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape[0] < 3:
        raise ValueError(f"acceleration needs at least 3 frames, got {a.shape[0]}")
    if fps <= 0:
        raise OptionError(f"fps must be positive, got {fps}")
    return (a[2:] - 2 * a[1:-1] + a[:-2]) * fps**2


def mean_acceleration(joints: np.ndarray, fps: float) -> float:
    """Mean acceleration magnitude, m/s^2, over frames 1..T-2 and all joints of ``joints (T, J, 3)``."""
    j = _as_points(joints, "joints")
    return float(np.linalg.norm(acceleration(j, fps), axis=-1).mean())


@dataclass
class SkatingConfig:
    """LEMO's foot-skating rule (Sec. 4.3, after MOJO): a frame skates when *both* heel markers
    move faster than ``speed_threshold`` while lower than ``height_threshold`` above the floor.

    Attributes:
        speed_threshold: m/s (LEMO: 0.10).
        height_threshold: metres above ``floor_z`` (LEMO: 0.10).
        floor_z: floor height in the world frame, metres.
        horizontal: measure the speed in the floor plane only (default False: 3D speed, as LEMO).
    """

    speed_threshold: float = 0.10
    height_threshold: float = 0.10
    floor_z: float = 0.0
    horizontal: bool = False


def heel_positions(markers: np.ndarray, marker_names: Sequence[str] | None = None) -> np.ndarray:
    """``(T, 2, 3)`` LHEE and RHEE of ``markers (T, M, 3)`` (names default to SSM2_81 when M = 81)."""
    from lemo_phys.body.markers import SSM2_81

    m = _as_points(markers, "markers")
    names = list(marker_names) if marker_names is not None else (list(SSM2_81) if m.shape[1] == 81 else None)
    if names is None or "LHEE" not in names or "RHEE" not in names:
        raise OptionError("skating needs the LHEE and RHEE heel markers: pass marker_names (or the 81 SSM2 markers)")
    return m[:, [names.index("LHEE"), names.index("RHEE")]]


def skating_ratio(
    points: np.ndarray, fps: float, config: SkatingConfig | None = None, marker_names: Sequence[str] | None = None
) -> float:
    """Foot-skating ratio (LEMO Table 3): fraction of frame pairs ``(t, t+1)`` in which every heel
    is faster than the speed threshold and, at both frames, lower than the height threshold.

    Args:
        points: ``(T, 2, 3)`` heel positions (left, right), or ``(T, M, 3)`` markers from which
            LHEE/RHEE are taken (``marker_names``, SSM2_81 by default).
        fps: frames per second.

    Returns:
        A ratio in [0, 1] over the ``T - 1`` frame pairs.
    """
    cfg = config or SkatingConfig()
    p = _as_points(points, "points")
    heels = p if p.shape[1] == 2 else heel_positions(p, marker_names)
    if heels.shape[0] < 2:
        raise ValueError("skating_ratio needs at least 2 frames")
    d = np.diff(heels, axis=0)
    if cfg.horizontal:
        d = d[..., :2]
    speed = np.linalg.norm(d, axis=-1) * fps  # (T-1, 2)
    h = heels[..., 2] - cfg.floor_z
    low = np.maximum(h[1:], h[:-1]) < cfg.height_threshold
    skate = ((speed > cfg.speed_threshold) & low).all(axis=1)
    return float(skate.mean())


@dataclass
class FootSkatingConfig:
    """A per-foot skating rule: a foot skates between two frames when one of its joints is within
    ``height_threshold`` of the floor at both and slides faster than ``speed_threshold`` along
    the floor (horizontal speed: a heel landing or a toe lifting off moves vertically).

    LEMO's rule (:class:`SkatingConfig`) needs *both* heels to slide at once, so a walk whose
    stance foot slides while the other swings reads 0; this rule counts each foot on its own.

    Attributes:
        speed_threshold: m/s (default 0.25).
        height_threshold: metres above ``floor_z`` (default 0.05).
        floor_z: floor height in the world frame, metres.
        joints: canonical joints taken as the feet, ``left_*`` and ``right_*`` (default the
            toe-base joints: the ankles of a standing body are 6-8 cm up).
    """

    speed_threshold: float = 0.25
    height_threshold: float = 0.05
    floor_z: float = 0.0
    joints: tuple[str, ...] = ("left_foot", "right_foot")


def foot_skating_ratio(joints: np.ndarray, fps: float, config: FootSkatingConfig | None = None) -> float:
    """Per-foot skating ratio: over the ``T - 1`` frame pairs and both feet, the fraction of
    (frame pair, foot) in which any of that foot's joints (:class:`FootSkatingConfig`) is low at
    both frames and faster than the threshold, among the pairs where the foot is low at all.

    Args:
        joints: ``(T, 22, 3)`` canonical joints (:data:`lemo_phys.body.model.CANONICAL_JOINTS`),
            world metres, z up.
        fps: frames per second.

    Returns:
        A ratio in [0, 1]; NaN when no foot is ever low (nothing to skate on).
    """
    from lemo_phys.body.model import CANONICAL_JOINTS

    cfg = config or FootSkatingConfig()
    j = _as_points(joints, "joints")
    if j.shape[1] != len(CANONICAL_JOINTS):
        raise ValueError(f"foot_skating_ratio needs the {len(CANONICAL_JOINTS)} canonical joints, got {j.shape[1]}")
    if j.shape[0] < 2:
        raise ValueError("foot_skating_ratio needs at least 2 frames")
    if fps <= 0:
        raise OptionError(f"fps must be positive, got {fps}")
    idx = [CANONICAL_JOINTS.index(n) for n in cfg.joints]
    feet = j[:, idx]  # (T, F, 3)
    speed = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1) * fps  # (T-1, F) horizontal
    h = feet[..., 2] - cfg.floor_z
    low = np.maximum(h[1:], h[:-1]) < cfg.height_threshold  # (T-1, F)
    side = np.array([0 if n.startswith("left") else 1 for n in cfg.joints])
    low_foot = np.stack([low[:, side == s].any(axis=1) for s in (0, 1)], axis=1)  # (T-1, 2)
    skate_foot = np.stack([(low & (speed > cfg.speed_threshold))[:, side == s].any(axis=1) for s in (0, 1)], axis=1)
    n = int(low_foot.sum())
    return float(skate_foot.sum() / n) if n else float("nan")


def facing_direction(joints: np.ndarray) -> np.ndarray:
    """``(T, 2)`` unit horizontal direction the torso faces (world xy, z up) from ``joints (T, 22, 3)``
    (canonical joints): ``across x up`` with ``across`` the sum of the left-minus-right hip and
    shoulder vectors. Rows whose ``across`` has no horizontal extent are NaN."""
    from lemo_phys.body.model import CANONICAL_JOINTS

    j = _as_points(joints, "joints")
    ix = {n: CANONICAL_JOINTS.index(n) for n in ("left_hip", "right_hip", "left_shoulder", "right_shoulder")}
    across = (j[:, ix["left_hip"]] - j[:, ix["right_hip"]]) + (j[:, ix["left_shoulder"]] - j[:, ix["right_shoulder"]])
    fwd = np.stack([across[:, 1], -across[:, 0]], axis=-1)  # across x (0, 0, 1), horizontal part
    norm = np.linalg.norm(fwd, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 1e-9, fwd / norm, np.nan)


def facing_error_deg(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``(T,)`` angle, degrees in [0, 180], between the horizontal facing directions
    (:func:`facing_direction`) of ``pred`` and ``gt`` joints ``(T, 22, 3)``."""
    a, b = facing_direction(pred), facing_direction(gt)
    _same_shape(a, b, "joints")
    cos = np.clip((a * b).sum(axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def ankles_crossed(joints: np.ndarray) -> np.ndarray:
    """``(T,)`` bool: the ankles lie on the wrong sides of the hip line (the left ankle to the
    right of the right ankle, measured along the horizontal left-right hip axis) in
    ``joints (T, 22, 3)``. Walks in ground truth almost never do; fits with a left/right flip do."""
    from lemo_phys.body.model import CANONICAL_JOINTS

    j = _as_points(joints, "joints")
    ix = {n: CANONICAL_JOINTS.index(n) for n in ("left_hip", "right_hip", "left_ankle", "right_ankle")}
    hips = (j[:, ix["left_hip"]] - j[:, ix["right_hip"]])[:, :2]
    ankles = (j[:, ix["left_ankle"]] - j[:, ix["right_ankle"]])[:, :2]
    return (hips * ankles).sum(axis=-1) < 0.0


def free_fraction(vertices: np.ndarray, sdf) -> np.ndarray:
    """``(T,)`` fraction of the vertices ``(T, V, 3)`` (world metres) with SDF >= 0 in each frame.

    ``sdf``: a :class:`lemo_phys.scene.sdf.SceneSDF` (``query_numpy``) or any field with a torch
    ``query(points) -> (sdf, normals)`` (e.g. the fit's ``GroundPlane``).
    """
    v = _as_points(vertices, "vertices")
    if hasattr(sdf, "query_numpy"):
        d, _ = sdf.query_numpy(v)
    elif hasattr(sdf, "query"):
        import torch

        with torch.no_grad():
            d, _ = sdf.query(torch.as_tensor(v))
        d = d.numpy()
    else:
        raise TypeError(f"non_collision needs a SceneSDF or a field with query(), got {type(sdf).__name__}")
    return (np.asarray(d) >= 0).mean(axis=1)


def non_collision(vertices: np.ndarray, sdf, chunk_frames: int = 16) -> float:
    """Non-collision score: mean over frames of the fraction of body vertices with scene SDF >= 0.

    Args:
        vertices: ``(T, V, 3)`` world metres.
        sdf: :class:`lemo_phys.scene.sdf.SceneSDF` (points outside its box get the distance to
            the box added, so they count as free) or a ``query`` field (see :func:`free_fraction`).
        chunk_frames: frames per SDF query (bounds memory).
    """
    v = _as_points(vertices, "vertices")
    fr = [free_fraction(v[s : s + chunk_frames], sdf) for s in range(0, v.shape[0], chunk_frames)]
    return float(np.concatenate(fr).mean())


# --------------------------------------------------------------------------- PSKL
@dataclass
class PSKLConfig:
    """Power-spectrum settings shared by the reference and every evaluated motion.

    Attributes:
        fps: frame rate the features are sampled at (motions at another rate must be resampled).
        window: accelerations per FFT window (``nfft``; one-sided spectrum of ``window // 2 + 1`` bins).
        stride: window step; the last window is aligned to the end; a sequence shorter than
            ``window`` is zero-padded into one window.
        eps: added to the summed power before normalising (the common implementation's 1e-8).
    """

    fps: float = 30.0
    window: int = 64
    stride: int = 32
    eps: float = 1e-8


def _windows(n: int, window: int, stride: int) -> list[int]:
    if n <= window:
        return [0]
    starts = list(range(0, n - window + 1, stride))
    if starts[-1] != n - window:
        starts.append(n - window)
    return starts


def power_sum(features: np.ndarray, config: PSKLConfig | None = None) -> np.ndarray:
    """``(window // 2 + 1, F)`` un-normalised acceleration power summed over the windows of one
    sequence of ``features (T, F)`` (or ``(T, K, 3)``, flattened to ``F = 3K``); metres in, any
    unit out (only the normalised shape matters)."""
    cfg = config or PSKLConfig()
    x = np.asarray(features, dtype=np.float64)
    if x.ndim == 3:
        x = x.reshape(x.shape[0], -1)
    if x.ndim != 2 or not np.isfinite(x).all():
        raise ValueError(f"PSKL features must be finite (T, F) or (T, K, 3), got shape {np.shape(features)}")
    acc = acceleration(x, cfg.fps)  # (T-2, F)
    n = acc.shape[0]
    segs = np.stack([acc[s : s + cfg.window] for s in _windows(n, cfg.window, cfg.stride)])  # (W, <=window, F)
    spec = np.fft.rfft(segs, n=cfg.window, axis=1)
    return (np.abs(spec) ** 2).sum(0)


def normalise_power(power: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """``power (nfreq, F)`` -> per-feature distribution over frequency: ``(p + eps) / sum(p + eps)``."""
    p = np.asarray(power, dtype=np.float64) + eps
    return p / p.sum(0, keepdims=True)


def power_spectrum(sequences: np.ndarray | Sequence[np.ndarray], config: PSKLConfig | None = None) -> np.ndarray:
    """Normalised acceleration power spectrum ``(window // 2 + 1, F)`` of one sequence ``(T, F)``
    / ``(T, K, 3)`` or of a list of them (powers summed over all windows of all sequences)."""
    cfg = config or PSKLConfig()
    seqs = [sequences] if isinstance(sequences, np.ndarray) else list(sequences)
    if not seqs:
        raise ValueError("power_spectrum needs at least one sequence")
    total = sum(power_sum(s, cfg) for s in seqs)
    return normalise_power(total, cfg.eps)


def kl_per_feature(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``(F,)`` KL(p || q) = sum_f p log(p / q) over frequency, for distributions ``(nfreq, F)``."""
    if p.shape != q.shape:
        raise ValueError(f"spectra have different shapes {p.shape} vs {q.shape} (different window or features)")
    return np.sum(p * np.log(p / q), axis=0)


@dataclass
class PSKLReference:
    """Mean normalised acceleration spectra of real held-out mocap (``priors/pskl_reference_v1.npz``).

    Attributes:
        joints: ``(nfreq, 66)`` spectrum of the 22 canonical joints' world x, y, z.
        markers: ``(nfreq, 243)`` spectrum of the 81 SSM2 markers' world x, y, z.
        config: the :class:`PSKLConfig` they were computed with.
        info: provenance (data, split, clips, minutes).
    """

    joints: np.ndarray
    markers: np.ndarray
    config: PSKLConfig
    info: dict = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "PSKLReference":
        """Load the shipped reference (or ``path``); :class:`MissingModelFilesError` if absent."""
        path = Path(path) if path is not None else DEFAULT_PSKL_REFERENCE
        if not path.is_file():
            raise MissingModelFilesError(
                f"PSKL reference not found at {path}: build it with "
                "`python scripts/build_pskl_reference.py --clips INGEST_DIR --out priors/`"
            )
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("joints", "markers", "config") if k not in z.files]
            if missing:
                raise InputFileError(f"{path} lacks {missing}: not a PSKL reference file")
            cfg = PSKLConfig(**json.loads(str(z["config"])))
            info = json.loads(str(z["info"])) if "info" in z.files else {}
            return cls(np.asarray(z["joints"], np.float64), np.asarray(z["markers"], np.float64), cfg, info)

    def save(self, path: str | Path) -> Path:
        """Write the reference atomically (float32 spectra, JSON config and info)."""
        from lemo_phys.utils.atomic import write_npz

        return write_npz(path, {
            "joints": self.joints.astype(np.float32), "markers": self.markers.astype(np.float32),
            "config": np.array(json.dumps(asdict(self.config))), "info": np.array(json.dumps(self.info)),
            "conventions": np.array(json.dumps({"up": "z", "units": "metres", "fps": self.config.fps,
                                                "features": "world x, y, z per point", "quaternion_order": "wxyz"})),
        })


def pskl(
    motion_feats: np.ndarray | Sequence[np.ndarray], reference: np.ndarray, config: PSKLConfig | None = None
) -> tuple[float, float]:
    """PSKL of a motion (or of a set of motions) against a reference spectrum, both
    directions, averaged over features.

    Args:
        motion_feats: ``(T, F)`` or ``(T, K, 3)`` world positions (metres) at ``config.fps``, or a
            list of such sequences: the set-level PSKL of the common implementation, with the
            power summed over all sequences before normalising (a single short sequence's
            spectrum is a noisy estimate; LEMO's Table 1 is over all PROX sequences at once).
        reference: ``(nfreq, F)`` normalised reference spectrum (e.g. ``PSKLReference.joints``).
        config: must be the reference's (``PSKLReference.config``).

    Returns:
        ``(KL(P || A), KL(A || P))`` in nats: P = the motion's spectrum, A = the reference
        (LEMO's (P, A) and (A, P) columns).
    """
    cfg = config or PSKLConfig()
    seqs = motion_feats if isinstance(motion_feats, (list, tuple)) else np.asarray(motion_feats)
    p = power_spectrum(seqs, cfg)
    ref = np.asarray(reference, dtype=np.float64)
    if ref.shape != p.shape:
        raise ValueError(
            f"motion spectrum {p.shape} does not match the reference {ref.shape}: "
            f"pass the reference's config and the same features (22 joints or 81 markers)"
        )
    return float(kl_per_feature(p, ref).mean()), float(kl_per_feature(ref, p).mean())


__all__ = [
    "BODY25_2DJE_EXCLUDED", "DEFAULT_PSKL_REFERENCE", "PSKLConfig", "PSKLReference", "SkatingConfig",
    "FootSkatingConfig", "acceleration", "ankles_crossed", "body25_joint_index", "facing_direction", "facing_error_deg",
    "foot_skating_ratio", "free_fraction", "heel_positions", "joint_error_2d", "kl_per_feature",
    "mean_acceleration", "mpjpe", "non_collision", "normalise_power", "occluded_mpjpe", "power_spectrum",
    "power_sum", "project_world_points", "pskl", "pve", "skating_ratio",
]
