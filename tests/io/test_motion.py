"""Tests of the motion record's conversions (lemo_phys.io.motion, lemo_phys.physics.qpos) and
the chunked body-model evaluator (lemo_phys.body.model.pose_motion)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from lemo_phys.body.markers import SSM2_81
from lemo_phys.body.model import BodyParams, pose_chunks, pose_motion
from lemo_phys.body.rotations import axis_angle_to_matrix
from lemo_phys.errors import InputError
from lemo_phys.io.motion import body_motion, motion_params, motion_poses, params_motion, slice_motion
from lemo_phys.physics.humanoid import HumanoidConfig, build_humanoid
from lemo_phys.physics.qpos import motion_to_qpos, params_to_qpos, qpos_to_params

BETAS = np.array([0.4, 0.6, 0.5, 0.55, 0.6, 0.45])


def _params(model, T: int = 7, seed: int = 0, scale: float = 0.5) -> BodyParams:
    g = torch.Generator().manual_seed(seed)
    return BodyParams(
        torch.randn(T, 3, generator=g), torch.randn(T, 3, generator=g) * 0.5,
        torch.randn(T, model.num_joints, 3, generator=g) * scale, torch.as_tensor(BETAS[None], dtype=torch.float32),
    )  # fmt: skip


def test_motion_params_motion_round_trip_and_joint_order(anny_model):
    p = _params(anny_model)
    motion = params_motion(p, 30.0, "anny", anny_model.joint_names)
    back = motion_params(motion, anny_model)
    for f in ("global_orient", "transl", "body_pose", "betas"):
        assert torch.equal(getattr(back, f), getattr(p, f)), f
    # a file listing its joints in another order (plus an extra one) gives the same parameters
    order = list(reversed(anny_model.joint_names))
    poses = p.body_pose.double().numpy()[:, ::-1]
    poses = np.concatenate([poses, np.full((p.num_frames, 1, 3), 0.1)], axis=1)
    shuffled = dataclasses.replace(motion, poses=poses.reshape(p.num_frames, -1), joint_names=tuple(order) + ("extra",))
    assert torch.equal(motion_params(shuffled, anny_model).body_pose, p.body_pose)
    again = slice_motion(motion, 2, 5)
    assert torch.equal(motion_params(again, anny_model).body_pose, p.body_pose[2:5])


def test_motion_checks_name_the_file_and_key(anny_model):
    motion = dataclasses.replace(params_motion(_params(anny_model), 30.0, "anny", anny_model.joint_names), source="clip.npz")
    with pytest.raises(InputError, match=r"clip\.npz: key 'body_model' is 'smplx', expected 'anny'"):
        motion_params(dataclasses.replace(motion, body_model="smplx"), anny_model)
    with pytest.raises(InputError, match=r"clip\.npz: key 'betas' has 3 betas"):
        motion_params(dataclasses.replace(motion, betas=np.zeros(3)), anny_model)
    names = tuple(anny_model.joint_names[1:])
    short = dataclasses.replace(motion, joint_names=names, poses=motion.poses[:, 3:])
    with pytest.raises(InputError, match=rf"clip\.npz: key 'poses' has no rotation .*{anny_model.joint_names[0]}"):
        motion_params(short, anny_model)
    # the humanoid's conversion runs the same checks, plus its own betas
    hum = build_humanoid(anny_model, BETAS)
    with pytest.raises(InputError, match=r"clip\.npz: key 'body_model' .*rebuild the humanoid"):
        motion_to_qpos(hum, dataclasses.replace(motion, body_model="smplx"))
    with pytest.raises(InputError, match=r"clip\.npz: key 'poses' has no rotation"):
        motion_to_qpos(hum, short)
    with pytest.raises(InputError, match=r"clip\.npz: key 'betas' differs from the humanoid's"):
        motion_to_qpos(hum, dataclasses.replace(motion, betas=BETAS + 0.1))
    assert motion_poses(motion, "anny", tuple(anny_model.joint_names)).shape == (7, anny_model.num_joints, 3)


def test_pose_motion_chunks_change_rounding_only_and_float32_is_the_model_output(anny_model):
    p = _params(anny_model, T=9)
    with torch.no_grad():
        out = anny_model(p, markers=SSM2_81)
    ref = pose_motion(anny_model, p, all_vertices=True, markers=SSM2_81, chunk=9)
    for chunk in (1, 4):
        j, v, m = pose_motion(anny_model, p, all_vertices=True, markers=SSM2_81, chunk=chunk)
        assert j.dtype == np.float64
        for a, b in zip((j, v, m), ref):  # batch size changes float32 rounding only
            np.testing.assert_allclose(a, b, atol=1e-6)
    j32, v32, m32 = pose_motion(anny_model, p, all_vertices=True, markers=SSM2_81, chunk=9, dtype=np.float32)
    np.testing.assert_array_equal(j32, out.joints.numpy())
    np.testing.assert_array_equal(v32, out.vertices.numpy())
    np.testing.assert_array_equal(m32, out.markers.numpy())
    ids = np.array([5, 17, 400])
    j, v, m = pose_motion(anny_model, p, vertex_ids=ids)
    assert m is None and v.shape == (9, 3, 3)
    np.testing.assert_array_equal(v, ref[1][:, ids])
    starts = [s for s, *_ in pose_chunks(anny_model, p, chunk=4)]
    assert starts == [0, 4, 8]
    with pytest.raises(ValueError):
        pose_motion(anny_model, p, chunk=0)


def test_body_motion_record_matches_the_body_model(anny_model):
    p = _params(anny_model, T=5)
    motion = body_motion(anny_model, p, fps=30.0)
    with torch.no_grad():
        out = anny_model(p, return_vertices=False, markers=SSM2_81)
    assert motion.joints.dtype == np.float32 and motion.markers.dtype == np.float32
    np.testing.assert_array_equal(motion.joints, out.joints.numpy())
    np.testing.assert_array_equal(motion.markers, out.markers.numpy())
    assert motion.contacts.shape == (5, 4)


@pytest.mark.parametrize("joints", ["ball", "hinge3"])
def test_qpos_params_round_trip_incl_near_half_turns(anny_model, joints):
    hum = build_humanoid(anny_model, BETAS, HumanoidConfig(joints=joints))
    rng = np.random.default_rng(4)
    T, J = 12, len(hum.actuated_parts)
    axis = rng.normal(size=(T, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    root = axis * np.array([0.0, 1e-9, 1e-4, 0.5, 2.0, np.pi - 1e-3, np.pi - 1e-6, 3.0, 1.0, 0.2, 2.5, 1.5])[:, None]
    transl = rng.normal(size=(T, 3))
    pose = rng.normal(size=(T, J, 3)) * 0.4
    qpos = params_to_qpos(hum, root, transl, pose)
    back = qpos_to_params(hum, qpos, dtype=torch.float64)
    np.testing.assert_allclose(axis_angle_to_matrix(back.global_orient.numpy()), axis_angle_to_matrix(root), atol=1e-9)
    np.testing.assert_allclose(back.transl.numpy(), transl, atol=1e-12)
    np.testing.assert_allclose(back.body_pose.numpy(), pose, atol=1e-9)  # |pose| < pi: the vectors themselves
    np.testing.assert_allclose(params_to_qpos(hum, back.global_orient.numpy(), back.transl.numpy(), back.body_pose.numpy()), qpos, atol=1e-9)
