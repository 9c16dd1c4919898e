"""Anny backend: agreement with Anny's own forward pass, subsets, gradients, conventions."""

from __future__ import annotations

import numpy as np
import pytest
import roma
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lemo_phys.body import CANONICAL_JOINTS, CANONICAL_PARENTS, BodyParams, load_body_model
from lemo_phys.body.segmentation import part_names, part_vertex_ids, vertex_parts
from lemo_phys.errors import InputError


def _random_params(model, T: int, seed: int, scale: float = 0.4) -> BodyParams:
    g = torch.Generator().manual_seed(seed)
    return BodyParams(
        torch.randn(T, 3, generator=g) * 0.8,
        torch.randn(T, 3, generator=g),
        torch.randn(T, model.num_joints, 3, generator=g) * scale,
        torch.rand(1, model.num_betas, generator=g),
    )


def _anny_reference(model, p: BodyParams) -> dict:
    """Anny's own full forward pass with the same parameters (local-ref deltas)."""
    T = p.num_frames
    delta = torch.eye(4).expand(T, len(model.bone_labels), 4, 4).clone()
    coeffs = model._blend_coeffs(p.betas)
    h_root = model.anny.get_rest_model(coeffs)["rest_bone_poses"][:, 0, :3, 3]
    delta[:, 0, :3, :3] = roma.rotvec_to_rotmat(p.global_orient)
    delta[:, 0, :3, 3] = p.transl + h_root
    R = roma.rotvec_to_rotmat(p.body_pose)
    for b, j in enumerate(model._bone_joint.tolist()):
        if j > 0:
            delta[:, b, :3, :3] = R[:, j - 1]
    return model.anny(pose_parameters=delta, phenotype_kwargs=p.betas)


def test_metadata(anny_model) -> None:
    assert anny_model.name == "anny"
    assert anny_model.num_joints == 21 and anny_model.joint_names == CANONICAL_JOINTS[1:]
    # the optimised joints have SMPL's kinematic tree
    assert anny_model.joint_parents == CANONICAL_PARENTS[1:]
    assert anny_model.beta_names == ("gender", "age", "muscle", "weight", "height", "proportions")
    assert anny_model.faces.shape[1] == 3 and anny_model.faces.max() < anny_model.num_vertices
    assert len(anny_model.marker_names) == 81


def test_matches_anny_forward(anny_model) -> None:
    p = _random_params(anny_model, 3, seed=1)
    out = anny_model(p)
    ref = _anny_reference(anny_model, p)
    assert torch.allclose(out.vertices, ref["vertices"].to(out.vertices.dtype), atol=1e-5)
    heads = torch.einsum("cb,tbd->tcd", anny_model._head_regressor, ref["bone_poses"][..., :3, 3].float())
    assert torch.allclose(out.joints, heads, atol=1e-5)


def test_transl_is_root_offset_and_rotation_about_root(anny_model) -> None:
    p = anny_model.empty_params(2)
    rest_root = anny_model(p, return_vertices=False).joints[0, 0]
    p.transl[1] = torch.tensor([1.0, -2.0, 0.5])
    p.global_orient[1] = torch.tensor([0.0, 0.0, np.pi / 2])
    out = anny_model(p)
    assert torch.allclose(out.joints[1, 0], rest_root + p.transl[1], atol=1e-5)
    # a 90 deg turn about z maps the rest offset (x, y) -> (-y, x) about the root
    off0 = out.vertices[0] - out.joints[0, 0]
    off1 = out.vertices[1] - out.joints[1, 0]
    assert torch.allclose(off1[:, 0], -off0[:, 1], atol=1e-4) and torch.allclose(off1[:, 1], off0[:, 0], atol=1e-4)


def test_rest_pose_conventions(anny_model) -> None:
    joints = anny_model(anny_model.empty_params(1), return_vertices=False).joints[0]
    j = dict(zip(CANONICAL_JOINTS, joints))
    assert j["head"][2] > j["neck"][2] > j["pelvis"][2] > j["left_knee"][2] > j["left_ankle"][2]  # z up
    assert j["left_hip"][0] > 0 > j["right_hip"][0]  # left at +x
    assert j["left_foot"][1] < j["left_ankle"][1]  # facing -y
    height = anny_model.rest_vertices(anny_model.default_betas())[0, :, 2]
    assert 1.5 < float(height.max() - height.min()) < 1.9  # metres


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 40))
def test_subset_equals_full(anny_model, seed: int, n: int) -> None:
    p = _random_params(anny_model, 2, seed)
    ids = torch.randint(0, anny_model.num_vertices, (n,), generator=torch.Generator().manual_seed(seed))
    full = anny_model(p).vertices
    sub = anny_model(p, vertex_ids=ids, markers=["LHEE", "C7"])
    assert torch.allclose(sub.vertices, full[:, ids], atol=1e-5)
    assert torch.allclose(sub.markers, full[:, anny_model.marker_vertex_ids(["LHEE", "C7"])], atol=1e-5)


def test_joints_only_and_markers(anny_model) -> None:
    p = _random_params(anny_model, 2, seed=3)
    out = anny_model(p, return_vertices=False)
    assert out.vertices is None and out.markers is None and out.joints.shape == (2, 22, 3)
    out = anny_model(p, return_vertices=False, markers=anny_model.marker_names)
    assert out.vertices is None and out.markers.shape == (2, 81, 3)


def test_gradients_reach_every_parameter(anny_model) -> None:
    p = _random_params(anny_model, 2, seed=4)
    for t in (p.global_orient, p.transl, p.body_pose, p.betas):
        t.requires_grad_(True)
    out = anny_model(p, vertex_ids=np.arange(0, anny_model.num_vertices, 97), markers=["LTOE"])
    (out.vertices.sum() + out.joints.sum() + out.markers.sum()).backward()
    for t in (p.global_orient, p.transl, p.body_pose, p.betas):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0


def test_joint_rotations_move_fixed_points(anny_model) -> None:
    """A point fixed to a part follows joint_rotations: check with a bent elbow."""
    p = anny_model.empty_params(2)
    p.body_pose[1, anny_model.joint_names.index("left_elbow")] = torch.tensor([0.0, 0.0, 1.2])
    out = anny_model(p, return_vertices=False)
    k = CANONICAL_JOINTS.index("left_wrist")
    e = CANONICAL_JOINTS.index("left_elbow")
    rest_vec = out.joints[0, k] - out.joints[0, e]
    posed_vec = out.joints[1, k] - out.joints[1, e]
    assert torch.allclose(out.joint_rotations[1, e] @ rest_vec, posed_vec, atol=1e-5)
    assert torch.allclose(out.joint_rotations[0], torch.eye(3).expand(22, 3, 3), atol=1e-5)


def test_bad_params_get_clear_errors(anny_model) -> None:
    p = anny_model.empty_params(2)
    with pytest.raises(ValueError, match="body_pose has shape"):
        anny_model(BodyParams(p.global_orient, p.transl, p.body_pose[:, :5], p.betas))
    bad = p.body_pose.clone()
    bad[1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite.*frame 1"):
        anny_model(BodyParams(p.global_orient, p.transl, bad, p.betas))
    with pytest.raises(ValueError, match="out of range"):
        anny_model(p, vertex_ids=[anny_model.num_vertices])
    with pytest.raises(InputError, match="unknown marker"):
        anny_model(p, markers=["NOPE"])
    with pytest.raises(InputError, match="unknown body model"):
        load_body_model("star")


def test_segmentation_covers_body(anny_model) -> None:
    parts = vertex_parts(anny_model)
    assert parts.shape == (anny_model.num_vertices,)
    names = part_names(anny_model)
    ids = part_vertex_ids(anny_model)
    assert sum(len(v) for v in ids.values()) == anny_model.num_vertices
    assert all(len(ids[n]) > 20 for n in names), {n: len(ids[n]) for n in names}
    rest = anny_model.rest_vertices(anny_model.default_betas())[0].numpy()
    assert rest[ids["left_knee"], 0].mean() > 0 > rest[ids["right_knee"], 0].mean()
    assert rest[ids["head"], 2].mean() > rest[ids["spine3"], 2].mean() > rest[ids["left_ankle"], 2].mean()


@pytest.mark.parametrize("betas_grad", [False, True])
def test_node_space_skinning_matches_bone_skinning(anny_model, betas_grad: bool) -> None:
    """The one-shape fast path (``_skin_nodes``: skinning grouped by the 30 driven nodes) gives the
    vertices and gradients of the per-bone reference (``_skin`` over every weighted bone)."""
    m = anny_model
    p = _random_params(m, 4, seed=11)
    ids = torch.arange(3, m.num_vertices, 41)
    leaves = (p.global_orient, p.transl, p.body_pose, p.betas)
    for t in leaves:
        t.requires_grad_(t is not p.betas or betas_grad)

    def reference() -> torch.Tensor:
        W = m._bone_weights[ids]
        used = torch.nonzero(W.sum(0) > 0).squeeze(1)
        _, T_bone, coeffs, _, _ = m.bone_transforms(p, used)
        return m._skin(T_bone, W[:, used], coeffs, ids)

    fast, ref = m(p, vertex_ids=ids).vertices, reference()
    assert torch.allclose(fast, ref, atol=2e-6)
    grads = []
    for v in (fast, ref):
        for t in leaves:
            t.grad = None
        (v * torch.linspace(-1, 1, v.numel()).reshape(v.shape)).sum().backward()
        grads.append([t.grad.clone() for t in leaves if t.requires_grad])
    for a, b in zip(*grads):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-5 * float(b.abs().max()))
    # the cached node-space rest of a fixed shape is the same as a fresh one
    if not betas_grad:
        again = m(p, vertex_ids=ids).vertices
        assert torch.equal(again, fast)


@pytest.mark.parametrize("betas_grad", [False, True])
def test_a_frame_is_posed_bit_identically_whatever_the_batch(anny_model, betas_grad: bool) -> None:
    """One frame's vertices (all, and a subset) and joints are the same bit for bit when the frame is
    posed alone and inside batches of 5 and 17 frames (at any position): float rounding must not
    depend on how many frames a call holds (streamed and in-memory fits, chunked posing)."""
    m = anny_model
    p = _random_params(m, 17, seed=21)
    p.betas.requires_grad_(betas_grad)
    ids = torch.arange(1, m.num_vertices, 9)
    for start, stop, at in ((0, 17, 0), (0, 17, 11), (9, 14, 12)):
        for kw in ({"return_vertices": True}, {"vertex_ids": ids}):
            a, b = m(p.slice(start, stop), **kw), m(p.slice(at, at + 1), **kw)
            assert torch.equal(a.vertices[at - start], b.vertices[0]), (start, stop, at, list(kw))
            assert torch.equal(a.joints[at - start], b.joints[0]), (start, stop, at, list(kw))


def test_gradients_are_the_same_on_every_call_with_two_threads(anny_model) -> None:
    """With two intra-op threads, repeated forward + backward passes of the one-shape path give
    the same gradients bit for bit (no atomically accumulated index backward: a fit must not
    depend on the order in which threads add)."""
    m = anny_model
    p = _random_params(m, 24, seed=23)
    ids = torch.arange(3, m.num_vertices, 12)
    r = torch.linspace(-1, 1, 24 * len(ids) * 3).reshape(24, len(ids), 3)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        grads = []
        for _ in range(6):
            leaves = [t.detach().clone().requires_grad_() for t in (p.global_orient, p.transl, p.body_pose, p.betas)]
            (m(BodyParams(*leaves), vertex_ids=ids).vertices * r).sum().backward()
            grads.append([t.grad for t in leaves])
    finally:
        torch.set_num_threads(before)
    for g in grads[1:]:
        for a, b in zip(g, grads[0]):
            assert torch.equal(a, b)


def test_per_frame_shapes_use_bone_skinning(anny_model) -> None:
    """Shapes that differ per frame skin bone by bone; each frame matches a one-shape pass."""
    p = _random_params(anny_model, 2, seed=12)
    p.betas = torch.rand(2, anny_model.num_betas, generator=torch.Generator().manual_seed(1))
    ids = torch.arange(0, anny_model.num_vertices, 97)
    both = anny_model(p, vertex_ids=ids).vertices
    for t in range(2):
        frame = BodyParams(p.global_orient[t : t + 1], p.transl[t : t + 1], p.body_pose[t : t + 1], p.betas[t : t + 1])
        one = anny_model(frame, vertex_ids=ids).vertices
        assert torch.allclose(both[t], one[0], atol=2e-6)
