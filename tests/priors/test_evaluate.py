"""Evaluation helpers: foot skating, contact scores, body-to-marker fit, Table-3 windows."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lemo_phys.priors.evaluate import contact_scores, skating_ratio
from lemo_phys.priors.marker_fit import MarkerFitConfig, fit_body_to_markers


def test_skating_ratio() -> None:
    t = np.arange(30) / 30.0
    heels = np.zeros((30, 2, 3))
    assert skating_ratio(heels) == 0.0  # standing still on the floor
    heels[:, :, 0] = 0.5 * t[:, None]  # both heels sliding at 0.5 m/s on the floor
    assert skating_ratio(heels) == 1.0
    heels[:, 1, 2] = 0.3  # one heel lifted: not skating (LEMO: both heels)
    assert skating_ratio(heels) == 0.0


def test_contact_scores() -> None:
    truth = np.array([1, 1, 0, 0], bool)
    s = contact_scores(np.array([1, 0, 0, 1], bool), truth)
    assert s["acc"] == 0.5 and s["precision"] == 0.5 and s["recall"] == 0.5 and s["f1"] == pytest.approx(0.5)
    assert contact_scores(truth, truth)["f1"] == pytest.approx(1.0)


def test_marker_fit_recovers_pose(anny_model) -> None:
    from lemo_phys.body.markers import SSM2_67

    torch.manual_seed(0)
    p = anny_model.empty_params(6)
    pose = p.body_pose.clone()
    names = anny_model.joint_names
    pose[:, names.index("left_knee"), 0] = torch.linspace(0.0, 0.6, 6)
    pose[:, names.index("right_hip"), 0] = -0.3
    p.body_pose = pose
    p.transl = p.transl + torch.tensor([0.3, -0.2, 0.0])
    with torch.no_grad():
        out = anny_model(p, markers=SSM2_67)
    target = out.markers.numpy()
    fit = fit_body_to_markers(anny_model, target, SSM2_67, p.betas, config=MarkerFitConfig(iterations=80))
    with torch.no_grad():
        got = anny_model(fit, markers=SSM2_67)
    assert np.linalg.norm(got.markers.numpy() - target, axis=-1).mean() < 0.02
    assert np.linalg.norm(got.joints.numpy() - out.joints.numpy(), axis=-1).mean() < 0.03
    with pytest.raises(ValueError, match="NaN"):
        fit_body_to_markers(anny_model, np.full_like(target, np.nan), SSM2_67, p.betas)
    with pytest.raises(ValueError, match="contacts"):
        fit_body_to_markers(anny_model, target, SSM2_67, p.betas, contacts=np.zeros((2, 4), bool))
