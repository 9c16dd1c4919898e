"""Tests for lemo_phys.io.keypoints: OpenPose JSON reading and writing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from lemo_phys.errors import InputError
from lemo_phys.io.keypoints import (
    BODY25_NAMES,
    Keypoints2D,
    read_keypoints,
    read_people,
    select_person,
    write_keypoints,
)


def _person(center: tuple[float, float], half_size: float, conf: float = 0.9, seed: int = 0) -> Keypoints2D:
    rng = np.random.default_rng(seed)
    kps = Keypoints2D.empty()
    kps.body[:, :2] = np.asarray(center) + rng.uniform(-half_size, half_size, size=(25, 2))
    kps.body[:, 2] = conf
    kps.hands[:, :, :2] = rng.uniform(0, 100, size=(2, 21, 2))
    kps.hands[:, :, 2] = 0.5
    kps.face[:, :2] = rng.uniform(0, 100, size=(70, 2))
    kps.face[:, 2] = 0.7
    return kps


def _write_raw(path: Path, people: list[dict]) -> Path:
    path.write_text(json.dumps({"version": 1.3, "people": people}))
    return path


def test_body25_names() -> None:
    assert len(BODY25_NAMES) == 25 and len(set(BODY25_NAMES)) == 25
    assert BODY25_NAMES[0] == "Nose" and BODY25_NAMES[1] == "Neck" and BODY25_NAMES[8] == "MidHip"
    assert BODY25_NAMES.index("RAnkle") == 11 and BODY25_NAMES.index("LAnkle") == 14
    assert BODY25_NAMES[-1] == "RHeel" and BODY25_NAMES[19] == "LBigToe"


def test_round_trip_single_person(tmp_path: Path) -> None:
    kps = _person((500.0, 400.0), 100.0)
    path = write_keypoints(tmp_path / "f_keypoints.json", kps)
    data = json.loads(path.read_text())
    assert len(data["people"][0]["pose_keypoints_2d"]) == 75
    assert len(data["people"][0]["hand_left_keypoints_2d"]) == 63
    assert len(data["people"][0]["face_keypoints_2d"]) == 210
    back = read_keypoints(path)
    assert back.isclose(kps, atol=0.0)
    np.testing.assert_array_equal(back.left_hand, kps.hands[0])
    assert back.stacked().shape == (137, 3)


@settings(max_examples=25, deadline=None)
@given(body=arrays(np.float64, (25, 3), elements=st.floats(0.0, 4000.0, allow_subnormal=False)))
def test_round_trip_is_exact_for_any_values(body: np.ndarray) -> None:
    import tempfile

    kps = Keypoints2D.empty()
    kps.body[:] = body
    with tempfile.TemporaryDirectory() as folder:
        path = write_keypoints(Path(folder) / "k.json", kps)
        np.testing.assert_array_equal(read_keypoints(path, person=0).body, body)


def test_largest_person_is_chosen(tmp_path: Path) -> None:
    small = _person((300.0, 300.0), 30.0, seed=1)
    large = _person((900.0, 500.0), 200.0, seed=2)
    weak = _person((1500.0, 500.0), 400.0, conf=0.05, seed=3)  # below the confidence threshold
    path = write_keypoints(tmp_path / "k.json", [small, large, weak])
    assert read_keypoints(path).isclose(large)
    assert read_keypoints(path, person=0).isclose(small)
    assert read_keypoints(path, person=-1).isclose(weak)
    assert select_person(read_people(path)) == 1
    with pytest.raises(InputError, match=r"k\.json: person 3 requested but the file has 3 people"):
        read_keypoints(path, person=3)


def test_no_people_gives_zero_confidence(tmp_path: Path) -> None:
    path = write_keypoints(tmp_path / "k.json", [])
    kps = read_keypoints(path)
    assert not kps.has_person() and np.all(kps.stacked() == 0.0)
    assert read_people(path) == []
    assert kps.bbox() is None and kps.bbox_area() == 0.0
    with pytest.raises(InputError, match="0 people"):
        read_keypoints(path, person=0)


def test_missing_parts_read_as_zeros(tmp_path: Path) -> None:
    body = np.arange(75, dtype=float).tolist()
    path = _write_raw(tmp_path / "k.json", [{"pose_keypoints_2d": body, "face_keypoints_2d": []}])
    kps = read_keypoints(path)
    np.testing.assert_array_equal(kps.body.ravel(), body)
    assert np.all(kps.hands == 0.0) and np.all(kps.face == 0.0)


@pytest.mark.parametrize(
    ("person", "match"),
    [
        ({"pose_keypoints_2d": [1.0] * 74}, r"people\[0\]\.pose_keypoints_2d.*not a multiple of 3"),
        ({"pose_keypoints_2d": [1.0] * 54}, r"people\[0\]\.pose_keypoints_2d.*18 keypoints; expected 25"),
        ({"hand_left_keypoints_2d": [1.0] * 66}, r"people\[0\]\.hand_left_keypoints_2d.*expected 21"),
        ({"face_keypoints_2d": [1.0] * 204}, r"people\[0\]\.face_keypoints_2d.*expected 70"),
        ({"pose_keypoints_2d": [float("nan")] + [1.0] * 74}, r"people\[0\]\.pose_keypoints_2d.*NaN"),
        ({"pose_keypoints_2d": ["1"] + [1.0] * 74}, r"people\[0\]\.pose_keypoints_2d.*non-number"),
        ({"pose_keypoints_2d": [1.0, 1.0, -0.5] * 25}, r"people\[0\]\.pose_keypoints_2d.*negative confidence"),
        ({"pose_keypoints_2d": {"x": 1}}, r"people\[0\]\.pose_keypoints_2d.*must be a list"),
    ],
)
def test_bad_keypoint_lists_name_file_and_key(tmp_path: Path, person: dict, match: str) -> None:
    path = _write_raw(tmp_path / "bad_keypoints.json", [person])
    with pytest.raises(InputError, match=match) as info:
        read_keypoints(path)
    assert str(path) in str(info.value)


def test_nan_in_the_second_person_names_that_person(tmp_path: Path) -> None:
    good = {"pose_keypoints_2d": [1.0] * 75}
    bad = {"pose_keypoints_2d": [1.0] * 74 + [float("nan")]}
    path = _write_raw(tmp_path / "k.json", [good, bad])
    assert "NaN" in path.read_text()  # Python's json writes the NaN literal OpenPose never does
    with pytest.raises(InputError, match=r"people\[1\]\.pose_keypoints_2d"):
        read_keypoints(path)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('{"people": [', "malformed JSON"),
        ("[]", "no top-level key 'people'"),
        ('{"version": 1.3}', "no top-level key 'people'"),
        ('{"people": {}}', "'people' must be a list"),
        ('{"people": [3]}', r"people\[0\] must be a JSON object"),
    ],
)
def test_malformed_files_name_the_file(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad_keypoints.json"
    path.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_keypoints(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        read_keypoints(tmp_path / "nope_keypoints.json")


def test_keypoints2d_validates_shapes() -> None:
    with pytest.raises(ValueError, match="body"):
        Keypoints2D(np.zeros((18, 3)), np.zeros((2, 21, 3)), np.zeros((70, 3)))
    with pytest.raises(ValueError, match="NaN"):
        Keypoints2D(np.full((25, 3), np.nan), np.zeros((2, 21, 3)), np.zeros((70, 3)))
    with pytest.raises(TypeError, match="Keypoints2D"):
        write_keypoints("unused.json", [np.zeros((25, 3))])  # type: ignore[list-item]
