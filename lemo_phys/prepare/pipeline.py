"""``prepare``: a raw RGB-D capture and a scan -> a PROX-layout recording ``fit`` reads.

Steps (each timed, :class:`PrepareResult`):

1. ``registration`` (only when the capture has no ``cam2world`` and none is given):
   ``T_world_camera`` from the depth's static background and the scan
   (:mod:`lemo_phys.prepare.registration`); its residual goes to
   ``recordings/<rec>/registration.json``;
2. ``convert``: a plain capture is written in the PROX layout (colour re-encoded as JPEG
   quality 95, depth as PROX's 1/8 mm PNG, frame names carrying the capture times); a PROX
   capture written to another root has its Color/Depth files copied unchanged;
   calibration, ``cam2world`` and ``scenes/<Scene>.ply`` (+ sidecar) are written;
3. ``keypoints``: BlazePose -> BODY_25 OpenPose JSON and BlazePose's person segmentation
   (:mod:`lemo_phys.prepare.keypoints`), on the colour frame decoded at the detector's size; a
   frame in which BlazePose finds nobody is looked at again in a crop around the depth mask's
   person (chosen with the previous frame's keypoints); ``recordings/<rec>/keypoints_source.json``
   marks them as BlazePose's (``fit`` records the source in its inputs; it fits them to the
   OpenPose body points, ``docs/prepare.md`` says why not to BlazePose's own,
   :func:`lemo_phys.io.body25.body25_regressor`); a frame whose keypoints do not sit on the depth
   person (:mod:`lemo_phys.prepare.keypoint_check`) gets a second look in a crop, else no detection;
4. ``masks``: person masks from depth against the scan, their edges from the segmentation
   (:mod:`lemo_phys.prepare.masks`).

Keypoint files and masks are written (atomically, in frame order) by a background thread.

``cam2world`` comes from ``--cam2world FILE``, else the PROX capture's own file, else the
registration; a registration that does not converge raises
:class:`~lemo_phys.prepare.registration.RegistrationError` (an ``InputError``) before anything
is written.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from lemo_phys.errors import OptionError
from lemo_phys.io.body25 import write_keypoints_source
from lemo_phys.io.keypoints import Keypoints2D, write_keypoints
from lemo_phys.io.prox import (
    COLOR_DIR,
    DEPTH_DIR,
    KEYPOINTS_SUFFIX,
    MASK_DIR,
    MAX_DEPTH_M,
    ProxWriter,
    format_frame_name,
    mirror,
    read_cam2world,
    scene_from_recording,
)
from lemo_phys.prepare.capture import RawCapture, open_capture
from lemo_phys.prepare.keypoint_check import KeypointCheckConfig, is_consistent, keypoint_support, person_depth_m
from lemo_phys.prepare.keypoints import BlazePoseDetector, Detection, DetectorConfig, MEDIAPIPE_INSTALL, input_reduction, mediapipe_available
from lemo_phys.prepare.masks import MaskConfig, PersonMasker
from lemo_phys.prepare.person_region import PersonExcluder, PersonRegionConfig
from lemo_phys.prepare.registration import Registration, RegistrationConfig, register_depth
from lemo_phys.utils.atomic import atomic_path, write_json

log = logging.getLogger(__name__)

STEPS: tuple[str, ...] = ("keypoints", "masks")
"""The detection steps ``prepare`` can run (``convert`` always runs)."""


@dataclass(frozen=True)
class PrepareConfig:
    """Settings of :func:`prepare_recording`.

    Attributes:
        detector: BlazePose settings.
        masks: person-mask settings.
        registration: camera-to-scan registration settings (used when cam2world is missing).
        person_region: the person's region left out of the registration's background.
        keypoint_check: the check that a frame's keypoints sit on the depth person (with both
            the keypoint and the mask steps; a frame that fails it, also after a second look in a
            crop around the depth person, is written as no detection).
        steps: detection steps to run (default both; a subset keeps existing files of the others).
        overwrite: replace keypoints/masks (and calibration/cam2world) already in the output.
    """

    detector: DetectorConfig = DetectorConfig()
    masks: MaskConfig = MaskConfig()
    registration: RegistrationConfig = RegistrationConfig()
    person_region: PersonRegionConfig = PersonRegionConfig()
    keypoint_check: KeypointCheckConfig = KeypointCheckConfig()
    steps: tuple[str, ...] = STEPS
    overwrite: bool = False

    def __post_init__(self) -> None:
        from lemo_phys.errors import ConfigError

        bad = [s for s in self.steps if s not in STEPS]
        if bad or not self.steps:
            raise ConfigError(f"steps must be a non-empty subset of {STEPS}, got {self.steps!r}")


@dataclass
class PrepareResult:
    """What :func:`prepare_recording` wrote.

    Attributes:
        root: the PROX dataset root written.
        rec: recording name.
        rec_dir: ``<root>/recordings/<rec>``.
        n_frames: frames prepared.
        n_detected: frames in which BlazePose found a person (None when not run).
        n_masked: frames with a non-empty person mask (None when not run).
        n_inconsistent: frames whose detection failed the keypoints-on-the-depth-person check
            (:mod:`lemo_phys.prepare.keypoint_check`); ``n_recovered`` of them were found again by
            the second look, the others are written as no detection (not in ``n_detected``).
        n_recovered: see ``n_inconsistent``.
        step_s: seconds spent per step (``read``, ``registration``, ``convert``, ``keypoints``,
            ``masks``, ``write``).
        registration: the camera-to-scan registration, when it ran.
        step_cpu_s: CPU seconds of the process per step (all its threads: MediaPipe's graph and
            the background writer, whose time lands in the step it overlaps); on a machine shared
            with other jobs a steadier measure of the work than ``step_s``.
    """

    root: Path
    rec: str
    rec_dir: Path
    n_frames: int
    n_detected: int | None = None
    n_masked: int | None = None
    n_inconsistent: int = 0
    n_recovered: int = 0
    step_s: dict[str, float] = field(default_factory=dict)
    registration: Registration | None = None
    step_cpu_s: dict[str, float] = field(default_factory=dict)

    def frames_per_s(self, cpu: bool = False) -> dict[str, float]:
        """Frames per second of each step (``total``: the whole run); ``cpu``: frames per CPU
        second (:attr:`step_cpu_s`), the rate on a machine with one free core per busy thread."""
        step = self.step_cpu_s if cpu else self.step_s
        out = {k: self.n_frames / v for k, v in step.items() if v > 0}
        total = sum(step.values())
        out["total"] = self.n_frames / total if total > 0 else float("inf")
        return out


def default_name(scene_path: Path) -> str:
    """``<Scene>_00001_01`` with the scan file's stem (letters and digits only) as the scene."""
    stem = "".join(ch for ch in Path(scene_path).stem if ch.isalnum()) or "Scene"
    return f"{stem}_00001_01"


def _write_mask(path: Path, mask: np.ndarray) -> None:
    raw = mirror(np.where(mask, 0, 255).astype(np.uint8))
    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), raw):
            raise OSError(f"{path}: cv2.imwrite failed")


class _BackgroundWriter:
    """Writes the per-frame outputs in one background thread, in order (encoding and fsync
    overlap the next frame's detection); at most ``max_pending`` writes wait. Errors surface
    on :meth:`submit` or :meth:`drain`."""

    def __init__(self, max_pending: int = 8) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="prepare-write")
        self._pending: deque[Future] = deque()
        self._max_pending = max_pending

    def submit(self, fn, *args) -> None:
        self._pending.append(self._pool.submit(fn, *args))
        while len(self._pending) > self._max_pending:
            self._pending.popleft().result()

    def drain(self) -> None:
        while self._pending:
            self._pending.popleft().result()

    def close(self) -> None:
        for future in self._pending:
            future.cancel()
        self._pool.shutdown(wait=True)


def _same_path(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def prepare_recording(
    raw: str | Path,
    scene_path: str | Path,
    out: str | Path,
    name: str | None = None,
    *,
    cam2world: str | Path | None = None,
    scene_scale: float = 1.0,
    config: PrepareConfig = PrepareConfig(),
    progress: bool = True,
) -> PrepareResult:
    """Turn a raw capture into a PROX-layout recording (see the module docstring).

    Args:
        raw: plain capture folder or PROX dataset root (``docs/prepare.md``).
        scene_path: the room scan (PLY/OBJ/glTF, metres; :func:`lemo_phys.scene.open_scene`).
        out: PROX dataset root to write (may be ``raw`` itself for a PROX capture).
        name: recording name ``<Scene>_<subject>_<seq>`` (PROX capture: the recording to
            prepare, default the only one; plain: default :func:`default_name`).
        cam2world: a ``4x4`` JSON ``T_world_camera`` (colour camera -> scan), overriding the
            capture's; without either, the camera is registered to the scan.
        scene_scale: factor for a scan not in metres (e.g. 0.001 for millimetres).
        config: steps and their settings.
        progress: show a progress bar on a terminal.

    Raises:
        InputError: a bad capture or scan; RegistrationError: the registration did not
            converge; OptionError: a name that does not fit the layout, existing outputs
            without ``overwrite``.
        MissingDependencyError: MediaPipe missing (keypoint step).
    """
    from tqdm import tqdm

    from lemo_phys.scene import open_scene

    raw, out, scene_path = Path(raw), Path(out), Path(scene_path)
    t0 = _now()
    capture = open_capture(raw, rec=name)
    if name is None:
        name = capture.rec if capture.rec is not None else default_name(scene_path)
    scene_name = scene_from_recording(name)
    scene = open_scene(scene_path, scale=scene_scale)
    T_world_camera = read_cam2world(cam2world) if cam2world is not None else capture.T_world_camera
    in_place = capture.layout == "prox" and _same_path(raw, out) and capture.rec == name
    rec_dir, kp_dir = out / "recordings" / name, out / "keypoints" / name
    for step, folder in (("keypoints", kp_dir), ("masks", rec_dir / MASK_DIR)):
        if step in config.steps and folder.is_dir() and any(folder.iterdir()) and not config.overwrite:
            raise OptionError(f"{folder}: exists already; add --overwrite to replace it")
    if not in_place and rec_dir.is_dir() and any((rec_dir / COLOR_DIR).glob("*")) and not config.overwrite:
        raise OptionError(f"{rec_dir}: recording exists already; add --overwrite to replace it")
    step_s = {"read": 0.0, "registration": 0.0, "convert": 0.0, "keypoints": 0.0, "masks": 0.0, "write": 0.0}
    step_cpu_s = dict(step_s)
    _charge(step_s, step_cpu_s, "read", t0)
    registration = person_excluded = None
    if T_world_camera is None:
        t = _now()
        log.info("%s: no cam2world (PROX cam2world/%s.json or --cam2world): registering the camera to the scan", raw, scene_name)
        excluder = None
        if config.registration.exclude_person:
            if mediapipe_available():
                excluder = PersonExcluder(capture.read_color, capture.calibration, config.detector, config.person_region)
            else:
                log.warning("MediaPipe is missing: the registration's background keeps a person who stands still "
                            "(install it: %s)", MEDIAPIPE_INSTALL)
        try:
            registration = register_depth(capture.read_depth, capture.num_frames, capture.calibration,
                                          scene.mesh.vertices, scene.mesh.faces, config.registration, exclude=excluder)
        finally:
            if excluder is not None:
                excluder.close()
        if excluder is not None:
            person_excluded = {"frames": excluder.n_frames, "detected": excluder.n_detected,
                               "median_depth_fraction": float(np.median(excluder.excluded_fraction)) if excluder.excluded_fraction else 0.0}
        T_world_camera = registration.T_world_camera
        _charge(step_s, step_cpu_s, "registration", t)
    writer = ProxWriter(out, name, capture.calibration, T_world_camera, scene_name, fps=capture.fps, overwrite=config.overwrite)
    scene_ply = out / "scenes" / f"{scene_name}.ply"
    if not _same_path(scene_ply, scene_path):
        scene.save(scene_ply, extra={"prepared_from": str(scene_path)})
    if registration is not None:
        rec_dir.mkdir(parents=True, exist_ok=True)
        write_json(rec_dir / "registration.json", {"scan": str(scene_path), **registration.to_json(), "person_excluded": person_excluded})

    names = _frame_names(capture, name, in_place)
    detector = BlazePoseDetector(config.detector) if "keypoints" in config.steps else None
    masker = None
    if "masks" in config.steps:
        t = _now()
        masker = PersonMasker(capture.calibration, T_world_camera, vertices=scene.mesh.vertices, faces=scene.mesh.faces, config=config.masks)
        _charge(step_s, step_cpu_s, "masks", t)
    n_detected = n_masked = n_from_roi = n_inconsistent = n_recovered = 0
    check = config.keypoint_check if detector is not None and masker is not None and config.keypoint_check.enabled else None
    last_good: Keypoints2D | None = None  # the last keypoints that passed the check
    n_clipped = 0
    full_size = capture.calibration.color.size
    write_color = capture.layout == "plain" and not in_place
    reduce = input_reduction(full_size, config.detector.max_side_px)
    kps: Keypoints2D | None = None
    writer_thread = _BackgroundWriter()
    try:
        for i in tqdm(range(capture.num_frames), desc=f"prepare {name}", unit="frame", disable=None if progress else True, leave=False):
            t = _now()
            color = capture.read_color(i) if write_color else None
            small = None
            if detector is not None:  # decoded at the detector's size (JPEG: about twice as fast)
                small = capture.read_color(i, reduce=reduce) if color is None else color
            depth_m = capture.read_depth(i)
            _charge(step_s, step_cpu_s, "read", t)
            fname = names[i]
            t = _now()
            if not in_place:
                if capture.layout == "prox":
                    frame = capture.frames[i]
                    for src, sub in ((frame.color, COLOR_DIR), (frame.depth, DEPTH_DIR)):
                        (rec_dir / sub).mkdir(parents=True, exist_ok=True)
                        shutil.copyfile(src, rec_dir / sub / f"{fname}{src.suffix}")
                else:
                    far = depth_m > MAX_DEPTH_M
                    if far.any():
                        n_clipped += 1
                        depth_m = np.where(far, 0.0, depth_m).astype(np.float32)
                    writer.write_frame(i, color=color, depth_m=depth_m, seconds=capture.frames[i].seconds)
            _charge(step_s, step_cpu_s, "convert", t)
            work = roi = None
            if masker is not None:
                t = _now()
                work = masker.candidates(depth_m)
                if detector is not None:  # where BlazePose looks again when the whole frame gives nobody
                    roi = masker.person_box(work, kps, to_floor=True)
                _charge(step_s, step_cpu_s, "masks", t)
            detection = Detection(None)
            flagged = False
            if detector is not None:
                t = _now()
                detection = detector.detect_frame(small, full_size, roi)
                kps = detection.keypoints
                _charge(step_s, step_cpu_s, "keypoints", t)
                if check is not None and kps is not None:
                    t = _now()
                    z_cache: dict = {}  # the depth seen from the colour camera, for a frame that fails at first
                    if not _on_depth_person(kps, masker, work, depth_m, check, z_cache):
                        n_inconsistent, flagged = n_inconsistent + 1, True
                        box = masker.person_box(work, last_good, to_floor=True)
                        second = detector.detect_roi(small, full_size, box) if box is not None else Detection(None)
                        if second.keypoints is not None and _on_depth_person(second.keypoints, masker, work, depth_m, check, z_cache):
                            detection, n_recovered = second, n_recovered + 1
                        else:
                            detection = Detection(None)
                        kps = detection.keypoints
                    _charge(step_s, step_cpu_s, "keypoints", t)
                if kps is not None:
                    last_good = kps
                n_detected += kps is not None
                n_from_roi += detection.from_roi
                t = _now()
                writer_thread.submit(write_keypoints, kp_dir / f"{fname}{KEYPOINTS_SUFFIX}", [] if kps is None else kps)
                _charge(step_s, step_cpu_s, "write", t)
            if masker is not None:
                t = _now()
                # a frame whose detection failed the check: the depth person near the last good keypoints
                chooser = last_good if flagged and kps is None else kps
                mask = masker.mask(depth_m, chooser, detection.segmentation, work=work)
                _charge(step_s, step_cpu_s, "masks", t)
                n_masked += bool(mask.any())
                t = _now()
                writer_thread.submit(_write_mask, rec_dir / MASK_DIR / f"{fname}.png", mask)
                _charge(step_s, step_cpu_s, "write", t)
        t = _now()
        writer_thread.drain()
        if detector is not None:  # the fit records the keypoints' source (io/body25.py)
            write_keypoints_source(rec_dir, "blazepose", detector.description())
        _charge(step_s, step_cpu_s, "write", t)
    finally:
        writer_thread.close()
        if detector is not None:
            detector.close()
    if n_clipped:
        log.warning("%s: %d frame(s) had depth beyond %.2f m (PROX's limit), written as 0 (no measurement)", raw, n_clipped, MAX_DEPTH_M)
    n = capture.num_frames
    result = PrepareResult(out, name, rec_dir, n, n_detected if detector else None, n_masked if masker else None,
                           n_inconsistent, n_recovered, step_s, registration, step_cpu_s)
    if n_inconsistent:
        log.warning("%s: the keypoints of %d frame(s) did not sit on the depth person; %d found again in a crop around it, "
                    "%d written as no detection", name, n_inconsistent, n_recovered, n_inconsistent - n_recovered)
    if n_from_roi:
        log.info("%s: %d frame(s) found by a second look around the depth mask's person", name, n_from_roi)
    if detector is not None and n_detected < n:
        log.warning("%s: no person detected in %d of %d frames (their keypoint files list no people; fit skips them)", name, n - n_detected, n)
    log.info(
        "prepared %s: %d frames, person in %s, masks in %s; %s",
        rec_dir, n, n_detected if detector else "-", n_masked if masker else "-",
        ", ".join(f"{k} {v:.1f} frames/s" for k, v in result.frames_per_s().items()),
    )  # fmt: skip
    return result


def _now() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _charge(step_s: dict[str, float], step_cpu_s: dict[str, float], step: str, since: tuple[float, float]) -> None:
    """Add the wall and CPU seconds since ``since`` (:func:`_now`) to ``step``."""
    wall, cpu = _now()
    step_s[step] += wall - since[0]
    step_cpu_s[step] += cpu - since[1]


def _on_depth_person(keypoints: Keypoints2D, masker: PersonMasker, work: np.ndarray, depth_m: np.ndarray,
                     check: KeypointCheckConfig, z_cache: dict) -> bool:
    """Whether the keypoints pass the check against the depth person: at first without, then
    (when they fail) with the keypoints that something in front may hide or that lie outside the
    depth camera's view at the person's depth (``check.outside_depth_view``) left unjudged, and
    (``check.pieces``) against all the depth person's pieces (``z_cache`` keeps the frame's depth
    seen from the colour camera for a second call)."""
    s = masker.config.work_scale
    person = masker.depth_person(work, keypoints)
    if is_consistent(keypoint_support(keypoints, person, s, check), check):
        return True
    if "z" not in z_cache:
        z_cache["z"] = masker.depth_in_color(depth_m)
    z = z_cache["z"]
    z_p = person_depth_m(person, z) if check.outside_depth_view else None
    view = masker.depth_view(z_p) if z_p is not None else None
    if is_consistent(keypoint_support(keypoints, person, s, check, z, view), check):
        return True
    if not check.pieces:
        return False
    pieces = masker.depth_person_pieces(work, keypoints, z, check.piece_depth_gap_m)
    if pieces is None or person is None or pieces.sum() == person.sum():
        return False
    return is_consistent(keypoint_support(keypoints, pieces, s, check, z, view), check)


def _frame_names(capture: RawCapture, name: str, in_place: bool) -> list[str]:
    if capture.layout == "prox":
        return [f.color.stem for f in capture.frames]
    return [format_frame_name(i + 1, f.seconds) for i, f in enumerate(capture.frames)]


__all__ = ["PrepareConfig", "PrepareResult", "STEPS", "default_name", "prepare_recording"]
