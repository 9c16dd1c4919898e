"""DeepMimic reader: character-file parsing, FK, bad input, committed skeleton, shared clips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from lemo_phys.errors import InputError
from lemo_phys.mocap.deepmimic import (
    SKELETON_JSON,
    load_skeleton_json,
    parse_character_file,
    quat_wxyz_to_matrix,
    read_deepmimic,
)
from lemo_phys.mocap.readers import load_mocap
from lemo_phys.mocap.skeletons import load_mapping, mapped_positions

REPO = Path(__file__).resolve().parents[2]


def joint(i: int, name: str, jtype: str, parent: int, attach: tuple[float, float, float]) -> dict:
    return {
        "ID": i, "Name": name, "Type": jtype, "Parent": parent,
        "AttachX": attach[0], "AttachY": attach[1], "AttachZ": attach[2],
        "AttachThetaX": 0, "AttachThetaY": 0, "AttachThetaZ": 0,
    }


TINY_JOINTS = [
    joint(0, "root", "none", -1, (0, 0, 0)),
    joint(1, "hip", "spherical", 0, (0, 0, 0.1)),
    joint(2, "knee", "revolute", 1, (0, -0.4, 0)),
    joint(3, "ankle", "fixed", 2, (0, -0.4, 0)),
]


@pytest.fixture
def tiny_skeleton(tmp_path: Path):
    path = tmp_path / "tiny_character.txt"
    path.write_text(json.dumps({"Skeleton": {"Joints": TINY_JOINTS}}))
    return parse_character_file(path)


def clip(tmp_path: Path, frames: list[list[float]], name: str = "clip.txt") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps({"Loop": "none", "Frames": frames}))
    return path


IDENTITY_ROW = [0.5, 1.0, 0.9, 2.0, 1, 0, 0, 0, 1, 0, 0, 0, 0.0]  # duration, pos, quat, hip quat, knee angle


def test_parse_character(tiny_skeleton) -> None:
    assert tiny_skeleton.names == ("root", "hip", "knee", "ankle")
    assert tiny_skeleton.parents.tolist() == [-1, 0, 1, 2]
    assert tiny_skeleton.param_sizes == (7, 4, 1, 0)
    assert tiny_skeleton.row_length == 13


def test_fk_identity_and_z_up(tmp_path: Path, tiny_skeleton) -> None:
    motion = read_deepmimic(clip(tmp_path, [IDENTITY_ROW, IDENTITY_ROW]), tiny_skeleton, skeleton_id="tiny")
    # Y-up (x, y, z) -> z-up (x, -z, y).
    np.testing.assert_allclose(motion.positions[0, 0], [1.0, -2.0, 0.9])
    np.testing.assert_allclose(motion.positions[0, 1], [1.0, -2.1, 0.9])
    np.testing.assert_allclose(motion.positions[0, 2], [1.0, -2.1, 0.5])
    np.testing.assert_allclose(motion.positions[0, 3], [1.0, -2.1, 0.1])
    assert motion.fps == 2.0 and motion.n_frames == 2 and motion.skeleton == "tiny"


def test_revolute_about_local_z_and_root_quaternion(tmp_path: Path, tiny_skeleton) -> None:
    bend = list(IDENTITY_ROW)
    bend[12] = -np.pi / 2  # knee -90 deg about z: shin (0,-1,0) -> (-1,0,0) in source frame
    turn = list(IDENTITY_ROW)
    q = Rotation.from_euler("y", 90, degrees=True).as_quat()  # xyzw
    turn[4:8] = [q[3], q[0], q[1], q[2]]  # root 90 deg about up: hip offset +z -> +x
    motion = read_deepmimic(clip(tmp_path, [bend, turn, IDENTITY_ROW]), tiny_skeleton, skeleton_id="tiny")
    knee_to_ankle = motion.positions[0, 3] - motion.positions[0, 2]
    np.testing.assert_allclose(knee_to_ankle, [-0.4, 0.0, 0.0], atol=1e-12)  # source (-0.4, 0, 0)
    root_to_hip = motion.positions[1, 1] - motion.positions[1, 0]
    np.testing.assert_allclose(root_to_hip, [0.1, 0.0, 0.0], atol=1e-12)


def test_quaternion_matrix_matches_scipy() -> None:
    q_xyzw = Rotation.random(20, random_state=1).as_quat()
    q_wxyz = q_xyzw[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(quat_wxyz_to_matrix(q_wxyz), Rotation.from_quat(q_xyzw).as_matrix(), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_frames=st.integers(1, 6), scale=st.floats(0.5, 2.0))
def test_fk_preserves_bone_lengths(
    tmp_path_factory: pytest.TempPathFactory, seed: int, n_frames: int, scale: float
) -> None:
    """Random (non-unit) quaternions and knee angles keep every bone length."""
    rng = np.random.default_rng(seed)
    path = tmp_path_factory.mktemp("dm") / "tiny_character.txt"
    path.write_text(json.dumps({"Skeleton": {"Joints": TINY_JOINTS}}))
    skeleton = parse_character_file(path)
    rows = []
    for _ in range(n_frames):
        rows.append(
            [0.1, *rng.normal(size=3), *(rng.normal(size=4) * scale), *(rng.normal(size=4) * scale), rng.uniform(-3, 3)]
        )
    motion = read_deepmimic(clip(path.parent, rows), skeleton, skeleton_id="tiny")
    p = motion.positions
    for j, expected in ((1, 0.1), (2, 0.4), (3, 0.4)):
        np.testing.assert_allclose(np.linalg.norm(p[:, j] - p[:, j - 1], axis=1), expected, atol=1e-12)


def test_uneven_durations_are_resampled(tmp_path: Path, tiny_skeleton) -> None:
    rows = []
    for i, duration in enumerate([0.1, 0.2, 0.1, 0.0]):  # times 0, 0.1, 0.3, 0.4
        row = list(IDENTITY_ROW)
        row[0], row[1] = duration, [0.0, 1.0, 3.0, 4.0][i]  # root x = 10 * t
        rows.append(row)
    motion = read_deepmimic(clip(tmp_path, rows), tiny_skeleton, skeleton_id="tiny")
    assert motion.fps == 10.0 and motion.n_frames == 5
    np.testing.assert_allclose(motion.positions[:, 0, 0], [0, 1, 2, 3, 4], atol=1e-12)


def test_fps_snapped_from_rounded_durations(tmp_path: Path, tiny_skeleton) -> None:
    row = list(IDENTITY_ROW)
    row[0] = 0.016666
    motion = read_deepmimic(clip(tmp_path, [row, row, [0.0] + row[1:]]), tiny_skeleton, skeleton_id="tiny")
    assert motion.fps == 60.0


# ----------------------------------------------------------------------------- bad input


def test_row_of_wrong_length_says_expected_length(tmp_path: Path, tiny_skeleton) -> None:
    with pytest.raises(InputError) as info:
        read_deepmimic(clip(tmp_path, [IDENTITY_ROW, IDENTITY_ROW[:-1]], "walk.txt"), tiny_skeleton, skeleton_id="t")
    message = str(info.value)
    assert "walk.txt" in message and "frame 1 has 12 numbers, expected 13" in message
    assert "root quaternion 4" in message and "knee 1" in message


def test_humanoid3d_row_length_in_message(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="expected 44 .*right_knee 1"):
        read_deepmimic(clip(tmp_path, [[0.1] * 43]))


@pytest.mark.parametrize(
    "content,pieces",
    [
        ('{"Frames": [[0.1, 2,\n 3,, 4]]}', ["line 2", "not valid JSON"]),
        ('{"Loop": "wrap"}', ["no 'Frames' list"]),
        ('{"Skeleton": {"Joints": []}}', ["character file"]),
        ('{"Frames": []}', ["non-empty list"]),
        ('{"Frames": [5]}', ["frame 0 is a int, not a list of 13 numbers"]),
    ],
)
def test_malformed_json(tmp_path: Path, tiny_skeleton, content: str, pieces: list[str]) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(content)
    with pytest.raises(InputError) as info:
        read_deepmimic(path, tiny_skeleton, skeleton_id="t")
    assert "bad.txt" in str(info.value)
    for piece in pieces:
        assert piece in str(info.value)


def test_bad_values(tmp_path: Path, tiny_skeleton) -> None:
    text_row = list(IDENTITY_ROW)
    text_row[3] = "x"
    with pytest.raises(InputError, match="frame 1 value 3 is not a number"):
        read_deepmimic(clip(tmp_path, [IDENTITY_ROW, text_row]), tiny_skeleton, skeleton_id="t")
    path = tmp_path / "nan.txt"
    path.write_text('{"Frames": [[0.1, NaN, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0]]}')
    with pytest.raises(InputError, match="frame 0 value 1 is not finite"):
        read_deepmimic(path, tiny_skeleton, skeleton_id="t")
    zero_q = list(IDENTITY_ROW)
    zero_q[8:12] = [0, 0, 0, 0]
    with pytest.raises(InputError, match="quaternion of joint 'hip' is zero"):
        read_deepmimic(clip(tmp_path, [zero_q]), tiny_skeleton, skeleton_id="t")
    stop = list(IDENTITY_ROW)
    stop[0] = 0.0
    with pytest.raises(InputError, match="frame 0 has duration 0.0"):
        read_deepmimic(clip(tmp_path, [stop, stop]), tiny_skeleton, skeleton_id="t")
    with pytest.raises(InputError, match="frame rate is unknown"):
        read_deepmimic(clip(tmp_path, [stop]), tiny_skeleton, skeleton_id="t")
    with pytest.raises(InputError, match="no such file"):
        read_deepmimic(tmp_path / "missing.txt", tiny_skeleton, skeleton_id="t")


@pytest.mark.parametrize(
    "change,message",
    [
        ({"Type": "planar"}, "unsupported type 'planar'"),
        ({"AttachThetaZ": 0.3}, "non-zero AttachTheta"),
        ({"Parent": 3}, "parents must come first"),
        ({"ID": 7}, "IDs must be 0, 1, 2"),
        ({"AttachY": "far"}, "non-numeric offset"),
    ],
)
def test_bad_character_file(tmp_path: Path, change: dict, message: str) -> None:
    joints = [dict(j) for j in TINY_JOINTS]
    joints[2].update(change)
    path = tmp_path / "char.txt"
    path.write_text(json.dumps({"Skeleton": {"Joints": joints}}))
    with pytest.raises(InputError, match=message):
        parse_character_file(path)


# ----------------------------------------------------------------------------- committed skeleton and shared data


def test_committed_skeleton() -> None:
    skeleton = load_skeleton_json()
    assert len(skeleton.names) == 15 and skeleton.row_length == 44
    assert skeleton.types.count("revolute") == 4 and skeleton.types.count("fixed") == 2
    mapping = load_mapping("deepmimic_humanoid3d")
    assert set(mapping.source_joints) <= set(skeleton.names)
    assert set(mapping.signature) <= set(skeleton.names)


@pytest.mark.shared
def test_committed_skeleton_matches_character_file(shared: Path, tmp_path: Path) -> None:
    import importlib.util

    character = shared / "data" / "mocap" / "deepmimic" / "humanoid3d_character.txt"
    parsed = parse_character_file(character)
    committed = load_skeleton_json()
    assert parsed.names == committed.names and parsed.types == committed.types
    np.testing.assert_array_equal(parsed.parents, committed.parents)
    np.testing.assert_array_equal(parsed.offsets, committed.offsets)
    # The build script regenerates the committed file exactly.
    spec = importlib.util.spec_from_file_location("build_dm", REPO / "scripts" / "build_deepmimic_skeleton.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "skeleton.json"
    assert module.main(["--character", str(character), "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads(SKELETON_JSON.read_text())


@pytest.fixture(scope="module")
def deepmimic_clips(shared: Path) -> list:
    folder = shared / "data" / "mocap" / "deepmimic"
    return [load_mocap(f) for f in sorted(folder.glob("humanoid3d_*.txt")) if f.name != "humanoid3d_character.txt"]


UPRIGHT = ("walk", "jog", "run", "zombie", "dance", "jump", "spin", "kick", "punch", "cartwheel", "flip")


@pytest.mark.shared
def test_deepmimic_clips_load(shared: Path, deepmimic_clips: list) -> None:
    assert len(deepmimic_clips) == 26
    for motion in deepmimic_clips:
        assert motion.skeleton == "deepmimic_humanoid3d"
        assert motion.fps in (16.0, 24.0, 30.0, 60.0, 120.0), (motion.name, motion.fps)
        raw = json.loads(Path(motion.source).read_text())["Frames"]
        if motion.name != "humanoid3d_roll":  # roll has one double-length frame and is resampled
            assert motion.n_frames == len(raw)
    with pytest.raises(InputError, match="character file"):
        load_mocap(shared / "data" / "mocap" / "deepmimic" / "humanoid3d_character.txt")


@pytest.mark.shared
def test_deepmimic_geometry(deepmimic_clips: list) -> None:
    standing_heights = []
    for motion in deepmimic_clips:
        names, p, _ = mapped_positions(motion, load_mapping("deepmimic_humanoid3d"))

        def g(n: str) -> np.ndarray:
            return p[:, names.index(n)]

        femur = np.linalg.norm(g("left_hip") - g("left_knee"), axis=1)
        assert 0.35 < femur.mean() < 0.55 and femur.std() < 1e-3, motion.name
        if any(word in motion.name for word in UPRIGHT):
            assert g("neck")[:, 2].mean() > g("pelvis")[:, 2].mean() > g("left_ankle")[:, 2].mean(), motion.name
        legs_straight = np.ones(motion.n_frames, dtype=bool)
        for side in ("left", "right"):
            leg = g(f"{side}_hip") - g(f"{side}_ankle")
            legs_straight &= leg[:, 2] > 0.9 * 0.831  # thigh + shin = 0.42 + 0.41 m
        standing_heights.extend(g("pelvis")[legs_straight, 2].tolist())
        # Knees flex backwards (angle < 0 about the joint z axis = the character's right):
        # where bent by > 20 deg, thigh x shin points to the character's left.
        left = g("left_hip") - g("right_hip")
        thigh, shin = g("left_knee") - g("left_hip"), g("left_ankle") - g("left_knee")
        cos_bend = np.sum(thigh * shin, axis=1) / (np.linalg.norm(thigh, axis=1) * np.linalg.norm(shin, axis=1))
        bent = cos_bend < np.cos(np.deg2rad(20.0))
        if bent.any():
            assert np.all(np.sum(np.cross(thigh, shin) * left, axis=1)[bent] > 0), motion.name
    assert 0.8 < np.median(standing_heights) < 1.2
