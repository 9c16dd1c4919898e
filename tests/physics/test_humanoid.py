"""Tests for the MJCF humanoid (lemo_phys.physics.humanoid) and the qpos mapping (qpos.py).

Positions in metres, world z-up; quaternions wxyz.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from lemo_phys.body.markers import SSM2_81
from lemo_phys.body.model import CANONICAL_JOINTS, BodyParams
from lemo_phys.errors import ConfigError, InputError
from lemo_phys.physics.humanoid import HumanoidConfig, build_humanoid, joint_limit_violations, load_joint_limits
from lemo_phys.physics.qpos import motion_to_qpos, params_to_qpos, qpos_to_motion, qpos_to_params



@pytest.fixture(scope="module")
def humanoids(anny_model):
    betas = np.array([0.4, 0.6, 0.5, 0.55, 0.6, 0.45])
    return {
        (g, j): build_humanoid(anny_model, betas, HumanoidConfig(geometry=g, joints=j))
        for g, j in [("primitives", "ball"), ("primitives", "hinge3"), ("hulls", "ball")]
    }


def _random_params(model, betas: np.ndarray, T: int = 6, seed: int = 0) -> BodyParams:
    g = torch.Generator().manual_seed(seed)
    return BodyParams(
        global_orient=torch.randn(T, 3, generator=g) * 0.8,
        transl=torch.randn(T, 3, generator=g) * 0.5,
        body_pose=torch.randn(T, model.num_joints, 3, generator=g) * 0.4,
        betas=torch.as_tensor(betas[None], dtype=torch.float32),
    )


def _body_positions(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    data = mujoco.MjData(model)
    ids = [model.body(n).id for n in CANONICAL_JOINTS]
    out = np.empty((len(qpos), len(ids), 3))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[t] = data.xpos[ids]
    return out


def test_mass_is_realistic_and_follows_density(anny_model, humanoids):
    import trimesh

    for hum in humanoids.values():
        assert 40.0 < hum.mass < 100.0, hum.mass
        assert hum.part_masses.min() > 0.05
        assert np.isclose(hum.mass, hum.compile().body_subtreemass[1])
    # mass = density x the body mesh's volume
    params = anny_model.empty_params(1)
    params.betas = torch.as_tensor(humanoids["primitives", "ball"].betas[None], dtype=torch.float32)
    verts = anny_model(params).vertices[0].numpy()
    volume = trimesh.Trimesh(verts, anny_model.faces, process=True).volume
    assert humanoids["primitives", "ball"].mass == pytest.approx(1000.0 * volume, rel=1e-3)
    heavy = build_humanoid(anny_model, humanoids["primitives", "ball"].betas, HumanoidConfig(density=1100.0))
    assert heavy.mass == pytest.approx(1.1 * humanoids["primitives", "ball"].mass, rel=1e-6)


def test_structure_names_and_sites(anny_model, humanoids):
    hum = humanoids["primitives", "ball"]
    model = hum.compile()
    assert hum.part_names == CANONICAL_JOINTS
    assert model.joint("root").type == mujoco.mjtJoint.mjJNT_FREE
    assert hum.nq == 7 + 4 * 21 and humanoids["primitives", "hinge3"].nq == 7 + 3 * 21
    for g in range(model.ngeom):
        assert model.geom(g).name.startswith("body/")
        assert model.geom_contype[g] and model.geom_conaffinity[g]
    sites = [model.site(s).name for s in range(model.nsite)]
    assert sum(s.startswith("marker/") for s in sites) == len(SSM2_81)
    assert {"contact/l_heel", "contact/r_heel", "contact/l_toe", "contact/r_toe"} <= set(sites)
    # marker sites sit on the body model's markers in a posed frame
    params = _random_params(anny_model, hum.betas, T=2)
    q = params_to_qpos(hum, params.global_orient.numpy(), params.transl.numpy(), params.body_pose.numpy())
    data = mujoco.MjData(model)
    data.qpos[:] = q[0]
    mujoco.mj_kinematics(model, data)
    ids = [model.site(f"marker/{m}").id for m in SSM2_81]
    with torch.no_grad():
        markers = anny_model(params, return_vertices=False, markers=SSM2_81).markers[0].numpy()
    err = np.linalg.norm(data.site_xpos[ids] - markers, axis=1)
    assert np.median(err) < 0.03  # rigid sites vs skinned vertices: close, not exact
    # rest pose: contact sites are the lowest points of the feet, heels behind toes (facing -y)
    data.qpos[:] = model.qpos0
    mujoco.mj_kinematics(model, data)
    heel, toe = data.site_xpos[model.site("contact/l_heel").id], data.site_xpos[model.site("contact/l_toe").id]
    assert heel[1] > toe[1] + 0.08
    with torch.no_grad():
        rest = anny_model(_rest(anny_model, hum.betas)).vertices[0].numpy()
    assert abs(heel[2] - rest[:, 2].min()) < 0.02


def _rest(model, betas):
    p = model.empty_params(1)
    p.betas = torch.as_tensor(betas[None], dtype=torch.float32)
    return p


@pytest.mark.parametrize("key", [("primitives", "ball"), ("primitives", "hinge3")])
def test_qpos_replay_is_exact_on_random_poses(anny_model, humanoids, key):
    hum = humanoids[key]
    params = _random_params(anny_model, hum.betas, T=8, seed=3)
    qpos = params_to_qpos(hum, params.global_orient.numpy(), params.transl.numpy(), params.body_pose.numpy())
    assert qpos.shape == (8, hum.nq)
    assert np.allclose(np.linalg.norm(qpos[:, 3:7], axis=1), 1.0)
    with torch.no_grad():
        joints = anny_model(params, return_vertices=False).joints.double().numpy()
    err = np.linalg.norm(_body_positions(hum.compile(), qpos) - joints, axis=-1)
    assert err.max() < 1e-3, err.max()
    # inverse mapping
    back = qpos_to_params(hum, qpos)
    with torch.no_grad():
        joints2 = anny_model(back, return_vertices=False).joints.double().numpy()
    assert np.abs(joints2 - joints).max() < 1e-4


def test_motion_roundtrip_and_mismatch(anny_model, humanoids):
    hum = humanoids["primitives", "ball"]
    params = _random_params(anny_model, hum.betas, T=4, seed=5)
    from lemo_phys.io.motion import body_motion

    motion = body_motion(anny_model, params, fps=30.0)
    qpos = motion_to_qpos(hum, motion, anny_model)
    again = qpos_to_motion(hum, qpos, 30.0, anny_model)
    assert np.abs(again.joints - motion.joints).max() < 1e-4
    assert again.fps == 30.0 and again.body_model == "anny"
    bare = qpos_to_motion(hum, qpos, 30.0)
    assert np.abs(bare.trans - motion.trans).max() < 1e-5
    other = build_humanoid(anny_model, np.full(6, 0.3))
    with pytest.raises(InputError, match="betas"):
        motion_to_qpos(other, motion)
    with pytest.raises(ValueError, match="qpos"):
        qpos_to_params(hum, np.zeros((3, 10)))


def test_replay_real_clip_below_one_millimetre(anny_model):
    # CMU 07_01 fitted as `lemo-phys ingest` does, from the repository's embedded clip (tests/real_motion.py)
    from tests.real_motion import demo_walk_motion

    motion = demo_walk_motion(anny_model)
    hum = build_humanoid(anny_model, motion.betas)
    qpos = motion_to_qpos(hum, motion, anny_model)
    err = np.linalg.norm(_body_positions(hum.compile(), qpos) - motion.joints, axis=-1)
    assert err.max() < 1e-3, err.max()


def test_rest_pose_has_no_self_contacts_but_other_poses_do(anny_model, humanoids):
    for hum in humanoids.values():
        model = hum.compile()
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        assert data.ncon == 0, [(model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact[: data.ncon]]
        assert ("left_hip", "right_hip") not in hum.excluded_pairs
    # cross the left thigh through the right one: non-adjacent parts must collide
    hum = humanoids["primitives", "ball"]
    pose = np.zeros((1, 21, 3))
    pose[0, hum.actuated_parts.index("left_hip")] = [0.0, 0.7, 0.0]  # swing the left leg towards -x
    qpos = params_to_qpos(hum, np.zeros((1, 3)), np.zeros((1, 3)), pose)
    model = hum.compile()
    data = mujoco.MjData(model)
    data.qpos[:] = qpos[0]
    mujoco.mj_forward(model, data)
    pairs = {tuple(sorted((model.body(model.geom_bodyid[c.geom1]).name, model.body(model.geom_bodyid[c.geom2]).name)))
             for c in data.contact[: data.ncon]}
    assert any("left" in a and "right" in b or "right" in a and "left" in b for a, b in pairs), pairs


def test_joint_limit_report(humanoids):
    table = load_joint_limits()
    assert set(table) == set(CANONICAL_JOINTS[1:])
    for key in [("primitives", "ball"), ("primitives", "hinge3")]:
        hum = humanoids[key]
        pose = np.zeros((3, 21, 3))
        k = hum.actuated_parts.index("left_knee")
        pose[1, k] = [np.radians(-50.0), 0.0, 0.0]  # hyperextended knee (limit -30 deg)
        pose[2, k] = [np.radians(90.0), 0.0, 0.0]  # normal flexion
        qpos = params_to_qpos(hum, np.zeros((3, 3)), np.zeros((3, 3)), pose)
        rep = joint_limit_violations(hum, qpos)
        assert rep.frames_violated.tolist() == [False, True, False]
        j = rep.joint_names.index("left_knee")
        assert rep.excess_deg[1, j, 0] == pytest.approx(20.0, abs=1e-6)
        assert rep.summary()["worst_joints"][0]["joint"] == "left_knee"
    # not clamped: MJCF joints are unlimited
    model = humanoids["primitives", "ball"].compile()
    assert not model.jnt_limited.any()


def test_bad_inputs(anny_model):
    with pytest.raises(InputError, match="betas"):
        build_humanoid(anny_model, np.zeros(4))
    with pytest.raises(ConfigError, match="geometry"):
        HumanoidConfig(geometry="spheres")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="density"):
        HumanoidConfig(density=0.0)
