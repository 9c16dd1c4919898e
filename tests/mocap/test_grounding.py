"""Grounding a clip on its stance phases: a tilted capture floor is levelled, slow drift
removed, the stance soles put on z = 0; clips without stance fall back to a percentile.
World z-up, metres."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from lemo_phys.errors import InputError
from lemo_phys.mocap.grounding import GroundingConfig, find_stance, fit_floor, foot_sole_points, ground_params
from lemo_phys.io.motion import motion_params
from lemo_phys.synth.motion import synthetic_walk


def _standing(anny_model, n: int):
    return motion_params(synthetic_walk(anny_model, n, speed_m_per_s=0.0, swing_rad=0.0), anny_model, dtype=torch.float64)


def _rotate_clip(anny_model, params, R: np.ndarray, shift: np.ndarray) -> None:
    """Rotate the whole clip by R about the origin, then shift it per frame (T, 3)."""
    rest = anny_model.empty_params(1)
    rest.betas = params.betas[:1].to(rest.betas.dtype)
    with torch.no_grad():
        j0 = anny_model(rest, return_vertices=False).joints[0, 0].double().numpy()
    tr = params.transl.double().numpy()
    params.transl = torch.as_tensor((tr + j0) @ R.T - j0 + shift, dtype=params.transl.dtype)
    root = (Rotation.from_matrix(R) * Rotation.from_rotvec(params.global_orient.double().numpy())).as_rotvec()
    params.global_orient = torch.as_tensor(root, dtype=params.global_orient.dtype)


def _stance_heights(anny_model, params, fps: float = 30.0) -> np.ndarray:
    left, right = foot_sole_points(anny_model, params)
    st = find_stance(left, right, fps)
    low = np.stack([left[..., 2].min(axis=1), right[..., 2].min(axis=1)], axis=1)
    return low[st]


def test_tilted_capture_floor_is_levelled(anny_model):
    """A body stepping along x on a floor tilted by 1.2 deg (still for 10 frames, 0.35 m in 3)."""
    T = 104
    p = _standing(anny_model, T)
    x = np.zeros(T)
    for k, t0 in enumerate(range(10, T, 13)):
        x[t0 : t0 + 3] = 0.35 * k + 0.35 * np.arange(1, 4) / 3
        x[t0 + 3 :] = 0.35 * (k + 1)
    p.transl[:, 0] += torch.as_tensor(x, dtype=p.transl.dtype)
    tilt = math.radians(1.2)
    _rotate_clip(anny_model, p, Rotation.from_rotvec([0.0, -tilt, 0.0]).as_matrix(), np.array([0.0, 0.0, 0.04]))
    before = _stance_heights(anny_model, p)
    assert np.ptp(before) > 0.04  # the stance feet rise along the walk: 2.7 m x tan(1.2 deg)
    res = ground_params(anny_model, p, 30.0)
    assert res.method == "stance" and res.tilt_deg == pytest.approx(1.2, abs=0.05)
    after = _stance_heights(anny_model, p)
    assert np.abs(after).max() < 0.004 and res.residual_p95_m < 0.004
    assert res.to_json()["tilt_deg"] == pytest.approx(res.tilt_deg)


def test_slow_drift_is_removed(anny_model):
    T = 240
    p = _standing(anny_model, T)
    drift = np.linspace(0.0, 0.03, T) + 0.02  # 3 cm over 8 s, 2 cm up
    p.transl[:, 2] += torch.as_tensor(drift, dtype=p.transl.dtype)
    res = ground_params(anny_model, p, 30.0)
    assert res.tilt_deg < 0.01  # a body standing in place spans no distance: no slope fitted
    assert res.to_json()["drift_range_m"] == pytest.approx(0.03, abs=0.004)
    assert np.abs(_stance_heights(anny_model, p)).max() < 0.004


def test_steady_clip_gets_no_drift(anny_model):
    p = _standing(anny_model, 120)
    p.transl[:, 2] += 0.05
    res = ground_params(anny_model, p, 30.0)
    assert res.to_json()["drift_range_m"] == 0.0 and res.offset_m == pytest.approx(0.05, abs=0.002)


def test_no_stance_falls_back_to_the_percentile(anny_model, caplog):
    """A body gliding at 2 m/s never has a still foot: the 5th-percentile floor, with a warning."""
    motion = synthetic_walk(anny_model, 40, speed_m_per_s=2.0, swing_rad=0.0)
    p = motion_params(motion, anny_model, dtype=torch.float64)
    p.transl[:, 2] += 0.1
    with caplog.at_level(logging.WARNING, logger="lemo_phys.mocap.grounding"):
        res = ground_params(anny_model, p, 30.0)
    assert res.method == "percentile" and "no stance phase" in caplog.text
    left, right = foot_sole_points(anny_model, p)
    low = np.minimum(left[..., 2].min(axis=1), right[..., 2].min(axis=1))
    assert np.percentile(low, 5) == pytest.approx(0.0, abs=1e-4)


def test_steep_slope_is_refused(anny_model):
    """Stance points on a 10 deg slope are not a tilted capture floor."""
    T, fps = 60, 30.0
    left = np.zeros((T, 4, 3))
    right = np.zeros((T, 4, 3))
    x = np.repeat(np.linspace(0.0, 3.0, 6), 10)  # six still stances 0.6 m apart
    for foot, y in ((left, 0.1), (right, -0.1)):
        foot[..., 0] = x[:, None] + np.linspace(0.0, 0.2, 4)
        foot[..., 1] = y
        foot[..., 2] = math.tan(math.radians(10.0)) * foot[..., 0]
    with pytest.raises(InputError, match="tilted 10.0 deg"):
        fit_floor(left, right, fps)


def test_config_validates():
    with pytest.raises(ValueError, match="stance_speed"):
        GroundingConfig(stance_speed_m_per_s=0.0)


def test_flatten_toes_lifts_toes_a_tipped_foot_pushes_into_the_floor(anny_model):
    """Heel raised (ankle plantar-flexed): the rigid toe tip dips below the floor; after
    flatten_toes it is back at the floor, with no other joint moved."""
    from lemo_phys.mocap.grounding import flatten_toes

    p = anny_model.empty_params(1).to(torch.float64)
    ai = list(anny_model.joint_names).index("left_ankle")
    lefts, _ = foot_sole_points(anny_model, p)
    tip0 = int(np.argmin(lefts[0, :, 1]))  # Anny faces -y: the most forward left sole point
    best = None
    for sign in (1.0, -1.0):  # whichever pitch sends the toes down
        q = anny_model.empty_params(1).to(torch.float64)
        q.body_pose[0, ai, 0] = sign * 0.5
        low = foot_sole_points(anny_model, q)[0][0, :, 2]
        if best is None or low[tip0] < best[1]:
            best = (q, low[tip0])
    q = best[0]
    left, _ = foot_sole_points(anny_model, q)
    q.transl[0, 2] -= float(left[0, :, 2].min()) + 0.01  # the lowest sole point 1 cm under the floor
    with torch.no_grad():
        j_before = anny_model(q, return_vertices=False).joints.double().numpy()
    before = foot_sole_points(anny_model, q)[0][0, :, 2].min()
    assert flatten_toes(anny_model, q) == 1
    with torch.no_grad():
        j_after = anny_model(q, return_vertices=False).joints.double().numpy()
    after = foot_sole_points(anny_model, q)[0][0, :, 2].min()
    assert before < -0.009 and after > before + 0.005
    assert np.abs(j_after - j_before).max() < 1e-9  # joint positions unchanged (the toe joint turns in place)
    # toes in the air are left alone
    q.transl[0, 2] += 0.2
    assert flatten_toes(anny_model, q) == 0
