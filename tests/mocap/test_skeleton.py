"""SkeletonMotion, resampling, skeleton detection, mapping files and load_mocap dispatch."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from lemo_phys.errors import ConfigError, InputError, UnknownSkeletonError
from lemo_phys.mocap.skeleton import SkeletonMotion, resample, snap_fps
from lemo_phys.mocap.skeletons import detect_skeleton
from lemo_phys.mocap.readers import load_mocap
from lemo_phys.mocap.skeletons import (
    CANONICAL_JOINTS,
    MAPPINGS_DIR,
    known_mappings,
    load_mapping,
    load_mapping_file,
    mapped_positions,
)


def make_motion(n_frames: int = 5, fps: float = 10.0, names: tuple[str, ...] = ("a", "b", "c"), **kw) -> SkeletonMotion:
    positions = np.arange(n_frames * len(names) * 3, dtype=np.float64).reshape(n_frames, len(names), 3)
    args = dict(
        name="m", joint_names=names, parents=np.array([-1] + [0] * (len(names) - 1)),
        positions=positions, fps=fps, skeleton="test", source="clip.bvh",
    )
    args.update(kw)
    return SkeletonMotion(**args)


# ----------------------------------------------------------------------------- SkeletonMotion


def test_motion_basics() -> None:
    m = make_motion(n_frames=4, fps=2.0)
    assert m.n_frames == 4 and m.n_joints == 3 and m.duration == 1.5
    np.testing.assert_allclose(m.times, [0, 0.5, 1.0, 1.5])
    np.testing.assert_array_equal(m.joint("b"), m.positions[:, 1])
    with pytest.raises(InputError, match="clip.bvh: no joint 'z'"):
        m.joint_index("z")


@pytest.mark.parametrize(
    "kw,message",
    [
        ({"positions": np.zeros((0, 3, 3))}, "no frames"),
        ({"positions": np.zeros((2, 2, 3))}, r"positions must be \(T, 3, 3\)"),
        ({"positions": np.full((2, 3, 3), np.nan)}, "non-finite joint position at frame 0"),
        ({"fps": 0.0}, "fps must be positive"),
        ({"fps": float("inf")}, "fps must be positive"),
        ({"parents": np.array([-1, 2, 0])}, "parent index 2"),
        ({"parents": np.array([-1.0, 0.0, 0.0])}, "parents must be"),
        ({"joint_names": ("a", "a", "c")}, "duplicate joint names"),
        ({"joint_names": ("a", "", "c")}, "non-empty strings"),
    ],
)
def test_motion_validation_names_file(kw: dict, message: str) -> None:
    with pytest.raises(InputError, match=message) as info:
        make_motion(**kw)
    assert "clip.bvh" in str(info.value)


def test_snap_fps() -> None:
    assert snap_fps(1 / 0.0083333) == 120.0
    assert snap_fps(1 / 0.016666) == 60.0
    assert snap_fps(1 / 0.041667) == 24.0
    assert snap_fps(29.97) == 29.97


# ----------------------------------------------------------------------------- resample


def test_resample_linear_motion_exactly() -> None:
    t = np.arange(11) / 10.0
    positions = np.stack([t, 2 * t, -t], axis=-1)[:, None, :]  # (11, 1, 3), linear in time
    m = SkeletonMotion("m", ("a",), np.array([-1]), positions, 10.0, "test", "x")
    r = resample(m, 4.0)
    assert r.fps == 4.0 and r.n_frames == 5  # t = 0, .25, .5, .75, 1.0
    np.testing.assert_allclose(r.positions[:, 0, 0], [0, 0.25, 0.5, 0.75, 1.0], atol=1e-12)
    np.testing.assert_allclose(r.positions[:, 0, 1], 2 * r.positions[:, 0, 0], atol=1e-12)
    up = resample(m, 30.0)
    assert up.n_frames == 31
    np.testing.assert_allclose(up.positions[:, 0, 0], np.arange(31) / 30.0, atol=1e-12)


def test_resample_bad_rate_and_single_frame() -> None:
    m = make_motion(n_frames=1)
    r = resample(m, 3.0)
    assert r.n_frames == 1
    np.testing.assert_array_equal(r.positions, m.positions)
    with pytest.raises(InputError, match="resample fps"):
        resample(m, -1.0)


@settings(max_examples=60, deadline=None)
@given(
    n_frames=st.integers(1, 60),
    fps_in=st.floats(1.0, 240.0),
    fps_out=st.floats(1.0, 240.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_resample_properties(n_frames: int, fps_in: float, fps_out: float, seed: int) -> None:
    positions = np.random.default_rng(seed).normal(size=(n_frames, 2, 3))
    m = SkeletonMotion("m", ("a", "b"), np.array([-1, 0]), positions, fps_in, "test", "x")
    r = resample(m, fps_out)
    # First frame kept exactly; every output time lies within the clip; no time is missed.
    np.testing.assert_array_equal(r.positions[0], positions[0])
    last_t = (r.n_frames - 1) / fps_out
    assert last_t <= m.duration + 1e-9
    assert last_t + 1 / fps_out > m.duration - 1e-9
    # When the clip's end falls on an output frame, the last frame is kept too.
    if math.isclose(m.duration * fps_out, round(m.duration * fps_out), abs_tol=1e-9):
        np.testing.assert_allclose(r.positions[-1], positions[-1], atol=1e-9)
    if (r.n_frames - 1) * fps_in == (n_frames - 1) * fps_out:  # exactly on the last input frame
        np.testing.assert_array_equal(r.positions[-1], positions[-1])
    # Linear interpolation never leaves the range of the input.
    assert r.positions.min() >= positions.min() - 1e-12
    assert r.positions.max() <= positions.max() + 1e-12
    # Resampling to the same rate is the identity.
    same = resample(m, fps_in)
    np.testing.assert_allclose(same.positions, positions, atol=1e-12)


# ----------------------------------------------------------------------------- mappings


def test_known_mappings_load() -> None:
    assert known_mappings() == ["cmu_amc", "cmu_daz", "cmu_mb2", "deepmimic_humanoid3d", "lafan1", "mixamo", "reactidle", "style100"]
    for mapping_id in known_mappings():
        mapping = load_mapping(mapping_id)
        assert mapping.id == mapping_id and mapping.up_axis in ("y", "z", "auto")
        assert mapping.units_to_metres is None or mapping.units_to_metres > 0  # None: 'auto'
        names = mapping.canonical_names
        assert set(names) <= set(CANONICAL_JOINTS)
        assert list(names) == [c for c in CANONICAL_JOINTS if c in names]  # canonical order
        for joint in mapping.joints:
            assert 0 < joint.weight <= 1.0
    assert load_mapping("cmu_mb2").units_to_metres == 0.056444
    assert load_mapping("mixamo").units_to_metres is None and load_mapping("mixamo").strip_namespace
    assert load_mapping("cmu_daz").units_to_metres == 0.01 and load_mapping("cmu_daz").bvh_reference_frame
    assert "left_foot" not in load_mapping("reactidle").canonical_names  # no toes
    dm = load_mapping("deepmimic_humanoid3d").canonical_names
    assert "left_collar" not in dm and "left_foot" not in dm


def test_canonical_joints() -> None:
    assert len(CANONICAL_JOINTS) == 22 and CANONICAL_JOINTS[0] == "pelvis" and CANONICAL_JOINTS[-1] == "right_wrist"


def test_detect_skeleton() -> None:
    for mapping_id in known_mappings():
        assert detect_skeleton(load_mapping(mapping_id).signature) == mapping_id
    with pytest.raises(UnknownSkeletonError) as info:
        detect_skeleton(["Root", "Spine", "Head"])
    message = str(info.value)
    assert "Root, Spine, Head" in message
    for mapping_id in known_mappings():
        assert mapping_id in message
    assert str(MAPPINGS_DIR) in message and "<id>.yaml" in message
    with pytest.raises(UnknownSkeletonError, match="no skeleton mapping 'nope'"):
        load_mapping("nope")


def _mapping_yaml(tmp_path: Path, **changes) -> Path:
    raw = yaml.safe_load((MAPPINGS_DIR / "reactidle.yaml").read_text())
    raw["id"] = "custom"
    raw.update(changes)
    path = tmp_path / "custom.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.mark.parametrize(
    "changes,message",
    [
        ({"joints": {"pelvis": "pelvis", "left_toe": "foot.L"}}, "unknown canonical joint 'left_toe'"),
        ({"joints": {"pelvis": {"source": "pelvis", "weight": -1}}}, "joints.pelvis.weight"),
        ({"joints": {"pelvis": {"src": "pelvis"}}}, "unknown keys"),
        ({"joints": {"pelvis": []}}, "non-empty list"),
        ({"joints": {"pelvis": ["a", "a"]}}, "twice"),
        ({"joints": {}}, "non-empty mapping"),
        ({"id": "other"}, "'id' must equal the file name"),
        ({"up_axis": "x"}, "'up_axis'"),
        ({"units_to_metres": "cm"}, "'units_to_metres' must be a number"),
        ({"strip_namespace": "yes"}, "'strip_namespace' must be true or false"),
        ({"fps": 0}, "'fps' must be a positive"),
        ({"bvh_root_position": "sideways"}, "'bvh_root_position'"),
        ({"bvh_reference_frame": "yes"}, "'bvh_reference_frame'"),
        ({"signatur": ["pelvis"]}, "unknown keys"),
    ],
)
def test_bad_mapping_names_yaml(tmp_path: Path, changes: dict, message: str) -> None:
    path = _mapping_yaml(tmp_path, **changes)
    with pytest.raises(ConfigError, match=message) as info:
        load_mapping_file(path)
    assert "custom.yaml" in str(info.value)


def test_mapping_missing_key_and_bad_yaml(tmp_path: Path) -> None:
    path = tmp_path / "custom.yaml"
    path.write_text("id: custom\njoints: {pelvis: a}\n")
    with pytest.raises(ConfigError, match="custom.yaml: missing required keys"):
        load_mapping_file(path)
    path.write_text("id: [custom\n")
    with pytest.raises(ConfigError, match="custom.yaml: not valid YAML"):
        load_mapping_file(path)


def test_mapped_positions_average_and_missing_source(tmp_path: Path) -> None:
    path = _mapping_yaml(
        tmp_path,
        signature=["a"],
        joints={"pelvis": {"source": ["a", "b"], "weight": 0.5}, "head": "c"},
    )
    mapping = load_mapping_file(path)
    motion = make_motion()
    names, positions, weights = mapped_positions(motion, mapping)
    assert names == ("pelvis", "head")
    np.testing.assert_allclose(positions[:, 0], 0.5 * (motion.positions[:, 0] + motion.positions[:, 1]))
    np.testing.assert_allclose(positions[:, 1], motion.positions[:, 2])
    np.testing.assert_allclose(weights, [0.5, 1.0])
    other = make_motion(names=("a", "b", "x"))
    with pytest.raises(InputError) as info:
        mapped_positions(other, mapping)
    assert "custom.yaml" in str(info.value) and "'c'" in str(info.value) and "clip.bvh" in str(info.value)


def test_ambiguous_detection(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import lemo_phys.mocap.skeletons as skeletons

    for mapping_id in ("one", "two"):
        raw = yaml.safe_load((MAPPINGS_DIR / "reactidle.yaml").read_text())
        raw.update(id=mapping_id, signature=["pelvis", "neck"])
        (tmp_path / f"{mapping_id}.yaml").write_text(yaml.safe_dump(raw))
    monkeypatch.setattr(skeletons, "MAPPINGS_DIR", tmp_path)
    with pytest.raises(ConfigError, match="ambiguous"):
        detect_skeleton(["pelvis", "neck"])


# ----------------------------------------------------------------------------- load_mocap


def test_load_mocap_bad_paths(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unsupported mocap file type '.fbx'"):
        load_mocap(tmp_path / "walk.fbx")
    with pytest.raises(InputError, match="walk.bvh: no such file"):
        load_mocap(tmp_path / "walk.bvh")


@pytest.mark.shared
def test_mapped_positions_on_each_dataset(shared: Path) -> None:
    """One clip per dataset: every mapping source exists and the canonical skeleton is plausible."""
    mocap = shared / "data" / "mocap"
    for path, skeleton in (
        (mocap / "cmu" / "02" / "02_01.bvh", "cmu_mb2"),
        (mocap / "reactidle" / "010_acted.bvh", "reactidle"),
        (mocap / "deepmimic" / "humanoid3d_walk.txt", "deepmimic_humanoid3d"),
    ):
        motion = load_mocap(path)
        assert motion.skeleton == skeleton
        names, p, weights = mapped_positions(motion, load_mapping(skeleton))
        assert p.shape == (motion.n_frames, len(names), 3) and weights.shape == (len(names),)
        z = {n: p[:, i, 2].mean() for i, n in enumerate(names)}
        assert z["neck"] > z["left_shoulder"] - 0.1 > z["pelvis"] > z["left_knee"] > z["left_ankle"]
        assert z["left_elbow"] > z["left_wrist"] - 0.05  # arms hang down on average
        # Left is +y of the body frame: left joints are on the left of the pelvis->neck axis.
        g = lambda n: p[:, names.index(n)]  # noqa: E731
        forward = np.cross(g("left_hip") - g("right_hip"), g("neck") - g("pelvis"))
        side = np.cross(np.array([0.0, 0.0, 1.0]), forward)  # left, horizontally
        shoulder_offset = g("left_shoulder") - g("right_shoulder")
        assert np.mean(np.sum(side * shoulder_offset, axis=1)) > 0, path
        # resample keeps the canonical skeleton consistent.
        r = resample(motion, 30.0)
        assert r.fps == 30.0 and abs(r.duration - motion.duration) < 1 / 30
