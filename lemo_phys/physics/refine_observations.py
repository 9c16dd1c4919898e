"""The recording's own evidence as data terms of the refinement: 2-D keypoints and depth.

:func:`recording_terms` reads a PROX-layout recording through the fit's reader
(:func:`lemo_phys.fit.observations.load_observations`: BODY_25 keypoints, person point clouds,
depth images, the colour camera and ``T_world_camera``), matches its frames to the motion's and
returns :class:`RecordingTerms`: the extra body vertices the terms need and a term function of
the form :data:`lemo_phys.physics.refine.ExtraTerms` (chunk ``BodyOutput``, ``start``, ``stop``).

==============  =========================================================================  =======
term            definition (means over frames with evidence)                               scale
==============  =========================================================================  =======
``reproject``   BODY_25 points of the body (the fit's sources, :func:`body25_sources`)      5 px
                projected by the fit's colour camera (:class:`CameraProjector`), robust
                squared pixel distance to the detections (:func:`energies.keypoint_energy`,
                Geman-McClure 100 px), weighted by ``(w c)^2`` and divided by its sum: a
                confidence-weighted mean over keypoints
``depth``       the fit's E_D (:func:`energies.depth_energy`): both-direction robust          2 cm
                distance between the person point cloud and the body surface sample the
                camera sees; visibility (facing the camera, not hidden in the depth image)
                is computed once at the input motion
==============  =========================================================================  =======

Frames: ``T_world_camera`` maps colour-camera points (OpenCV axes) to the world (z up, metres).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from lemo_phys.errors import ConfigError, InputFileError
from lemo_phys.fit import energies as E
from lemo_phys.fit.body_points import BODY25_WEIGHTS, CameraProjector, depth_hidden, normal_stencil, stencil_vertices_normals
from lemo_phys.fit.observations import ObservationConfig, Observations, load_observations
from lemo_phys.io.body25 import body25_sources
from lemo_phys.io.keypoints import BODY25_NAMES
from lemo_phys.io.motion import motion_params

if TYPE_CHECKING:
    from lemo_phys.body.model import BodyModel, BodyOutput
    from lemo_phys.io.amass import AmassMotion

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ObservationTermsConfig:
    """Weights and scales of the recording's terms (module table).

    Attributes:
        w_reproject: weight of ``reproject`` (dimensionless; 0: off).
        reproject_scale_px: its scale, pixels.
        reproject_rho_px: Geman-McClure scale of the pixel residual (PROX: 100 px).
        w_depth: weight of ``depth`` (0: off; also off without depth images).
        depth_scale_m: its scale, m.
        depth_stride: every n-th body vertex is the surface sample of ``depth``.
        max_points: person point-cloud points per frame (the fit's reader subsamples, seeded).
    """

    w_reproject: float = 1.0
    reproject_scale_px: float = 5.0
    reproject_rho_px: float = 100.0
    w_depth: float = 0.0
    depth_scale_m: float = 0.02
    depth_stride: int = 12
    max_points: int = 250

    def __post_init__(self) -> None:
        for name in ("w_reproject", "reproject_scale_px", "reproject_rho_px", "w_depth", "depth_scale_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"ObservationTermsConfig.{name} must be a finite number >= 0, got {v!r}")
        for name in ("reproject_scale_px", "reproject_rho_px", "depth_scale_m"):
            if getattr(self, name) == 0:
                raise ConfigError(f"ObservationTermsConfig.{name} must be > 0")
        for name in ("depth_stride", "max_points"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ConfigError(f"ObservationTermsConfig.{name} must be an integer >= 1, got {getattr(self, name)!r}")


def default_config() -> ObservationTermsConfig:
    """The defaults (``docs/physics_refine.md``)."""
    return ObservationTermsConfig()


def reprojection_energy(p_world: torch.Tensor, observed: torch.Tensor, weights: torch.Tensor, projector: CameraProjector, rho_px: float = 100.0) -> torch.Tensor:
    """``(T,)`` confidence-weighted mean robust squared pixel error of the keypoints.

    Args:
        p_world: ``(T, K, 3)`` body keypoints, world metres.
        observed: ``(T, K, 3)`` detections: pixels (u, v) and confidence.
        weights: ``(K,)`` per-keypoint weights.
        projector: the colour camera.
        rho_px: Geman-McClure scale, pixels.

    Returns:
        ``sum_k (w c)^2 gmof(|r|^2) / sum_k (w c)^2`` per frame, pixels^2 (0 where no keypoint has
        confidence).
    """
    uv = projector.project(p_world)
    num = E.keypoint_energy(uv, observed, weights, rho=rho_px)
    den = ((observed[..., 2] * weights) ** 2).sum(-1)
    return num / den.clamp_min(1e-9)


def match_frames(motion: AmassMotion, obs: Observations) -> np.ndarray:
    """``(T,)`` recording frame of each motion frame: by the motion's ``frame_names`` when it
    stores them, else one to one (the counts must agree). :class:`InputFileError` otherwise."""
    names = (motion.extras or {}).get("frame_names")
    where = f"{obs.rec_dir}"
    if names is None:
        if obs.num_frames != motion.n_frames:
            raise InputFileError(f"{where}: the recording has {obs.num_frames} frames, the motion {motion.n_frames} "
                                 "(and the motion stores no frame_names to match them by)")  # fmt: skip
        return np.arange(motion.n_frames)
    names = [str(n) for n in np.asarray(names).reshape(-1)]
    if len(names) != motion.n_frames:
        raise InputFileError(f"{motion.source or 'motion'}: {len(names)} frame_names for {motion.n_frames} frames")
    index = {n: i for i, n in enumerate(obs.frame_names)}
    missing = [n for n in names if n not in index]
    if missing:
        raise InputFileError(f"{where}: {len(missing)} of the motion's {motion.n_frames} frames are not in the recording "
                             f"(first: {missing[0]!r}); is it the recording the motion was fitted to?")  # fmt: skip
    return np.array([index[n] for n in names], dtype=np.int64)


@dataclass
class RecordingTerms:
    """The recording's data terms for :func:`lemo_phys.physics.refine.refine_motion`.

    Attributes:
        vertex_ids: ``(K,)`` body vertex ids the terms read, to be appended (last) to the
            refinement's evaluated vertices (``refine_motion(extra_vertex_ids=...)``).
        frames: ``(T,)`` recording frame of each motion frame.
        info: JSON-ready description (recording, frames, which terms, weights).
    """

    vertex_ids: np.ndarray
    frames: np.ndarray
    info: dict[str, Any]
    _observed: torch.Tensor  # (T, 25, 3) detections at the motion's frames
    _weights: torch.Tensor  # (25,)
    _projector: CameraProjector
    _is_joint: np.ndarray
    _joint_index: np.ndarray
    _n_kp_vertices: int
    _config: ObservationTermsConfig
    _points: torch.Tensor | None = None  # (T, N, 3) world point clouds
    _points_valid: torch.Tensor | None = None  # (T, N)
    _visible: torch.Tensor | None = None  # (T, S) surface sample visible at the input

    def body25(self, out: BodyOutput) -> torch.Tensor:
        """``(T, 25, 3)`` BODY_25 points of a chunk's forward pass (vertices: the extra ids last)."""
        first = out.vertices.shape[1] - len(self.vertex_ids)
        kv = out.vertices[:, first : first + self._n_kp_vertices]
        kp = out.joints.new_empty((out.joints.shape[0], 25, 3))
        kp[:, self._is_joint] = out.joints[:, self._joint_index[self._is_joint]]
        kp[:, ~self._is_joint] = kv
        return kp

    def __call__(self, out: BodyOutput, start: int, stop: int) -> dict[str, tuple[float, torch.Tensor]]:
        """The terms on motion frames ``start:stop`` (``{name: (weight, value)}``)."""
        cfg = self._config
        t: dict[str, tuple[float, torch.Tensor]] = {}
        if cfg.w_reproject > 0:
            obs = self._observed[start:stop].to(out.joints.dtype)
            e = reprojection_energy(self.body25(out), obs, self._weights.to(out.joints.dtype), self._projector, cfg.reproject_rho_px)
            has = (obs[..., 2] > 0).any(-1).to(e.dtype)
            t["reproject"] = (cfg.w_reproject, (e * has).sum() / has.sum().clamp_min(1.0) / cfg.reproject_scale_px**2)
        if cfg.w_depth > 0 and self._points is not None:
            K = len(self.vertex_ids)
            surf = out.vertices[:, out.vertices.shape[1] - K + self._n_kp_vertices :]
            pv = self._points_valid[start:stop]
            e = E.depth_energy(surf, self._visible[start:stop], self._points[start:stop].to(surf.dtype), pv)
            has = pv.any(-1).to(e.dtype)
            t["depth"] = (cfg.w_depth, (e * has).sum() / has.sum().clamp_min(1.0) / cfg.depth_scale_m**2)
        return t


def recording_terms(rec_dir: str | Path, motion: AmassMotion, body: BodyModel, config: ObservationTermsConfig | None = None) -> RecordingTerms:
    """The recording's keypoint (and depth) terms for refining ``motion`` (module doc).

    Args:
        rec_dir: the PROX-layout recording folder ``<root>/recordings/<name>`` (keypoints,
            calibration, ``cam2world``; depth images and masks for ``depth``).
        motion: the motion to refine (fitted to this recording: its ``frame_names`` select the
            recording's frames).
        body: its body model.
        config: weights and scales (None: :func:`default_config`).

    Raises:
        InputFileError: not a recording, a missing camera or calibration, frames that do not match.
    """
    cfg = config if config is not None else default_config()
    fitted_to = (motion.extras or {}).get("recording")
    rec_name = Path(rec_dir).name
    if fitted_to is not None and Path(str(fitted_to)).name not in (rec_name, ""):
        raise InputFileError(f"{rec_dir}: the motion was fitted to recording {Path(str(fitted_to)).name!r}, not {rec_name!r}")
    use_depth = cfg.w_depth > 0
    obs = load_observations(rec_dir, ObservationConfig(max_points=cfg.max_points, use_depth=use_depth), stream=not use_depth)
    frames = match_frames(motion, obs)
    if abs(float(obs.fps) - float(motion.fps)) > 1e-3 * float(motion.fps):
        raise InputFileError(f"{rec_dir}: the recording runs at {obs.fps:g} fps, the motion at {motion.fps:g} fps")
    is_joint, joint_index, vertex_id = body25_sources(body)
    kp_ids = np.asarray(vertex_id[~is_joint], dtype=np.int64)
    observed = torch.as_tensor(obs.keypoints[frames], dtype=torch.float32)
    observed[torch.as_tensor(~obs.valid[frames]), :, 2] = 0.0  # flagged frames: no evidence
    weights = torch.tensor([BODY25_WEIGHTS.get(n, 1.0) for n in BODY25_NAMES], dtype=torch.float32)
    projector = CameraProjector(obs.calibration.color, obs.T_world_camera)
    ids = kp_ids
    points = points_valid = visible = None
    depth_used = use_depth and obs.has_depth
    if use_depth and not obs.has_depth:
        log.warning("%s: no depth point clouds (no person masks); the refinement's depth term is off", rec_dir)
    if depth_used:
        surf_ids = np.arange(0, body.num_vertices, cfg.depth_stride, dtype=np.int64)
        params = motion_params(motion, body)
        verts, normals = stencil_vertices_normals(body, params, normal_stencil(body.faces, surf_ids))
        to_cam = projector.p_camera_in_world.numpy()[None, None] - verts
        facing = (normals * to_cam).sum(-1) > 0
        depth_img = np.stack([np.asarray(obs.depth[int(i)]) for i in frames])
        hidden, measured = depth_hidden(verts, depth_img, obs.calibration, obs.T_world_camera)
        visible = torch.as_tensor(facing & measured & ~hidden)
        pw = obs.points_in_world()[frames]
        points = torch.as_tensor(pw, dtype=torch.float32)
        points_valid = torch.as_tensor(obs.points_valid[frames] & obs.valid[frames][:, None])
        ids = np.concatenate([kp_ids, surf_ids])
    info = {
        "recording": str(obs.rec_dir),
        "frames": [int(frames[0]), int(frames[-1])],
        "keypoints_source": obs.keypoints_source,
        "terms": (["reproject"] if cfg.w_reproject > 0 else []) + (["depth"] if depth_used else []),
        "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
    }
    return RecordingTerms(
        vertex_ids=ids, frames=frames, info=info, _observed=observed, _weights=weights, _projector=projector,
        _is_joint=is_joint, _joint_index=joint_index, _n_kp_vertices=len(kp_ids), _config=cfg,
        _points=points, _points_valid=points_valid, _visible=visible,
    )  # fmt: skip
