"""AMASS-style ``.npz`` body-model motion files: reading genuine AMASS, reading/writing ours.

Genuine AMASS files come in two layouts, both read by :func:`read_amass`:

* SMPL-H (``poses (T, 156)`` = root + 21 body + 30 hand joints, axis-angle; ``trans
  (T, 3)``; ``betas (16,)``; ``gender``; ``mocap_framerate``; often ``dmpls``);
* SMPL-X (``root_orient (T, 3)``, ``pose_body (T, 63)``, ``pose_hand (T, 90)``,
  ``pose_jaw (T, 3)``, ``pose_eye (T, 6)``, ``trans``, ``betas``, ``gender``,
  ``mocap_frame_rate``, ``surface_model_type``).

Our own files (:func:`write_motion_npz`, format version 2) hold, all in metres, world
z-up, axis-angle, the keys AMASS-era tools read plus ours:

=========================  =====================================================
key                        content
=========================  =====================================================
``trans``                  ``(T, 3)`` root-joint translation, in the body model's
                           own convention (SMPL's: see README)
``root_orient``            ``(T, 3)`` root orientation, axis-angle
``poses``                  ``(T, 3 * len(poses_joint_names))`` **root first**, laid
                           out as AMASS lays it out: the SMPL-X order
                           (``(T, 165)`` = 55 x 3: root, 21 body, jaw, 2 eyes,
                           2 x 15 fingers) for Anny and SMPL-X motion, SMPL-H's
                           ``(T, 156)`` for SMPL-H, SMPL's ``(T, 72)`` for SMPL;
                           joints the motion has no rotation for are zero. So
                           ``poses[:, :3]`` is the root and ``poses[:, 3:66]``
                           the 21 body joints, as stock AMASS loaders read it. A
                           motion whose joints are not SMPL joints gets
                           ``root + joint_names`` instead.
``poses_joint_names``      names of the ``poses`` columns (3 each), root first
``pose_body``              ``(T, 63)`` the 21 body joints (``left_hip`` …
                           ``right_wrist``) = ``poses[:, 3:66]`` (SMPL layouts)
``pose_jaw``, ``pose_eye`` ``(T, 3)``, ``(T, 6)`` (SMPL-X layout) and
``pose_hand``              ``(T, 90)`` (SMPL-X and SMPL-H layouts): slices of
                           ``poses``, zero unless the motion rotates those joints
``betas``                  ``(S,)`` shape parameters (Anny: six phenotype values,
                           **not** SMPL shape coefficients)
``mocap_frame_rate``       frames per second (also written as ``mocap_framerate``)
``gender``, ``body_model`` strings (e.g. ``"neutral"``, ``"anny"``)
``surface_model_type``     the body model again (``"anny"``, ``"smplx"``, …), the
                           key AMASS SMPL-X files use
``joint_names``            ``(J,)`` the joints the motion rotates (in memory:
                           :attr:`AmassMotion.poses` holds them, root excluded)
``lemo_phys_format_version`` ``2``; files without it (version 1) have ``poses
                           (T, J*3)`` = the ``joint_names`` joints only
``markers``                optional ``(T, M, 3)`` with ``marker_names (M,)``
``joints``                 optional ``(T, K, 3)`` joint positions with
                           ``joint_positions_names (K,)``
``contacts``               optional ``(T, C)`` bool (usually C = 4) with
                           ``contact_names (C,)``
``conventions``            JSON string ``{"up": "z", "units": "metres",
                           "quaternion_order": "wxyz", "rotation":
                           "axis-angle", "fps": ...}``
=========================  =====================================================

Anny motion is not SMPL: its joints are named and ordered as SMPL's and rotate the same
way (each relative to its parent, in world-aligned rest axes), so SMPL tools read its
*skeleton motion*, but its ``betas`` are Anny phenotypes and its rest skeleton is Anny's, so
an SMPL body built from the file has the wrong shape (``body_model``/``surface_model_type``
say ``anny``). With ``--body-model smplx`` the files are SMPL-X motion that a stock SMPL-X
loader poses exactly (``tests/test_peer_amass_loader.py``).

Float arrays keep float32 or float64 as given (other numbers become float64). Any other
array in a file is kept in :attr:`AmassMotion.extras` and written back.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lemo_phys.errors import InputError, InputFileError
from lemo_phys.body.model import CANONICAL_JOINTS
from lemo_phys.utils.atomic import write_npz

log = logging.getLogger(__name__)

_HAND_FINGERS = ("index", "middle", "pinky", "ring", "thumb")
LEFT_HAND_JOINTS: tuple[str, ...] = tuple(f"left_{f}{i}" for f in _HAND_FINGERS for i in (1, 2, 3))
RIGHT_HAND_JOINTS: tuple[str, ...] = tuple(f"right_{f}{i}" for f in _HAND_FINGERS for i in (1, 2, 3))
#: SMPL joints (24): the 22 canonical ones plus the two hands.
SMPL_JOINT_NAMES: tuple[str, ...] = CANONICAL_JOINTS + ("left_hand", "right_hand")
#: SMPL-H joints (52): 22 body + 15 left-hand + 15 right-hand.
SMPLH_JOINT_NAMES: tuple[str, ...] = CANONICAL_JOINTS + LEFT_HAND_JOINTS + RIGHT_HAND_JOINTS
#: SMPL-X joints (55): 22 body + jaw + eyes + 15 left-hand + 15 right-hand.
SMPLX_JOINT_NAMES: tuple[str, ...] = (
    CANONICAL_JOINTS + ("jaw", "left_eye_smplhf", "right_eye_smplhf") + LEFT_HAND_JOINTS + RIGHT_HAND_JOINTS
)
#: Pose blocks of a SMPL-X AMASS file, in joint order, with the joints they hold.
SMPLX_POSE_PARTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("pose_body", SMPLX_JOINT_NAMES[1:22]),
    ("pose_jaw", SMPLX_JOINT_NAMES[22:23]),
    ("pose_eye", SMPLX_JOINT_NAMES[23:25]),
    ("pose_hand", SMPLX_JOINT_NAMES[25:55]),
)

#: Root-first AMASS pose layouts (the column blocks of ``poses``), by body-model family.
AMASS_POSE_LAYOUTS: dict[str, tuple[str, ...]] = {
    "smplx": SMPLX_JOINT_NAMES,
    "smplh": SMPLH_JOINT_NAMES,
    "smpl": SMPL_JOINT_NAMES,
}
_LAYOUT_BY_WIDTH: dict[int, str] = {3 * len(v): k for k, v in AMASS_POSE_LAYOUTS.items()}
#: Version of the files :func:`write_motion_npz` writes (key ``lemo_phys_format_version``).
FORMAT_VERSION = 2
ANNY_NOTE = (
    "Anny motion is not SMPL: joints named, ordered and rotated as SMPL's (SMPL tools read the skeleton motion), "
    "but betas are Anny phenotypes and the rest skeleton is Anny's (an SMPL body built from this file has the wrong shape)"
)

CONVENTIONS_FIXED: dict[str, str] = {
    "up": "z",
    "units": "metres",
    "quaternion_order": "wxyz",
    "rotation": "axis-angle",
}

_KNOWN_KEYS = frozenset(
    {
        "trans", "root_orient", "poses", "betas", "mocap_frame_rate", "mocap_framerate", "gender",
        "body_model", "joint_names", "markers", "marker_names", "joints", "joint_positions_names",
        "contacts", "contact_names", "conventions", "poses_joint_names", "pose_body", "pose_jaw", "pose_eye",
        "pose_hand", "surface_model_type", "lemo_phys_format_version",
    }
)
_EXTRA_KEY_RE = re.compile(r"^[A-Za-z0-9_]+$")


def _check_name(value: Any, what: str, where: str, allow_empty: bool = False) -> str:
    if not isinstance(value, str):
        raise InputFileError(f"{where}: {what} must be a string, got {type(value).__name__}")
    if "\x00" in value or (not value and not allow_empty):
        raise InputFileError(f"{where}: {what} must be a non-empty string without NUL characters, got {value!r}")
    return value


def _check_names(values: Any, key: str, where: str) -> tuple[str, ...]:
    names = tuple(values)
    for name in names:
        _check_name(name, f"an entry of '{key}'", where)
    if len(set(names)) != len(names):
        raise InputFileError(f"{where}: key '{key}' has duplicate names")
    return names


def _float_array(value: Any, key: str, where: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a float array with the given shape (None = any), all finite.

    float32 and float64 are kept as they are (float32 keeps marker files compact); other
    numeric types become float64.
    """
    arr = np.ascontiguousarray(value)  # a view into a wider array (poses[:, 3:66]) would stay strided
    if arr.dtype.kind not in "fiu":
        raise InputFileError(f"{where}: key '{key}' must be numeric, got dtype {arr.dtype}")
    if arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise InputFileError(f"{where}: key '{key}' has shape {arr.shape}, expected {want}")
    if not np.isfinite(arr).all():
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise InputFileError(f"{where}: key '{key}' has a non-finite value at index {idx}")
    return arr


@dataclass(frozen=True, eq=False)
class AmassMotion:
    """Body-model motion: shapes ``(T, ...)`` metres, world z-up, axis-angle (see module doc).

    ``poses`` ``(T, 3 * len(joint_names))``; optional groups (``markers``/``marker_names``,
    ``joints``/``joint_positions_names``, ``contacts``/``contact_names``) are both set or
    both None. ``extras`` holds other arrays found in a file. Validated on construction
    (:class:`InputError` naming ``source`` and the key).
    """

    trans: np.ndarray
    root_orient: np.ndarray
    poses: np.ndarray
    betas: np.ndarray
    fps: float
    gender: str
    body_model: str
    joint_names: tuple[str, ...]
    markers: np.ndarray | None = None
    marker_names: tuple[str, ...] | None = None
    joints: np.ndarray | None = None
    joint_positions_names: tuple[str, ...] | None = None
    contacts: np.ndarray | None = None
    contact_names: tuple[str, ...] | None = None
    extras: Mapping[str, np.ndarray] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or "<AmassMotion>"
        setattr_ = object.__setattr__
        trans = _float_array(self.trans, "trans", where, (None, 3))
        n_frames = trans.shape[0]
        if n_frames < 1:
            raise InputFileError(f"{where}: key 'trans' has no frames (T = 0)")
        setattr_(self, "trans", trans)
        setattr_(self, "root_orient", _float_array(self.root_orient, "root_orient", where, (n_frames, 3)))
        names = _check_names(self.joint_names, "joint_names", where)
        setattr_(self, "joint_names", names)
        poses = np.asarray(self.poses)
        if poses.ndim == 2 and poses.shape[1] != 3 * len(names) and poses.shape[1] in _LAYOUT_BY_WIDTH:
            # a file's root-first AMASS ``poses`` given with its ``joint_names``: pick those joints
            layout = AMASS_POSE_LAYOUTS[_LAYOUT_BY_WIDTH[poses.shape[1]]]
            if set(names) <= set(layout[1:]):
                poses = from_root_first(poses, layout, names, self.root_orient, where)
        setattr_(self, "poses", _float_array(poses, "poses", where, (n_frames, 3 * len(names))))
        setattr_(self, "betas", _float_array(self.betas, "betas", where, (None,)))
        if isinstance(self.fps, bool) or not isinstance(self.fps, (int, float, np.floating, np.integer)):
            raise InputFileError(f"{where}: key 'mocap_frame_rate' must be a number, got {self.fps!r}")
        fps = float(self.fps)
        if not math.isfinite(fps) or fps <= 0:
            raise InputFileError(f"{where}: key 'mocap_frame_rate' must be positive and finite, got {fps}")
        setattr_(self, "fps", fps)
        _check_name(self.gender, "key 'gender'", where)
        _check_name(self.body_model, "key 'body_model'", where)
        self._validate_group("markers", "marker_names", n_frames, where)
        self._validate_group("joints", "joint_positions_names", n_frames, where)
        self._validate_contacts(n_frames, where)
        self._validate_extras(where)

    def _validate_group(self, key: str, names_key: str, n_frames: int, where: str) -> None:
        values, names = getattr(self, key), getattr(self, names_key)
        if values is None and names is None:
            return
        if values is None or names is None:
            raise InputFileError(f"{where}: keys '{key}' and '{names_key}' must be given together")
        names = _check_names(names, names_key, where)
        object.__setattr__(self, names_key, names)
        object.__setattr__(self, key, _float_array(values, key, where, (n_frames, len(names), 3)))

    def _validate_contacts(self, n_frames: int, where: str) -> None:
        if self.contacts is None and self.contact_names is None:
            return
        if self.contacts is None or self.contact_names is None:
            raise InputFileError(f"{where}: keys 'contacts' and 'contact_names' must be given together")
        names = _check_names(self.contact_names, "contact_names", where)
        contacts = np.asarray(self.contacts)
        if contacts.dtype.kind in "iu" and np.isin(contacts, (0, 1)).all():
            contacts = contacts.astype(bool)
        if contacts.dtype != np.bool_:
            raise InputFileError(f"{where}: key 'contacts' must be boolean, got dtype {contacts.dtype}")
        if contacts.shape != (n_frames, len(names)):
            raise InputFileError(f"{where}: key 'contacts' has shape {contacts.shape}, expected ({n_frames}, {len(names)})")
        object.__setattr__(self, "contact_names", names)
        object.__setattr__(self, "contacts", contacts)

    def _validate_extras(self, where: str) -> None:
        extras: dict[str, np.ndarray] = {}
        for key, value in dict(self.extras).items():
            if key in _KNOWN_KEYS or not _EXTRA_KEY_RE.match(key):
                raise InputFileError(f"{where}: extra key {key!r} clashes with a standard key or is not a plain name")
            arr = np.asarray(value)
            if arr.dtype.kind == "O":
                raise InputFileError(f"{where}: extra key '{key}' holds Python objects; only plain arrays are supported")
            extras[key] = arr
        object.__setattr__(self, "extras", extras)

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.trans.shape[0])

    @property
    def conventions(self) -> dict[str, Any]:
        """The ``conventions`` record written to files: axes, units, rotation format, fps."""
        return {**CONVENTIONS_FIXED, "fps": self.fps}


# --------------------------------------------------------------------------- pose layouts


def pose_layout(body_model: str, joint_names: tuple[str, ...]) -> tuple[str, tuple[str, ...]]:
    """``(layout id, column joint names, root first)`` of the ``poses`` written for a motion:
    the AMASS layout of its family (SMPL-X for Anny, SMPL-X and others, SMPL-H for
    ``smplh``, SMPL for ``smpl``) holding every one of ``joint_names``, else ``("custom",
    ("root",) + joint_names)``."""
    order = {"smplh": ("smplh", "smplx"), "smpl": ("smpl", "smplh", "smplx")}.get(body_model, ("smplx", "smplh", "smpl"))
    for layout_id in order:
        layout = AMASS_POSE_LAYOUTS[layout_id]
        if set(joint_names) <= set(layout[1:]):
            return layout_id, layout
    return "custom", ("root",) + tuple(joint_names)


def to_root_first(root_orient: np.ndarray, poses: np.ndarray, joint_names: tuple[str, ...], layout: tuple[str, ...]) -> np.ndarray:
    """``(T, 3 * len(layout))`` root-first poses (root, then each ``layout[1:]`` joint, zero
    where ``joint_names`` has none) from ``root_orient (T, 3)`` and ``poses (T, 3J)``; the
    dtype of ``poses``."""
    T = len(root_orient)
    full = np.zeros((T, 3 * len(layout)), dtype=poses.dtype)
    full[:, :3] = root_orient
    col = {n: i for i, n in enumerate(layout[1:], start=1)}
    for j, name in enumerate(joint_names):
        full[:, 3 * col[name] : 3 * col[name] + 3] = poses[:, 3 * j : 3 * j + 3]
    return full


def from_root_first(full: Any, layout: tuple[str, ...], joint_names: tuple[str, ...], root_orient: Any, where: str) -> np.ndarray:
    """``(T, 3J)`` poses of ``joint_names`` out of root-first ``full (T, 3 * len(layout))``.

    :class:`InputError` when a joint is not in the layout or the root columns
    ``full[:, :3]`` disagree with ``root_orient`` (one was edited without the other)."""
    full = _float_array(full, "poses", where, (None, 3 * len(layout)))
    col = {n: i for i, n in enumerate(layout[1:], start=1)}
    missing = [n for n in joint_names if n not in col]
    if missing:
        raise InputFileError(f"{where}: key 'joint_names' lists {missing}, which the columns of key 'poses' do not hold")
    root = np.asarray(root_orient)
    if root.shape == (len(full), 3) and root.dtype.kind in "fiu":
        bad = np.flatnonzero(~(np.abs(full[:, :3] - root.astype(full.dtype)) <= 1e-6 * (1 + np.abs(root))).all(axis=1))
        if bad.size:
            raise InputFileError(
                f"{where}: key 'poses' root columns [:, :3] differ from key 'root_orient' at frame {int(bad[0])}; "
                "the file was edited inconsistently"
            )
    idx = np.array([3 * col[n] + k for n in joint_names for k in range(3)], dtype=np.int64)
    return full[:, idx]


# --------------------------------------------------------------------------- reading


def _load_npz(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` (read eagerly); truncated/corrupt archives -> :class:`InputError`."""
    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
        if not magic.startswith((b"PK", b"\x93NUMPY")):
            what = "an empty file" if not magic else "not a zip archive"
            raise InputFileError(f"{path}: not a readable .npz archive ({what}; truncated, corrupt or another format?)")
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise InputFileError(f"{path}: is a single .npy array, not an .npz archive")
        with npz:
            return {key: npz[key] for key in npz.files}
    except InputError:
        raise
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputFileError(f"{path}: is a directory, not an .npz file") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
        raise InputFileError(f"{path}: not a readable .npz archive (truncated or corrupt?): {exc}") from None


def _required(arrays: Mapping[str, np.ndarray], key: str, where: str, layout: str) -> np.ndarray:
    if key not in arrays:
        raise InputFileError(f"{where}: missing key '{key}' ({layout} layout); keys present: {', '.join(sorted(arrays))}")
    return arrays[key]


def _scalar_str(arr: np.ndarray, key: str, where: str) -> str:
    if arr.size != 1 or arr.dtype.kind not in "US":
        raise InputFileError(f"{where}: key '{key}' must be a single string, got dtype {arr.dtype} shape {arr.shape}")
    value = arr.reshape(()).item()
    if isinstance(value, bytes):
        try:
            value = value.decode("utf-8")
        except UnicodeDecodeError:
            raise InputFileError(f"{where}: key '{key}' is not UTF-8 text") from None
    return str(value)


def _scalar_float(arr: np.ndarray, key: str, where: str) -> float:
    if arr.size != 1 or arr.dtype.kind not in "fiu":
        raise InputFileError(f"{where}: key '{key}' must be a single number, got dtype {arr.dtype} shape {arr.shape}")
    return float(arr.reshape(()).item())


def _names(arr: np.ndarray, key: str, where: str) -> tuple[str, ...]:
    if arr.ndim != 1 or (arr.size and arr.dtype.kind not in "US"):
        raise InputFileError(
            f"{where}: key '{key}' must be a 1-D array of strings, got dtype {arr.dtype} shape {arr.shape}"
        )
    return tuple(v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in arr.tolist())


def _frame_rate(arrays: Mapping[str, np.ndarray], where: str) -> float:
    """``mocap_frame_rate`` or ``mocap_framerate`` (they must agree when both are present)."""
    rates = {k: _scalar_float(arrays[k], k, where) for k in ("mocap_frame_rate", "mocap_framerate") if k in arrays}
    if not rates:
        raise InputFileError(f"{where}: missing key 'mocap_frame_rate' (or 'mocap_framerate')")
    values = list(rates.values())
    if len(values) == 2 and values[0] != values[1]:
        raise InputFileError(f"{where}: 'mocap_frame_rate' {values[0]} and 'mocap_framerate' {values[1]} disagree")
    return values[0]


def _optional_pair(arrays: Mapping[str, np.ndarray], key: str, names_key: str, where: str) -> tuple[Any, Any]:
    values = arrays.get(key)
    names = arrays.get(names_key)
    return values, (None if names is None else _names(names, names_key, where))


def _extras(arrays: Mapping[str, np.ndarray], used: set[str]) -> dict[str, np.ndarray]:
    return {k: v for k, v in arrays.items() if k not in used}


def _check_conventions(raw: np.ndarray, fps: float, where: str) -> None:
    text = _scalar_str(raw, "conventions", where)
    try:
        conv = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputFileError(f"{where}: key 'conventions' is not valid JSON: {exc.msg}") from None
    if not isinstance(conv, dict):
        raise InputFileError(f"{where}: key 'conventions' must be a JSON object")
    for name, expected in CONVENTIONS_FIXED.items():
        if name in conv and conv[name] != expected:
            raise InputFileError(f"{where}: key 'conventions' says {name}={conv[name]!r}; only {expected!r} is supported")
    if "fps" in conv and (not isinstance(conv["fps"], (int, float)) or abs(float(conv["fps"]) - fps) > 1e-9 * fps):
        raise InputFileError(f"{where}: key 'conventions' fps {conv['fps']!r} differs from mocap_frame_rate {fps}")


def _format_version(arrays: Mapping[str, np.ndarray], where: str) -> int:
    if "lemo_phys_format_version" not in arrays:
        return 1
    value = _scalar_float(arrays["lemo_phys_format_version"], "lemo_phys_format_version", where)
    if value not in (1, 2):
        raise InputFileError(
            f"{where}: key 'lemo_phys_format_version' is {value:g}; this lemo-phys reads versions 1 and 2 (a newer lemo-phys wrote it?)"
        )
    return int(value)


def _our_poses(arrays: Mapping[str, np.ndarray], names: tuple[str, ...], where: str) -> np.ndarray:
    """In-memory poses ``(T, 3J)`` of our file: version 2 root-first (``poses_joint_names``,
    else the AMASS layout of its width), version 1 as stored."""
    raw = np.asarray(_required(arrays, "poses", where, "lemo-phys"))
    version = _format_version(arrays, where)
    if "poses_joint_names" in arrays:
        layout = _names(arrays["poses_joint_names"], "poses_joint_names", where)
    elif raw.ndim == 2 and (version >= 2 or raw.shape[1] != 3 * len(names)) and raw.shape[1] in _LAYOUT_BY_WIDTH:
        layout = AMASS_POSE_LAYOUTS[_LAYOUT_BY_WIDTH[raw.shape[1]]]  # detected by shape
    elif version >= 2:
        raise InputFileError(f"{where}: key 'poses' has shape {raw.shape}, expected (T, 165), (T, 156) or (T, 72), or a 'poses_joint_names' key")
    else:
        return raw  # version 1: the joint_names joints only
    n_frames = len(_float_array(_required(arrays, "trans", where, "lemo-phys"), "trans", where, (None, 3)))
    if n_frames < 1:
        raise InputFileError(f"{where}: key 'trans' has no frames (T = 0)")
    full = _float_array(raw, "poses", where, (n_frames, 3 * len(layout)))
    root = _float_array(_required(arrays, "root_orient", where, "lemo-phys"), "root_orient", where, (n_frames, 3))
    if "pose_body" in arrays and tuple(layout[1:22]) == CANONICAL_JOINTS[1:]:
        body = _float_array(arrays["pose_body"], "pose_body", where, (n_frames, 63))
        bad = np.flatnonzero(~(np.abs(full[:, 3:66] - body.astype(full.dtype)) <= 1e-6 * (1 + np.abs(body))).all(axis=1))
        if bad.size:
            raise InputFileError(f"{where}: key 'pose_body' differs from key 'poses' [:, 3:66] at frame {int(bad[0])}; the file was edited inconsistently")
    return from_root_first(full, layout, names, root, where)


def _read_ours(arrays: Mapping[str, np.ndarray], where: str) -> AmassMotion:
    layout = "lemo-phys"
    fps = _frame_rate(arrays, where)
    joint_names = _names(_required(arrays, "joint_names", where, layout), "joint_names", where)
    markers, marker_names = _optional_pair(arrays, "markers", "marker_names", where)
    joints, joint_positions_names = _optional_pair(arrays, "joints", "joint_positions_names", where)
    contacts, contact_names = _optional_pair(arrays, "contacts", "contact_names", where)
    motion = AmassMotion(
        trans=_required(arrays, "trans", where, layout),
        root_orient=_required(arrays, "root_orient", where, layout),
        poses=_our_poses(arrays, joint_names, where),
        betas=_required(arrays, "betas", where, layout),
        fps=fps,
        gender=_scalar_str(_required(arrays, "gender", where, layout), "gender", where),
        body_model=_scalar_str(arrays["body_model"], "body_model", where),
        joint_names=joint_names,
        markers=markers,
        marker_names=marker_names,
        joints=joints,
        joint_positions_names=joint_positions_names,
        contacts=contacts,
        contact_names=contact_names,
        extras=_extras(arrays, set(_KNOWN_KEYS)),
        source=where,
    )
    _check_conventions(arrays["conventions"], motion.fps, where)
    return motion


def _read_amass_smplh(arrays: Mapping[str, np.ndarray], where: str) -> AmassMotion:
    layout = "AMASS SMPL-H"
    full = np.asarray(_required(arrays, "poses", where, layout))
    widths = {
        len(SMPLH_JOINT_NAMES) * 3: ("smplh", SMPLH_JOINT_NAMES),
        len(SMPL_JOINT_NAMES) * 3: ("smpl", SMPL_JOINT_NAMES),
    }
    if full.ndim != 2 or full.shape[1] not in widths:
        raise InputFileError(
            f"{where}: key 'poses' has shape {full.shape}, expected (T, 156) (SMPL-H) or (T, 72) (SMPL)"
        )
    body_model, names = widths[full.shape[1]]
    return AmassMotion(
        trans=_required(arrays, "trans", where, layout),
        root_orient=full[:, :3],
        poses=full[:, 3:],
        betas=_required(arrays, "betas", where, layout),
        fps=_frame_rate(arrays, where),
        gender=_scalar_str(_required(arrays, "gender", where, layout), "gender", where),
        body_model=body_model,
        joint_names=names[1:],
        extras=_extras(arrays, {"trans", "poses", "betas", "gender", "mocap_framerate", "mocap_frame_rate"}),
        source=where,
    )


def _read_amass_smplx(arrays: Mapping[str, np.ndarray], where: str) -> AmassMotion:
    layout = "AMASS SMPL-X"
    used = {
        "trans", "root_orient", "betas", "gender", "mocap_frame_rate", "mocap_framerate", "surface_model_type", "poses",
    }
    parts = [(key, names) for key, names in SMPLX_POSE_PARTS if key in arrays]
    if parts:
        blocks, names = [], []
        for key, part_names in parts:
            block = np.asarray(arrays[key])
            if block.ndim != 2 or block.shape[1] != 3 * len(part_names):
                raise InputFileError(f"{where}: key '{key}' has shape {block.shape}, expected (T, {3 * len(part_names)})")
            blocks.append(block)
            names.extend(part_names)
            used.add(key)
        if len({b.shape[0] for b in blocks}) != 1:
            raise InputFileError(f"{where}: pose blocks {[k for k, _ in parts]} have different frame counts")
        poses = np.concatenate(blocks, axis=1)
        root_orient = _required(arrays, "root_orient", where, layout)
    else:
        full = np.asarray(_required(arrays, "poses", where, layout))
        if full.ndim != 2 or full.shape[1] != 3 * len(SMPLX_JOINT_NAMES):
            raise InputFileError(f"{where}: key 'poses' has shape {full.shape}, expected (T, 165) (SMPL-X)")
        poses, names = full[:, 3:], list(SMPLX_JOINT_NAMES[1:])
        root_orient = arrays["root_orient"] if "root_orient" in arrays else full[:, :3]
    body_model = "smplx"
    if "surface_model_type" in arrays:
        body_model = _scalar_str(arrays["surface_model_type"], "surface_model_type", where)
    return AmassMotion(
        trans=_required(arrays, "trans", where, layout),
        root_orient=root_orient,
        poses=poses,
        betas=_required(arrays, "betas", where, layout),
        fps=_frame_rate(arrays, where),
        gender=_scalar_str(_required(arrays, "gender", where, layout), "gender", where),
        body_model=body_model,
        joint_names=tuple(names),
        extras=_extras(arrays, used),
        source=where,
    )


#: a root further than this from the origin (metres) means the file is not in metres
MAX_TRANS_M = 100.0


def check_metres(motion: AmassMotion, where: str = "", max_trans_m: float = MAX_TRANS_M) -> AmassMotion:
    """Raise :class:`InputError` when ``motion.trans`` ``(T, 3)`` is clearly not metres (a
    root more than ``max_trans_m`` metres from the origin, e.g. a millimetre file); else
    return ``motion``. For commands that put the body into a scene."""
    far = float(np.abs(motion.trans).max())
    if far > max_trans_m:
        raise InputFileError(
            f"{where or motion.source}: key 'trans' reaches {far:.0f} m from the origin; motion files are in metres "
            "(millimetres or centimetres? divide trans by 1000 or 100)"
        )
    return motion


def _warn_if_not_metres(motion: AmassMotion, where: str) -> AmassMotion:
    far = float(np.abs(motion.trans).max())
    if far > MAX_TRANS_M:
        log.warning(
            "%s: key 'trans' reaches %.0f m from the origin; motion files are in metres "
            "(millimetres or centimetres? divide trans by 1000 or 100)", where, far,
        )
    return motion


def read_amass(path: str | os.PathLike[str]) -> AmassMotion:
    """Read an AMASS (SMPL-H or SMPL-X layout) or lemo-phys motion ``.npz``.

    Raises :class:`InputError` naming the file (and key) for a missing, truncated or
    corrupt archive, missing keys, wrong shapes, non-finite values or inconsistent T.
    Values are returned exactly as stored; a ``trans`` more than :data:`MAX_TRANS_M` metres
    from the origin (a millimetre file?) logs a warning -- :func:`check_metres` makes it an error.
    """
    where = str(path)
    arrays = _load_npz(path)
    if "body_model" in arrays and "conventions" in arrays:
        return _warn_if_not_metres(_read_ours(arrays, where), where)
    if "surface_model_type" in arrays or "pose_body" in arrays or "root_orient" in arrays:
        return _warn_if_not_metres(_read_amass_smplx(arrays, where), where)
    if "poses" in arrays:
        return _warn_if_not_metres(_read_amass_smplh(arrays, where), where)
    raise InputFileError(
        f"{where}: neither an AMASS nor a lemo-phys motion file (no 'poses', 'pose_body' or 'body_model' key); "
        f"keys present: {', '.join(sorted(arrays)) or '(none)'}"
    )


# --------------------------------------------------------------------------- writing


def _str_array(names: tuple[str, ...]) -> np.ndarray:
    return np.array(list(names), dtype=str) if names else np.zeros(0, dtype="<U1")


def file_conventions(motion: AmassMotion) -> dict[str, Any]:
    """The ``conventions`` record of a written file: :attr:`AmassMotion.conventions` plus the
    ``poses`` layout and, for Anny, that it is not SMPL."""
    layout_id, _ = pose_layout(motion.body_model, motion.joint_names)
    conv: dict[str, Any] = {
        **motion.conventions,
        "poses": f"root first, 3 columns per poses_joint_names entry ({layout_id} layout); poses[:, :3] = root_orient",
        "format_version": FORMAT_VERSION,
    }
    if motion.body_model == "anny":
        conv["body_model_note"] = ANNY_NOTE
    return conv


def motion_arrays(motion: AmassMotion) -> dict[str, np.ndarray]:
    """The arrays :func:`write_motion_npz` stores, by key (format version 2, see module doc)."""
    layout_id, layout = pose_layout(motion.body_model, motion.joint_names)
    full = to_root_first(motion.root_orient, motion.poses, motion.joint_names, layout)
    arrays: dict[str, np.ndarray] = dict(motion.extras)
    arrays.update(
        trans=motion.trans,
        root_orient=motion.root_orient,
        poses=full,
        poses_joint_names=_str_array(layout),
        betas=motion.betas,
        mocap_frame_rate=np.array(motion.fps, dtype=np.float64),
        mocap_framerate=np.array(motion.fps, dtype=np.float64),
        gender=np.array(motion.gender),
        body_model=np.array(motion.body_model),
        surface_model_type=np.array(motion.body_model),
        joint_names=_str_array(motion.joint_names),
        lemo_phys_format_version=np.array(FORMAT_VERSION, dtype=np.int64),
        conventions=np.array(json.dumps(file_conventions(motion), sort_keys=True)),
    )
    if layout_id != "custom":
        arrays["pose_body"] = full[:, 3:66]
    if layout_id == "smplx":
        arrays.update(pose_jaw=full[:, 66:69], pose_eye=full[:, 69:75], pose_hand=full[:, 75:165])
    elif layout_id == "smplh":
        arrays["pose_hand"] = full[:, 66:156]
    if motion.markers is not None and motion.marker_names is not None:
        arrays.update(markers=motion.markers, marker_names=_str_array(motion.marker_names))
    if motion.joints is not None and motion.joint_positions_names is not None:
        arrays.update(joints=motion.joints, joint_positions_names=_str_array(motion.joint_positions_names))
    if motion.contacts is not None and motion.contact_names is not None:
        arrays.update(contacts=motion.contacts, contact_names=_str_array(motion.contact_names))
    return arrays


def write_motion_npz(path: str | os.PathLike[str], motion: AmassMotion) -> Path:
    """Atomically write ``motion`` to ``path`` in our AMASS-compatible layout (see module doc)."""
    out = write_npz(path, motion_arrays(motion))
    log.debug("wrote %s (%d frames, %s)", out, motion.n_frames, motion.body_model)
    return out


__all__ = [
    "AMASS_POSE_LAYOUTS",
    "AmassMotion",
    "FORMAT_VERSION",
    "file_conventions",
    "from_root_first",
    "pose_layout",
    "to_root_first",
    "MAX_TRANS_M",
    "check_metres",
    "CONVENTIONS_FIXED",
    "SMPLH_JOINT_NAMES",
    "SMPLX_JOINT_NAMES",
    "SMPL_JOINT_NAMES",
    "motion_arrays",
    "read_amass",
    "write_motion_npz",
]
