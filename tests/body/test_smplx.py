"""Tests of the SMPL-X backend against the ``smplx`` package, on a synthetic model file.

The licensed SMPL-X files are never needed: :mod:`smplx_synthetic` writes a fake model
with the real file's keys and shapes into a temporary folder.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

smplx = pytest.importorskip("smplx")

from tests.smplx_synthetic import SMPLX_PARENTS, write_synthetic_smplx  # noqa: E402

from lemo_phys.body import load_body_model  # noqa: E402
from lemo_phys.body.markers import SMPLX_MARKER_IDS, SSM2_81  # noqa: E402
from lemo_phys.body.model import CANONICAL_JOINTS, CANONICAL_PARENTS, BodyParams  # noqa: E402
from lemo_phys.body.smplx_model import SmplxBody  # noqa: E402
from lemo_phys.errors import InputError, MissingModelFilesError  # noqa: E402

T = 4
ATOL = 1e-5


@pytest.fixture(scope="session")
def smplx_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder holding a synthetic ``SMPLX_NEUTRAL.npz``."""
    folder = tmp_path_factory.mktemp("smplx_models")
    write_synthetic_smplx(folder, seed=0)
    return folder


@pytest.fixture(scope="session")
def smplx_file(smplx_dir: Path) -> Path:
    return smplx_dir / "SMPLX_NEUTRAL.npz"


@pytest.fixture(scope="session")
def body(smplx_dir: Path) -> SmplxBody:
    model = load_body_model("smplx", model_path=smplx_dir)
    assert isinstance(model, SmplxBody)
    return model


def _reference(path: Path, batch_size: int, num_betas: int = 10, dtype: torch.dtype = torch.float32):
    """smplx's own model with the backend's fixed settings (flat hands, zero face)."""
    return smplx.create(
        str(path), model_type="smplx", gender="neutral", ext="npz", use_pca=False, flat_hand_mean=True,
        num_betas=num_betas, batch_size=batch_size, dtype=dtype,
    )


@pytest.fixture(scope="session")
def reference(smplx_file: Path):
    return _reference(smplx_file, T)


def _reference_forward(ref, params: BodyParams):
    n = params.num_frames
    betas = params.betas.expand(n, -1) if params.betas.shape[0] == 1 else params.betas
    with torch.no_grad():
        return ref(betas=betas, global_orient=params.global_orient, body_pose=params.body_pose.reshape(n, -1), transl=params.transl)


def _random_params(seed: int, num_frames: int = T, num_betas: int = 10, shared_betas: bool = True,
                   dtype: torch.dtype = torch.float32) -> BodyParams:
    g = torch.Generator().manual_seed(seed)
    nb = 1 if shared_betas else num_frames
    return BodyParams(
        global_orient=(torch.rand(num_frames, 3, generator=g) - 0.5) * 3.0,
        transl=torch.randn(num_frames, 3, generator=g),
        body_pose=(torch.rand(num_frames, 21, 3, generator=g) - 0.5) * 1.6,
        betas=torch.randn(nb, num_betas, generator=g) * 1.5,
    ).to(dtype)


# ---------------------------------------------------------------- metadata & loading
def test_metadata(body: SmplxBody) -> None:
    assert body.name == "smplx"
    assert body.joint_names == CANONICAL_JOINTS[1:]
    assert body.num_joints == 21
    assert body.joint_parents == tuple(CANONICAL_PARENTS[1:])
    assert body.joint_parents == tuple(SMPLX_PARENTS[1:22])  # ("root",) + names indexing == kintree
    assert body.beta_names == tuple(f"beta{i}" for i in range(10))
    assert body.marker_names == SSM2_81
    assert body.num_vertices == 10475
    assert body.faces.shape == (20908, 3) and body.faces.dtype == np.int64
    assert int(body.faces.max()) < body.num_vertices
    betas = body.default_betas()
    assert betas.shape == (1, 10) and not betas.any()
    p = body.empty_params(3)
    assert p.body_pose.shape == (3, 21, 3)


def test_folder_layouts_and_file(smplx_file: Path, tmp_path: Path) -> None:
    nested = tmp_path / "nested"
    (nested / "smplx").mkdir(parents=True)
    os.symlink(smplx_file, nested / "smplx" / "SMPLX_NEUTRAL.npz")
    zipped = tmp_path / "unzipped"
    (zipped / "models" / "smplx").mkdir(parents=True)
    os.symlink(smplx_file, zipped / "models" / "smplx" / "SMPLX_MALE.npz")
    by_folder = SmplxBody(nested)
    by_file = SmplxBody(smplx_file)
    male = load_body_model("smplx", model_path=zipped, gender="male", cache=False)
    assert by_folder.model_file.name == "SMPLX_NEUTRAL.npz" and male.model_file.name == "SMPLX_MALE.npz"
    params = _random_params(1)
    ref = by_file(params, vertex_ids=[0, 5000, 10474]).vertices
    for model in (by_folder, male):
        torch.testing.assert_close(model(params, vertex_ids=[0, 5000, 10474]).vertices, ref)


def test_missing_folder_message(tmp_path: Path) -> None:
    with pytest.raises(MissingModelFilesError) as info:
        load_body_model("smplx", model_path=tmp_path / "does_not_exist", cache=False)
    msg = str(info.value)
    for needle in ("SMPLX_NEUTRAL.npz", "--model-path", "--body-model smplx", "smpl-x.is.tue.mpg.de", "v1.1"):
        assert needle in msg
    with pytest.raises(MissingModelFilesError, match="SMPLX_NEUTRAL.npz"):
        SmplxBody(tmp_path)  # exists, but empty
    with pytest.raises(MissingModelFilesError, match="--model-path"):
        SmplxBody(None)
    with pytest.raises(MissingModelFilesError, match="SMPLX_FEMALE.npz"):
        SmplxBody(tmp_path, gender="female")


def test_bad_arguments_and_files(smplx_file: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="gender"):
        SmplxBody(smplx_file, gender="robot")
    pkl = tmp_path / "SMPLX_NEUTRAL.pkl"
    pkl.write_bytes(b"x")
    with pytest.raises(InputError, match="npz"):
        SmplxBody(pkl)
    broken = tmp_path / "SMPLX_NEUTRAL.npz"
    broken.write_bytes(b"not a zip file")
    with pytest.raises(InputError, match="not a readable SMPL-X model file"):
        SmplxBody(tmp_path)
    partial = tmp_path / "partial" / "SMPLX_NEUTRAL.npz"
    partial.parent.mkdir()
    with np.load(smplx_file, allow_pickle=True) as data:
        np.savez(partial, **{k: data[k] for k in ("v_template", "f", "shapedirs")})
    with pytest.raises(InputError, match="not a readable SMPL-X model file"):
        SmplxBody(partial)
    with pytest.raises(InputError, match="shape components"):
        SmplxBody(smplx_file, num_betas=301)
    with pytest.raises(InputError, match="num_betas"):
        SmplxBody(smplx_file, num_betas=0)


# ---------------------------------------------------------------- agreement with smplx
@pytest.mark.parametrize("shared_betas", [True, False])
def test_matches_smplx_forward(body: SmplxBody, reference, shared_betas: bool) -> None:
    for seed in range(3):
        params = _random_params(seed, shared_betas=shared_betas)
        out = body(params)
        ref = _reference_forward(reference, params)
        assert out.joints.shape == (T, 22, 3) and out.vertices.shape == (T, 10475, 3)
        assert out.vertex_ids is None
        torch.testing.assert_close(out.joints, ref.joints[:, :22], atol=ATOL, rtol=0)
        torch.testing.assert_close(out.vertices, ref.vertices, atol=ATOL, rtol=0)


def test_matches_smplx_more_betas_float64(smplx_file: Path) -> None:
    model = SmplxBody(smplx_file, num_betas=16, dtype=torch.float64)
    assert model.num_betas == 16 and model.default_betas().dtype == torch.float64
    ref = _reference(smplx_file, 2, num_betas=16, dtype=torch.float64)
    params = _random_params(7, num_frames=2, num_betas=16, dtype=torch.float64)
    out = model(params)
    expected = _reference_forward(ref, params)
    assert out.vertices.dtype == torch.float64
    torch.testing.assert_close(out.joints, expected.joints[:, :22], atol=1e-10, rtol=0)
    torch.testing.assert_close(out.vertices, expected.vertices, atol=1e-10, rtol=0)


def test_world_convention(body: SmplxBody) -> None:
    """transl + J_pelvis(betas) is the pelvis; global_orient rotates about the pelvis."""
    params = _random_params(3)
    out = body(params, return_vertices=False)
    j_rest = body.rest_joints(params.betas)
    torch.testing.assert_close(out.joints[:, 0], j_rest[:, 0] + params.transl, atol=ATOL, rtol=0)
    zero = BodyParams(torch.zeros(1, 3), torch.zeros(1, 3), torch.zeros(1, 21, 3), params.betas)
    rest = body(zero)
    torch.testing.assert_close(rest.vertices, body.rest_vertices(params.betas), atol=ATOL, rtol=0)
    torch.testing.assert_close(rest.joints, j_rest, atol=ATOL, rtol=0)
    # a quarter turn about +y maps (x, y, z) - J0 to (z, y, -x) about the pelvis
    turn = BodyParams(torch.tensor([[0.0, math.pi / 2, 0.0]]), torch.zeros(1, 3), torch.zeros(1, 21, 3), params.betas)
    rel = body(turn).vertices[0] - j_rest[0, 0]
    rel0 = rest.vertices[0] - j_rest[0, 0]
    torch.testing.assert_close(rel, torch.stack([rel0[:, 2], rel0[:, 1], -rel0[:, 0]], dim=1), atol=ATOL, rtol=0)


def test_rest_vertices(body: SmplxBody) -> None:
    betas = torch.randn(3, 10)
    rest = body.rest_vertices(betas)
    assert rest.shape == (3, 10475, 3)
    torch.testing.assert_close(body.rest_vertices(torch.zeros(1, 10))[0], body._v_template)
    assert not torch.allclose(rest[0], rest[1])
    with pytest.raises(ValueError, match="betas"):
        body.rest_vertices(torch.zeros(1, 9))


# ---------------------------------------------------------------- subsets & markers
def test_subset_equals_full(body: SmplxBody) -> None:
    params = _random_params(11, shared_betas=False)
    full = body(params).vertices
    ids = torch.tensor([0, 17, 3000, 3000, 8846, 10474])
    sub = body(params, vertex_ids=ids)
    assert sub.vertices.shape == (T, len(ids), 3)
    assert torch.equal(sub.vertex_ids, ids)
    torch.testing.assert_close(sub.vertices, full[:, ids], atol=ATOL, rtol=0)
    sub_np = body(params, vertex_ids=np.array([5, 6]))
    torch.testing.assert_close(sub_np.vertices, full[:, [5, 6]], atol=ATOL, rtol=0)
    empty = body(params, vertex_ids=np.zeros(0, dtype=np.int64))
    assert empty.vertices.shape == (T, 0, 3)
    torch.testing.assert_close(sub.joints, body(params, return_vertices=False).joints)


def test_markers(body: SmplxBody) -> None:
    params = _random_params(5)
    full = body(params)
    ids = body.marker_vertex_ids()
    assert ids.tolist() == [SMPLX_MARKER_IDS[n] for n in SSM2_81]
    names = ["LHEE", "RHEE", "LTOE", "RTOE", "CHN1"]
    expected = full.vertices[:, [SMPLX_MARKER_IDS[n] for n in names]]
    for kwargs in ({}, {"vertex_ids": [1, 2, 3]}, {"return_vertices": False}):
        out = body(params, markers=names, **kwargs)
        assert out.markers.shape == (T, len(names), 3)
        torch.testing.assert_close(out.markers, expected, atol=ATOL, rtol=0)
    only = body(params, return_vertices=False, markers=names)
    assert only.vertices is None and only.vertex_ids is None
    assert body(params, return_vertices=False).vertices is None
    all_markers = body(params, markers=body.marker_names, return_vertices=False).markers
    assert all_markers.shape == (T, 81, 3)
    with pytest.raises(InputError, match="unknown marker"):
        body.marker_vertex_ids(["NOPE"])


# ---------------------------------------------------------------- weights, gradients, validation
def test_skinning_weights(body: SmplxBody, smplx_file: Path) -> None:
    W = body.skinning_weights()
    assert W.shape == (10475, 22)
    torch.testing.assert_close(W.sum(1), torch.ones(10475), atol=1e-5, rtol=0)
    assert (W >= 0).all()
    with np.load(smplx_file) as data:
        raw = torch.as_tensor(data["weights"], dtype=torch.float32)
    plain = [j for j in range(22) if j not in (15, 20, 21)]  # head and wrists gain weight
    torch.testing.assert_close(W[:, plain], raw[:, plain])
    torch.testing.assert_close(W[:, 15], raw[:, 15] + raw[:, 22:25].sum(1))
    torch.testing.assert_close(W[:, 20], raw[:, 20] + raw[:, 25:40].sum(1))
    torch.testing.assert_close(W[:, 21], raw[:, 21] + raw[:, 40:55].sum(1))


def test_gradients_flow(body: SmplxBody) -> None:
    params = _random_params(2)
    for name in ("global_orient", "transl", "body_pose", "betas"):
        getattr(params, name).requires_grad_(True)
    out = body(params, vertex_ids=torch.arange(0, 10475, 97), markers=["LHEE", "RTHMB"])
    loss = out.vertices.square().sum() + out.joints.square().sum() + out.markers.square().sum()
    loss.backward()
    for name in ("global_orient", "transl", "body_pose", "betas"):
        grad = getattr(params, name).grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name
    # every body joint's rotation moves something
    assert (params.body_pose.grad.abs().sum(dim=(0, 2)) > 0).all()
    # gradient at the exact rest pose is finite
    rest = body.empty_params(2)
    rest.body_pose.requires_grad_(True)
    body(rest, vertex_ids=[100, 5000]).vertices.sum().backward()
    assert torch.isfinite(rest.body_pose.grad).all()


def test_shapes_validated(body: SmplxBody) -> None:
    good = _random_params(0)
    bad_cases = {
        "body_pose": BodyParams(good.global_orient, good.transl, torch.zeros(T, 23, 3), good.betas),
        "betas": BodyParams(good.global_orient, good.transl, good.body_pose, torch.zeros(1, 11)),
        "transl": BodyParams(good.global_orient, torch.zeros(T + 1, 3), good.body_pose, good.betas),
    }
    for name, params in bad_cases.items():
        with pytest.raises(ValueError, match=name):
            body(params)
    nan_pose = good.body_pose.clone()
    nan_pose[2, 3, 1] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        body(BodyParams(good.global_orient, good.transl, nan_pose, good.betas))
    with pytest.raises(ValueError, match="out of range"):
        body(good, vertex_ids=[10475])


# ---------------------------------------------------------------- property test
_axis_angle = st.tuples(
    st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(0.0, math.pi * 0.999)
).filter(lambda v: v[0] ** 2 + v[1] ** 2 + v[2] ** 2 > 1e-4)


@settings(max_examples=50, deadline=None)
@given(
    poses=st.lists(_axis_angle, min_size=22, max_size=22),
    betas=st.lists(st.floats(-3.0, 3.0), min_size=10, max_size=10),
    ids=st.lists(st.integers(0, 10474), min_size=1, max_size=40),
)
def test_property_subset_equals_full(body: SmplxBody, poses, betas, ids) -> None:
    aa = torch.tensor([[x, y, z] for x, y, z, _ in poses])
    angle = torch.tensor([a for *_, a in poses])
    aa = aa / aa.norm(dim=1, keepdim=True) * angle[:, None]
    params = BodyParams(aa[:1], torch.zeros(1, 3), aa[None, 1:], torch.tensor([betas]))
    full = body(params).vertices
    sub = body(params, vertex_ids=ids).vertices
    torch.testing.assert_close(sub, full[:, ids], atol=ATOL, rtol=0)
