"""AMASS-style npz: round trips of our own files, genuine AMASS layouts, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from lemo_phys.errors import InputError
from lemo_phys.io.amass import (
    SMPLH_JOINT_NAMES,
    SMPLX_JOINT_NAMES,
    AmassMotion,
    motion_arrays,
    read_amass,
    write_motion_npz,
)

FINITE = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64)
NAME = st.text(alphabet=st.characters(codec="utf-8", exclude_characters="\x00"), min_size=1, max_size=12)


def names(n: int) -> st.SearchStrategy[tuple[str, ...]]:
    return st.lists(NAME, min_size=n, max_size=n, unique=True).map(tuple)


@st.composite
def motions(draw: st.DrawFn) -> AmassMotion:
    n_frames = draw(st.integers(1, 5))
    n_joints = draw(st.integers(0, 4))
    arr = lambda *shape: draw(hnp.arrays(np.float64, shape, elements=FINITE))  # noqa: E731
    kwargs: dict = dict(
        trans=arr(n_frames, 3),
        root_orient=arr(n_frames, 3),
        poses=arr(n_frames, 3 * n_joints),
        betas=arr(draw(st.integers(0, 16))),
        fps=draw(st.floats(0.1, 1000.0, allow_nan=False)),
        gender=draw(st.sampled_from(["neutral", "male", "female"])),
        body_model=draw(st.sampled_from(["anny", "smplx", "smplh"])),
        joint_names=draw(names(n_joints)),
        source="",
    )
    if draw(st.booleans()):
        n_markers = draw(st.integers(0, 3))
        markers = draw(hnp.arrays(np.float32, (n_frames, n_markers, 3), elements=st.floats(-1e3, 1e3, width=32)))
        kwargs.update(markers=markers, marker_names=draw(names(n_markers)))
    if draw(st.booleans()):
        n_pos = draw(st.integers(1, 3))
        kwargs.update(joints=arr(n_frames, n_pos, 3), joint_positions_names=draw(names(n_pos)))
    if draw(st.booleans()):
        kwargs.update(
            contacts=draw(hnp.arrays(np.bool_, (n_frames, 4))),
            contact_names=("left_heel", "left_toe", "right_heel", "right_toe"),
        )
    if draw(st.booleans()):
        kwargs["extras"] = {"dmpls": arr(n_frames, 8), "note": np.array("fit v2")}
    return AmassMotion(**kwargs)


def assert_same(a: AmassMotion, b: AmassMotion) -> None:
    for key in ("trans", "root_orient", "poses", "betas", "markers", "joints", "contacts"):
        va, vb = getattr(a, key), getattr(b, key)
        if va is None:
            assert vb is None, key
        else:
            assert va.dtype == vb.dtype and va.shape == vb.shape, key
            np.testing.assert_array_equal(va, vb, err_msg=key)
    for key in ("fps", "gender", "body_model", "joint_names", "marker_names", "joint_positions_names", "contact_names"):
        assert getattr(a, key) == getattr(b, key), key
    assert set(a.extras) == set(b.extras)
    for key in a.extras:
        np.testing.assert_array_equal(a.extras[key], b.extras[key])


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(motion=motions())
def test_round_trip_is_exact(tmp_path: Path, motion: AmassMotion) -> None:
    path = tmp_path / "motion.npz"
    write_motion_npz(path, motion)
    back = read_amass(path)
    assert_same(motion, back)
    assert back.source == str(path)
    # And once more: reading our file and writing it again changes nothing.
    write_motion_npz(path, back)
    assert_same(motion, read_amass(path))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]


def test_written_keys_and_conventions(tmp_path: Path) -> None:
    motion = AmassMotion(
        trans=np.zeros((2, 3)), root_orient=np.zeros((2, 3)), poses=np.zeros((2, 6)), betas=np.zeros(10),
        fps=30.0, gender="neutral", body_model="anny", joint_names=("a", "b"),
    )
    path = write_motion_npz(tmp_path / "m.npz", motion)
    with np.load(path) as npz:
        keys = set(npz.files)
        conventions = json.loads(str(npz["conventions"]))
        assert float(npz["mocap_frame_rate"]) == float(npz["mocap_framerate"]) == 30.0
        assert str(npz["body_model"]) == "anny" and npz["joint_names"].tolist() == ["a", "b"]
    assert keys == {
        "trans", "root_orient", "poses", "poses_joint_names", "betas", "mocap_frame_rate", "mocap_framerate",
        "gender", "body_model", "surface_model_type", "joint_names", "lemo_phys_format_version", "conventions",
    }
    assert {k: conventions[k] for k in ("up", "units", "quaternion_order", "rotation", "fps", "format_version")} == {
        "up": "z", "units": "metres", "quaternion_order": "wxyz", "rotation": "axis-angle", "fps": 30.0, "format_version": 2,
    }
    assert "not SMPL" in conventions["body_model_note"]


def _body_motion(body_model: str = "anny", T: int = 4, seed: int = 0) -> AmassMotion:
    rng = np.random.default_rng(seed)
    return AmassMotion(
        trans=rng.normal(size=(T, 3)), root_orient=rng.normal(size=(T, 3)), poses=rng.normal(size=(T, 63)),
        betas=rng.uniform(size=6 if body_model == "anny" else 10), fps=30.0, gender="neutral", body_model=body_model,
        joint_names=SMPLX_JOINT_NAMES[1:22],
    )


@pytest.mark.parametrize("body_model", ["anny", "smplx"])
def test_amass_layout_root_first(tmp_path: Path, body_model: str) -> None:
    """poses is AMASS's (T, 165), root first: poses[:, :3] is the root, [:, 3:66] the body."""
    motion = _body_motion(body_model)
    with np.load(write_motion_npz(tmp_path / "m.npz", motion)) as bdata:
        assert bdata["poses"].shape == (4, 165)
        np.testing.assert_array_equal(bdata["poses"][:, :3], motion.root_orient)
        np.testing.assert_array_equal(bdata["poses"][:, 3:66], motion.poses)
        np.testing.assert_array_equal(bdata["poses"][:, 66:], 0.0)
        np.testing.assert_array_equal(bdata["pose_body"], motion.poses)
        np.testing.assert_array_equal(bdata["root_orient"], motion.root_orient)
        assert bdata["pose_hand"].shape == (4, 90) and bdata["pose_jaw"].shape == (4, 3) and bdata["pose_eye"].shape == (4, 6)
        assert str(bdata["surface_model_type"]) == body_model == str(bdata["body_model"])
        assert bdata["poses_joint_names"].tolist() == list(SMPLX_JOINT_NAMES)
        assert int(bdata["lemo_phys_format_version"]) == 2
    assert_same(motion, read_amass(tmp_path / "m.npz"))


def test_smplh_motion_keeps_smplh_layout(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    motion = AmassMotion(
        trans=rng.normal(size=(3, 3)), root_orient=rng.normal(size=(3, 3)), poses=rng.normal(size=(3, 153)),
        betas=rng.normal(size=16), fps=120.0, gender="male", body_model="smplh", joint_names=SMPLH_JOINT_NAMES[1:],
    )
    with np.load(write_motion_npz(tmp_path / "h.npz", motion)) as bdata:
        assert bdata["poses"].shape == (3, 156)
        np.testing.assert_array_equal(bdata["poses"][:, 3:], motion.poses)
        np.testing.assert_array_equal(bdata["pose_hand"], motion.poses[:, 63:])
    assert_same(motion, read_amass(tmp_path / "h.npz"))


def test_reads_version_1_files(tmp_path: Path) -> None:
    """Files written before format version 2: poses (T, 63), body joints only, no version key."""
    motion = _body_motion("anny", T=5, seed=4)
    np.savez(
        tmp_path / "v1.npz", trans=motion.trans, root_orient=motion.root_orient, poses=motion.poses, betas=motion.betas,
        mocap_frame_rate=np.array(30.0), mocap_framerate=np.array(30.0), gender=np.array("neutral"),
        body_model=np.array("anny"), joint_names=np.array(motion.joint_names),
        conventions=np.array(json.dumps({"up": "z", "units": "metres", "quaternion_order": "wxyz", "rotation": "axis-angle", "fps": 30.0})),
    )
    back = read_amass(tmp_path / "v1.npz")
    assert_same(motion, back)
    assert not back.extras
    write_motion_npz(tmp_path / "v2.npz", back)  # upgrading keeps everything
    assert_same(motion, read_amass(tmp_path / "v2.npz"))


def test_constructor_accepts_a_files_root_first_poses(tmp_path: Path) -> None:
    """Readers that build AmassMotion from a file's raw arrays (np.load + joint_names) keep working."""
    motion = _body_motion("anny", seed=5)
    with np.load(write_motion_npz(tmp_path / "m.npz", motion)) as d:
        rebuilt = AmassMotion(
            trans=d["trans"], root_orient=d["root_orient"], poses=d["poses"], betas=d["betas"], fps=float(d["mocap_frame_rate"]),
            gender=str(d["gender"]), body_model=str(d["body_model"]), joint_names=tuple(d["joint_names"]),
        )
        np.testing.assert_array_equal(rebuilt.poses, motion.poses)
        with pytest.raises(InputError, match="root columns"):
            AmassMotion(
                trans=d["trans"], root_orient=d["root_orient"] + 0.1, poses=d["poses"], betas=d["betas"], fps=30.0,
                gender="neutral", body_model="anny", joint_names=tuple(d["joint_names"]), source="x.npz",
            )


def test_inconsistent_edits_are_caught(tmp_path: Path) -> None:
    motion = _body_motion("smplx", seed=6)
    arrays = motion_arrays(motion)
    for key, frame in (("root_orient", 2), ("pose_body", 1)):
        bad = {k: v.copy() for k, v in arrays.items()}
        bad[key][frame, 0] += 0.5
        np.savez(tmp_path / "edited.npz", **bad)
        with pytest.raises(InputError, match=f"edited.npz.*frame {frame}"):
            read_amass(tmp_path / "edited.npz")
    newer = dict(arrays, lemo_phys_format_version=np.array(3))
    np.savez(tmp_path / "newer.npz", **newer)
    with pytest.raises(InputError, match="newer.npz: key 'lemo_phys_format_version' is 3"):
        read_amass(tmp_path / "newer.npz")
    lost = {k: v for k, v in arrays.items() if k != "poses_joint_names"}  # detected by shape (T, 165)
    np.savez(tmp_path / "noname.npz", **lost)
    assert_same(motion, read_amass(tmp_path / "noname.npz"))


# ----------------------------------------------------------------------------- genuine AMASS layouts


def test_read_genuine_smplh(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(7, 156))
    path = tmp_path / "amass_smplh.npz"
    np.savez(
        path, trans=rng.normal(size=(7, 3)), poses=poses, betas=rng.normal(size=16), gender=np.array(b"female"),
        mocap_framerate=np.array(120.0), dmpls=rng.normal(size=(7, 8)),
    )
    motion = read_amass(path)
    assert motion.body_model == "smplh" and motion.gender == "female" and motion.fps == 120.0
    np.testing.assert_array_equal(motion.root_orient, poses[:, :3])
    np.testing.assert_array_equal(motion.poses, poses[:, 3:])
    assert motion.joint_names == SMPLH_JOINT_NAMES[1:] and len(motion.joint_names) == 51
    assert motion.joint_names[:3] == ("left_hip", "right_hip", "spine1")
    assert set(motion.extras) == {"dmpls"}
    # ...and it converts to our format.
    write_motion_npz(tmp_path / "ours.npz", motion)
    assert_same(motion, read_amass(tmp_path / "ours.npz"))


def test_read_genuine_smplx(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    parts = {"pose_body": 63, "pose_hand": 90, "pose_jaw": 3, "pose_eye": 6}
    arrays = {k: rng.normal(size=(4, n)) for k, n in parts.items()}
    root = rng.normal(size=(4, 3))
    order = ["pose_body", "pose_jaw", "pose_eye", "pose_hand"]
    full = np.concatenate([root] + [arrays[k] for k in order], axis=1)
    path = tmp_path / "amass_smplx.npz"
    np.savez(
        path, trans=rng.normal(size=(4, 3)), root_orient=root, poses=full, betas=rng.normal(size=16),
        gender=np.array("male"), mocap_frame_rate=np.array(60.0), surface_model_type=np.array("smplx"),
        num_betas=np.array(16), latent_labels=np.array(["C7", "LFHD"]), **arrays,
    )
    motion = read_amass(path)
    assert motion.body_model == "smplx" and motion.fps == 60.0 and motion.gender == "male"
    assert motion.joint_names == SMPLX_JOINT_NAMES[1:] and len(motion.joint_names) == 54
    np.testing.assert_array_equal(motion.poses, full[:, 3:])
    np.testing.assert_array_equal(motion.root_orient, root)
    assert set(motion.extras) == {"num_betas", "latent_labels"}


def test_smplx_body_only(tmp_path: Path) -> None:
    path = tmp_path / "body.npz"
    np.savez(
        path, trans=np.zeros((2, 3)), root_orient=np.zeros((2, 3)), pose_body=np.ones((2, 63)),
        betas=np.zeros(10), gender=np.array("neutral"), mocap_frame_rate=np.array(30),
    )
    motion = read_amass(path)
    assert motion.joint_names == SMPLX_JOINT_NAMES[1:22] and motion.poses.shape == (2, 63)


def test_both_frame_rate_spellings(tmp_path: Path) -> None:
    base = dict(trans=np.zeros((2, 3)), poses=np.zeros((2, 156)), betas=np.zeros(16), gender=np.array("male"))
    np.savez(tmp_path / "a.npz", mocap_frame_rate=np.array(50.0), **base)
    np.savez(tmp_path / "b.npz", mocap_framerate=np.array(50.0), **base)
    assert read_amass(tmp_path / "a.npz").fps == read_amass(tmp_path / "b.npz").fps == 50.0
    np.savez(tmp_path / "c.npz", mocap_framerate=np.array(50.0), mocap_frame_rate=np.array(60.0), **base)
    with pytest.raises(InputError, match="disagree"):
        read_amass(tmp_path / "c.npz")
    np.savez(tmp_path / "d.npz", **base)
    with pytest.raises(InputError, match="d.npz: missing key 'mocap_frame_rate'"):
        read_amass(tmp_path / "d.npz")


# ----------------------------------------------------------------------------- bad input


def _good_arrays() -> dict[str, np.ndarray]:
    motion = AmassMotion(
        trans=np.zeros((3, 3)), root_orient=np.zeros((3, 3)), poses=np.zeros((3, 6)), betas=np.zeros(4),
        fps=30.0, gender="neutral", body_model="anny", joint_names=("a", "b"),
        contacts=np.zeros((3, 4), dtype=bool), contact_names=("lh", "lt", "rh", "rt"),
    )
    return motion_arrays(motion)


@pytest.mark.parametrize(
    "change,pieces",
    [
        ({"trans": np.zeros((3, 2))}, ["key 'trans' has shape (3, 2), expected (?, 3)"]),
        ({"trans": np.zeros((0, 3))}, ["key 'trans' has no frames"]),
        ({"root_orient": np.zeros((4, 3))}, ["key 'root_orient' has shape (4, 3), expected (3, 3)"]),
        ({"poses": np.zeros((3, 7))}, ["key 'poses' has shape (3, 7), expected (3, 9)"]),  # root + a + b
        ({"poses": np.full((3, 9), np.nan)}, ["key 'poses' has a non-finite value at index (0, 0)"]),
        ({"betas": np.zeros((2, 2))}, ["key 'betas' has shape"]),
        (
            {"mocap_frame_rate": np.array(-5.0), "mocap_framerate": np.array(-5.0)},
            ["'mocap_frame_rate' must be positive"],
        ),
        ({"contacts": np.zeros((3, 4), dtype=np.float32)}, ["key 'contacts' must be boolean"]),
        ({"contacts": np.zeros((3, 3), dtype=bool)}, ["key 'contacts' has shape (3, 3), expected (3, 4)"]),
        ({"joint_names": np.array(["a", "a"])}, ["'joint_names' has duplicate names"]),
        ({"gender": np.array([1.0])}, ["key 'gender' must be a single string"]),
        ({"conventions": np.array('{"up": "y"}')}, ["conventions' says up='y'"]),
        ({"conventions": np.array('{"fps": 25}')}, ["fps 25 differs"]),
        ({"conventions": np.array("{not json")}, ["'conventions' is not valid JSON"]),
        ({"markers": np.zeros((3, 2, 3))}, ["'markers' and 'marker_names' must be given together"]),
        ({"trans": np.array([["a", "b", "c"]] * 3)}, ["key 'trans' must be numeric"]),
    ],
)
def test_bad_arrays_name_file_and_key(tmp_path: Path, change: dict, pieces: list[str]) -> None:
    arrays = _good_arrays()
    arrays.update(change)
    path = tmp_path / "fit.npz"
    np.savez(path, **arrays)
    with pytest.raises(InputError) as info:
        read_amass(path)
    message = str(info.value)
    assert "fit.npz" in message
    for piece in pieces:
        assert piece in message, message


def test_missing_key(tmp_path: Path) -> None:
    arrays = _good_arrays()
    del arrays["betas"]
    np.savez(tmp_path / "fit.npz", **arrays)
    with pytest.raises(InputError, match="fit.npz: missing key 'betas'"):
        read_amass(tmp_path / "fit.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(InputError, match="neither an AMASS nor a lemo-phys motion file"):
        read_amass(tmp_path / "other.npz")


def test_truncated_and_corrupt_files(tmp_path: Path) -> None:
    path = tmp_path / "fit.npz"
    np.savez_compressed(path, **_good_arrays())
    data = path.read_bytes()
    cases = {
        "truncated.npz": data[: len(data) // 2],
        "tail_cut.npz": data[:-10],
        "empty.npz": b"",
        "text.npz": b"hello, this is not an archive\n",
        "flipped.npz": data[:100] + bytes(b ^ 0xFF for b in data[100:160]) + data[160:],
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(InputError) as info:
            read_amass(tmp_path / name)
        assert name in str(info.value), name
    np.save(tmp_path / "single.npy", np.zeros(3))
    with pytest.raises(InputError, match="single .npy array"):
        read_amass(tmp_path / "single.npy")
    with pytest.raises(InputError, match="no such file"):
        read_amass(tmp_path / "missing.npz")


def test_construction_validation() -> None:
    good = dict(
        trans=np.zeros((2, 3)), root_orient=np.zeros((2, 3)), poses=np.zeros((2, 3)), betas=np.zeros(1),
        fps=30.0, gender="male", body_model="anny", joint_names=("a",), source="mine.npz",
    )
    AmassMotion(**good)
    with pytest.raises(InputError, match="mine.npz: key 'body_model' must be a non-empty string"):
        AmassMotion(**{**good, "body_model": ""})
    with pytest.raises(InputError, match="NUL"):
        AmassMotion(**{**good, "joint_names": ("a\x00",)})
    with pytest.raises(InputError, match="clashes"):
        AmassMotion(**{**good, "extras": {"poses": np.zeros(1)}})
    with pytest.raises(InputError, match="must be a number"):
        AmassMotion(**{**good, "fps": "30"})
    ints = AmassMotion(**{**good, "contacts": np.array([[1, 0], [0, 1]]), "contact_names": ("l", "r")})
    assert ints.contacts.dtype == np.bool_
    typed = AmassMotion(**{**good, "trans": np.zeros((2, 3), dtype=np.int32), "betas": np.zeros(1, dtype=np.float32)})
    assert typed.trans.dtype == np.float64 and typed.betas.dtype == np.float32
