"""Stage-1 initialisation: body root from torso keypoints lifted to 3D.

Per frame, the torso keypoints (neck, shoulders, mid-hip, hips) are lifted to the
colour-camera frame: their depth is the median depth of the person's point-cloud points
that project within ``radius_px`` of the keypoint, plus ``surface_offset_m`` (joints sit
behind the visible skin). Without depth the distance comes from similar triangles
(rest torso length over its pixel length, PROX's camera initialisation). A rigid
(Kabsch) fit of the rest-pose torso joints to those points gives the root rotation and
translation in the world frame. Frames without enough torso keypoints copy the nearest
frame that has them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from lemo_phys.body.model import CANONICAL_JOINTS, BodyModel, BodyParams
from lemo_phys.body.rotations import matrix_to_axis_angle
from lemo_phys.errors import FitError
from lemo_phys.fit.observations import Observations
from lemo_phys.io.camera import transform_points
from lemo_phys.io.keypoints import BODY25_NAMES

log = logging.getLogger(__name__)

TORSO_KEYPOINTS: dict[str, str] = {
    "Neck": "neck", "RShoulder": "right_shoulder", "LShoulder": "left_shoulder",
    "MidHip": "pelvis", "RHip": "right_hip", "LHip": "left_hip",
}  # fmt: skip


@dataclass(frozen=True)
class InitConfig:
    """Initialisation settings.

    Attributes:
        min_confidence: keypoints below this confidence are not used.
        radius_px: point-cloud points within this many pixels of a keypoint give its depth.
        surface_offset_m: added to the measured skin depth to reach the joint.
    """

    min_confidence: float = 0.3
    radius_px: float = 25.0
    surface_offset_m: float = 0.08


def kabsch(p_src: np.ndarray, p_dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``R (3, 3)`` and translation ``t (3,)`` minimising ``|R p_src + t - p_dst|``."""
    ms, md = p_src.mean(0), p_dst.mean(0)
    H = (p_src - ms).T @ (p_dst - md)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, md - R @ ms


def _lift(obs: Observations, uv: np.ndarray, conf: np.ndarray, rest: np.ndarray, cfg: InitConfig) -> np.ndarray:
    """``(T, K, 3)`` camera-frame torso points (NaN where unknown)."""
    T, K = uv.shape[:2]
    out = np.full((T, K, 3), np.nan)
    cam = obs.calibration.color
    xy = cam.pixels_to_normalized(uv.reshape(-1, 2)).reshape(T, K, 2)
    # similar-triangles distance: rest shoulder-to-hip length over its pixel length
    rest_len = np.linalg.norm(rest[0] - rest[3])
    for t in range(T):
        ok = conf[t] >= cfg.min_confidence
        if ok.sum() < 3:
            continue
        z = np.full(K, np.nan)
        pts = obs.points[t][obs.points_valid[t]]
        if len(pts) >= 10:
            puv = cam.project(pts)
            for k in np.flatnonzero(ok):
                near = np.linalg.norm(puv - uv[t, k], axis=1) < cfg.radius_px
                if near.sum() >= 3:
                    z[k] = np.median(pts[near, 2]) + cfg.surface_offset_m
            if np.isnan(z[ok]).all():
                z[ok] = np.median(pts[:, 2]) + cfg.surface_offset_m
            z[ok & np.isnan(z)] = np.nanmedian(z[ok])
        else:
            if ok[0] and ok[3]:
                pix = np.linalg.norm(uv[t, 0] - uv[t, 3])
            else:
                pix = np.nan
            if not np.isfinite(pix) or pix < 5:
                continue
            z[ok] = cam.fx * rest_len / pix
        out[t, ok] = np.column_stack([xy[t, ok] * z[ok, None], z[ok]])
    return out


def initialise_root(model: BodyModel, obs: Observations, betas: torch.Tensor, cfg: InitConfig = InitConfig()) -> BodyParams:
    """Rest-pose body parameters ``(T frames)`` with root rotation/translation fitted to the torso.

    Raises:
        FitError: no frame of the recording shows enough of the torso.
    """
    T = obs.num_frames
    names = list(TORSO_KEYPOINTS)
    kp_idx = [BODY25_NAMES.index(n) for n in names]
    j_idx = [CANONICAL_JOINTS.index(TORSO_KEYPOINTS[n]) for n in names]
    params = BodyParams.zeros(T, model.num_joints, betas.reshape(1, -1))
    with torch.no_grad():
        rest_out = model(params.slice(0, 1), return_vertices=False)
    rest = rest_out.joints[0, j_idx].double().numpy()
    uv = obs.keypoints[:, kp_idx, :2]
    conf = obs.keypoints[:, kp_idx, 2]
    p_cam = _lift(obs, uv, conf, rest, cfg)
    # rest-pose joints are relative to the model origin with zero translation
    R_all = np.full((T, 3, 3), np.nan)
    t_all = np.full((T, 3), np.nan)
    for t in range(T):
        ok = np.isfinite(p_cam[t]).all(1)
        if ok.sum() < 3:
            continue
        p_world = transform_points(obs.T_world_camera, p_cam[t, ok])
        R, tr = kabsch(rest[ok], p_world)
        R_all[t], t_all[t] = R, tr
    have = np.flatnonzero(np.isfinite(t_all).all(1))
    if len(have) == 0:
        raise FitError(f"{obs.name}: no frame shows at least 3 torso keypoints (neck, shoulders, hips) with confidence >= {cfg.min_confidence}; cannot initialise the body")
    nearest = have[np.abs(np.arange(T)[:, None] - have[None]).argmin(1)]
    R_all, t_all = R_all[nearest], t_all[nearest]
    # the model's root rotates about the pelvis joint: transl such that R p_rest + t is reached
    pelvis_rest = rest_out.joints[0, 0].double().numpy()
    go = matrix_to_axis_angle(torch.as_tensor(R_all))
    # joints = R (p - pelvis_rest) + pelvis_rest + transl  (SMPL convention)
    transl = t_all + np.einsum("tij,j->ti", R_all, pelvis_rest) - pelvis_rest
    params.global_orient = go.to(torch.float32)
    params.transl = torch.as_tensor(transl, dtype=torch.float32)
    log.info("%s: root initialised from the torso in %d of %d frames", obs.name, len(have), T)
    return params


def choose_start_poses(problem, params: BodyParams, candidates: np.ndarray | None, chunk: int = 4) -> tuple[torch.Tensor, np.ndarray]:
    """Per frame, the start body pose whose BODY_25 keypoints reproject best.

    Candidates are ``params.body_pose`` itself (the warm start, index 0) and each pose of
    ``candidates (K, 21, 3)`` (the shipped start-pose bank,
    :mod:`lemo_phys.priors.start_poses`), all with the frame's fitted root. The score is E_J
    (robust 2D reprojection with confidences) of each frame.

    Args:
        problem: the window's :class:`lemo_phys.fit.problem.FitProblem`.
        params: ``(T frames)`` parameters after the root-only phase.
        candidates: ``(K, 21, 3)`` axis-angle radians, or None (keeps the warm start).
        chunk: candidates posed per forward pass (bounded memory).

    Returns:
        ``(T, 21, 3)`` chosen body poses and ``(T,)`` chosen index (0 = warm start, k = bank pose k-1).
    """
    from lemo_phys.fit import energies as E
    from lemo_phys.fit.body_points import body25_points

    pose0 = params.body_pose.detach()
    T = pose0.shape[0]
    if candidates is None or len(candidates) == 0:
        return pose0.clone(), np.zeros(T, dtype=np.int64)
    cand = torch.as_tensor(np.asarray(candidates), dtype=pose0.dtype)
    poses = [pose0] + [c.expand_as(pose0) for c in cand]
    scores = []
    with torch.no_grad():
        for s in range(0, len(poses), chunk):
            group = poses[s : s + chunk]
            n = len(group)
            batch = BodyParams(
                params.global_orient.detach().repeat(n, 1), params.transl.detach().repeat(n, 1),
                torch.cat(group), params.betas.detach(),
            )  # fmt: skip
            uv = problem.projector.project(body25_points(problem.forward(batch), problem.points))
            kp = problem.keypoints.repeat(n, 1, 1)
            scores.append(E.keypoint_energy(uv, kp, problem.points.weights).reshape(n, T))
    best = torch.cat(scores).argmin(0)  # (T,)
    chosen = torch.stack(poses)[best, torch.arange(T)]
    return chosen.clone(), best.numpy()
