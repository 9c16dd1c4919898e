"""Raw RGB-D captures that ``lemo-phys prepare`` reads (layouts in ``docs/prepare.md``).

Two layouts:

* **PROX layout** missing keypoints, masks and/or ``cam2world``: ``<root>/recordings/<rec>/
  Color``, ``Depth`` and ``<root>/calibration/Color.json, IR.json`` (:mod:`lemo_phys.io.prox`).
* **Plain folder**: ``color/`` (jpg/png), ``depth/`` (16-bit png, same file stems as the
  colour frames), ``intrinsics.json`` and optionally ``timestamps.txt`` (one time in
  seconds per frame, in frame order). ``intrinsics.json``::

      {"color": {"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "dist": [k1, k2, p1, p2, k3],
                 "width": 1920, "height": 1080},
       "depth": {"K": ..., "dist": ..., "width": 512, "height": 424},
       "T_color_depth": [[...4x4...]],       # depth-camera points -> colour camera, metres
       "registered": false,                  # true: depth is aligned to colour (no "depth", no T)
       "depth_scale_m": 0.001,               # metres per depth unit (RealSense 0.001, PROX 0.000125)
       "fps": 30,
       "mirrored": false}                    # true: images are stored flipped left-right

  ``dist`` is optional (zeros). Images are un-mirrored unless ``mirrored`` is true.

Both give a :class:`RawCapture`: the calibration (:class:`~lemo_phys.io.camera.KinectCalibration`,
whatever the sensor), the frames in time order with their times, and readers returning
un-mirrored RGB uint8 colour and float32 depth in metres (0 = no measurement).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from lemo_phys.errors import InputError, InputFileError, OptionError
from lemo_phys.io.camera import CameraIntrinsics, KinectCalibration
from lemo_phys.io.prox import (
    COLOR_DIR,
    DEPTH_DIR,
    DEPTH_UNITS_PER_METRE,
    decode_color,
    decode_depth,
    parse_frame_name,
    read_cam2world,
    scene_from_recording,
)

log = logging.getLogger(__name__)

INTRINSICS_FILE = "intrinsics.json"
TIMESTAMPS_FILE = "timestamps.txt"
_COLOR_SUFFIXES = (".jpg", ".jpeg", ".png")
_REDUCED_FLAGS = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


@dataclass(frozen=True)
class RawFrame:
    """One frame of a capture: its files and capture time (seconds from the start)."""

    color: Path
    depth: Path
    seconds: float


@dataclass(frozen=True)
class RawCapture:
    """A raw RGB-D capture in either layout.

    Attributes:
        layout: ``"prox"`` or ``"plain"``.
        root: the folder given (PROX: the dataset root; plain: the capture folder).
        rec: PROX recording name (``None`` for a plain folder).
        calibration: colour and depth intrinsics and ``T_color_depth``.
        frames: frames in time order.
        fps: nominal frame rate (frames per second).
        depth_scale_m: metres per depth-file unit.
        mirrored: whether the files are stored flipped left-right (PROX: True).
        T_world_camera: ``(4, 4)`` colour camera -> world when the capture has one, else None.
    """

    layout: Literal["prox", "plain"]
    root: Path
    rec: str | None
    calibration: KinectCalibration
    frames: tuple[RawFrame, ...]
    fps: float
    depth_scale_m: float
    mirrored: bool
    T_world_camera: np.ndarray | None

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    def read_color(self, i: int, reduce: int = 1) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB, un-mirrored; with ``reduce`` 2, 4 or 8 decoded at that
        fraction of the size (``ceil(H / reduce)`` rows; JPEG decodes its DCT at the smaller
        size, about twice as fast at 2 as decoding full size)."""
        path = self.frames[i].color
        if reduce not in _REDUCED_FLAGS:
            raise ValueError(f"reduce must be one of {sorted(_REDUCED_FLAGS)}, got {reduce!r}")
        if self.layout == "prox" and reduce == 1:
            return decode_color(path, self.calibration.color.size)
        image = _imread(path, _REDUCED_FLAGS[reduce], "colour image")
        _check_size(image, self.calibration.color, path, "colour image", reduce)
        rgb = image[:, :, ::-1]
        return np.ascontiguousarray(rgb[:, ::-1] if self.mirrored else rgb)

    def read_depth(self, i: int) -> np.ndarray:
        """``(H_d, W_d)`` float32 metres, un-mirrored, 0 = no measurement."""
        path = self.frames[i].depth
        if self.layout == "prox":
            return decode_depth(path, self.calibration.depth.size)
        raw = _imread(path, cv2.IMREAD_UNCHANGED, "depth image")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise InputFileError(f"{path}: depth image must be single-channel 16-bit, got {raw.dtype} {raw.shape}")
        _check_size(raw, self.calibration.depth, path, "depth image")
        depth_m = raw.astype(np.float32) * np.float32(self.depth_scale_m)
        return np.ascontiguousarray(depth_m[:, ::-1] if self.mirrored else depth_m)


def _imread(path: Path, flags: int, what: str) -> np.ndarray:
    data = np.fromfile(path, dtype=np.uint8) if path.is_file() else None
    if data is None:
        raise InputFileError(f"{path}: {what} not found")
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise InputFileError(f"{path}: corrupt {what} (cannot be decoded)")
    return image


def _check_size(image: np.ndarray, cam: CameraIntrinsics, path: Path, what: str, reduce: int = 1) -> None:
    expected = (-(-cam.height // reduce), -(-cam.width // reduce))
    if image.shape[:2] != expected and not (reduce > 1 and np.abs(np.subtract(image.shape[:2], expected)).max() <= 1):
        size = f"{image.shape[1]}x{image.shape[0]}" + (f" at 1/{reduce}" if reduce > 1 else "")
        raise InputFileError(f"{path}: {what} is {size}, {INTRINSICS_FILE} says {cam.width}x{cam.height}")


def detect_layout(raw: Path) -> Literal["prox", "plain"]:
    """``"prox"`` when ``raw`` holds ``recordings/``, ``"plain"`` when it holds ``intrinsics.json``."""
    raw = Path(raw)
    if not raw.is_dir():
        raise InputFileError(f"{raw}: capture folder not found")
    if (raw / "recordings").is_dir():
        return "prox"
    if (raw / INTRINSICS_FILE).is_file():
        return "plain"
    raise InputFileError(
        f"{raw}: neither a PROX-layout root (recordings/, calibration/) nor a plain capture folder "
        f"(color/, depth/, {INTRINSICS_FILE}); see docs/prepare.md"
    )


def open_capture(raw: str | Path, rec: str | None = None) -> RawCapture:
    """Open a capture in either layout (see the module docstring).

    Args:
        raw: the capture folder (plain) or PROX dataset root.
        rec: PROX recording name; optional when the root holds one recording.
    """
    raw = Path(raw)
    if detect_layout(raw) == "prox":
        return _open_prox(raw, rec)
    return _open_plain(raw)


# ---------------------------------------------------------------------------------------- PROX
def _open_prox(root: Path, rec: str | None) -> RawCapture:
    recs = sorted(d.name for d in (root / "recordings").iterdir() if d.is_dir())
    if rec is None:
        if len(recs) != 1:
            raise OptionError(f"{root}: holds {len(recs)} recordings ({', '.join(recs[:5])}); choose one with --name")
        rec = recs[0]
    rec_dir = root / "recordings" / rec
    if not rec_dir.is_dir():
        raise InputFileError(f"{rec_dir}: recording folder not found (available: {', '.join(recs[:5])})")
    calibration = KinectCalibration.from_prox_dir(root / "calibration")
    colors = _frames_in(rec_dir / COLOR_DIR, _COLOR_SUFFIXES, "colour")
    depths = _frames_in(rec_dir / DEPTH_DIR, (".png",), "depth")
    names = sorted(set(colors) & set(depths), key=lambda n: parse_frame_name(n)[0])
    for extra in sorted(set(colors) ^ set(depths)):
        log.warning("%s: frame %s has colour or depth but not both; skipped", rec_dir, extra)
    if not names:
        raise InputFileError(f"{rec_dir}: no frame has both a {COLOR_DIR} and a {DEPTH_DIR} image")
    frames = tuple(RawFrame(colors[n], depths[n], parse_frame_name(n)[1]) for n in names)
    cam2world = root / "cam2world" / f"{scene_from_recording(rec)}.json"
    T = read_cam2world(cam2world) if cam2world.is_file() else None
    return RawCapture("prox", root, rec, calibration, frames, _fps_from_times(frames, 30.0), 1.0 / DEPTH_UNITS_PER_METRE, True, T)


def _frames_in(folder: Path, suffixes: tuple[str, ...], what: str) -> dict[str, Path]:
    if not folder.is_dir():
        raise InputFileError(f"{folder}: {what} folder not found")
    out: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        if path.name.startswith(".") or path.suffix.lower() not in suffixes:
            continue
        try:
            parse_frame_name(path.stem)
        except InputError:
            log.warning("%s: not a PROX frame name; ignored", path)
            continue
        out[path.stem] = path
    return out


def _fps_from_times(frames: tuple[RawFrame, ...], default: float) -> float:
    if len(frames) < 3:
        return default
    step = float(np.median(np.diff([f.seconds for f in frames])))
    return round(1.0 / step, 3) if step > 0 else default


# --------------------------------------------------------------------------------------- plain
def _intrinsics(data: Any, key: str, path: Path) -> CameraIntrinsics:
    if not isinstance(data, dict):
        raise InputFileError(f"{path}: '{key}' must be an object with K, width, height (and optional dist)")
    try:
        return CameraIntrinsics(
            K=np.asarray(data["K"], dtype=np.float64),
            dist=np.asarray(data.get("dist", np.zeros(5)), dtype=np.float64),
            width=data["width"],
            height=data["height"],
        )
    except KeyError as exc:
        raise InputFileError(f"{path}: '{key}' lacks {exc}") from None
    except (OptionError, TypeError, ValueError) as exc:
        raise InputFileError(f"{path}: '{key}': {exc}") from None


def read_intrinsics(path: Path) -> tuple[KinectCalibration, float, float, bool]:
    """Parse ``intrinsics.json``: ``(calibration, depth_scale_m, fps, mirrored)``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(f"{path}: unreadable or malformed JSON ({exc})") from None
    if not isinstance(data, dict) or "color" not in data:
        raise InputFileError(f"{path}: needs an object with a 'color' camera (docs/prepare.md)")
    color = _intrinsics(data["color"], "color", path)
    registered = bool(data.get("registered", False))
    if registered:
        if "depth" in data or "T_color_depth" in data:
            raise InputFileError(f"{path}: 'registered': true means depth is aligned to colour; drop 'depth' and 'T_color_depth'")
        depth, T_color_depth = color, np.eye(4)
    else:
        if "depth" not in data or "T_color_depth" not in data:
            raise InputFileError(
                f"{path}: needs 'depth' intrinsics and 'T_color_depth' (4x4, depth camera -> colour camera, "
                "metres), or \"registered\": true when depth is aligned to colour"
            )
        depth = _intrinsics(data["depth"], "depth", path)
        T_color_depth = np.asarray(data["T_color_depth"], dtype=np.float64)
        if T_color_depth.shape != (4, 4):
            raise InputFileError(f"{path}: 'T_color_depth' must be 4x4, got shape {T_color_depth.shape}")
        if np.linalg.norm(T_color_depth[:3, 3]) > 1.0:
            raise InputFileError(f"{path}: 'T_color_depth' moves the camera more than 1 m: millimetres? (metres expected)")
    try:
        calibration = KinectCalibration(color, depth, T_color_depth)
    except OptionError as exc:
        raise InputFileError(f"{path}: {exc}") from None
    if "depth_scale_m" not in data:
        raise InputFileError(f"{path}: needs 'depth_scale_m' (metres per depth unit, e.g. 0.001 for millimetres)")
    scale = data["depth_scale_m"]
    if not isinstance(scale, (int, float)) or not 0 < scale <= 0.01:
        raise InputFileError(f"{path}: 'depth_scale_m' must be in (0, 0.01] metres per unit, got {scale!r}")
    fps = data.get("fps", 30.0)
    if not isinstance(fps, (int, float)) or not math.isfinite(fps) or fps <= 0:
        raise InputFileError(f"{path}: 'fps' must be a positive number, got {fps!r}")
    return calibration, float(scale), float(fps), bool(data.get("mirrored", False))


def _open_plain(folder: Path) -> RawCapture:
    calibration, scale, fps, mirrored = read_intrinsics(folder / INTRINSICS_FILE)
    colors = {p.stem: p for p in _files(folder / "color", _COLOR_SUFFIXES, "colour")}
    depths = {p.stem: p for p in _files(folder / "depth", (".png",), "depth")}
    missing = sorted(set(colors) ^ set(depths))
    if missing:
        raise InputFileError(
            f"{folder}: {len(missing)} frame(s) have colour or depth but not both (e.g. {missing[0]}); "
            "color/ and depth/ must hold the same file stems"
        )
    stems = sorted(colors, key=_natural_key)
    if not stems:
        raise InputFileError(f"{folder}: no frames in color/ and depth/")
    ts_path = folder / TIMESTAMPS_FILE
    if ts_path.is_file():
        try:
            times = [float(x) for x in ts_path.read_text(encoding="utf-8").split()]
        except ValueError as exc:
            raise InputFileError(f"{ts_path}: one time in seconds per line expected ({exc})") from None
        if len(times) != len(stems):
            raise InputFileError(f"{ts_path}: {len(times)} times for {len(stems)} frames")
        if not all(math.isfinite(t) for t in times) or np.any(np.diff(times) <= 0):
            raise InputFileError(f"{ts_path}: times must be finite and strictly increasing")
        times = [t - times[0] for t in times]
    else:
        times = [i / fps for i in range(len(stems))]
    frames = tuple(RawFrame(colors[s], depths[s], float(t)) for s, t in zip(stems, times))
    return RawCapture("plain", folder, None, calibration, frames, fps, scale, mirrored, None)


def _files(folder: Path, suffixes: tuple[str, ...], what: str) -> list[Path]:
    if not folder.is_dir():
        raise InputFileError(f"{folder}: {what} folder not found (a plain capture has color/, depth/, {INTRINSICS_FILE})")
    return [p for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in suffixes]


def _natural_key(stem: str) -> tuple:
    import re

    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", stem))


__all__ = ["INTRINSICS_FILE", "TIMESTAMPS_FILE", "RawCapture", "RawFrame", "detect_layout", "open_capture", "read_intrinsics"]
