"""BVH reader: parsing, forward kinematics, bad input, and the shared CMU / ReActIdle clips."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from lemo_phys.errors import InputError, UnknownSkeletonError
from lemo_phys.mocap.bvh import euler_to_matrix, load_bvh, parse_bvh, read_bvh
from lemo_phys.mocap.readers import load_mocap
from lemo_phys.mocap.skeletons import load_mapping, mapped_positions

# ----------------------------------------------------------------------------- helpers

TWO_JOINT = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Chest
  {
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 0.5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0083333
1 2 3 0 0 0 0 0 0
1 2 3 90 0 0 0 0 0
"""


def write(tmp_path: Path, text: str, name: str = "clip.bvh") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def chain_bvh(offsets: np.ndarray, orders: list[str], angles: np.ndarray, root_pos: np.ndarray) -> str:
    """A serial chain BVH: joint j has ``offsets[j]`` and Euler ``orders[j]``; angles (T, J, 3) degrees."""
    lines = ["HIERARCHY"]
    depth = 0
    for j, (offset, order) in enumerate(zip(offsets, orders)):
        keyword = "ROOT" if j == 0 else "JOINT"
        rot = " ".join(f"{a}rotation" for a in order)
        chans = f"CHANNELS 6 Xposition Yposition Zposition {rot}" if j == 0 else f"CHANNELS 3 {rot}"
        lines += [f"{keyword} J{j}", "{", "OFFSET " + " ".join(repr(float(v)) for v in offset), chans]
        depth += 1
    lines += ["End Site", "{", "OFFSET 0 0.25 0", "}"]
    lines += ["}"] * depth
    n_frames = angles.shape[0]
    lines += ["MOTION", f"Frames: {n_frames}", "Frame Time: 0.1"]
    for t in range(n_frames):
        row = list(root_pos[t]) + list(angles[t].reshape(-1))
        lines.append(" ".join(repr(float(v)) for v in row))
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- parsing and FK


def test_parse_two_joint(tmp_path: Path) -> None:
    data = parse_bvh(write(tmp_path, TWO_JOINT))
    assert data.joint_names == ("Hips", "Chest", "Chest_end")
    assert data.parents.tolist() == [-1, 0, 1]
    assert data.joints[0].channels[:3] == ("Xposition", "Yposition", "Zposition")
    assert data.joints[1].channel_start == 6
    assert data.joints[2].is_end_site and data.joints[2].channels == ()
    assert data.motion.shape == (2, 9)
    assert data.fps == 120.0  # 1 / 0.0083333 snapped


def test_fk_known_answer_and_z_up(tmp_path: Path) -> None:
    motion = read_bvh(write(tmp_path, TWO_JOINT), scale=2.0)
    # Frame 0: no rotation. Y-up file (x, y, z) -> world (x, -z, y); scale 2.
    p_hips = np.array([2.0, -6.0, 4.0])
    np.testing.assert_allclose(motion.positions[0, 0], p_hips)
    np.testing.assert_allclose(motion.positions[0, 1], p_hips + [0, 0, 2.0])
    np.testing.assert_allclose(motion.positions[0, 2], p_hips + [0, 0, 3.0])
    # Frame 1: root turned +90 deg about the file's z: file +y -> file -x.
    np.testing.assert_allclose(motion.positions[1, 1], p_hips + [-2.0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(motion.positions[1, 2], p_hips + [-3.0, 0, 0], atol=1e-12)
    assert motion.fps == 120.0 and motion.name == "clip" and motion.skeleton == "unknown"


def test_up_axis_z_keeps_axes(tmp_path: Path) -> None:
    motion = read_bvh(write(tmp_path, TWO_JOINT), up_axis="z")
    np.testing.assert_allclose(motion.positions[0, 0], [1, 2, 3])
    np.testing.assert_allclose(motion.positions[0, 1], [1, 3, 3])


@pytest.mark.parametrize("order", ["XYZ", "ZYX", "YXZ", "ZXY", "XZY", "YZX"])
def test_channel_order_is_intrinsic(tmp_path: Path, order: str) -> None:
    angles = np.array([[[30.0, -50.0, 70.0], [0.0, 0.0, 0.0]]])
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    text = chain_bvh(offsets, [order, "ZYX"], angles, np.zeros((1, 3)))
    motion = read_bvh(write(tmp_path, text), up_axis="z")
    r = Rotation.from_euler(order, angles[0, 0], degrees=True)
    np.testing.assert_allclose(motion.positions[0, 1], r.apply([0.0, 1.0, 0.0]), atol=1e-12)


def test_non_root_position_channels_replace_offset(tmp_path: Path) -> None:
    text = TWO_JOINT.replace(
        "CHANNELS 3 Zrotation Yrotation Xrotation",
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation",
    ).replace("1 2 3 0 0 0 0 0 0\n1 2 3 90 0 0 0 0 0", "0 0 0 0 0 0 0 5 0 0 0 0\n0 0 0 0 0 0 1 5 0 0 0 0")
    motion = read_bvh(write(tmp_path, text), up_axis="z")
    np.testing.assert_allclose(motion.positions[0, 1], [0, 5, 0])
    np.testing.assert_allclose(motion.positions[1, 1], [1, 5, 0])


def test_root_offset_plus_channels(tmp_path: Path) -> None:
    text = TWO_JOINT.replace("OFFSET 0 0 0", "OFFSET 0 10 0", 1)
    plain = read_bvh(write(tmp_path, text), up_axis="z")
    added = read_bvh(write(tmp_path, text), up_axis="z", root_position="offset_plus_channels")
    np.testing.assert_allclose(plain.positions[0, 0], [1, 2, 3])
    np.testing.assert_allclose(added.positions[0, 0], [1, 12, 3])


def test_reference_frame_and_blank_rows_dropped(tmp_path: Path) -> None:
    text = TWO_JOINT.replace("Frames: 2", "Frames: 4").replace(
        "1 2 3 0 0 0 0 0 0\n", "9 9 9 0 0 0 0 0 0\n0 0 0 0 0 0 0 0 0\n1 2 3 0 0 0 0 0 0\n"
    )
    motion = read_bvh(write(tmp_path, text), up_axis="z", reference_frame=True)
    assert motion.n_frames == 2
    np.testing.assert_allclose(motion.positions[:, 0], [[1, 2, 3], [1, 2, 3]])
    only_blank = TWO_JOINT.replace("1 2 3 0 0 0 0 0 0\n1 2 3 90 0 0 0 0 0", "9 9 9 0 0 0 0 0 0\n0 0 0 0 0 0 0 0 0")
    with pytest.raises(InputError, match="no motion frames"):
        read_bvh(write(tmp_path, only_blank), reference_frame=True)


def test_three_channel_root_multiple_roots_and_windows_newlines(tmp_path: Path) -> None:
    text = (
        "HIERARCHY\r\nROOT A\r\n{\r\nOFFSET 1 0 0\r\nCHANNELS 3 Xposition Yposition Zposition\r\n}\r\n"
        "ROOT B\r\n{\r\nOFFSET 0 0 0\r\nCHANNELS 1 Yrotation\r\nEnd Site\r\n{\r\nOFFSET 1 0 0\r\n}\r\n}\r\n"
        "MOTION\r\nFrames: 1\r\nFrame Time: 0.04\r\n0 0 7 90\r\n"
    )
    motion = read_bvh(write(tmp_path, text), up_axis="z")
    assert motion.joint_names == ("A", "B", "B_end")
    assert motion.parents.tolist() == [-1, -1, 1]
    np.testing.assert_allclose(motion.positions[0], [[0, 0, 7], [0, 0, 0], [0, 0, -1]], atol=1e-12)
    assert motion.fps == 25.0


@settings(max_examples=40, deadline=None)
@given(
    n_joints=st.integers(1, 6),
    n_frames=st.integers(1, 8),
    seed=st.integers(0, 2**32 - 1),
    scale=st.floats(0.01, 10.0),
)
def test_fk_preserves_bone_lengths(
    tmp_path_factory: pytest.TempPathFactory, n_joints: int, n_frames: int, seed: int, scale: float
) -> None:
    rng = np.random.default_rng(seed)
    offsets = rng.normal(size=(n_joints, 3))
    orders = ["".join(rng.permutation(list("XYZ"))) for _ in range(n_joints)]
    angles = rng.uniform(-360, 360, size=(n_frames, n_joints, 3))
    root = rng.normal(size=(n_frames, 3)) * 10
    path = write(tmp_path_factory.mktemp("fk"), chain_bvh(offsets, orders, angles, root))
    motion = read_bvh(path, scale=scale)
    p = motion.positions
    for j in range(1, motion.n_joints):
        parent = motion.parents[j]
        bone = np.linalg.norm(p[:, j] - p[:, parent], axis=1)
        expected = np.linalg.norm(offsets[j]) * scale if j < n_joints else 0.25 * scale
        np.testing.assert_allclose(bone, expected, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(p[:, 0], (root * scale) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]).T, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    order=st.sampled_from(["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "X", "ZY", "XYX"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_euler_matches_scipy(order: str, seed: int) -> None:
    angles = np.random.default_rng(seed).uniform(-720, 720, size=(5, len(order)))
    expected = Rotation.from_euler(order, angles, degrees=True).as_matrix()
    np.testing.assert_allclose(euler_to_matrix(order, angles), expected, atol=1e-12)


# ----------------------------------------------------------------------------- bad input


CH3 = "CHANNELS 3 Zrotation Yrotation Xrotation"
BAD_CASES = [
    # (replace this, with this, expected message pieces)
    ("1 2 3 90 0 0 0 0 0", "1 2 3 90 0 0 0 0", ["line 20", "expected 9 channel values, got 8"]),
    ("1 2 3 90 0 0 0 0 0", "1 2 3 90 0 abc 0 0 0", ["line 20", "non-numeric value 'abc' in column 6"]),
    ("1 2 3 90 0 0 0 0 0", "1 2 3 90 0 nan 0 0 0", ["line 20", "non-finite value nan in column 6"]),
    ("Frames: 2", "Frames: 3", ["line 17", "frame count says 3 but there are 2 frame lines"]),
    ("Frames: 2", "Frames 2", ["line 17", "expected 'Frames: N'"]),
    ("Frame Time: 0.0083333", "Frame Time: 0", ["line 18", "positive number of seconds"]),
    ("Frame Time: 0.0083333", "Frame Time: fast", ["line 18", "not a number"]),
    ("OFFSET 0 1 0", "OFFSET 0 1", ["line 8", "expected 3 OFFSET values, got 2"]),
    ("OFFSET 0 1 0", "OFFSET 0 1 0 4", ["line 8", "more than 3 values"]),
    (CH3, "CHANNELS 3 Zrotation Yrotation", ["line 9", "CHANNELS says 3 but lists 2"]),
    (CH3, "CHANNELS 3 Zrotation Yrotation Wrotation", ["line 9", "unknown channel name 'Wrotation'"]),
    (CH3, "CHANNELS 2 Zrotation Yrotation Xrotation", ["line 9", "lists more channel names"]),
    (CH3, "CHANNELS 3 Zrotation Zrotation Xrotation", ["line 9", "listed twice"]),
    ("JOINT Chest", "JIONT Chest", ["line 6", "expected 'JOINT', 'End Site' or '}'"]),
    ("JOINT Chest", "JOINT Hips", ["line 6", "'Hips' used twice"]),
    ("HIERARCHY", "HIERARCHIE", ["line 1", "expected 'HIERARCHY'"]),
    ("ROOT Hips", "JOINT Hips", ["line 2", "expected 'ROOT'"]),
    ("End Site", "End Sight", ["line 10", "expected 'End Site'"]),
    ("OFFSET 0 0.5 0\n", "OFFSET 0 0.5 0\n      CHANNELS 1 Xrotation\n", ["line 13", "close End Site"]),
    ("  }\n}\nMOTION", "  }\nMOTION", ["line 14", "file ends early"]),
    ("MOTION", "MOTON", ["no 'MOTION' section"]),
]


@pytest.mark.parametrize("old,new,pieces", BAD_CASES, ids=[c[2][-1][:30] for c in BAD_CASES])
def test_bad_bvh_names_file_and_line(tmp_path: Path, old: str, new: str, pieces: list[str]) -> None:
    assert old in TWO_JOINT
    path = write(tmp_path, TWO_JOINT.replace(old, new, 1), "walk.bvh")
    with pytest.raises(InputError) as info:
        parse_bvh(path)
    message = str(info.value)
    assert "walk.bvh" in message
    for piece in pieces:
        assert piece in message, message


def test_no_frames_and_non_text(tmp_path: Path) -> None:
    empty = TWO_JOINT.replace("1 2 3 0 0 0 0 0 0\n1 2 3 90 0 0 0 0 0\n", "")
    with pytest.raises(InputError, match="no frame lines"):
        parse_bvh(write(tmp_path, empty))
    binary = tmp_path / "bin.bvh"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match="bin.bvh: not a text file"):
        parse_bvh(binary)
    with pytest.raises(InputError, match="nothere.bvh: no such file"):
        parse_bvh(tmp_path / "nothere.bvh")


def test_unknown_skeleton_lists_mappings(tmp_path: Path) -> None:
    path = write(tmp_path, TWO_JOINT)
    with pytest.raises(UnknownSkeletonError) as info:
        load_bvh(path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert "cmu_mb2" in message and "reactidle" in message and "deepmimic_humanoid3d" in message
    assert "lemo_phys/mocap/skeletons" in message and ".yaml" in message
    with pytest.raises(UnknownSkeletonError):
        load_mocap(path)


# ----------------------------------------------------------------------------- shared data


def _standing(names: tuple[str, ...], p: np.ndarray) -> np.ndarray:
    """(T,) bool: both legs straight and vertical, torso upright."""
    def g(n: str) -> np.ndarray:
        return p[:, names.index(n)]

    ok = np.ones(p.shape[0], dtype=bool)
    for side in ("left", "right"):
        hip, knee, ankle = g(f"{side}_hip"), g(f"{side}_knee"), g(f"{side}_ankle")
        leg = np.linalg.norm(hip - knee, axis=1) + np.linalg.norm(knee - ankle, axis=1)
        ok &= (hip - ankle)[:, 2] > 0.9 * leg
    torso = g("neck") - g("pelvis")
    return ok & (torso[:, 2] > 0.8 * np.linalg.norm(torso, axis=1))


def check_geometry(motion, pelvis_range: tuple[float, float], femur_range: tuple[float, float]) -> dict[str, float]:
    """Common z-up sanity checks on one clip; returns a few statistics."""
    names, p, _ = mapped_positions(motion, load_mapping(motion.skeleton))

    def g(n: str) -> np.ndarray:
        return p[:, names.index(n)]

    top = g("head") if "head" in names else g("neck")
    feet = 0.5 * (g("left_ankle") + g("right_ankle"))
    assert top[:, 2].mean() > g("pelvis")[:, 2].mean() > feet[:, 2].mean(), motion.source
    femur = np.linalg.norm(g("left_hip") - g("left_knee"), axis=1)
    assert femur_range[0] < femur.mean() < femur_range[1], (motion.source, femur.mean())
    assert femur.std() < 1e-3, motion.source  # rigid bones
    # Knees bend backwards: where bent by > 20 deg, thigh x shin points to the body's left.
    left = g("left_hip") - g("right_hip")
    thigh, shin = g("left_knee") - g("left_hip"), g("left_ankle") - g("left_knee")
    cos_bend = np.sum(thigh * shin, axis=1) / (np.linalg.norm(thigh, axis=1) * np.linalg.norm(shin, axis=1))
    bent = cos_bend < np.cos(np.deg2rad(20.0))
    if bent.sum() >= 10:
        side = np.sum(np.cross(thigh, shin) * left, axis=1)[bent]
        assert np.mean(side > 0) > 0.9, motion.source
    standing = _standing(names, p)
    stats = {"pelvis_standing": float("nan"), "n_standing": int(standing.sum())}
    if standing.sum() >= 10:
        height = float(np.median(g("pelvis")[standing, 2]))
        assert pelvis_range[0] < height < pelvis_range[1], (motion.source, height)
        stats["pelvis_standing"] = height
    return stats


@pytest.fixture(scope="module")
def cmu_clips(shared: Path) -> list:
    files = sorted((shared / "data" / "mocap" / "cmu").glob("*/*.bvh"))
    start = time.perf_counter()
    clips = [load_mocap(f) for f in files]
    print(f"\nloaded {len(clips)} CMU clips in {time.perf_counter() - start:.2f} s")
    return clips


@pytest.fixture(scope="module")
def reactidle_clips(shared: Path) -> list:
    files = sorted((shared / "data" / "mocap" / "reactidle").glob("*.bvh"))
    return [load_mocap(f) for f in files]


@pytest.mark.shared
def test_cmu_all_clips_load(cmu_clips: list) -> None:
    assert len(cmu_clips) == 98
    for motion in cmu_clips:
        assert motion.skeleton == "cmu_mb2"
        assert motion.fps == 120.0
        assert motion.n_joints == 31 + 7  # 31 joints + 7 End Sites
        assert motion.n_frames > 100


@pytest.mark.shared
def test_cmu_geometry(cmu_clips: list) -> None:
    heights = []
    for motion in cmu_clips:
        stats = check_geometry(motion, pelvis_range=(0.6, 1.4), femur_range=(0.35, 0.55))
        if stats["n_standing"] >= 10:
            heights.append(stats["pelvis_standing"])
        # Feet reach the floor (z = 0) at some point (playground clips climb a lot).
        lowest = motion.positions[:, :, 2].min(axis=1)
        assert -0.15 < np.percentile(lowest, 2) < 0.15, motion.source
        assert lowest.min() > -0.3, motion.source  # no reference / blank frame at the origin
        # Toes point forward (catches a mirrored axis conversion).
        names, p, _ = mapped_positions(motion, load_mapping("cmu_mb2"))
        g = lambda n: p[:, names.index(n)]  # noqa: E731
        forward = np.cross(g("left_hip") - g("right_hip"), g("neck") - g("pelvis"))
        assert np.mean(np.sum(forward * (g("left_foot") - g("left_ankle")), axis=1)) > 0, motion.source
    assert len(heights) > 50
    assert 0.8 < np.median(heights) < 1.2


@pytest.mark.shared
def test_reactidle_all_clips_load(reactidle_clips: list) -> None:
    assert len(reactidle_clips) == 12
    for motion in reactidle_clips:
        assert motion.skeleton == "reactidle"
        assert motion.fps == 24.0
        assert motion.n_joints == 19 + 7  # 19 joints + 7 End Sites


@pytest.mark.shared
def test_reactidle_geometry(reactidle_clips: list) -> None:
    for motion in reactidle_clips:
        # Subjects' skeletons differ in size: hip height 0.64-0.92 m, femur 0.31-0.44 m.
        stats = check_geometry(motion, pelvis_range=(0.6, 1.0), femur_range=(0.28, 0.5))
        assert stats["n_standing"] > 0.9 * motion.n_frames  # idle standing
        # Root OFFSET + channels puts the toe tips on the floor.
        toes = motion.positions[:, [motion.joint_index("foot.L_end"), motion.joint_index("foot.R_end")], 2]
        assert abs(np.median(toes.min(axis=1))) < 0.05, motion.source
        left = motion.joint("thigh.L") - motion.joint("thigh.R")
        forward = np.cross(left, motion.joint("neck") - motion.joint("pelvis"))
        toe = motion.joint("foot.L_end") - motion.joint("foot.L")
        assert np.mean(np.sum(forward * toe, axis=1)) > 0, motion.source
