"""Ground a mocap clip on its floor from its stance phases.

Mocap floors are rarely exactly ``z = 0`` of the capture frame: the capture volume is
calibrated with a small tilt (CMU 07_01: about 1 degree, the stance feet rise 6 cm over a
3 m walk), and markers drift slowly over long takes. A single vertical offset leaves such a
clip floating at one end and sinking at the other. :func:`ground_params` instead finds the
frames where each foot is in stance, fits the floor under those stance soles, and moves the
clip so that floor is level at ``z = 0``:

1. **stance**: a foot is in stance at a frame when the centroid of its sole points moves
   slower than :attr:`GroundingConfig.stance_speed_m_per_s`, its lowest sole point is
   within :attr:`GroundingConfig.stance_band_m` of the lower foot's, and both hold for at
   least :attr:`GroundingConfig.stance_min_s` (a running foot is that still for 2-3 frames at
   30 fps; a jump's apex is shorter);
2. **tilt**: a plane ``z = a x + b y + c`` through the lowest sole point of every stance
   foot-frame (robust least squares), its slope fitted only along horizontal directions
   the stance points span by more than :attr:`GroundingConfig.min_tilt_extent_m`; the clip
   is rotated about the horizontal axis that levels this plane (the capture frame was
   tilted, floors are level);
3. **drift**: what is left, as a smooth function of time (piecewise linear, one knot every
   :attr:`GroundingConfig.drift_knot_s`), removed as a per-frame vertical shift when it
   spans more than :attr:`GroundingConfig.min_drift_m`;
4. **offset**: the median stance height goes to ``z = 0``;
5. **toes**: where a tipped foot would push its rigid toes into the floor, the toes bend up
   at the ball of the foot (:func:`flatten_toes`), and the clip is grounded once more.

A clip without any stance frame (the body never stands still on a foot: hanging,
swimming-like motion) falls back to the 5th percentile of the lowest sole point as its
floor, with a warning; ``GroundingResult.method`` says which was used.

The result records the correction and the residual stance heights, which ingestion writes
to the manifest. World frame z-up, metres, seconds.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from lemo_phys.body.model import POSE_CHUNK_FRAMES, BodyModel, BodyParams, pose_motion
from lemo_phys.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from lemo_phys.errors import ConfigError, InputFileError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GroundingConfig:
    """Settings of :func:`find_stance` and :func:`ground_params` (units in the names)."""

    #: a foot can be in stance when its sole centroid is slower than this, m/s
    stance_speed_m_per_s: float = 0.3
    #: ... and its lowest sole point is within this of the lower foot's, m
    stance_band_m: float = 0.05
    #: ... for at least this long, s
    stance_min_s: float = 0.06
    #: fit the floor's slope along a horizontal direction only when the stance points span
    #: more than this along it, m
    min_tilt_extent_m: float = 0.5
    #: refuse to level a floor tilted more than this (not a calibration error), deg
    max_tilt_deg: float = 5.0
    #: knot spacing of the slow vertical drift, s
    drift_knot_s: float = 2.0
    #: remove the drift only when it spans more than this (peak to peak), m
    min_drift_m: float = 0.005
    #: robust fits: residuals beyond this many robust standard deviations are dropped
    outlier_sigmas: float = 3.0
    #: bend the toes up where a tipped foot would push them into the floor (:func:`flatten_toes`)
    flatten_toes: bool = True

    def __post_init__(self) -> None:
        for name in ("stance_speed_m_per_s", "stance_band_m", "stance_min_s", "min_tilt_extent_m", "max_tilt_deg", "drift_knot_s", "outlier_sigmas"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"GroundingConfig.{name} must be positive and finite, got {v}")


@dataclass
class GroundingResult:
    """What :func:`ground_params` did to a clip and how well its stance soles now sit.

    Attributes:
        tilt_deg: angle between the fitted floor and the horizontal, before levelling, deg.
        tilt_axis: (3,) unit horizontal axis of the levelling rotation (world).
        offset_m: median stance height removed (after levelling), m.
        drift_m: (T,) per-frame vertical shift removed on top of ``offset_m``, m (zeros
            when the drift was below :attr:`GroundingConfig.min_drift_m`).
        stance: (T, 2) bool, left/right foot in stance.
        residual_median_m: median |stance sole height| after grounding, m.
        residual_p95_m: 95th percentile of |stance sole height| after grounding, m.
        stance_slide_m_per_s: median horizontal speed of stance feet (sole centroid), m/s.
        stance_fraction: frames with at least one foot in stance / frames.
        method: ``stance`` (levelled and grounded on the stance soles) or ``percentile``
            (no stance found: the 5th percentile of the lowest sole point).
    """

    tilt_deg: float = 0.0
    tilt_axis: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    offset_m: float = 0.0
    drift_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stance: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), bool))
    residual_median_m: float = 0.0
    residual_p95_m: float = 0.0
    stance_slide_m_per_s: float = 0.0
    stance_fraction: float = 0.0
    method: str = "stance"

    def to_json(self) -> dict[str, float | str]:
        """The scalar fields (the manifest's per-clip grounding record)."""
        d = asdict(self)
        return {
            "tilt_deg": float(d["tilt_deg"]),
            "offset_m": float(d["offset_m"]),
            "drift_range_m": float(np.ptp(self.drift_m)) if self.drift_m.size else 0.0,
            "residual_median_m": float(d["residual_median_m"]),
            "residual_p95_m": float(d["residual_p95_m"]),
            "stance_slide_m_per_s": float(d["stance_slide_m_per_s"]),
            "stance_fraction": float(d["stance_fraction"]),
            "method": self.method,
        }


def foot_sole_ids(model: BodyModel) -> tuple[np.ndarray, np.ndarray]:
    """Vertex ids of the left and right sole: Anny's contact sets, else the heel/toe markers."""
    if model.name == "anny":
        from lemo_phys.body.markers import anny_contact_sets

        sets = anny_contact_sets()
        return np.asarray(sets["left_sole"]), np.asarray(sets["right_sole"])
    return model.marker_vertex_ids(("LHEE", "LTOE")), model.marker_vertex_ids(("RHEE", "RTOE"))


def foot_sole_points(model: BodyModel, params: BodyParams, chunk: int = POSE_CHUNK_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """``(T, N_left, 3)`` and ``(T, N_right, 3)`` sole points of ``params``, metres."""
    left, right = foot_sole_ids(model)
    pts = pose_motion(model, params, vertex_ids=np.concatenate([left, right]), chunk=chunk)[1]
    return pts[:, : len(left)], pts[:, len(left) :]


def _runs_at_least(mask: np.ndarray, n: int) -> np.ndarray:
    """``mask`` with its True runs shorter than ``n`` frames cleared (along axis 0)."""
    out = np.zeros_like(mask)
    for k in range(mask.shape[1]):
        m = mask[:, k]
        edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= n:
                out[a:b, k] = True
    return out


def find_stance(left: np.ndarray, right: np.ndarray, fps: float, cfg: GroundingConfig = GroundingConfig()) -> np.ndarray:
    """``(T, 2)`` bool: left/right foot in stance (rule in the module docstring). When fewer
    than 2 % of the frames qualify (a jog: the feet roll through short stances faster than
    ``stance_speed_m_per_s``), the speed limit is doubled once.

    Args:
        left, right: ``(T, N, 3)`` sole points of each foot, metres, z-up.
        fps: frames per second.
    """
    st = _stance(left, right, fps, cfg.stance_speed_m_per_s, cfg)
    if st.any(axis=1).mean() < 0.02:
        st = _stance(left, right, fps, 2.0 * cfg.stance_speed_m_per_s, cfg)
    return st


def _stance(left: np.ndarray, right: np.ndarray, fps: float, speed_m_per_s: float, cfg: GroundingConfig) -> np.ndarray:
    low = np.stack([left[..., 2].min(axis=1), right[..., 2].min(axis=1)], axis=1)  # (T, 2)
    cen = np.stack([left.mean(axis=1), right.mean(axis=1)], axis=1)  # (T, 2, 3)
    if cen.shape[0] < 3:
        return np.ones(low.shape, bool)
    speed = np.linalg.norm(np.gradient(cen, axis=0) * fps, axis=-1)
    slow = speed < speed_m_per_s
    near = low <= low.min(axis=1, keepdims=True) + cfg.stance_band_m
    return _runs_at_least(slow & near, max(1, int(round(cfg.stance_min_s * fps))))


def _robust_lstsq(A: np.ndarray, z: np.ndarray, sigmas: float, reg: np.ndarray | None = None) -> np.ndarray:
    """Least squares ``A x ~ z`` refitted twice without residuals beyond ``sigmas`` robust std."""
    keep = np.ones(len(z), bool)
    x = np.zeros(A.shape[1])
    for _ in range(3):
        Ak, zk = A[keep], z[keep]
        if reg is not None:
            Ak, zk = np.vstack([Ak, reg]), np.concatenate([zk, np.zeros(len(reg))])
        x = np.linalg.lstsq(Ak, zk, rcond=None)[0]
        r = z - A @ x
        s = 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-4
        keep = np.abs(r - np.median(r)) <= sigmas * s
    return x


def _hat_basis(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """``(len(t), len(knots))`` piecewise-linear (hat) basis, constant beyond the end knots."""
    tc = np.clip(t, knots[0], knots[-1])
    B = np.zeros((len(t), len(knots)))
    i = np.clip(np.searchsorted(knots, tc, side="right") - 1, 0, len(knots) - 2)
    w = (tc - knots[i]) / (knots[i + 1] - knots[i])
    B[np.arange(len(t)), i] = 1.0 - w
    B[np.arange(len(t)), i + 1] += w
    return B


@dataclass(frozen=True)
class FloorFit:
    """The floor under a clip's stance soles (see :func:`fit_floor`).

    Attributes:
        slope: (2,) dz/dx, dz/dy of the floor plane.
        offset_m: height of the plane at x = y = 0 plus the median drift, m.
        drift_m: (T,) slow vertical drift around the plane, m (median zero).
        stance: (T, 2) bool.
    """

    slope: np.ndarray
    offset_m: float
    drift_m: np.ndarray
    stance: np.ndarray


def fit_floor(left: np.ndarray, right: np.ndarray, fps: float, cfg: GroundingConfig = GroundingConfig()) -> FloorFit:
    """Fit the floor under the stance soles: plane slope, slow drift and offset.

    Raises:
        InputError: no stance frame (the body never stands), or the floor is tilted more
            than :attr:`GroundingConfig.max_tilt_deg`.
    """
    T = left.shape[0]
    stance = find_stance(left, right, fps, cfg)
    feet = (left, right)
    pts, tt = [], []
    for k in range(2):
        f = np.flatnonzero(stance[:, k])
        if f.size:
            lowest = feet[k][f, np.argmin(feet[k][f, :, 2], axis=1)]  # (n, 3)
            pts.append(lowest)
            tt.append(f / fps)
    if not pts:
        raise InputFileError("the clip has no stance phase (no foot is ever still near the lowest point); cannot find its floor")
    P, t = np.concatenate(pts), np.concatenate(tt)
    xy = P[:, :2] - P[:, :2].mean(axis=0)
    # slope only along the horizontal directions the stance points span
    _, sv, vt = np.linalg.svd(xy, full_matrices=False)
    extent = 4.0 * sv / math.sqrt(max(len(P), 1))  # ~ range of a uniform spread
    dirs = [vt[i] for i in range(len(sv)) if extent[i] > cfg.min_tilt_extent_m]
    A = np.column_stack([xy @ d for d in dirs] + [np.ones(len(P))])
    coef = _robust_lstsq(A, P[:, 2], cfg.outlier_sigmas)
    slope = np.zeros(2)
    for d, c in zip(dirs, coef[:-1]):
        slope += c * d
    tilt = math.degrees(math.atan(float(np.linalg.norm(slope))))
    if tilt > cfg.max_tilt_deg:
        raise InputFileError(
            f"the clip's stance feet lie on a plane tilted {tilt:.1f} deg (limit {cfg.max_tilt_deg:.1f}): "
            "a slope or stairs, not a tilted capture floor; cannot ground it on a level floor"
        )
    plane = P[:, :2] @ slope
    resid = P[:, 2] - plane
    # slow drift in time
    duration = (T - 1) / fps
    n_knots = max(2, int(math.floor(duration / cfg.drift_knot_s)) + 1)
    drift = np.zeros(T)
    if n_knots >= 3:
        knots = np.linspace(0.0, duration, n_knots)
        B = _hat_basis(t, knots)
        # second-difference smoothness keeps knots without stance samples tied to their neighbours
        D = np.diff(np.eye(n_knots), 2, axis=0) * 0.3
        w = _robust_lstsq(B, resid - np.median(resid), cfg.outlier_sigmas, reg=D)
        drift = _hat_basis(np.arange(T) / fps, knots) @ w
        drift -= np.median(drift[stance.any(axis=1)]) if stance.any() else np.median(drift)
        if np.ptp(drift) < cfg.min_drift_m:
            drift = np.zeros(T)
    at = np.interp(t, np.arange(T) / fps, drift)
    offset = float(np.median(resid - at))
    return FloorFit(slope, offset, drift, stance)


def _rotate_params(model: BodyModel, params: BodyParams, R: np.ndarray) -> None:
    """Rotate the whole clip by ``R`` (3, 3) about the world origin (``params`` in place)."""
    rest = model.empty_params(1)
    rest.betas = params.betas[:1].detach().to(rest.betas.dtype)
    with torch.no_grad():
        j_rest = model(rest, return_vertices=False).joints[0, 0].double().numpy()  # j_root_rest(betas)
    trans = params.transl.detach().double().numpy()
    root = params.global_orient.detach().double().numpy()
    new_trans = (trans + j_rest) @ R.T - j_rest
    new_root = matrix_to_axis_angle(R @ axis_angle_to_matrix(root))
    params.transl = torch.as_tensor(new_trans, dtype=params.transl.dtype)
    params.global_orient = torch.as_tensor(new_root, dtype=params.global_orient.dtype)


def ground_params(model: BodyModel, params: BodyParams, fps: float, cfg: GroundingConfig = GroundingConfig()) -> GroundingResult:
    """Level and ground ``params`` on ``z = 0`` from its stance phases (in place).

    Returns:
        :class:`GroundingResult` with the correction and the residual stance heights.

    Raises:
        InputError: see :func:`fit_floor`.
    """
    left, right = foot_sole_points(model, params)
    if not find_stance(left, right, fps, cfg).any():
        low = np.minimum(left[..., 2].min(axis=1), right[..., 2].min(axis=1))
        offset = float(np.percentile(low, 5))
        log.warning("no stance phase found (no foot is still near the floor for %.2f s): grounding on the 5th percentile "
                    "of the lowest sole point instead (%.3f m)", cfg.stance_min_s, offset)  # fmt: skip
        params.transl = params.transl.clone()
        params.transl[:, 2] -= offset
        hh = np.abs(low - offset)
        return GroundingResult(offset_m=offset, drift_m=np.zeros(len(low)), stance=np.zeros((len(low), 2), bool),
                               residual_median_m=float(np.median(hh)), residual_p95_m=float(np.percentile(hh, 95)), method="percentile")
    fit = fit_floor(left, right, fps, cfg)
    tilt_deg = math.degrees(math.atan(float(np.linalg.norm(fit.slope))))
    axis = np.array([1.0, 0.0, 0.0])
    if tilt_deg > 1e-4:
        n = np.array([-fit.slope[0], -fit.slope[1], 1.0])
        n /= np.linalg.norm(n)
        axis = np.cross(n, [0.0, 0.0, 1.0])
        axis /= np.linalg.norm(axis)
        R = axis_angle_to_matrix(axis * math.acos(float(np.clip(n[2], -1.0, 1.0))))
        _rotate_params(model, params, R)
        left, right = foot_sole_points(model, params)
        fit = fit_floor(left, right, fps, cfg)  # level now; offset and drift in the new frame
    shift = fit.offset_m + fit.drift_m
    params.transl = params.transl.clone()
    params.transl[:, 2] -= torch.as_tensor(shift, dtype=params.transl.dtype)
    if cfg.flatten_toes and flatten_toes(model, params, 0.0):
        left, right = foot_sole_points(model, params)  # the toes moved: ground once more on the new soles
        refit = fit_floor(left, right, fps, cfg)
        params.transl[:, 2] -= torch.as_tensor(refit.offset_m + refit.drift_m, dtype=params.transl.dtype)
        shift = shift + refit.offset_m + refit.drift_m
        left[..., 2] -= (refit.offset_m + refit.drift_m)[:, None]
        right[..., 2] -= (refit.offset_m + refit.drift_m)[:, None]
        fit = FloorFit(fit.slope, float(fit.offset_m + refit.offset_m), fit.drift_m + refit.drift_m, refit.stance)
    else:
        left[..., 2] -= shift[:, None]
        right[..., 2] -= shift[:, None]
    stance = fit.stance
    h, slide = [], []
    for k, foot in enumerate((left, right)):
        f = np.flatnonzero(stance[:, k])
        if f.size:
            h.append(foot[f, :, 2].min(axis=1))
            v = np.gradient(foot.mean(axis=1)[:, :2], axis=0) * fps
            slide.append(np.linalg.norm(v[f], axis=1))
    hh = np.abs(np.concatenate(h))
    res = GroundingResult(
        tilt_deg=tilt_deg,
        tilt_axis=axis,
        offset_m=float(fit.offset_m),
        drift_m=fit.drift_m,
        stance=stance,
        residual_median_m=float(np.median(hh)),
        residual_p95_m=float(np.percentile(hh, 95)),
        stance_slide_m_per_s=float(np.median(np.concatenate(slide))),
        stance_fraction=float(stance.any(axis=1).mean()),
    )
    log.debug("grounding: %s", res.to_json())
    return res


def floor_height_from_soles(left: np.ndarray, right: np.ndarray, fps: float, cfg: GroundingConfig = GroundingConfig()) -> float:
    """Height (m) of a (level) floor under a clip: the median lowest sole point of its stance frames."""
    stance = find_stance(left, right, fps, cfg)
    h = [foot[stance[:, k]][..., 2].min(axis=1) for k, foot in enumerate((left, right)) if stance[:, k].any()]
    if not h:
        return float(np.percentile(np.minimum(left[..., 2].min(axis=1), right[..., 2].min(axis=1)), 5))
    return float(np.median(np.concatenate(h)))


#: the toes bend only while their tip is within this of the floor (fully at the floor), m
TOE_FLATTEN_BAND_M = 0.03


def flatten_toes(model: BodyModel, params: BodyParams, floor_z: float = 0.0, band_m: float = TOE_FLATTEN_BAND_M) -> int:
    """Bend the toes up where a tipped foot would push them into the floor (``params`` in place).

    Mocap skeletons and the skeleton fit leave the toe joints (``left_foot``/``right_foot``,
    the ball of the foot) at their rest rotation, so the toes turn with the foot: when the heel
    rises in push-off or a weight shift, the toe tips dig into the floor (1-2 cm in CMU walks
    and ReActIdle idles). A real forefoot bends at the ball instead. Per frame and foot, when
    the toe segment (ball -> toe tip) points lower than at rest and its tip is within ``band_m``
    of ``floor_z``, the toe joint is turned about the horizontal axis across the segment back
    towards its rest elevation: fully at the floor, not at all ``band_m`` above it. Toes that
    point up (a heel strike) and toes in the air are left alone. The body's other joints, and so
    its joints' positions and the stance soles, do not change.

    Returns:
        the number of foot-frames changed.
    """
    names = list(model.joint_names)
    need = [f"{s}_{j}" for s in ("left", "right") for j in ("hip", "knee", "ankle", "foot")]
    if not set(need) <= set(names):
        return 0
    left_ids, right_ids = foot_sole_ids(model)
    rest = model.empty_params(1)
    rest.betas = params.betas[:1].detach().to(rest.betas.dtype)
    with torch.no_grad():
        out0 = model(rest, vertex_ids=np.concatenate([left_ids, right_ids]))
    rest_v = out0.vertices[0].double().numpy()
    rest_j = out0.joints[0].double().numpy()  # canonical joints: 0 pelvis, 7/8 ankles, 10/11 feet
    pose = params.body_pose.detach().double().numpy().copy()  # (T, J, 3)
    root = axis_angle_to_matrix(params.global_orient.detach().double().numpy())  # (T, 3, 3)
    tips, d0s = [], []
    for side, ids, (ja, jf) in (("left", left_ids, (7, 10)), ("right", right_ids, (8, 11))):
        v = rest_v[: len(left_ids)] if side == "left" else rest_v[len(left_ids) :]
        fwd = rest_j[jf] - rest_j[ja]
        fwd[2] = 0.0
        fwd /= max(np.linalg.norm(fwd), 1e-9)
        k = int(np.argmax((v - rest_j[jf]) @ fwd))
        tips.append(int(ids[k]))
        d0s.append(v[k] - rest_j[jf])
    tip_z = pose_motion(model, params, vertex_ids=np.array(tips))[1][..., 2]  # (T, 2)
    changed = 0
    for f, side in enumerate(("left", "right")):
        d0 = d0s[f]
        el0 = math.asin(float(np.clip(d0[2] / np.linalg.norm(d0), -1.0, 1.0)))
        G = root
        for j in ("hip", "knee", "ankle"):
            G = G @ axis_angle_to_matrix(pose[:, names.index(f"{side}_{j}")])
        ti = names.index(f"{side}_foot")
        Rt = axis_angle_to_matrix(pose[:, ti])
        d = (G @ Rt) @ d0  # (T, 3) posed toe segment
        el = np.arcsin(np.clip(d[:, 2] / np.linalg.norm(d, axis=1), -1.0, 1.0))
        w = np.clip((floor_z + band_m - tip_z[:, f]) / band_m, 0.0, 1.0)
        lift = np.where(el < el0, (el0 - el) * w, 0.0)
        idx = np.flatnonzero(lift > 1e-4)
        if not idx.size:
            continue
        horiz = d[idx].copy()
        horiz[:, 2] = 0.0
        axis = np.cross(horiz, [0.0, 0.0, 1.0])  # turning about it raises the segment
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
        Rfix = axis_angle_to_matrix(axis * lift[idx, None])
        Gi = G[idx]
        pose[idx, ti] = matrix_to_axis_angle(Gi.transpose(0, 2, 1) @ Rfix @ Gi @ Rt[idx])
        changed += idx.size
    params.body_pose = torch.as_tensor(pose, dtype=params.body_pose.dtype)
    return changed
