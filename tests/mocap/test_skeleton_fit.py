"""Fitting the body to joint trajectories (used by mocap ingestion)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lemo_phys.body import CANONICAL_JOINTS, BodyParams
from lemo_phys.mocap.skeleton_fit import SkeletonFitConfig, fit_body_to_joints

FAST = SkeletonFitConfig(shape_frames=16)


def _motion(model, T: int = 24) -> tuple[BodyParams, np.ndarray]:
    t = torch.linspace(0, 2 * np.pi, T)
    bp = torch.zeros(T, 21, 3)
    names = model.joint_names
    bp[:, names.index("left_hip"), 0] = 0.5 * torch.sin(t)
    bp[:, names.index("right_hip"), 0] = -0.5 * torch.sin(t)
    bp[:, names.index("left_knee"), 0] = 0.6 * (1 + torch.sin(t)) / 2
    bp[:, names.index("right_elbow"), 2] = -0.8
    go = torch.zeros(T, 3)
    go[:, 2] = 0.9 * t  # turns past pi: axis-angle wraps, the fit must not care
    tr = torch.stack([0.3 * t, 0.1 * t, torch.full_like(t, 0.95)], 1)
    p = BodyParams(go, tr, bp, torch.tensor([[0.3, 0.6, 0.5, 0.4, 0.7, 0.5]]))
    with torch.no_grad():
        joints = model(p, return_vertices=False).joints.numpy()
    return p, joints


def test_recovers_known_motion(anny_model) -> None:
    _, joints = _motion(anny_model)
    result = fit_body_to_joints(anny_model, joints, CANONICAL_JOINTS, config=FAST)
    assert result.accepted, result.reason
    assert result.mean_error_m < 0.015 and result.max_error_m < 0.06
    assert np.allclose(result.offsets_m, 0.0)  # weight-1 joints get no offset


def test_loose_joints_get_offsets(anny_model) -> None:
    """A target joint displaced by a constant offset on its part is absorbed when loose."""
    p, joints = _motion(anny_model)
    k = CANONICAL_JOINTS.index("neck")
    with torch.no_grad():
        R = anny_model(p, return_vertices=False).joint_rotations[:, k].numpy()
    shifted = joints.copy()
    shifted[:, k] += R @ np.array([0.0, 0.0, 0.08])
    weights = np.ones(22)
    weights[k] = 0.5
    result = fit_body_to_joints(anny_model, shifted, CANONICAL_JOINTS, weights, config=FAST)
    assert result.errors_m[:, k].mean() < 0.02
    assert abs(result.offsets_m[k, 2] - 0.08) < 0.03


def test_rejects_unfittable_targets(anny_model) -> None:
    _, joints = _motion(anny_model, T=6)
    joints = joints.copy()
    joints[:, CANONICAL_JOINTS.index("left_wrist")] += np.array([0.0, 0.0, 0.6])  # arm 60 cm too long
    result = fit_body_to_joints(anny_model, joints, CANONICAL_JOINTS, config=FAST)
    assert not result.accepted and "joint error" in result.reason


@pytest.mark.parametrize(
    "targets, names, message",
    [
        (np.zeros((0, 22, 3)), CANONICAL_JOINTS, "shape"),
        (np.full((3, 22, 3), np.nan), CANONICAL_JOINTS, "NaN"),
        (np.zeros((3, 2, 3)), ("pelvis", "tail"), "unknown canonical"),
        (np.zeros((3, 2, 3)), ("pelvis",), "joint names"),
    ],
)
def test_bad_targets(anny_model, targets, names, message) -> None:
    with pytest.raises(ValueError, match=message):
        fit_body_to_joints(anny_model, targets, names, config=FAST)
