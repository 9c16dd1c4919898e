"""Reader and writer for PROX-style RGB-D recordings (Kinect v2).

Layout (``<root>`` is the dataset folder; ``<rec>`` = ``<Scene>_<subject>_<seq>``, e.g.
``N3OpenArea_00157_01``; the scene is the part before the first underscore)::

    <root>/recordings/<rec>/Color/<frame>.jpg            1920x1080 RGB, JPEG
    <root>/recordings/<rec>/Depth/<frame>.png            512x424 uint16, metres = value / 8 / 1000
    <root>/recordings/<rec>/BodyIndexColor/<frame>.png   1920x1080 uint8, person = 0, background 255
    <root>/keypoints/<rec>/<frame>_keypoints.json        OpenPose (BODY_25, hands, face)
    <root>/calibration/Color.json, IR.json               see lemo_phys.io.camera
    <root>/cam2world/<Scene>.json                        4x4 T_world_camera (nested list)
    <root>/scenes/<Scene>.ply                            scene mesh, world frame
    <root>/sdf/<Scene>.json, <Scene>_sdf.npy             signed distance grid, world frame

Other folders PROX ships (``Infrared``, ``Skeleton``, ``BodyIndex``, ``keypoints_overlay``,
``fittings``, ``body_segments``) are not needed and ignored when present.

Frame names: ``s001_frame_00001__00.00.00.033`` = prefix ``s001``, 1-based frame index
``00001`` (5 digits, more if needed) and the capture time ``hh.mm.ss.mmm``. Genuine PROX
timestamps are measured (``00.00.00.029`` for frame 1 is common), so
:func:`parse_frame_name` accepts any time; :func:`frame_name` writes ``index / fps``
rounded to the millisecond.

Conventions (all images as returned by the reader):

* **Mirroring.** PROX stores Color, Depth and BodyIndexColor images mirrored left-right
  (the Kinect SDK's output). The calibration describes the *un-mirrored* images, so the
  reader flips every image horizontally (``cv2.flip(img, 1)``: column ``u`` of the file
  becomes column ``W - 1 - u``) and returns true pinhole images; :class:`ProxWriter` flips
  the same way before writing. Keypoint files are *not* mirrored: their pixel coordinates
  refer to the un-mirrored colour image (PROX ran OpenPose on flipped images and its
  fitting code reads keypoints without flipping them).
* **Units.** Depth in metres, float32, ``0`` = no measurement; file value
  ``round(metres * 8000)`` (so a step is 0.125 mm and the range ends at 8.19 m).
* **Camera frame.** "camera" means the *colour* camera, OpenCV axes (x right, y down,
  z forward), metres. ``T_world_camera`` (PROX's ``cam2world``) maps colour-camera points to
  the scene's world frame: ``p_point_in_world = R p_point_in_camera + t``.
* **Person point cloud** (:func:`person_point_cloud`, PROX's ``create_scan`` with
  ``mask_on_color=True``): each depth pixel with depth > 0 is undistorted with the IR
  intrinsics and lifted to 3D in the depth camera (``z`` = depth); moved to the colour
  camera with ``T_color_depth_projection`` and projected with the colour intrinsics; the
  pixel is rounded to the nearest integer and the point kept when it falls inside the
  colour image on a person pixel of BodyIndexColor; kept points are moved into the colour
  camera with ``T_color_depth`` and those with ``z <= 0.01`` m dropped; optionally moved to
  the world with ``T_world_camera``.

Bad frames are flagged, not dropped: :attr:`ProxRecording.frames` is the sorted union of
frame names seen in Color, Depth, BodyIndexColor and keypoints, so index ``i`` always names
the same frame; :attr:`ProxRecording.valid` and :attr:`ProxRecording.problems` say which
frames are unusable and why.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from lemo_phys.errors import InputError, InputFileError, OptionError
from lemo_phys.io.camera import (
    KinectCalibration,
    check_rigid_transform,
    transform_points,
)
from lemo_phys.io.keypoints import Keypoints2D, read_people, select_person, write_keypoints
from lemo_phys.utils.atomic import atomic_path, write_bytes, write_json

log = logging.getLogger(__name__)

DEPTH_UNITS_PER_METRE = 8000.0
"""PROX depth PNG value per metre (value / 8 = millimetres)."""

MAX_DEPTH_M = 65535 / DEPTH_UNITS_PER_METRE
"""Largest depth a uint16 PROX depth PNG can hold, metres."""

MIN_POINT_Z_M = 0.01
"""Point-cloud points with colour-camera z at or below this (metres) are dropped (PROX's TH)."""

JPEG_QUALITY = 95
"""JPEG quality of colour frames written by :class:`ProxWriter`."""

COLOR_DIR = "Color"
DEPTH_DIR = "Depth"
MASK_DIR = "BodyIndexColor"
KEYPOINTS_SUFFIX = "_keypoints.json"
_COLOR_SUFFIXES = (".jpg", ".jpeg", ".png")

_FRAME_RE = re.compile(
    r"^(?P<prefix>[A-Za-z0-9]+)_frame_(?P<index>\d+)__"
    r"(?P<h>\d{2,})\.(?P<m>\d{2})\.(?P<s>\d{2})\.(?P<ms>\d{3})$"
)

FrameSpace = Literal["camera", "world"]


# --------------------------------------------------------------------------------------
# Names
# --------------------------------------------------------------------------------------


def format_frame_name(index: int, seconds: float, prefix: str = "s001") -> str:
    """Frame name for a 1-based ``index`` captured at ``seconds`` (rounded to 1 ms).

    >>> format_frame_name(1, 0.029)
    's001_frame_00001__00.00.00.029'
    """
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 1:
        raise OptionError(f"frame index must be an integer >= 1 (PROX counts from 1), got {index!r}")
    if not math.isfinite(seconds) or seconds < 0:
        raise OptionError(f"frame time must be a finite number of seconds >= 0, got {seconds!r}")
    if not re.fullmatch(r"[A-Za-z0-9]+", prefix):
        raise OptionError(f"frame name prefix must be letters and digits, got {prefix!r}")
    total_msec = int(round(seconds * 1000.0))
    hours, rest = divmod(total_msec, 3_600_000)
    minutes, rest = divmod(rest, 60_000)
    secs, msec = divmod(rest, 1000)
    return f"{prefix}_frame_{int(index):05d}__{hours:02d}.{minutes:02d}.{secs:02d}.{msec:03d}"


def frame_name(index: int, fps: float = 30.0, prefix: str = "s001") -> str:
    """PROX frame name of 1-based frame ``index`` at a constant ``fps`` (time = index / fps).

    >>> frame_name(1)
    's001_frame_00001__00.00.00.033'
    """
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise OptionError(f"fps must be a positive number, got {fps!r}")
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 1:
        raise OptionError(f"frame index must be an integer >= 1 (PROX counts from 1), got {index!r}")
    return format_frame_name(index, index / fps, prefix)


def parse_frame_name(name: str) -> tuple[int, float]:
    """Parse a PROX frame name (no extension) into ``(1-based index, seconds)``.

    >>> parse_frame_name("s001_frame_00002__00.00.00.050")
    (2, 0.05)
    """
    match = _FRAME_RE.match(name)
    if match is None:
        raise InputError(
            f"not a PROX frame name: {name!r} (expected like 's001_frame_00001__00.00.00.033')"
        )
    index = int(match["index"])
    hours, minutes, secs, msec = (int(match[k]) for k in ("h", "m", "s", "ms"))
    if index < 1:
        raise InputError(f"frame name {name!r}: frame index must be >= 1")
    if minutes >= 60 or secs >= 60:
        raise InputError(f"frame name {name!r}: minutes and seconds must be below 60")
    total_msec = ((hours * 60 + minutes) * 60 + secs) * 1000 + msec
    return index, total_msec / 1000.0


#: the rate PROX recordings are taken at (Kinect v2), frames per second
PROX_FPS = 30.0
#: nominal rates a rate measured from frame names snaps to when within ``_SNAP_TOLERANCE``
NOMINAL_FPS: tuple[float, ...] = (10.0, 15.0, 24.0, 25.0, 30.0, 50.0, 60.0, 90.0, 100.0, 120.0)
_SNAP_TOLERANCE = 0.02


def rate_from_frame_names(names: Sequence[str]) -> float | None:
    """Frame rate, frames per second, that the names' frame numbers and capture times imply:
    ``(last number - first) / (last time - first)``, so dropped frames do not bias it. A rate
    within 2 % of a nominal one (:data:`NOMINAL_FPS`, e.g. 29.97 or Kinect's jittered 30) is that
    nominal rate; otherwise it is rounded to 0.01. None for fewer than 3 frames or times that do
    not increase."""
    if len(names) < 3:
        return None
    parsed = [parse_frame_name(n) for n in names]
    (n0, t0), (n1, t1) = parsed[0], parsed[-1]
    if t1 <= t0 or n1 <= n0:
        return None
    rate = (n1 - n0) / (t1 - t0)
    for nominal in NOMINAL_FPS:
        if abs(rate / nominal - 1.0) <= _SNAP_TOLERANCE:
            return nominal
    return round(rate, 2)


def scene_from_recording(rec: str) -> str:
    """Scene of a recording name ``<Scene>_<subject>_<seq>``: the part before the first ``_``."""
    scene, sep, rest = rec.partition("_")
    if not sep or not scene or not rest:
        raise OptionError(
            f"recording name {rec!r} is not '<Scene>_<subject>_<seq>' (e.g. 'N3OpenArea_00157_01'); "
            "pass scene_name explicitly"
        )
    return scene


# --------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------


def mirror(image: np.ndarray) -> np.ndarray:
    """Flip an ``(H, W)`` or ``(H, W, C)`` image left-right (its own inverse); contiguous copy."""
    return np.ascontiguousarray(image[:, ::-1])


#: a camera further than this from the scene origin (metres) means a unit mistake in cam2world
MAX_CAMERA_DISTANCE_M = 100.0


def read_cam2world(path: str | os.PathLike[str]) -> np.ndarray:
    """Read ``cam2world/<Scene>.json`` (a 4x4 nested list) as ``T_world_camera`` ``(4, 4)``.

    Raises:
        InputError: missing file, malformed JSON, wrong shape, NaN, not a rigid transform, or
            a camera more than :data:`MAX_CAMERA_DISTANCE_M` from the origin (wrong units).
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: camera-to-world file not found (needed for T_world_camera)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{path}: malformed JSON ({exc})") from None
    try:
        shape = np.asarray(data, dtype=np.float64).shape
    except (TypeError, ValueError):
        raise InputFileError(f"{path}: cam2world must be a 4x4 numeric matrix (nested list)") from None
    if shape != (4, 4):
        raise InputFileError(f"{path}: cam2world must be a 4x4 matrix, got shape {shape}")
    T_world_camera = check_rigid_transform(data, f"{path}: cam2world")
    distance_m = float(np.linalg.norm(T_world_camera[:3, 3]))
    if distance_m > MAX_CAMERA_DISTANCE_M:
        raise InputFileError(
            f"{path}: cam2world puts the camera {distance_m:.0f} m from the scene origin; PROX cam2world "
            f"translations are metres (millimetres or centimetres? divide the last column by 1000 or 100)"
        )
    return T_world_camera


def _decode(path: Path, flags: int, what: str) -> np.ndarray:
    """Decode an image file with OpenCV; InputError naming the file when it is unreadable."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputFileError(f"{path}: {what} file not found") from None
    if len(data) == 0:
        raise InputFileError(f"{path}: corrupt {what} (empty file)")
    if data[:2] == b"\xff\xd8" and b"\xff\xd9" not in data[-64:]:
        raise InputFileError(f"{path}: corrupt {what} (JPEG ends without its end-of-image marker: truncated)")
    try:
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    except cv2.error as exc:
        raise InputFileError(f"{path}: corrupt {what} (OpenCV: {str(exc).strip()})") from None
    if image is None:
        raise InputFileError(f"{path}: corrupt {what} (cannot be decoded as an image)")
    return image


def _check_size(image: np.ndarray, size: tuple[int, int], path: Path, what: str) -> None:
    width, height = size
    if image.shape[:2] != (height, width):
        raise InputFileError(
            f"{path}: {what} is {image.shape[1]}x{image.shape[0]}, expected {width}x{height} "
            "(from the calibration)"
        )


def decode_color(path: Path, size: tuple[int, int]) -> np.ndarray:
    """Read a PROX colour frame: ``(H, W, 3)`` uint8 RGB, un-mirrored."""
    image = _decode(path, cv2.IMREAD_COLOR, "colour image")
    _check_size(image, size, path, "colour image")
    return np.ascontiguousarray(image[:, ::-1, ::-1])  # un-mirror columns, BGR -> RGB


def decode_depth(path: Path, size: tuple[int, int]) -> np.ndarray:
    """Read a PROX depth frame: ``(H, W)`` float32 metres (0 = missing), un-mirrored."""
    raw = _decode(path, cv2.IMREAD_UNCHANGED, "depth image")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise InputFileError(
            f"{path}: depth image must be single-channel 16-bit, got {raw.dtype} with shape {raw.shape}"
        )
    _check_size(raw, size, path, "depth image")
    return mirror(raw.astype(np.float32) / np.float32(DEPTH_UNITS_PER_METRE))


def decode_mask(path: Path, size: tuple[int, int]) -> np.ndarray:
    """Read a BodyIndexColor frame: ``(H, W)`` bool, True = person (file value 0), un-mirrored."""
    raw = _decode(path, cv2.IMREAD_GRAYSCALE, "person mask")
    _check_size(raw, size, path, "person mask")
    return mirror(raw == 0)


# --------------------------------------------------------------------------------------
# Point cloud
# --------------------------------------------------------------------------------------


def person_point_cloud(
    depth_m: np.ndarray,
    person_mask: np.ndarray,
    calibration: KinectCalibration,
    T_world_camera: np.ndarray | None = None,
    min_z: float = MIN_POINT_Z_M,
) -> np.ndarray:
    """PROX's person point cloud from one depth frame and its colour-image person mask.

    Args:
        depth_m: ``(H_d, W_d)`` un-mirrored depth, metres, 0 = missing.
        person_mask: ``(H_c, W_c)`` un-mirrored bool colour-image mask, True = person.
        calibration: the Kinect calibration.
        T_world_camera: ``(4, 4)``; when given the points are returned in the world frame.
        min_z: points with colour-camera z <= this (metres) are dropped.

    Returns:
        ``(N, 3)`` float64 points (colour-camera frame, or world with ``T_world_camera``),
        in row-major order of their depth pixels.
    """
    depth_cam, color_cam = calibration.depth, calibration.color
    depth_m = np.asarray(depth_m)
    if depth_m.shape != (depth_cam.height, depth_cam.width):
        raise ValueError(f"depth must have shape {(depth_cam.height, depth_cam.width)}, got {depth_m.shape}")
    if person_mask.shape != (color_cam.height, color_cam.width) or person_mask.dtype != bool:
        raise ValueError(
            f"person mask must be bool with shape {(color_cam.height, color_cam.width)}, "
            f"got {person_mask.dtype} {person_mask.shape}"
        )
    rays = depth_cam.pixel_grid_rays()
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)
    p_point_in_depth = np.column_stack([rays[v, u, 0] * z, rays[v, u, 1] * z, z])

    assert calibration.T_color_depth_projection is not None
    uv = color_cam.project(transform_points(calibration.T_color_depth_projection, p_point_in_depth))
    uv_px = np.round(uv)
    inside = (
        np.isfinite(uv_px).all(axis=1)
        & (uv_px[:, 0] >= 0) & (uv_px[:, 0] < color_cam.width)
        & (uv_px[:, 1] >= 0) & (uv_px[:, 1] < color_cam.height)
    )  # fmt: skip
    keep = inside.copy()
    cols = uv_px[inside, 0].astype(np.intp)
    rows = uv_px[inside, 1].astype(np.intp)
    keep[inside] = person_mask[rows, cols]

    p_point_in_camera = transform_points(calibration.T_color_depth, p_point_in_depth[keep])
    p_point_in_camera = p_point_in_camera[p_point_in_camera[:, 2] > min_z]
    if T_world_camera is None:
        return p_point_in_camera
    return transform_points(np.asarray(T_world_camera, dtype=np.float64), p_point_in_camera)


# --------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameFiles:
    """Files of one frame; None where the frame has no such file."""

    color: Path | None
    depth: Path | None
    mask: Path | None
    keypoints: Path | None


def _list_frame_files(
    folder: Path, suffixes: Sequence[str], what: str
) -> tuple[dict[str, Path], dict[str, list[str]]]:
    """Map frame name -> file in ``folder`` for files ending in one of ``suffixes``.

    Hidden files (``.*``, including atomic-write temporaries) are skipped; other files that
    do not look like frames are logged as warnings and ignored. Returns the mapping and
    per-frame problems (a frame present with two extensions).
    """
    found: dict[str, Path] = {}
    problems: dict[str, list[str]] = {}
    ignored: list[str] = []
    for path in sorted(folder.iterdir()):
        if path.name.startswith(".") or not path.is_file():
            continue
        suffix = next((s for s in suffixes if path.name.lower().endswith(s)), None)
        name = path.name[: -len(suffix)] if suffix else None
        if name is None or _FRAME_RE.match(name) is None:
            ignored.append(path.name)
            continue
        if name in found:
            problems.setdefault(name, []).append(f"two {what} files: {found[name]} and {path}")
            continue
        found[name] = path
    if ignored:
        log.warning("%s: ignoring %d file(s) that are not %s frames, e.g. %s", folder, len(ignored), what, ignored[0])
    return found, problems


class ProxRecording:
    """One PROX recording opened for reading (use :meth:`open`).

    Frame indices ``i`` are 0-based positions in :attr:`frames` (the sorted union of all
    frame names found); the PROX frame number is :attr:`frame_numbers` ``[i]`` (1-based).
    Every image returned is un-mirrored (see the module docstring).
    """

    def __init__(
        self,
        *,
        root: Path,
        rec: str,
        scene_name: str,
        calibration: KinectCalibration,
        T_world_camera: np.ndarray,
        fps: float,
        frames: Sequence[str],
        files: Sequence[FrameFiles],
        has_masks: bool,
        person: Literal["largest"] | int,
    ) -> None:
        self.root = root
        self.rec = rec
        self.rec_dir = root / "recordings" / rec
        self._scene_name = scene_name
        self._calibration = calibration
        self._T_world_camera = T_world_camera
        self._T_world_camera.setflags(write=False)
        self._fps = fps
        self._frames = tuple(frames)
        self.files: tuple[FrameFiles, ...] = tuple(files)
        self.has_masks = has_masks
        self._person = person
        parsed = [parse_frame_name(name) for name in self._frames]
        self.frame_numbers = np.array([p[0] for p in parsed], dtype=np.int64)
        """``(T,)`` 1-based PROX frame numbers."""
        self.timestamps = np.array([p[1] for p in parsed], dtype=np.float64)
        """``(T,)`` capture times from the frame names, seconds."""
        self._reasons: dict[str, list[str]] = {}
        self._keypoints: list[Keypoints2D | None] = [None] * len(self._frames)
        self._keypoint_errors: dict[int, str] = {}
        self._checked: set[int] = set()

    # ---- opening ---------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        root: str | os.PathLike[str],
        rec: str,
        *,
        fps: float | None = None,
        scene_name: str | None = None,
        person: Literal["largest"] | int = "largest",
        check_images: bool = False,
    ) -> ProxRecording:
        """Open ``<root>/recordings/<rec>`` and validate the layout.

        Raises :class:`InputError` (naming the path) for what makes the whole recording
        unusable: no recording folder, no Color/Depth/keypoints folder, bad or missing
        calibration, missing or bad ``cam2world/<Scene>.json``, no frames at all.
        Per-frame trouble is flagged in :attr:`problems` instead: a frame missing from
        Color, Depth, keypoints or (when that folder exists) BodyIndexColor, a frame name
        found twice, a malformed keypoint file, a keypoint file with no person; with
        ``check_images`` also corrupt or wrongly sized images and empty person masks
        (otherwise see :meth:`check_frame`). All keypoint files are read here.

        Args:
            root: dataset folder holding ``recordings``, ``keypoints``, ``calibration``, ...
            rec: recording name ``<Scene>_<subject>_<seq>``.
            fps: frame rate; None (default) takes it from the frame names' numbers and times
                (:func:`rate_from_frame_names`: 30 for PROX, the capture's rate for a recording
                `lemo-phys prepare` wrote), or 30 when they do not say. The per-frame times are
                :attr:`timestamps`.
            scene_name: override for recording names that do not follow the pattern.
            person: which OpenPose person to use per frame (``"largest"`` or an index).
            check_images: decode every image now to flag corrupt frames (slow on long
                recordings: ~1920x1080 JPEG + PNG per frame).
        """
        root = Path(root)
        if not root.is_dir():
            raise InputFileError(f"{root}: PROX dataset folder not found")
        rec_dir = root / "recordings" / rec
        if not rec_dir.is_dir():
            raise InputFileError(f"{rec_dir}: recording folder not found{_available(root / 'recordings')}")
        scene = scene_name if scene_name is not None else scene_from_recording(rec)
        if fps is not None and not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise OptionError(f"fps must be a positive number, got {fps!r}")
        if person != "largest" and (isinstance(person, bool) or not isinstance(person, int)):
            raise OptionError(f"person must be 'largest' or an integer index, got {person!r}")
        calibration = KinectCalibration.from_prox_dir(root / "calibration")
        if not (root / "cam2world" / f"{scene}.json").is_file():
            raise InputFileError(f"{root / 'cam2world' / f'{scene}.json'}: camera-to-world file not found "
                                 "(run `lemo-phys prepare` to register the camera to the scan, docs/prepare.md)")
        T_world_camera = read_cam2world(root / "cam2world" / f"{scene}.json")

        color_dir, depth_dir, mask_dir = rec_dir / COLOR_DIR, rec_dir / DEPTH_DIR, rec_dir / MASK_DIR
        keypoint_dir = root / "keypoints" / rec
        for folder, what in ((color_dir, "colour"), (depth_dir, "depth"), (keypoint_dir, "keypoint")):
            if not folder.is_dir():
                hint = " (run `lemo-phys prepare` to detect 2D keypoints, docs/prepare.md)" if what == "keypoint" else ""
                raise InputFileError(f"{folder}: {what} folder not found{hint}")
        has_masks = mask_dir.is_dir()
        if not has_masks:
            log.warning("%s: no BodyIndexColor folder; person masks and point clouds are unavailable "
                        "(`lemo-phys prepare` makes them)", mask_dir)

        colors, p_color = _list_frame_files(color_dir, _COLOR_SUFFIXES, "colour")
        depths, p_depth = _list_frame_files(depth_dir, (".png",), "depth")
        masks, p_mask = _list_frame_files(mask_dir, (".png",), "mask") if has_masks else ({}, {})
        keyps, p_keyp = _list_frame_files(keypoint_dir, (KEYPOINTS_SUFFIX,), "keypoint")
        names = sorted(set(colors) | set(depths) | set(masks) | set(keyps), key=frame_sort_key)
        if not names:
            raise InputFileError(f"{rec_dir}: no frames found in {COLOR_DIR}, {DEPTH_DIR} or {keypoint_dir}")
        files = [FrameFiles(colors.get(n), depths.get(n), masks.get(n), keyps.get(n)) for n in names]
        if fps is None:
            measured = rate_from_frame_names(names)
            fps = PROX_FPS if measured is None else measured
            if fps != PROX_FPS:
                log.info("%s: %g frames/s, from the frame names' times", rec_dir, fps)

        recording = cls(
            root=root, rec=rec, scene_name=scene, calibration=calibration, T_world_camera=T_world_camera,
            fps=float(fps), frames=names, files=files, has_masks=has_masks, person=person,
        )  # fmt: skip
        for extra in (p_color, p_depth, p_mask, p_keyp):
            for name, reasons in extra.items():
                for reason in reasons:
                    recording._flag(names.index(name), reason)
        recording._flag_missing_files()
        recording._flag_duplicate_numbers()
        recording._load_keypoints()
        if check_images:
            for i in range(len(names)):
                recording.check_frame(i)
        recording._log_summary()
        return recording

    def _flag(self, i: int, reason: str) -> None:
        reasons = self._reasons.setdefault(self._frames[i], [])
        if reason not in reasons:
            reasons.append(reason)

    def _flag_missing_files(self) -> None:
        for i, files in enumerate(self.files):
            for kind in ("color", "depth", "mask", "keypoints"):
                if kind == "mask" and not self.has_masks:
                    continue
                if getattr(files, kind) is None:
                    self._flag(i, f"missing {_KIND_WORDS[kind]} file {self.expected_path(i, kind)}")

    def _flag_duplicate_numbers(self) -> None:
        numbers, counts = np.unique(self.frame_numbers, return_counts=True)
        for number in numbers[counts > 1]:
            same = [self._frames[i] for i in np.flatnonzero(self.frame_numbers == number)]
            for i in np.flatnonzero(self.frame_numbers == number):
                self._flag(int(i), f"frame number {number} appears under several names: {', '.join(same)}")

    def _load_keypoints(self) -> None:
        for i, files in enumerate(self.files):
            if files.keypoints is None:
                continue
            try:
                people = read_people(files.keypoints)
                chosen = self._choose_person(people, files.keypoints)
            except InputError as exc:
                self._keypoint_errors[i] = str(exc)
                self._flag(i, str(exc))
                continue
            self._keypoints[i] = chosen
            if not chosen.has_person(min_confidence=0.0):
                self._flag(i, f"no person in keypoint file {files.keypoints}")

    def _choose_person(self, people: list[Keypoints2D], path: Path) -> Keypoints2D:
        if self._person == "largest":
            j = select_person(people)
            return Keypoints2D.empty() if j is None else people[j]
        if not -len(people) <= self._person < len(people):
            raise InputFileError(f"{path}: person {self._person} requested but the file has {len(people)} people")
        return people[self._person]

    def _log_summary(self) -> None:
        gaps = self.missing_frame_numbers
        if gaps:
            log.warning(
                "%s: %d frame number(s) absent from every folder (e.g. %d); indices skip them",
                self.rec_dir, len(gaps), gaps[0],
            )
        if len(self.timestamps) > 2:
            step = float(np.median(np.diff(self.timestamps)))
            if step > 0 and abs(step * self._fps - 1.0) > 0.2:
                log.warning(
                    "%s: median frame interval %.4f s does not match fps=%g", self.rec_dir, step, self._fps
                )
        n_bad = len(self._reasons)
        log.info("%s: %d frames, %d flagged", self.rec_dir, self.num_frames, n_bad)
        for name, reasons in list(self._reasons.items())[:5]:
            log.info("  %s: %s", name, "; ".join(reasons))

    # ---- per-frame validation --------------------------------------------------------
    def check_frame(self, i: int) -> str | None:
        """Decode frame ``i``'s images, flag what is wrong, return the frame's problem or None.

        Flags corrupt or wrongly sized colour, depth and mask images and an empty person
        mask. Cheap to call again (each frame is decoded once).
        """
        i = self._check_index(i)
        if i not in self._checked:
            self._checked.add(i)
            files = self.files[i]
            checks = (
                (files.color, lambda p: decode_color(p, self._calibration.color.size)),
                (files.depth, lambda p: decode_depth(p, self._calibration.depth.size)),
                (files.mask, lambda p: decode_mask(p, self._calibration.color.size)),
            )
            for path, decode in checks:
                if path is None:
                    continue
                try:
                    image = decode(path)
                except InputError as exc:
                    self._flag(i, str(exc))
                    continue
                if path is files.mask and not image.any():
                    self._flag(i, f"no person in mask {path} (no pixel is 0)")
        return self.problems.get(self._frames[i])

    # ---- properties ------------------------------------------------------------------
    @property
    def frames(self) -> tuple[str, ...]:
        """Frame names (no extension), sorted by frame number; index ``i`` is stable."""
        return self._frames

    @property
    def num_frames(self) -> int:
        """Number of frames (valid or not)."""
        return len(self._frames)

    @property
    def fps(self) -> float:
        """Nominal frame rate, frames per second."""
        return self._fps

    @property
    def calibration(self) -> KinectCalibration:
        """Colour/depth intrinsics and the depth->colour extrinsic."""
        return self._calibration

    @property
    def T_world_camera(self) -> np.ndarray:
        """``(4, 4)`` colour camera -> world (PROX's ``cam2world``); read-only."""
        return self._T_world_camera

    @property
    def scene_name(self) -> str:
        """Scene name (``N3OpenArea`` for ``N3OpenArea_00157_01``)."""
        return self._scene_name

    @property
    def scene_mesh_path(self) -> Path:
        """``<root>/scenes/<Scene>.ply``; InputError when it does not exist."""
        path = self.root / "scenes" / f"{self._scene_name}.ply"
        if not path.is_file():
            raise InputFileError(f"{path}: scene mesh not found")
        return path

    @property
    def sdf_dir(self) -> Path:
        """``<root>/sdf``; InputError unless it holds ``<Scene>.json`` and ``<Scene>_sdf.npy``."""
        folder = self.root / "sdf"
        for path in (folder / f"{self._scene_name}.json", folder / f"{self._scene_name}_sdf.npy"):
            if not path.is_file():
                raise InputFileError(f"{path}: scene SDF file not found")
        return folder

    @property
    def problems(self) -> dict[str, str]:
        """Frame name -> why the frame is unusable (frames in order; valid frames absent)."""
        return {name: "; ".join(self._reasons[name]) for name in self._frames if name in self._reasons}

    @property
    def valid(self) -> np.ndarray:
        """``(T,)`` bool: True where the frame has no known problem."""
        return np.array([name not in self._reasons for name in self._frames], dtype=bool)

    @property
    def valid_indices(self) -> np.ndarray:
        """Indices ``i`` of the valid frames."""
        return np.flatnonzero(self.valid)

    @property
    def missing_frame_numbers(self) -> list[int]:
        """1-based frame numbers between the first and last frame that no folder has."""
        if len(self.frame_numbers) == 0:
            return []
        present = set(self.frame_numbers.tolist())
        return [n for n in range(int(self.frame_numbers.min()), int(self.frame_numbers.max()) + 1) if n not in present]

    def index_of(self, name: str) -> int:
        """Index ``i`` of a frame name."""
        try:
            return self._frames.index(name)
        except ValueError:
            raise OptionError(f"{self.rec_dir}: no frame named {name!r}") from None

    def expected_path(self, i: int, kind: Literal["color", "depth", "mask", "keypoints"]) -> Path:
        """Where frame ``i``'s file of ``kind`` is (or would be, when missing)."""
        i = self._check_index(i)
        actual = getattr(self.files[i], kind)
        if actual is not None:
            return actual
        name = self._frames[i]
        return {
            "color": self.rec_dir / COLOR_DIR / f"{name}.jpg",
            "depth": self.rec_dir / DEPTH_DIR / f"{name}.png",
            "mask": self.rec_dir / MASK_DIR / f"{name}.png",
            "keypoints": self.root / "keypoints" / self.rec / f"{name}{KEYPOINTS_SUFFIX}",
        }[kind]

    # ---- reading ---------------------------------------------------------------------
    def _check_index(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"frame index must be an int, got {type(i).__name__}")
        if not 0 <= i < len(self._frames):
            raise IndexError(f"frame index {i} out of range for {len(self._frames)} frames of {self.rec}")
        return int(i)

    def _file(self, i: int, kind: Literal["color", "depth", "mask", "keypoints"]) -> Path:
        i = self._check_index(i)
        if kind == "mask" and not self.has_masks:
            raise InputFileError(f"{self.rec_dir / MASK_DIR}: no BodyIndexColor folder, so no person masks")
        path = getattr(self.files[i], kind)
        if path is None:
            raise InputFileError(
                f"{self.expected_path(i, kind)}: missing {_KIND_WORDS[kind]} file for frame {i} ({self._frames[i]})"
            )
        return path

    def read_color(self, i: int) -> np.ndarray:
        """Colour frame ``i``: ``(H, W, 3)`` uint8 RGB, un-mirrored (1080x1920 for Kinect)."""
        return decode_color(self._file(i, "color"), self._calibration.color.size)

    def read_depth(self, i: int) -> np.ndarray:
        """Depth frame ``i``: ``(H, W)`` float32 metres, un-mirrored, 0 = missing (424x512)."""
        return decode_depth(self._file(i, "depth"), self._calibration.depth.size)

    def read_mask(self, i: int) -> np.ndarray:
        """Person mask ``i`` from BodyIndexColor: ``(H, W)`` bool, True = person, un-mirrored."""
        return decode_mask(self._file(i, "mask"), self._calibration.color.size)

    def read_keypoints(self, i: int) -> Keypoints2D:
        """Keypoints of frame ``i`` (the ``person`` chosen at :meth:`open`), in un-mirrored pixels.

        A frame whose file has no person gives :meth:`Keypoints2D.empty` (and is flagged).

        Raises:
            InputError: the frame has no keypoint file or it is malformed.
        """
        path = self._file(i, "keypoints")
        if i in self._keypoint_errors:
            raise InputFileError(self._keypoint_errors[i])
        kps = self._keypoints[i]
        if kps is None:  # pragma: no cover - every present file is parsed in open()
            raise InputFileError(f"{path}: keypoints were not loaded")
        return Keypoints2D(kps.body.copy(), kps.hands.copy(), kps.face.copy())

    def _stack_keypoints(self, part: Literal["body", "hands", "face"]) -> np.ndarray:
        empty = getattr(Keypoints2D.empty(), part)
        return np.stack([getattr(k, part) if k is not None else empty for k in self._keypoints])

    def load_all_keypoints(self) -> np.ndarray:
        """``(T, 25, 3)`` BODY_25 keypoints of every frame; zeros (confidence 0) where a frame
        has no usable keypoint file -- see :attr:`valid`."""
        return self._stack_keypoints("body")

    def load_all_hand_keypoints(self) -> np.ndarray:
        """``(T, 2, 21, 3)`` hand keypoints (left, right); zeros where unavailable."""
        return self._stack_keypoints("hands")

    def load_all_face_keypoints(self) -> np.ndarray:
        """``(T, 70, 3)`` face keypoints; zeros where unavailable."""
        return self._stack_keypoints("face")

    def point_cloud(self, i: int, frame: FrameSpace = "camera") -> np.ndarray:
        """Person point cloud of frame ``i`` (PROX's construction, :func:`person_point_cloud`).

        Args:
            i: frame index.
            frame: ``"camera"`` (colour camera) or ``"world"`` (via :attr:`T_world_camera`).

        Returns:
            ``(N, 3)`` float64 points, metres.
        """
        if frame not in ("camera", "world"):
            raise OptionError(f"frame must be 'camera' or 'world', got {frame!r}")
        depth_m = self.read_depth(i)
        mask = self.read_mask(i)
        T = self._T_world_camera if frame == "world" else None
        return person_point_cloud(depth_m, mask, self._calibration, T_world_camera=T)

    def __len__(self) -> int:
        return len(self._frames)

    def __repr__(self) -> str:
        return f"ProxRecording({self.rec_dir}, {self.num_frames} frames, {len(self._reasons)} flagged)"


_KIND_WORDS = {"color": "colour", "depth": "depth", "mask": "person-mask", "keypoints": "keypoint"}


def frame_sort_key(name: str) -> tuple[int, float, str]:
    """Sort key of a frame name: (index, seconds, name). Plain string order breaks past
    frame 99999, where the index gains a sixth digit."""
    index, seconds = parse_frame_name(name)
    return (index, seconds, name)


def _available(folder: Path) -> str:
    if not folder.is_dir():
        return f" (and {folder} does not exist)"
    names = sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not names:
        return f" ({folder} is empty)"
    shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "")
    return f" (available: {shown})"


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------


class ProxWriter:
    """Write a recording in the PROX layout (mirrored images, PROX units), atomically.

    On construction writes ``calibration/Color.json``, ``calibration/IR.json`` and
    ``cam2world/<Scene>.json``; when these exist already with different numbers an
    :class:`InputError` is raised unless ``overwrite=True`` (they are shared by every
    recording under ``root``).

    Frame ``i`` (0-based) is written as PROX frame number ``i + 1``.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        rec: str,
        calibration: KinectCalibration,
        T_world_camera: np.ndarray,
        scene_name: str,
        *,
        fps: float = 30.0,
        prefix: str = "s001",
        overwrite: bool = False,
    ) -> None:
        self.root = Path(root)
        self.rec = rec
        if scene_from_recording(rec) != scene_name:
            raise OptionError(
                f"recording {rec!r} does not start with its scene name {scene_name!r} + '_' "
                "(PROX derives the scene from the recording name)"
            )
        self.scene_name = scene_name
        self.calibration = calibration
        self.T_world_camera = check_rigid_transform(T_world_camera, "T_world_camera")
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise OptionError(f"fps must be a positive number, got {fps!r}")
        self.fps = float(fps)
        self.prefix = prefix
        self.rec_dir = self.root / "recordings" / rec
        self.keypoint_dir = self.root / "keypoints" / rec
        self._write_shared(overwrite)

    def _write_shared(self, overwrite: bool) -> None:
        calib_dir = self.root / "calibration"
        cam2world = self.root / "cam2world" / f"{self.scene_name}.json"
        present = [(calib_dir / name).exists() for name in ("Color.json", "IR.json")]
        if all(present) and not overwrite:
            existing = KinectCalibration.from_prox_dir(calib_dir)
            if not existing.isclose(self.calibration, atol=1e-9):
                raise InputFileError(f"{calib_dir}: holds a different calibration; pass overwrite=True to replace it")
        elif any(present) and not overwrite:
            raise InputFileError(
                f"{calib_dir}: has only one of Color.json and IR.json; pass overwrite=True to write both"
            )
        else:
            self.calibration.to_prox_dir(calib_dir)
        if cam2world.exists():
            same = np.allclose(read_cam2world(cam2world), self.T_world_camera, rtol=0.0, atol=1e-12)
            if not same and not overwrite:
                raise InputFileError(f"{cam2world}: holds a different T_world_camera; pass overwrite=True to replace it")
            if same:
                return
        write_json(cam2world, self.T_world_camera.tolist())

    def frame_name(self, i: int) -> str:
        """Name of 0-based frame ``i`` (PROX frame number ``i + 1`` at :attr:`fps`)."""
        return frame_name(i + 1, self.fps, self.prefix)

    def write_frame(
        self,
        i: int,
        color: np.ndarray | None = None,
        depth_m: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        keypoints: Keypoints2D | Sequence[Keypoints2D] | None = None,
        *,
        seconds: float | None = None,
    ) -> str:
        """Write the files of 0-based frame ``i``; a part passed as None is not written.

        Args:
            i: frame position (written as PROX frame number ``i + 1``).
            color: ``(H, W, 3)`` uint8 RGB, un-mirrored (calibration colour size).
            depth_m: ``(H_d, W_d)`` float metres, un-mirrored, 0 = missing, at most 8.19 m.
            mask: ``(H, W)`` bool, True = person, un-mirrored.
            keypoints: one person, several, or ``[]`` for "no person"; pixel coordinates
                of the un-mirrored colour image (written as they are).
            seconds: capture time for the name; default ``(i + 1) / fps``.

        Returns:
            The frame name.
        """
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 0:
            raise OptionError(f"frame position must be an integer >= 0, got {i!r}")
        name = self.frame_name(i) if seconds is None else format_frame_name(i + 1, seconds, self.prefix)
        if color is not None:
            self._write_color(name, color)
        if depth_m is not None:
            self._write_depth(name, depth_m)
        if mask is not None:
            self._write_mask(name, mask)
        if keypoints is not None:
            write_keypoints(self.keypoint_dir / f"{name}{KEYPOINTS_SUFFIX}", keypoints)
        return name

    def _write_color(self, name: str, color: np.ndarray) -> None:
        color = np.asarray(color)
        width, height = self.calibration.color.size
        if color.dtype != np.uint8 or color.shape != (height, width, 3):
            raise ValueError(
                f"colour frame {name}: expected uint8 {(height, width, 3)}, got {color.dtype} {color.shape}"
            )
        bgr_mirrored = np.ascontiguousarray(color[:, ::-1, ::-1])
        _imwrite(self.rec_dir / COLOR_DIR / f"{name}.jpg", bgr_mirrored, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])

    def _write_depth(self, name: str, depth_m: np.ndarray) -> None:
        depth_m = np.asarray(depth_m, dtype=np.float64)
        width, height = self.calibration.depth.size
        if depth_m.shape != (height, width):
            raise ValueError(f"depth frame {name}: expected shape {(height, width)}, got {depth_m.shape}")
        if not np.all(np.isfinite(depth_m)):
            raise ValueError(f"depth frame {name}: contains NaN or infinite values (use 0 for missing)")
        if depth_m.min() < 0.0 or depth_m.max() > MAX_DEPTH_M:
            raise ValueError(
                f"depth frame {name}: values must lie in [0, {MAX_DEPTH_M:.4f}] m, "
                f"got [{depth_m.min():.4f}, {depth_m.max():.4f}]"
            )
        raw = np.round(depth_m * DEPTH_UNITS_PER_METRE).astype(np.uint16)
        _imwrite(self.rec_dir / DEPTH_DIR / f"{name}.png", mirror(raw), [])

    def _write_mask(self, name: str, mask: np.ndarray) -> None:
        mask = np.asarray(mask)
        width, height = self.calibration.color.size
        if mask.dtype != bool or mask.shape != (height, width):
            raise ValueError(f"mask frame {name}: expected bool {(height, width)}, got {mask.dtype} {mask.shape}")
        raw = np.where(mask, 0, 255).astype(np.uint8)
        _imwrite(self.rec_dir / MASK_DIR / f"{name}.png", mirror(raw), [])

    def write_scene(self, mesh: str | os.PathLike[str] | bytes) -> Path:
        """Write ``scenes/<Scene>.ply`` from a PLY file path or PLY bytes (world frame)."""
        data = bytes(mesh) if isinstance(mesh, (bytes, bytearray)) else Path(mesh).read_bytes()
        if not data.startswith(b"ply"):
            raise ValueError("scene mesh is not a PLY file (it does not start with 'ply')")
        return write_bytes(self.root / "scenes" / f"{self.scene_name}.ply", data)

    def write_sdf(self, sdf: np.ndarray, grid_min: np.ndarray, grid_max: np.ndarray) -> tuple[Path, Path]:
        """Write ``sdf/<Scene>.json`` ({min, max, dim}) and ``sdf/<Scene>_sdf.npy``.

        Args:
            sdf: ``(D, D, D)`` signed distances, metres, indexed ``[x, y, z]`` in the world frame.
            grid_min, grid_max: ``(3,)`` world coordinates of the grid's corner samples, metres.
        """
        sdf = np.asarray(sdf, dtype=np.float32)
        if sdf.ndim != 3 or len(set(sdf.shape)) != 1:
            raise ValueError(f"SDF grid must be cubic (D, D, D), got {sdf.shape}")
        if not np.all(np.isfinite(sdf)):
            raise ValueError("SDF grid contains NaN or infinite values")
        lo, hi = np.asarray(grid_min, dtype=np.float64), np.asarray(grid_max, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
            raise ValueError(f"SDF bounds must be (3,) with max > min, got {lo} and {hi}")
        folder = self.root / "sdf"
        buf = io.BytesIO()
        np.save(buf, sdf)
        npy = write_bytes(folder / f"{self.scene_name}_sdf.npy", buf.getvalue())
        meta_payload = {"min": lo.tolist(), "max": hi.tolist(), "dim": sdf.shape[0]}
        meta = write_json(folder / f"{self.scene_name}.json", meta_payload)
        return meta, npy


def _imwrite(dest: Path, image: np.ndarray, params: list[int]) -> None:
    with atomic_path(dest, suffix=dest.suffix) as tmp:
        if not cv2.imwrite(str(tmp), image, params):
            raise OSError(f"{dest}: cv2.imwrite failed")
