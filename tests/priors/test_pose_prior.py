"""Pose / bending / shape priors (lemo_phys.priors.pose_prior)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lemo_phys.errors import ConfigError, InputError, MissingModelFilesError
from lemo_phys.priors.pose_prior import (
    DEFAULT_POSE_PRIOR, FLEXION_JOINTS, BendingPriorConfig, GMMConfig, PosePrior, fit_gmm,
    flexion_axes_from_rest, save_pose_prior, shape_prior,
)

INGEST = Path("/tmp/ingest_all")


@pytest.fixture(scope="module")
def prior() -> PosePrior:
    return PosePrior.load()


def _heldout_poses(anny_model, n_clips: int = 4) -> np.ndarray:
    """Poses (N, 21, 3) of held-out (test-split) real motion.

    Always the embedded CMU 07_01 walk fitted as ``lemo-phys ingest`` does (tests/real_motion.py,
    no ../shared needed); plus up to ``n_clips`` test-split clips of a dev ingest folder when present.
    """
    from tests.real_motion import demo_walk_motion

    from lemo_phys.io.amass import read_amass

    parts = [demo_walk_motion(anny_model).poses]
    man = INGEST / "manifest.json"
    if man.is_file():
        clips = [c for c in json.loads(man.read_text())["clips"] if c["split"] == "test" and c["accepted"]][:n_clips]
        parts += [read_amass(INGEST / c["file"]).poses for c in clips]
    return np.concatenate(parts).reshape(-1, 21, 3)


def test_fit_gmm_recovers_two_clusters():
    rng = np.random.default_rng(0)
    a = rng.normal([0, 0], 0.1, size=(400, 2))
    b = rng.normal([3, 1], 0.3, size=(200, 2))
    g = fit_gmm(np.concatenate([a, b]), GMMConfig(n_components=2, seed=0))
    order = np.argsort(g.means[:, 0])
    np.testing.assert_allclose(g.means[order], [[0, 0], [3, 1]], atol=0.08)
    np.testing.assert_allclose(g.weights[order], [2 / 3, 1 / 3], atol=0.02)
    assert np.all(np.diff(g.history) > -1e-9)  # EM never decreases the likelihood
    L = g.precision_chol()
    np.testing.assert_allclose(L[0] @ L[0].T, np.linalg.inv(g.covariances[0]), rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError):
        fit_gmm(np.full((5, 2), np.nan), GMMConfig(n_components=2))


def test_energy_matches_numpy_gmm(tmp_path):
    rng = np.random.default_rng(1)
    x = rng.normal(0, 0.3, size=(600, 21, 3))
    x[:, 9:11] = 0.0  # toes constant, as in the ingested data
    modelled = np.array([j for j in range(21) if j not in (9, 10)])
    g = fit_gmm(x[:, modelled].reshape(600, -1), GMMConfig(n_components=3, seed=0, max_iter=30))
    names = [f"j{i}" for i in range(21)]
    names[17], names[18], names[4], names[5] = FLEXION_JOINTS
    ax = np.eye(3)[[0, 0, 0, 0]]
    prox = np.tile([0.0, 0.0, -1.0], (4, 1))
    path = save_pose_prior(tmp_path / "p.npz", g, names, modelled, 0.2, ax, {"x": 1}, prox, prox)
    p = PosePrior.load(path)
    assert p.info == {"x": 1}
    pose = torch.tensor(x[:10], dtype=torch.float64, requires_grad=True)
    e = p.energy(pose)
    assert e.shape == (10,) and torch.all(e >= -1e-6)
    e.sum().backward()
    assert torch.isfinite(pose.grad).all()
    # min-component energy + const = -max_k log(w_k N_k) up to one shared constant
    comp = g.component_log_prob(x[:10, modelled].reshape(10, -1))
    diff = e.detach().numpy() + comp.max(1)
    np.testing.assert_allclose(diff, diff[0], atol=2e-3)
    np.testing.assert_allclose(p.log_likelihood(x[:10]), g.log_likelihood(x[:10, modelled].reshape(10, -1)), atol=2e-3)
    # unmodelled joints cost 0.5 (theta / sigma)^2
    y = pose.detach().clone()
    y[:, 9, 0] += 0.2
    np.testing.assert_allclose((p.energy(y) - e.detach()).numpy(), 0.5, atol=1e-9)
    # float32 input works and keeps its dtype
    assert p.energy(pose.detach().float()).dtype == torch.float32


def test_shipped_prior_loads(prior):
    assert prior.num_joints == 21 and 4 <= prior.n_components <= 32 and prior.body_model == "anny"
    assert DEFAULT_POSE_PRIOR.stat().st_size < 1_000_000
    assert prior.info["splits"]["train"]["clips"] > 0
    assert set(prior.info["unmodelled_joints"]) <= {"left_foot", "right_foot"}
    e0 = prior.energy(torch.zeros(2, 21, 3))
    assert e0.shape == (2,) and torch.isfinite(e0).all()
    assert prior.energy(torch.zeros(3, 63)).shape == (3,)


def test_heldout_real_poses_beat_perturbed_and_random(prior, anny_model):
    poses = _heldout_poses(anny_model)
    rng = np.random.default_rng(0)
    real = torch.as_tensor(poses)
    pert = real + torch.as_tensor(rng.normal(0, 0.2, size=poses.shape))
    pert[:, prior.unmodelled] = 0.0
    rand = torch.as_tensor(rng.uniform(-np.pi / 2, np.pi / 2, size=poses.shape))
    rand[:, prior.unmodelled] = 0.0
    with torch.no_grad():
        e_real, e_pert, e_rand = prior.energy(real), prior.energy(pert), prior.energy(rand)
    assert (e_real < e_pert).float().mean() > 0.95
    assert e_real.median() < e_rand.min()
    assert np.mean(prior.log_likelihood(poses)) > np.mean(prior.log_likelihood(pert.numpy()))


def _rotation_about(axes: torch.Tensor, angle: float) -> torch.Tensor:
    return angle * axes


def test_bending_prior_signs(prior):
    # rotating each limb about its flexion axis by +x flexes it by exactly x more than at rest
    idx = prior.flexion_joints
    rest_bend = prior.flexion_angles(torch.zeros(1, 21, 3, dtype=torch.float64))[0]
    assert torch.all(rest_bend >= 0) and torch.all(rest_bend < 1.0)
    flexed = torch.zeros(1, 21, 3, dtype=torch.float64)
    flexed[0, idx] = _rotation_about(prior.flexion_axes, 0.8)
    np.testing.assert_allclose(prior.flexion_angles(flexed)[0].numpy(), (rest_bend + 0.8).numpy(), atol=1e-9)
    hyper = torch.zeros(1, 21, 3, dtype=torch.float64)
    hyper[0, idx] = _rotation_about(prior.flexion_axes, -1.0)
    assert torch.all(prior.flexion_angles(hyper) < 0)
    for form in ("exp", "hinge"):
        cfg = BendingPriorConfig(form=form)
        assert prior.bending_prior(flexed, cfg) < prior.bending_prior(hyper, cfg)
    assert prior.bending_prior(flexed, BendingPriorConfig("hinge")).item() == 0.0
    # twist about the distal segment does not change the bend angle
    twist = torch.zeros(1, 21, 3, dtype=torch.float64)
    twist[0, idx] = 0.7 * prior.flexion_distal
    np.testing.assert_allclose(prior.flexion_angles(twist).numpy(), rest_bend[None].numpy(), atol=1e-9)
    pose = flexed.clone().requires_grad_(True)
    prior.bending_prior(pose).sum().backward()
    assert torch.isfinite(pose.grad).all()
    with pytest.raises(ConfigError):
        prior.bending_prior(flexed, BendingPriorConfig("cubic"))


def test_bending_angle_matches_joint_geometry(prior, anny_model):
    """phi equals (to ~1 degree) the geometric angle between the posed segments (knees: hip-knee-ankle)."""
    from lemo_phys.body.model import CANONICAL_JOINTS as C

    poses = _heldout_poses(1)
    if poses is None:  # flexion of each limb plus small noise everywhere
        rng = np.random.default_rng(0)
        poses = rng.normal(0, 0.02, size=(200, 21, 3))
        poses[:, prior.flexion_joints.numpy()] += rng.uniform(0, 1.5, (200, 4, 1)) * prior.flexion_axes.numpy()
    pose = torch.as_tensor(poses[::10][:20], dtype=torch.float32)
    params = anny_model.empty_params(len(pose))
    params.body_pose = pose
    with torch.no_grad():
        j = anny_model(params, return_vertices=False).joints.double().numpy()
    phi = prior.flexion_angles(pose.double()).numpy()
    for k, (a, b, c) in enumerate([("left_shoulder", "left_elbow", "left_wrist"), ("right_shoulder", "right_elbow", "right_wrist"),
                                   ("left_hip", "left_knee", "left_ankle"), ("right_hip", "right_knee", "right_ankle")]):
        prox = j[:, C.index(b)] - j[:, C.index(a)]
        dist = j[:, C.index(c)] - j[:, C.index(b)]
        cos = (prox * dist).sum(-1) / np.linalg.norm(prox, axis=-1) / np.linalg.norm(dist, axis=-1)
        # not exact: Anny poses bones about its reference orientations, which differ from the
        # rest-pose segment geometry by about a degree
        np.testing.assert_allclose(np.abs(phi[:, k]), np.arccos(np.clip(cos, -1, 1)), atol=0.03)


def test_real_motion_is_rarely_hyperextended(prior, anny_model):
    poses = _heldout_poses(anny_model)
    phi = prior.flexion_angles(torch.as_tensor(poses)).numpy()
    assert np.all(np.median(phi, axis=0) > 0.05)
    assert np.all((phi < -0.05).mean(0) < 0.05)


def test_flexion_axes_from_rest_geometry():
    from lemo_phys.body.model import CANONICAL_JOINTS

    j = np.zeros((22, 3))
    pos = {"left_shoulder": (0.2, 0, 1.4), "left_elbow": (0.2, 0, 1.1), "left_wrist": (0.2, -0.1, 0.85),
           "right_shoulder": (-0.2, 0, 1.4), "right_elbow": (-0.2, 0, 1.1), "right_wrist": (-0.2, -0.1, 0.85),
           "left_hip": (0.1, 0, 0.9), "left_knee": (0.1, 0, 0.5), "left_ankle": (0.1, 0, 0.1),
           "right_hip": (-0.1, 0, 0.9), "right_knee": (-0.1, 0, 0.5), "right_ankle": (-0.1, 0, 0.1)}
    for n, p in pos.items():
        j[CANONICAL_JOINTS.index(n)] = p
    axes, prox, dist = flexion_axes_from_rest(j)
    # straight knee: shank (0,0,-1) x +y = +x; bent elbow (forearm forward, -y) -> -x
    np.testing.assert_allclose(axes[2], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(axes[0], [-1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(prox, axis=1), 1.0)
    np.testing.assert_allclose(dist[2], [0, 0, -1], atol=1e-9)


def test_shape_prior():
    b = torch.full((2, 6), 0.5, requires_grad=True)
    assert torch.allclose(shape_prior(b), torch.zeros(2))
    far = torch.tensor([[0.5, 0.5, 0.5, 0.5, 0.5, 1.0]])
    out = torch.tensor([[0.5, 0.5, 0.5, 0.5, 0.5, 1.2]])
    assert shape_prior(far).item() == pytest.approx(1.0)
    assert shape_prior(out).item() > 100 * 0.2**2
    assert shape_prior(torch.full((6,), 0.5)).shape == (1,)


def test_bad_inputs(prior, tmp_path):
    with pytest.raises(ValueError, match="body_pose"):
        prior.energy(torch.zeros(4, 22, 3))
    with pytest.raises(MissingModelFilesError, match="train-priors --model pose"):
        PosePrior.load(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    np.savez(bad, weights=np.ones(1))
    with pytest.raises(InputError, match="lacks"):
        PosePrior.load(bad)
    with pytest.raises(ValueError):
        shape_prior(torch.zeros(1, 2, 6))


def test_energy_gradient_descent_reaches_plausible_pose(prior):
    """Minimising the energy from a random pose ends at a component mean (each component of a
    max-mixture is a local minimum whose energy is its constant c_k - min c)."""
    rng = np.random.default_rng(3)
    x0 = rng.uniform(-0.8, 0.8, size=(4, 21, 3))
    x = torch.tensor(x0, requires_grad=True)
    opt = torch.optim.LBFGS([x], lr=1.0, max_iter=100, line_search_fn="strong_wolfe")
    e0 = prior.energy(x).detach()

    def closure():
        opt.zero_grad()
        e = prior.energy(x).sum()
        e.backward()
        return e

    opt.step(closure)
    e1 = prior.energy(x).detach()
    assert torch.all(e1 < 0.02 * e0)
    gap = (e1[:, None] - prior.consts[None]).abs().min(dim=1).values
    assert torch.all(gap < 0.1), (e1, prior.consts)
    # without the constants every component mean costs nothing
    means = torch.zeros(prior.n_components, 21, 3, dtype=torch.float64)
    means[:, prior.modelled] = prior.means.reshape(prior.n_components, -1, 3)
    np.testing.assert_allclose(prior.energy(means, constants=False).numpy(), 0.0, atol=1e-6)
    np.testing.assert_allclose(prior.energy(means).numpy(), prior.consts.numpy(), atol=1e-6)
