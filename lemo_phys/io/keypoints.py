"""OpenPose 2D keypoint JSON files (BODY_25 body, 2 x 21 hand and 70 face keypoints).

An OpenPose file is ``{"version": ..., "people": [person, ...]}`` where each person holds
flat lists ``[x0, y0, c0, x1, y1, c1, ...]``: ``pose_keypoints_2d`` (25 keypoints, BODY_25
order :data:`BODY25_NAMES`), ``hand_left_keypoints_2d`` and ``hand_right_keypoints_2d``
(21 each) and ``face_keypoints_2d`` (70). ``x``/``y`` are pixels of the image OpenPose ran on
(for PROX: the un-mirrored colour image, see :mod:`lemo_phys.io.prox`); ``c`` is a
confidence in [0, 1], and 0 means "not detected" (OpenPose then writes x = y = 0).

Missing keys or empty lists read as zeros with confidence 0. Anything else that is not
exactly the expected count, or holds NaN/inf, negative confidences or non-numbers, is an
:class:`InputError` naming the file and the key.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lemo_phys.errors import InputFileError, OptionError
from lemo_phys.utils.atomic import write_json

log = logging.getLogger(__name__)

BODY25_NAMES: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
    "MidHip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye",
    "LEye", "REar", "LEar", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
)  # fmt: skip
"""OpenPose BODY_25 keypoint names, in file order."""

NUM_BODY = 25
NUM_HAND = 21
NUM_FACE = 70

_PERSON_KEYS: dict[str, int] = {
    "pose_keypoints_2d": NUM_BODY,
    "hand_left_keypoints_2d": NUM_HAND,
    "hand_right_keypoints_2d": NUM_HAND,
    "face_keypoints_2d": NUM_FACE,
}

DEFAULT_MIN_CONFIDENCE = 0.1
"""Confidence above which a keypoint counts as detected when choosing the largest person."""


@dataclass(eq=False)
class Keypoints2D:
    """2D keypoints of one person in one image.

    Attributes:
        body: ``(25, 3)`` BODY_25 ``(x px, y px, confidence)``.
        hands: ``(2, 21, 3)``, index 0 = left hand, 1 = right hand.
        face: ``(70, 3)``.
    """

    body: np.ndarray
    hands: np.ndarray
    face: np.ndarray

    def __post_init__(self) -> None:
        for name, shape in (("body", (NUM_BODY, 3)), ("hands", (2, NUM_HAND, 3)), ("face", (NUM_FACE, 3))):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"Keypoints2D.{name} must have shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"Keypoints2D.{name} contains NaN or infinite values")
            setattr(self, name, arr)

    @classmethod
    def empty(cls) -> Keypoints2D:
        """No person: every keypoint at (0, 0) with confidence 0."""
        return cls(np.zeros((NUM_BODY, 3)), np.zeros((2, NUM_HAND, 3)), np.zeros((NUM_FACE, 3)))

    @property
    def left_hand(self) -> np.ndarray:
        """``(21, 3)`` left-hand keypoints."""
        return self.hands[0]

    @property
    def right_hand(self) -> np.ndarray:
        """``(21, 3)`` right-hand keypoints."""
        return self.hands[1]

    def has_person(self, min_confidence: float = DEFAULT_MIN_CONFIDENCE) -> bool:
        """Whether any body keypoint has confidence above ``min_confidence``."""
        return bool(np.any(self.body[:, 2] > min_confidence))

    def bbox(self, min_confidence: float = DEFAULT_MIN_CONFIDENCE) -> np.ndarray | None:
        """``(4,)`` ``[x_min, y_min, x_max, y_max]`` (px) of confident body keypoints, or None."""
        confident = self.body[self.body[:, 2] > min_confidence, :2]
        if confident.shape[0] == 0:
            return None
        return np.concatenate([confident.min(axis=0), confident.max(axis=0)])

    def bbox_area(self, min_confidence: float = DEFAULT_MIN_CONFIDENCE) -> float:
        """Area (px^2) of :meth:`bbox`; 0 when no body keypoint is confident."""
        box = self.bbox(min_confidence)
        if box is None:
            return 0.0
        return float((box[2] - box[0]) * (box[3] - box[1]))

    def stacked(self) -> np.ndarray:
        """``(137, 3)``: body (25), left hand (21), right hand (21), face (70)."""
        return np.concatenate([self.body, self.hands[0], self.hands[1], self.face], axis=0)

    def isclose(self, other: Keypoints2D, atol: float = 1e-9) -> bool:
        """Whether all keypoints agree within ``atol``."""
        return bool(np.allclose(self.stacked(), other.stacked(), rtol=0.0, atol=atol))


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------


def _load(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(f"{path}: keypoint file not found") from None
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{path}: not UTF-8 text ({exc})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputFileError(f"{path}: malformed JSON ({exc})") from None


def _parse_keypoint_list(values: Any, count: int, path: Path, key: str) -> np.ndarray:
    """Parse one flat ``[x, y, c, ...]`` list into ``(count, 3)``; empty/None -> zeros."""
    if values is None or (isinstance(values, list) and len(values) == 0):
        return np.zeros((count, 3))
    if not isinstance(values, list):
        raise InputFileError(f"{path}: key '{key}' must be a list of numbers, got {type(values).__name__}")
    if len(values) % 3 != 0:
        raise InputFileError(
            f"{path}: key '{key}' has {len(values)} values, not a multiple of 3 (x, y, confidence)"
        )
    if len(values) != 3 * count:
        raise InputFileError(
            f"{path}: key '{key}' has {len(values) // 3} keypoints; expected {count} "
            f"({3 * count} values)"
        )
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        bad = next(v for v in values if not isinstance(v, (int, float)) or isinstance(v, bool))
        raise InputFileError(f"{path}: key '{key}' holds a non-number {bad!r}")
    if not all(math.isfinite(v) for v in values):
        raise InputFileError(f"{path}: key '{key}' contains NaN or infinite values")
    arr = np.asarray(values, dtype=np.float64).reshape(count, 3)
    if np.any(arr[:, 2] < 0.0):
        raise InputFileError(f"{path}: key '{key}' has a negative confidence {arr[:, 2].min()}")
    return arr


def _parse_person(person: Any, path: Path, where: str) -> Keypoints2D:
    if not isinstance(person, dict):
        raise InputFileError(f"{path}: {where} must be a JSON object, got {type(person).__name__}")
    arrays = {
        key: _parse_keypoint_list(person.get(key), count, path, f"{where}.{key}")
        for key, count in _PERSON_KEYS.items()
    }
    return Keypoints2D(
        body=arrays["pose_keypoints_2d"],
        hands=np.stack([arrays["hand_left_keypoints_2d"], arrays["hand_right_keypoints_2d"]]),
        face=arrays["face_keypoints_2d"],
    )


def read_people(path: str | os.PathLike[str]) -> list[Keypoints2D]:
    """Every person in an OpenPose JSON file, in file order (possibly none).

    Raises:
        InputError: unreadable or malformed file, a missing ``people`` list, or a bad
            keypoint list (the message names the file and ``people[j].<key>``).
    """
    path = Path(path)
    data = _load(path)
    if not isinstance(data, dict) or "people" not in data:
        raise InputFileError(f"{path}: not an OpenPose keypoint file (no top-level key 'people')")
    people = data["people"]
    if not isinstance(people, list):
        raise InputFileError(f"{path}: key 'people' must be a list, got {type(people).__name__}")
    return [_parse_person(person, path, f"people[{j}]") for j, person in enumerate(people)]


def select_person(
    people: Sequence[Keypoints2D], min_confidence: float = DEFAULT_MIN_CONFIDENCE
) -> int | None:
    """Index of the person whose confident body keypoints span the largest box.

    Ties (e.g. several people with a single confident keypoint) go to the larger summed
    body confidence, then to the earlier person. None when ``people`` is empty.
    """
    if len(people) == 0:
        return None
    scores = [(p.bbox_area(min_confidence), float(p.body[:, 2].sum())) for p in people]
    return max(range(len(people)), key=lambda j: (scores[j], -j))


def read_keypoints(
    path: str | os.PathLike[str],
    person: Literal["largest"] | int = "largest",
    min_confidence: float = DEFAULT_MIN_CONFIDENCE,
) -> Keypoints2D:
    """Read one person's keypoints from an OpenPose JSON file.

    Args:
        path: the ``*_keypoints.json`` file.
        person: ``"largest"`` (see :func:`select_person`) or an index into ``people``.
        min_confidence: confidence threshold used by ``"largest"``.

    Returns:
        The person's keypoints. With ``"largest"`` and no people in the file,
        :meth:`Keypoints2D.empty` (all confidences 0) -- check :meth:`Keypoints2D.has_person`.

    Raises:
        InputError: see :func:`read_people`; also an integer ``person`` out of range.
    """
    path = Path(path)
    people = read_people(path)
    if person == "largest":
        chosen = select_person(people, min_confidence)
        if chosen is None:
            log.debug("%s: no people", path)
            return Keypoints2D.empty()
        if len(people) > 1:
            log.debug("%s: %d people, using people[%d] (largest box)", path, len(people), chosen)
        return people[chosen]
    if isinstance(person, bool) or not isinstance(person, int):
        raise OptionError(f"person must be 'largest' or an integer index, got {person!r}")
    if not -len(people) <= person < len(people):
        raise InputFileError(f"{path}: person {person} requested but the file has {len(people)} people")
    return people[person]


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def _person_payload(kps: Keypoints2D) -> dict[str, Any]:
    return {
        "person_id": [-1],
        "pose_keypoints_2d": kps.body.reshape(-1).tolist(),
        "face_keypoints_2d": kps.face.reshape(-1).tolist(),
        "hand_left_keypoints_2d": kps.hands[0].reshape(-1).tolist(),
        "hand_right_keypoints_2d": kps.hands[1].reshape(-1).tolist(),
        "pose_keypoints_3d": [],
        "face_keypoints_3d": [],
        "hand_left_keypoints_3d": [],
        "hand_right_keypoints_3d": [],
    }


def write_keypoints(path: str | os.PathLike[str], kps: Keypoints2D | Sequence[Keypoints2D]) -> Path:
    """Write an OpenPose (version 1.3 layout) JSON file atomically.

    Args:
        path: destination ``*_keypoints.json``.
        kps: one person, or a sequence of people (an empty sequence writes ``"people": []``).
    """
    people = [kps] if isinstance(kps, Keypoints2D) else list(kps)
    for j, person in enumerate(people):
        if not isinstance(person, Keypoints2D):
            raise TypeError(f"write_keypoints: people[{j}] is a {type(person).__name__}, not Keypoints2D")
    return write_json(path, {"version": 1.3, "people": [_person_payload(p) for p in people]}, indent=None)
