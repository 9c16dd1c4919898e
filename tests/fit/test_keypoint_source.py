"""Keypoint sources: BlazePose keypoints (from ``prepare``) are fitted to BlazePose's own body
points, OpenPose keypoints to the OpenPose ones."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.fit.body_points import body25_points, make_fit_points
from lemo_phys.io.body25 import (
    KEYPOINTS_SOURCE_FILE,
    body25_regressor,
    body25_sources,
    read_keypoints_source,
    write_keypoints_source,
)
from lemo_phys.io.keypoints import BODY25_NAMES


def test_marker_round_trip_and_errors(tmp_path):
    assert read_keypoints_source(tmp_path) == "openpose"  # no marker: OpenPose (the synthetic recordings)
    write_keypoints_source(tmp_path, "blazepose", "MediaPipe BlazePose")
    assert read_keypoints_source(tmp_path) == "blazepose"
    (tmp_path / KEYPOINTS_SOURCE_FILE).write_text(json.dumps({"source": "alphapose"}))
    with pytest.raises(InputFileError, match="unknown keypoint source"):
        read_keypoints_source(tmp_path)
    (tmp_path / KEYPOINTS_SOURCE_FILE).write_text("{not json")
    with pytest.raises(InputFileError, match="unreadable"):
        read_keypoints_source(tmp_path)
    with pytest.raises(OptionError):
        body25_regressor(None, "alphapose")


def test_blazepose_regressor_is_convex_and_off_the_openpose_points(anny_model):
    blends = body25_regressor(anny_model, "blazepose")
    assert body25_regressor(anny_model, "openpose") == {}
    assert set(blends) == set(BODY25_NAMES) - {"LSmallToe", "RSmallToe"}
    for name, (ids, w) in blends.items():
        assert (w >= 0).all() and w.sum() == pytest.approx(1.0), name
        assert ids.min() >= 0 and ids.max() < anny_model.num_vertices
    with torch.no_grad():
        out = anny_model(anny_model.empty_params(1))
    V = out.vertices[0].double().numpy()
    is_joint, joint_index, vertex_id = body25_sources(anny_model)

    def openpose_point(name):
        k = BODY25_NAMES.index(name)
        return out.joints[0, joint_index[k]].double().numpy() if is_joint[k] else V[vertex_id[k]]

    point = {n: w @ V[ids] for n, (ids, w) in blends.items()}
    np.testing.assert_allclose(point["MidHip"], (point["LHip"] + point["RHip"]) / 2, atol=1e-9)
    # BlazePose's shoulders and ears are centimetres from OpenPose's (docs/prepare.md), its wrists close
    for name in ("LShoulder", "RShoulder", "LEar", "REar"):
        assert 0.03 < np.linalg.norm(point[name] - openpose_point(name)) < 0.12, name
    for name in ("LWrist", "RWrist"):
        assert np.linalg.norm(point[name] - openpose_point(name)) < 0.04, name
    # on the body's side: the left shoulder's point at +x (Anny's rest pose faces -y, left at +x)
    assert point["LShoulder"][0] > 0.1 and point["RShoulder"][0] < -0.1


def test_fit_points_evaluate_the_blend(anny_model):
    op = make_fit_points(anny_model)
    bp = make_fit_points(anny_model, keypoints_source="blazepose")
    assert len(op.regressed) == 0
    params = anny_model.empty_params(2)
    params.body_pose[1, :6] = 0.3  # a second, bent pose
    with torch.no_grad():
        full = anny_model(params).vertices.double()
        kp_bp = body25_points(anny_model(params, vertex_ids=bp.ids), bp).double()
        kp_op = body25_points(anny_model(params, vertex_ids=op.ids), op).double()
        kp_op_in_bp = body25_points(anny_model(params, vertex_ids=bp.ids), op_like(op, bp)).double()
    for name, (ids, w) in body25_regressor(anny_model, "blazepose").items():
        k = BODY25_NAMES.index(name)
        expected = torch.einsum("tkd,k->td", full[:, torch.as_tensor(ids)], torch.as_tensor(w))
        torch.testing.assert_close(kp_bp[:, k], expected, atol=1e-5, rtol=0)
    small = [BODY25_NAMES.index(n) for n in ("LSmallToe", "RSmallToe")]
    torch.testing.assert_close(kp_bp[:, small], kp_op[:, small], atol=1e-5, rtol=0)  # no BlazePose point: OpenPose's
    torch.testing.assert_close(kp_op_in_bp, kp_op, atol=1e-5, rtol=0)


def op_like(op, bp):
    """``bp``'s vertex subset read with ``op``'s keypoint definitions (no blends)."""
    from dataclasses import replace

    pos = {int(i): p for p, i in enumerate(bp.ids.tolist())}
    keypoint = torch.as_tensor([pos[int(op.ids[i])] for i in op.keypoint.tolist()])
    return replace(bp, keypoint=keypoint, regressed=op.regressed, regressor_cols=op.regressor_cols, regressor_weights=op.regressor_weights)


def test_observations_read_the_marker(tiny_rec):
    from lemo_phys.fit.observations import load_observations
    from lemo_phys.fit.pipeline import observation_digest

    obs = load_observations(tiny_rec)
    assert obs.keypoints_source == "openpose" and obs.slice(0, 4).keypoints_source == "openpose"
    digest = observation_digest(obs)
    write_keypoints_source(tiny_rec, "blazepose")
    try:
        obs = load_observations(tiny_rec)
        assert obs.keypoints_source == "blazepose" and obs.take(np.arange(3)).keypoints_source == "blazepose"
        assert observation_digest(obs) != digest  # a fit of the other source is not resumed
    finally:
        (tiny_rec / KEYPOINTS_SOURCE_FILE).unlink()
