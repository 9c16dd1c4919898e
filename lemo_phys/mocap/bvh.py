"""BVH (Biovision hierarchy) reader with vectorised forward kinematics.

Supports any channel order per joint (0 to 6 channels, e.g. 3 rotations or 3 positions
+ 3 rotations), several ROOTs and End Sites. Euler channels are intrinsic rotations in
the order listed (``Zrotation Yrotation Xrotation`` -> ``R = Rz @ Ry @ Rx``), degrees.

Translation of a joint in its parent's frame: its OFFSET, except that position channels,
when present, replace the OFFSET components they name. For the root, the mapping option
``bvh_root_position: offset_plus_channels`` instead adds the channels to the OFFSET (some
exporters write the root's rest height in OFFSET and only the displacement in channels).

End Sites become joints named ``<parent>_end`` (``_end2``, ... for further ones) so that
e.g. a toe tip or head top is available; they carry no channels.

Some exports start with a reference pose (e.g. every CMU "mb2" and "Daz-friendly" clip):
with ``reference_frame=True`` (mapping key ``bvh_reference_frame``) frame 0 is dropped, and
so are all-zero blank rows right after it (logged).

Units and up axis come from the skeleton's mapping, declared (``units_to_metres: 0.01``,
``up_axis: y``) or measured per file (``auto``, :func:`detect_units_and_up`).
"""

from __future__ import annotations

import io
import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict, Unpack

import numpy as np

from lemo_phys.errors import (
    InputError,
    InputFileError,
    OptionError,
    UnknownSkeletonError,
)
from lemo_phys.mocap.skeleton import R_ZUP_FROM_YUP, SkeletonMotion, snap_fps
from lemo_phys.mocap.skeletons import detect_skeleton

log = logging.getLogger(__name__)

CHANNEL_NAMES: tuple[str, ...] = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
END_SITE_SUFFIX = "_end"
_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


@dataclass(frozen=True, eq=False)
class BvhJoint:
    """One HIERARCHY entry.

    ``offset`` is ``(3,)`` in file units; ``channels`` the channel names in file order;
    ``channel_start`` the first column of this joint's channels in the MOTION rows;
    ``line`` the line of its ROOT / JOINT / End Site keyword.
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...]
    channel_start: int
    is_end_site: bool
    line: int


@dataclass(frozen=True, eq=False)
class BvhData:
    """A parsed BVH file: hierarchy plus the raw ``(T, C)`` channel values (file units, degrees)."""

    path: str
    joints: tuple[BvhJoint, ...]
    frame_time: float
    motion: np.ndarray

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of all joints (End Sites included), parents first."""
        return tuple(j.name for j in self.joints)

    @property
    def parents(self) -> np.ndarray:
        """``(J,)`` parent indices, -1 for roots."""
        return np.array([j.parent for j in self.joints], dtype=np.int64)

    @property
    def fps(self) -> float:
        """Frame rate from ``Frame Time`` (snapped to an integer when within 1e-4)."""
        return snap_fps(1.0 / self.frame_time)

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.motion.shape[0])


class _Tokens:
    """Whitespace tokens of the HIERARCHY section with their 1-based line numbers."""

    def __init__(self, lines: list[str], path: str) -> None:
        self.path = path
        self.items: list[tuple[str, int]] = []
        for line_no, line in enumerate(lines, start=1):
            self.items.extend((tok, line_no) for tok in line.split())
        self.pos = 0

    def error(self, message: str, line: int | None = None) -> InputError:
        if line is None:
            line = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return InputError(f"{self.path} line {line}: {message}")

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            last_line = self.items[-1][1] if self.items else 1
            raise self.error(f"file ends early: expected {what}", last_line)
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def expect(self, keyword: str) -> int:
        tok, line = self.next(f"'{keyword}'")
        if tok != keyword:
            raise self.error(f"expected '{keyword}', got '{tok}'", line)
        return line


class _HierarchyParser:
    """Recursive-descent parser for the HIERARCHY section."""

    def __init__(self, tokens: _Tokens) -> None:
        self.tok = tokens
        self.joints: list[BvhJoint] = []
        self.n_channels = 0

    def parse(self) -> list[BvhJoint]:
        self.tok.expect("HIERARCHY")
        if self.tok.peek() != "ROOT":
            tok, line = self.tok.next("'ROOT'")
            raise self.tok.error(f"expected 'ROOT', got '{tok}'", line)
        while self.tok.peek() == "ROOT":
            _, line = self.tok.next("'ROOT'")
            name, _ = self.tok.next("a root joint name")
            self._joint(name, parent=-1, line=line, is_end_site=False)
        if self.tok.peek() is not None:
            tok, line = self.tok.next("'MOTION'")
            raise self.tok.error(f"expected 'ROOT' or 'MOTION', got '{tok}'", line)
        return self.joints

    def _offset(self) -> np.ndarray:
        line = self.tok.expect("OFFSET")
        values: list[float] = []
        while len(values) < 3:
            tok, _ = self.tok.next("an OFFSET value")
            try:
                values.append(float(tok))
            except ValueError:
                raise self.tok.error(f"expected 3 OFFSET values, got {len(values)} (then '{tok}')", line) from None
        nxt = self.tok.peek()
        if nxt is not None and _is_float(nxt):
            raise self.tok.error("OFFSET has more than 3 values", line)
        offset = np.array(values, dtype=np.float64)
        if not np.isfinite(offset).all():
            raise self.tok.error(f"OFFSET is not finite: {values}", line)
        return offset

    def _channels(self) -> tuple[str, ...]:
        line = self.tok.expect("CHANNELS")
        count_tok, count_line = self.tok.next("the channel count")
        if not count_tok.isdigit():
            raise self.tok.error(f"expected a channel count after CHANNELS, got '{count_tok}'", count_line)
        count = int(count_tok)
        names: list[str] = []
        for _ in range(count):
            name, name_line = self.tok.next("a channel name")
            if name not in CHANNEL_NAMES:
                if name.endswith(("position", "rotation")):
                    raise self.tok.error(
                        f"unknown channel name '{name}' (channel names are {', '.join(CHANNEL_NAMES)})", name_line
                    )
                raise self.tok.error(f"CHANNELS says {count} but lists {len(names)} names before '{name}'", line)
            if name in names:
                raise self.tok.error(f"channel '{name}' listed twice", name_line)
            names.append(name)
        if self.tok.peek() in CHANNEL_NAMES:
            raise self.tok.error(f"CHANNELS says {count} but lists more channel names", line)
        return tuple(names)

    def _joint(self, name: str, parent: int, line: int, is_end_site: bool) -> None:
        self.tok.expect("{")
        offset = self._offset()
        channels: tuple[str, ...] = ()
        if not is_end_site and self.tok.peek() == "CHANNELS":
            channels = self._channels()
        index = len(self.joints)
        self.joints.append(
            BvhJoint(
                name=name,
                parent=parent,
                offset=offset,
                channels=channels,
                channel_start=self.n_channels,
                is_end_site=is_end_site,
                line=line,
            )
        )
        self.n_channels += len(channels)
        while True:
            tok, tok_line = self.tok.next("'}'")
            if tok == "}":
                return
            if is_end_site:
                raise self.tok.error(f"expected '}}' to close End Site, got '{tok}'", tok_line)
            if tok == "JOINT":
                child, _ = self.tok.next("a joint name")
                self._joint(child, parent=index, line=tok_line, is_end_site=False)
            elif tok == "End":
                site, site_line = self.tok.next("'Site'")
                if site != "Site":
                    raise self.tok.error(f"expected 'End Site', got 'End {site}'", site_line)
                n_sites = sum(1 for j in self.joints if j.parent == index and j.is_end_site)
                site_name = name + END_SITE_SUFFIX + (str(n_sites + 1) if n_sites else "")
                self._joint(site_name, parent=index, line=tok_line, is_end_site=True)
            else:
                raise self.tok.error(f"expected 'JOINT', 'End Site' or '}}' in joint '{name}', got '{tok}'", tok_line)


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


_FRAMES_RE = re.compile(r"^\s*Frames:\s*(\S+)\s*$")
_FRAME_TIME_RE = re.compile(r"^\s*Frame\s+Time:\s*(\S+)\s*$")


def _find_motion_line(lines: list[str], path: str) -> int:
    """0-based index of the ``MOTION`` line."""
    for i, line in enumerate(lines):
        if line.strip() == "MOTION":
            return i
    raise InputFileError(f"{path}: no 'MOTION' section (is this a BVH file?)")


def _parse_motion_header(lines: list[str], motion_idx: int, path: str) -> tuple[int, float, int]:
    """Parse ``Frames:`` and ``Frame Time:``; returns (n_frames, frame_time, first data line index)."""
    idx = motion_idx + 1
    if idx >= len(lines):
        raise InputFileError(f"{path} line {motion_idx + 1}: file ends after 'MOTION'; expected 'Frames: N'")
    m = _FRAMES_RE.match(lines[idx])
    if not m or not m.group(1).isdigit():
        raise InputFileError(f"{path} line {idx + 1}: expected 'Frames: N', got '{lines[idx].strip()}'")
    n_frames = int(m.group(1))
    idx += 1
    if idx >= len(lines):
        raise InputFileError(f"{path} line {idx}: file ends early; expected 'Frame Time: seconds'")
    m = _FRAME_TIME_RE.match(lines[idx])
    if not m:
        raise InputFileError(f"{path} line {idx + 1}: expected 'Frame Time: seconds', got '{lines[idx].strip()}'")
    try:
        frame_time = float(m.group(1))
    except ValueError:
        raise InputFileError(f"{path} line {idx + 1}: Frame Time '{m.group(1)}' is not a number") from None
    if not math.isfinite(frame_time) or frame_time <= 0:
        raise InputFileError(f"{path} line {idx + 1}: Frame Time must be a positive number of seconds, got {frame_time}")
    return n_frames, frame_time, idx + 1


def _diagnose_motion(lines: list[str], first: int, n_channels: int, path: str) -> InputError:
    """Find the first bad MOTION line (slow path, only after the fast parser failed)."""
    for i in range(first, len(lines)):
        values = lines[i].split()
        if not values:
            continue
        if len(values) != n_channels:
            return InputError(f"{path} line {i + 1}: expected {n_channels} channel values, got {len(values)}")
        for k, tok in enumerate(values):
            try:
                float(tok)
            except ValueError:
                return InputError(f"{path} line {i + 1}: non-numeric value '{tok}' in column {k + 1}")
    return InputError(f"{path}: could not read the MOTION values")


def _data_line_numbers(lines: list[str], first: int) -> list[int]:
    """1-based line numbers of the non-blank MOTION data lines."""
    return [i + 1 for i in range(first, len(lines)) if lines[i].strip()]


def _parse_motion(
    lines: list[str], first: int, n_channels: int, n_frames: int, frames_line: int, path: str
) -> np.ndarray:
    """``(T, C)`` channel values of the data lines ``lines[first:]``; checks count and finiteness."""
    if n_channels == 0:
        raise InputFileError(f"{path}: the hierarchy has no channels, so there is no motion to read")
    text = "\n".join(lines[first:])
    if not text.strip():
        raise InputFileError(f"{path} line {frames_line}: no frame lines after 'Frame Time' (Frames says {n_frames})")
    try:
        values = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        raise _diagnose_motion(lines, first, n_channels, path) from None
    if values.shape[1] != n_channels:
        raise _diagnose_motion(lines, first, n_channels, path)
    if values.shape[0] != n_frames:
        raise InputFileError(
            f"{path} line {frames_line}: frame count says {n_frames} but there are {values.shape[0]} frame lines"
        )
    finite = np.isfinite(values)
    if not finite.all():
        row, col = (int(v) for v in np.argwhere(~finite)[0])
        line_no = _data_line_numbers(lines, first)[row]
        raise InputFileError(f"{path} line {line_no}: non-finite value {values[row, col]} in column {col + 1}")
    return values


def parse_bvh(path: str | os.PathLike[str]) -> BvhData:
    """Parse a BVH file into its hierarchy and raw channel values (no kinematics).

    Raises :class:`InputError` naming the file and line for any malformation.
    """
    path_str = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise InputFileError(f"{path_str}: no such file") from None
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{path_str}: not a text file ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise InputFileError(f"{path_str}: cannot read: {exc}") from exc
    lines = text.splitlines()
    motion_idx = _find_motion_line(lines, path_str)
    joints = _HierarchyParser(_Tokens(lines[:motion_idx], path_str)).parse()
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        line = next(j.line for j in joints[::-1] if j.name == dup)
        raise InputFileError(f"{path_str} line {line}: joint name '{dup}' used twice")
    n_channels = sum(len(j.channels) for j in joints)
    n_frames, frame_time, first = _parse_motion_header(lines, motion_idx, path_str)
    motion = _parse_motion(lines, first, n_channels, n_frames, motion_idx + 2, path_str)
    return BvhData(path=path_str, joints=tuple(joints), frame_time=frame_time, motion=motion)


def drop_reference_frame(data: BvhData) -> BvhData:
    """Drop frame 0 (a reference pose) and the all-zero blank rows that directly follow it.

    Raises :class:`InputError` when nothing would be left.
    """
    motion = data.motion[1:]
    blank = np.all(motion == 0.0, axis=1)
    n_blank = int(np.argmin(blank)) if not blank.all() else motion.shape[0]
    if n_blank:
        log.warning("%s: dropping %d all-zero blank frame(s) after the reference frame", data.path, n_blank)
    motion = motion[n_blank:]
    if motion.shape[0] == 0:
        raise InputFileError(f"{data.path}: no motion frames after the reference frame")
    log.debug("%s: dropped the reference frame 0", data.path)
    return BvhData(path=data.path, joints=data.joints, frame_time=data.frame_time, motion=motion)


def _axis_rotation(axis: int, angle_rad: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` rotation matrices about coordinate ``axis`` (0=x, 1=y, 2=z) by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    i, k = ((1, 2), (2, 0), (0, 1))[axis]
    m = np.zeros(angle_rad.shape + (3, 3), dtype=np.float64)
    m[..., axis, axis] = 1.0
    m[..., i, i] = c
    m[..., k, k] = c
    m[..., i, k] = -s
    m[..., k, i] = s
    return m


def euler_to_matrix(seq: str, angles_deg: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` matrices of intrinsic Euler rotations ``seq`` (e.g. ``"ZYX"``), angles ``(T, len(seq))`` degrees.

    ``R = R_seq[0] @ R_seq[1] @ ...``: the same as
    ``scipy.spatial.transform.Rotation.from_euler(seq.upper(), angles, degrees=True).as_matrix()``
    (checked in the tests) but about 7x faster, which matters for 100+ clips of 31 joints.
    """
    angles_rad = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    r_local = _axis_rotation(_AXIS_INDEX[seq[0]], angles_rad[:, 0])
    for k in range(1, len(seq)):
        r_local = r_local @ _axis_rotation(_AXIS_INDEX[seq[k]], angles_rad[:, k])
    return r_local


def _local_rotation(joint: BvhJoint, motion: np.ndarray) -> np.ndarray | None:
    """``(T, 3, 3)`` rotation of ``joint`` relative to its parent, or None without rotation channels."""
    rot = [(k, c[0]) for k, c in enumerate(joint.channels) if c.endswith("rotation")]
    if not rot:
        return None
    cols = [joint.channel_start + k for k, _ in rot]
    seq = "".join(axis for _, axis in rot)  # intrinsic, in the order the file lists them
    return euler_to_matrix(seq, motion[:, cols])


def _local_translation(joint: BvhJoint, motion: np.ndarray, scale: float, add_to_offset: bool) -> np.ndarray:
    """``(T, 3)`` translation of ``joint`` in its parent's frame, metres (before the up-axis turn)."""
    n_frames = motion.shape[0]
    t_joint_in_parent = np.broadcast_to(joint.offset * scale, (n_frames, 3)).copy()
    for k, channel in enumerate(joint.channels):
        if channel.endswith("position"):
            axis = _AXIS_INDEX[channel[0]]
            values = motion[:, joint.channel_start + k] * scale
            t_joint_in_parent[:, axis] = t_joint_in_parent[:, axis] + values if add_to_offset else values
    return t_joint_in_parent


def forward_kinematics(data: BvhData, scale: float = 1.0, root_position: str = "channels") -> np.ndarray:
    """Joint positions ``(T, J, 3)`` in the file's own axes, ``scale`` * file units.

    Vectorised over frames (one loop over joints). ``root_position`` is ``"channels"``
    (root position channels replace its OFFSET) or ``"offset_plus_channels"``.
    """
    if root_position not in ("channels", "offset_plus_channels"):
        raise ValueError(f"root_position must be 'channels' or 'offset_plus_channels', got {root_position!r}")
    n_frames = data.n_frames
    p_joint_in_file = np.empty((n_frames, len(data.joints), 3), dtype=np.float64)
    # Orientation of each joint frame in the file frame; None = identity (saves work).
    r_joint_in_file: list[np.ndarray | None] = []
    for j, joint in enumerate(data.joints):
        is_root = joint.parent < 0
        add = is_root and root_position == "offset_plus_channels"
        t_joint_in_parent = _local_translation(joint, data.motion, scale, add)
        r_joint_in_parent = _local_rotation(joint, data.motion)
        if is_root:
            p_joint_in_file[:, j] = t_joint_in_parent
            r_joint_in_file.append(r_joint_in_parent)
            continue
        r_parent_in_file = r_joint_in_file[joint.parent]
        p_parent_in_file = p_joint_in_file[:, joint.parent]
        if r_parent_in_file is None:
            p_joint_in_file[:, j] = p_parent_in_file + t_joint_in_parent
            r_joint_in_file.append(r_joint_in_parent)
            continue
        p_joint_in_file[:, j] = p_parent_in_file + np.einsum("tij,tj->ti", r_parent_in_file, t_joint_in_parent)
        if r_joint_in_parent is None:
            r_joint_in_file.append(r_parent_in_file)
        else:
            r_joint_in_file.append(r_parent_in_file @ r_joint_in_parent)
    return p_joint_in_file


def to_world(p_in_file: np.ndarray, up_axis: str) -> np.ndarray:
    """Turn ``(..., 3)`` positions with ``up_axis`` ("y" or "z") into world z-up."""
    if up_axis == "z":
        return p_in_file
    if up_axis == "y":
        return p_in_file @ R_ZUP_FROM_YUP.T
    raise ValueError(f"up_axis must be 'y' or 'z', got {up_axis!r}")


class BvhSettings(TypedDict, total=False):
    """Keyword settings of :func:`bvh_to_motion` / :func:`read_bvh` (defaults there)."""

    scale: float
    up_axis: str
    root_position: str
    reference_frame: bool
    skeleton: str


def bvh_to_motion(
    data: BvhData,
    *,
    scale: float = 1.0,
    up_axis: str = "y",
    root_position: str = "channels",
    reference_frame: bool = False,
    skeleton: str = "unknown",
) -> SkeletonMotion:
    """Run forward kinematics on parsed ``data`` and return metres, world z-up positions."""
    if not (math.isfinite(scale) and scale > 0):
        raise OptionError(f"{data.path}: scale must be positive and finite, got {scale!r}")
    if reference_frame:
        data = drop_reference_frame(data)
    p_joint_in_world = to_world(forward_kinematics(data, scale, root_position), up_axis)
    return SkeletonMotion(
        name=Path(data.path).stem,
        joint_names=data.joint_names,
        parents=data.parents,
        positions=p_joint_in_world,
        fps=data.fps,
        skeleton=skeleton,
        source=data.path,
    )


def read_bvh(path: str | os.PathLike[str], **settings: Unpack[BvhSettings]) -> SkeletonMotion:
    """Read a BVH file with explicit settings (no skeleton detection): :func:`parse_bvh`, then
    :func:`bvh_to_motion` with ``settings`` (``scale``: metres per file unit; ``up_axis``: the
    file's up axis, "y" or "z"; ``root_position``: ``"channels"`` or ``"offset_plus_channels"``;
    ``reference_frame``: drop frame 0 and blank rows after it; ``skeleton``: the mapping id to
    record). Returns positions ``(T, J, 3)`` metres world z-up, End Sites included as
    ``<parent>_end``.
    """
    return bvh_to_motion(parse_bvh(path), **settings)


def _chain_length(data: BvhData, child: int, ancestor: int) -> float:
    """Sum of the OFFSET lengths (file units) from joint ``child`` up to ``ancestor``; -1 if not an ancestor."""
    length, j = 0.0, child
    while j != ancestor:
        if j < 0:
            return -1.0
        length += float(np.linalg.norm(data.joints[j].offset))
        j = data.joints[j].parent
    return length


def detect_units_and_up(data: BvhData, mapping) -> tuple[float, str]:
    """``(metres per unit, up axis)`` of ``data`` for a mapping with ``auto`` units or up axis.

    Measured on the left leg (the mapping's ``left_hip`` and ``left_ankle`` sources): the unit
    is the one of :data:`~lemo_phys.mocap.skeletons.AUTO_UNITS` (metres, inches, centimetres,
    millimetres) that makes the thigh + shin bones 0.5-1.2 m long; the up axis is the axis
    (y or z) the leg points down along in the rest pose (zero rotations), or, when the rest
    pose does not stand (bones along local x, as in LAFAN1-style rigs), in the median frame
    of the motion. Declared values in the mapping are kept. :class:`InputError` when the
    file cannot be told apart (the message says to declare the value in the mapping).
    """
    from lemo_phys.mocap.skeletons import AUTO_UNITS

    index = mapping.resolve(data.joint_names)
    src = {j.canonical: j.sources[0] for j in mapping.joints}
    hip, ankle = index[src["left_hip"]], index[src["left_ankle"]]
    scale = mapping.units_to_metres
    if scale is None:
        leg = _chain_length(data, ankle, hip)
        if leg <= 0:
            raise InputFileError(f"{data.path}: joint {data.joint_names[hip]!r} is not above {data.joint_names[ankle]!r}: cannot measure the leg")
        fits = [(name, m) for name, m in AUTO_UNITS.items() if 0.5 <= leg * m <= 1.2]
        if len(fits) != 1:
            raise InputFileError(
                f"{data.path}: cannot tell the units: the leg ({data.joint_names[hip]} -> {data.joint_names[ankle]}) is {leg:.4g} file units long; "
                f"declare units_to_metres in {mapping.path}"
            )
        scale = fits[0][1]
        log.info("%s: units detected: %s (leg %.4g units = %.2f m)", data.path, fits[0][0], leg, leg * scale)
    up = mapping.up_axis
    if up == "auto":
        rest = np.zeros((len(data.joints), 3))
        for j, joint in enumerate(data.joints):
            rest[j] = joint.offset + (rest[joint.parent] if joint.parent >= 0 else 0.0)
        v = rest[ankle] - rest[hip]
        how = "rest pose"
        if not (np.abs(v[1:]).max() > 0.8 * np.linalg.norm(v) and v[1 + int(np.argmax(np.abs(v[1:])))] < 0):
            p = forward_kinematics(data, 1.0, mapping.bvh_root_position)
            v = np.median(p[:, ankle] - p[:, hip], axis=0)
            how = "median frame"
        axis = int(np.argmax(np.abs(v)))
        if axis == 0 or v[axis] >= 0 or abs(v[axis]) < 0.7 * np.linalg.norm(v):
            raise InputFileError(f"{data.path}: cannot tell the up axis (the leg points along {np.round(v / np.linalg.norm(v), 2).tolist()}); declare up_axis in {mapping.path}")
        up = "yz"[axis - 1]
        log.info("%s: up axis detected: %s (leg direction in the %s)", data.path, up, how)
    return float(scale), up


def load_bvh(path: str | os.PathLike[str]) -> SkeletonMotion:
    """Read a BVH file, detecting its skeleton and using that mapping's units, axes and root convention.

    Units and up axis declared ``auto`` in the mapping are measured (:func:`detect_units_and_up`).
    Raises :class:`~lemo_phys.errors.UnknownSkeletonError` when no mapping matches its joints.
    """
    from lemo_phys.mocap.skeletons import load_mapping

    data = parse_bvh(path)
    try:
        mapping = load_mapping(detect_skeleton(data.joint_names))
    except UnknownSkeletonError as exc:
        raise UnknownSkeletonError(f"{data.path}: {exc}") from None
    if abs(data.fps - mapping.fps) > 1e-6 * mapping.fps:
        log.info("%s: %.4g fps, the '%s' skeleton is nominally %.4g fps", data.path, data.fps, mapping.id, mapping.fps)
    scale, up_axis = mapping.units_to_metres, mapping.up_axis
    if scale is None or up_axis == "auto":
        scale, up_axis = detect_units_and_up(data, mapping)
    return bvh_to_motion(
        data,
        scale=scale,
        up_axis=up_axis,
        root_position=mapping.bvh_root_position,
        reference_frame=mapping.bvh_reference_frame,
        skeleton=mapping.id,
    )


__all__ = [
    "BvhData",
    "BvhJoint",
    "bvh_to_motion",
    "detect_units_and_up",
    "drop_reference_frame",
    "euler_to_matrix",
    "forward_kinematics",
    "load_bvh",
    "parse_bvh",
    "read_bvh",
    "to_world",
]
