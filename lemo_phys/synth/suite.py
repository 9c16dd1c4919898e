"""The fixed synthetic benchmark suite: PROX-layout recordings of held-out mocap in two rooms.

:func:`synthesize_suite` reads an ingested clip folder (``lemo-phys ingest`` output with
``manifest.json``) and writes the recordings of :data:`SUITE` - walk, turn, sit and idle
motions, 100-300 frames each, lower-body occlusion from none to heavy, in the demo room
(:func:`~lemo_phys.scene.load_demo_scene`) and a seeded primitive room
(:func:`~lemo_phys.scene.primitives.make_room`) - plus ``suite.json`` and a contact sheet
per recording.

Clips are chosen by motion statistics of sliding windows, not by names
(:func:`~lemo_phys.synth.motion.motion_statistics`):

=======  ================================================================================
walk     median root speed >= 0.6 m/s and net heading change < 45 deg (closest to 1.2 m/s)
turn     net heading change >= 90 deg (largest)
sit      pelvis drop >= 0.3 m, lowest pelvis <= 0.7 m with the feet on the floor, the
         lowest frame in the middle half of the window (largest drop)
idle     median root speed <= 0.15 m/s, pelvis drop < 0.15 m, extent < 0.5 m (slowest)
=======  ================================================================================

A recording is kept only when its ground truth passes the physics checks in its scene
(:func:`gt_physics`: the checks of :mod:`lemo_phys.physics.checks`, with the same thresholds
the plausibility report uses; :data:`GATE_CHECKS`): a clip hanging from playground bars,
floating, skating or sitting at a height no seat of the room has is no reference for a
scene-aware fit; otherwise the next candidate window is tried.

Named suites (:data:`SUITES`, ``lemo-phys synth-suite --suite NAME``):

=========  =========================================================================
default    :data:`SUITE` (7 entries); windows from the ``test`` split, a category the test
           split lacks is taken from ``val``, then ``train`` (logged, and recorded as
           ``split_used``/``fallback`` in ``suite.json``)
tuning     :data:`SPLIT_SUITE` (12 entries) from the ``val`` split ONLY: the suite every
           default is chosen on
test       :data:`SPLIT_SUITE` from the ``test`` split ONLY: the suite the benchmark
           (``scripts/bench_fit.py``) reports on
=========  =========================================================================

A suite restricted to one split never takes a window from another one: an entry whose
category the split lacks is skipped and listed under ``skipped`` in ``suite.json`` with the
reason. Entries of the same category use different clips where possible; in the tuning and
test suites no two recordings share a frame of the same clip (``distinct_windows``), so a
long clip gives several windows instead of one window several times.
"""

from __future__ import annotations

import logging
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lemo_phys.body import load_body_model
from lemo_phys.body.model import BodyModel
from lemo_phys.errors import InputError, InputFileError, OptionError
from lemo_phys.io.amass import read_amass
from lemo_phys.io.camera import KinectCalibration
from lemo_phys.mocap.ingest import read_manifest
from lemo_phys.scene import Scene, load_demo_scene
from lemo_phys.scene.primitives import make_room
from lemo_phys.synth.camera_rig import LOWER_BODY_TARGET, CameraConfig
from lemo_phys.io.motion import motion_params, slice_motion
from lemo_phys.synth.motion import motion_statistics
from lemo_phys.body.model import pose_motion
from lemo_phys.synth.noise import NoiseConfig
from lemo_phys.synth.placement import PlacementConfig, PlacementError
from lemo_phys.synth.recording import synthesize_recording
from lemo_phys.io.gt import load_gt
from lemo_phys.utils import atomic

log = logging.getLogger(__name__)

#: 3: the ground truth must pass the physics checks (:func:`gt_physics`), clips grounded on
#: their stance phases at ingestion; 2: hidden keypoints drift slowly
#: (NoiseConfig.kp_drift_occluded_px), sitting clips must match their seat's height
#: (PlacementConfig.strict_seat), a vertex-distance soundness gate; 1: white keypoint noise only
SUITE_VERSION = 3
SPLIT_ORDER: tuple[str, ...] = ("test", "val", "train")
#: the physics checks a suite recording's ground truth must pass
GATE_CHECKS: tuple[str, ...] = ("penetration", "ghost_force", "skating", "floating", "balance")
#: the primitive room of the suite (seeded, so identical everywhere)
ROOM_SEED = 11
ROOM_SIZE = (6.0, 5.0)
ROOM_FURNITURE = ("sofa", "table", "chair", "chair", "bed")
MIN_FRAMES, MAX_FRAMES = 100, 300


@dataclass(frozen=True)
class SuiteEntry:
    """One recording of the suite.

    Attributes:
        category: ``walk``, ``turn``, ``sit`` or ``idle``.
        room: ``demo`` or ``primitive``.
        occlusion: requested lower-body occlusion (``none``, ``partial``, ``heavy``).
        frames: window length (100-300).
        target: furniture category to sit on / stand by (``None``: the placement's choice).
    """

    category: str
    room: str
    occlusion: str
    frames: int
    target: str | None = None


SUITE: tuple[SuiteEntry, ...] = (
    SuiteEntry("walk", "demo", "none", 100),
    SuiteEntry("walk", "primitive", "partial", 100),
    SuiteEntry("turn", "primitive", "none", 120),
    SuiteEntry("sit", "demo", "partial", 150, target="sofa"),
    SuiteEntry("sit", "primitive", "none", 150),
    SuiteEntry("idle", "primitive", "heavy", 150, target="sofa"),
    SuiteEntry("idle", "demo", "partial", 150),
)
CATEGORIES: tuple[str, ...] = ("walk", "turn", "sit", "idle")

#: entries of the tuning and test suites: 4 walks, 2 turns, 2 sits, 4 idles over both rooms and
#: occlusion none/partial/heavy; a split without sitting or turning motion (the test split has
#: neither) still yields 8 recordings
SPLIT_SUITE: tuple[SuiteEntry, ...] = (
    SuiteEntry("walk", "demo", "none", 100),
    SuiteEntry("walk", "primitive", "partial", 100),
    SuiteEntry("walk", "demo", "heavy", 100),
    SuiteEntry("walk", "primitive", "none", 100),
    SuiteEntry("turn", "primitive", "none", 100),
    SuiteEntry("turn", "demo", "partial", 100),
    SuiteEntry("sit", "demo", "partial", 150, target="sofa"),
    SuiteEntry("sit", "primitive", "none", 150),
    SuiteEntry("idle", "primitive", "heavy", 150, target="sofa"),
    SuiteEntry("idle", "demo", "partial", 150),
    SuiteEntry("idle", "primitive", "none", 150),
    SuiteEntry("idle", "demo", "heavy", 150),
)


@dataclass(frozen=True)
class SuiteSpec:
    """A named suite.

    Attributes:
        name: the ``--suite`` name.
        splits: the manifest splits windows are drawn from, in order of preference; a category
            the first split lacks is taken from the next one.
        entries: the recordings to make.
        distinct_windows: no two recordings use overlapping frames of the same clip.
    """

    name: str
    splits: tuple[str, ...]
    entries: tuple[SuiteEntry, ...]
    distinct_windows: bool = False


SUITES: dict[str, SuiteSpec] = {
    "default": SuiteSpec("default", SPLIT_ORDER, SUITE),
    "tuning": SuiteSpec("tuning", ("val",), SPLIT_SUITE, distinct_windows=True),
    "test": SuiteSpec("test", ("test",), SPLIT_SUITE, distinct_windows=True),
}


#: windows tried per suite entry before it is skipped
CANDIDATES = 4


def window_score(category: str, stats: dict[str, float], length: int) -> float | None:
    """Score of a window for ``category`` (higher is better), None when it does not qualify."""
    if category == "walk":
        if stats["root_speed_m_per_s"] >= 0.6 and stats["yaw_change_deg"] < 45.0:
            return -abs(stats["root_speed_m_per_s"] - 1.2)
    elif category == "turn":
        if stats["yaw_change_deg"] >= 90.0:
            return stats["yaw_change_deg"]
    elif category == "sit":
        mid = length / 4.0 <= stats["sit_frame"] <= 3.0 * length / 4.0
        if stats["pelvis_drop_m"] >= 0.3 and stats["pelvis_min_m"] <= 0.7 and stats["feet_at_sit_m"] <= 0.2 and mid:
            return stats["pelvis_drop_m"]
    elif category == "idle":
        if stats["root_speed_m_per_s"] <= 0.15 and stats["pelvis_drop_m"] < 0.15 and stats["extent_m"] < 0.5:
            return -stats["root_speed_m_per_s"]
    else:
        raise OptionError(f"unknown category {category!r}; choose from {', '.join(CATEGORIES)}")
    return None


@dataclass
class Window:
    """A scored clip window."""

    clip: str
    file: str
    subject: str
    split: str
    start: int
    stop: int
    score: float
    stats: dict[str, float]


def find_windows(
    clips_root: Path, entries: list[dict], category: str, length: int, model: BodyModel, cache: dict[str, np.ndarray], step: int = 10,
    exclude: dict[str, list[tuple[int, int]]] | None = None,
) -> list[Window]:
    """The best qualifying window of ``length`` frames of each clip in the manifest ``entries``,
    best first; a window overlapping a ``(start, stop)`` frame range of ``exclude[clip]`` is not
    considered."""
    exclude = exclude or {}
    out: list[Window] = []
    for e in sorted(entries, key=lambda c: c["clip"]):
        if e["frames"] < length:
            continue
        path = clips_root / e["file"]
        if e["file"] not in cache:
            motion = read_amass(path)
            cache[e["file"]] = pose_motion(model, motion_params(motion, model))[0]
        joints = cache[e["file"]]
        fps = float(e.get("fps", 30.0))
        best: Window | None = None
        taken = exclude.get(e["clip"], [])
        for start in range(0, joints.shape[0] - length + 1, step):
            if any(start < b and a < start + length for a, b in taken):
                continue
            stats = motion_statistics(joints[start : start + length], fps)
            score = window_score(category, stats, length)
            if score is not None and (best is None or score > best.score):
                best = Window(e["clip"], e["file"], e.get("subject", ""), e["split"], start, start + length, score, stats)
        if best is not None:
            out.append(best)
    out.sort(key=lambda w: (-w.score, w.clip))
    return out


def suite_room(room: str) -> Scene:
    """The suite's ``demo`` or ``primitive`` room."""
    if room == "demo":
        return load_demo_scene()
    if room == "primitive":
        return make_room(ROOM_SEED, size=ROOM_SIZE, furniture=ROOM_FURNITURE, name=f"room_{ROOM_SEED}")
    raise OptionError(f"unknown suite room {room!r}; use 'demo' or 'primitive'")


def _target_label(scene: Scene, category: str | None) -> str | None:
    if category is None:
        return None
    labels = [o.label for o in scene.objects if o.category == category]
    if not labels:
        raise InputFileError(f"scene {scene.name!r} has no {category}")
    return sorted(labels)[0]


def _achieved_level(lower: float) -> str:
    """The occlusion level a lower-body occluded fraction falls in (``met`` also checks the upper body)."""
    if lower <= LOWER_BODY_TARGET["none"][1]:
        return "none"
    return "heavy" if lower >= LOWER_BODY_TARGET["heavy"][0] else "partial"


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]", "", text) or "x"


def gt_physics(rec_dir: str | Path, scene_ply: str | Path, model: BodyModel) -> dict[str, Any]:
    """The physics checks of a recording's ground truth (``gt.npz``) in its scene.

    Returns ``{"passed": {check: bool}, "not_judged": [check], "headline": str, "reasons": {check: str}}`` (the
    judged checks of :func:`lemo_phys.physics.human.check_human_motion`, default
    thresholds, no simulation)."""
    from lemo_phys.physics.human import PipelineConfig, check_human_motion
    from lemo_phys.io.gt import motion_from_gt
    from lemo_phys.scene import open_scene

    scene = open_scene(scene_ply)
    res = check_human_motion(motion_from_gt(rec_dir), scene.mesh, body=model, floor_z=scene.floor_z,
                             cfg=PipelineConfig(simulate=False), name="ground_truth")  # fmt: skip
    return {"passed": dict(res.passed), "not_judged": [k for k, v in res.verdicts.items() if v.status == "not judged"],
            "headline": res.headline(), "reasons": {v.check: v.reason for v in res.failures()}}


def _remove_recording(out_root: Path, rec_name: str) -> None:
    import shutil

    for sub in ("recordings", "keypoints"):
        shutil.rmtree(out_root / sub / rec_name, ignore_errors=True)


def synthesize_suite(
    clips_root: str | Path,
    out_root: str | Path,
    seed: int = 0,
    entries: tuple[SuiteEntry, ...] | None = None,
    noise: NoiseConfig = NoiseConfig(),
    contact_sheets: bool = True,
    progress: bool = True,
    attempts: int = 6,
    body_model: BodyModel | None = None,
    calibration: KinectCalibration | None = None,
    gate_checks: tuple[str, ...] = GATE_CHECKS,
    suite: str | SuiteSpec = "default",
) -> Path:
    """Write a benchmark suite (see the module docstring) into ``out_root``.

    Args:
        clips_root: an ingested clip folder (``manifest.json``, ``clips/...``).
        out_root: the PROX-layout dataset folder to write (``suite.json`` inside).
        seed: base seed of placements, cameras and noise (entry ``k`` uses ``seed + 101 k``).
        entries: the recordings to make (default: those of ``suite``).
        noise: sensor effects of every recording.
        contact_sheets: also write ``contact_sheets/<rec>.png``.
        progress: progress bars.
        attempts: placement/camera tries per recording to meet its occlusion level.
        body_model: the clips' body model (loaded from the manifest when None).
        calibration: Kinect calibration (default: the nominal Kinect v2 at full size).
        gate_checks: the physics checks the ground truth must pass (see the module
            docstring; ``()`` keeps every recording).
        suite: a name of :data:`SUITES` or a :class:`SuiteSpec`: the splits windows come
            from, the entries (unless ``entries`` is given) and whether windows are distinct.

    Returns:
        The path of ``suite.json``.

    Raises:
        InputError: no manifest, or no clip of the suite's splits qualifies for any entry.
        OptionError: an unknown suite name.
    """
    clips_root, out_root = Path(clips_root), Path(out_root)
    if isinstance(suite, str):
        if suite not in SUITES:
            raise OptionError(f"unknown suite {suite!r}; choose from {', '.join(SUITES)}")
        suite = SUITES[suite]
    spec = suite
    entries = spec.entries if entries is None else entries
    split_names = " or ".join(spec.splits)
    all_splits = {split: read_manifest(clips_root, split=split) for split in dict.fromkeys(SPLIT_ORDER + spec.splits)}
    if not any(all_splits.values()):
        raise InputFileError(f"{clips_root}/manifest.json lists no accepted clips")
    by_split = {split: all_splits[split] for split in spec.splits}
    import json

    manifest = json.loads((clips_root / "manifest.json").read_text())
    model = body_model if body_model is not None else load_body_model(manifest.get("body_model", "anny"))
    cache: dict[str, np.ndarray] = {}
    rooms: dict[str, Scene] = {}
    used_clips: dict[str, set[str]] = {c: set() for c in CATEGORIES}
    used_frames: dict[str, list[tuple[int, int]]] = {}  # clip -> frame ranges taken (distinct_windows)
    records: list[dict[str, Any]] = []
    fallbacks: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    for k, entry in enumerate(entries):
        length = int(np.clip(entry.frames, MIN_FRAMES, MAX_FRAMES))
        # candidate windows: the suite's first split first, unused clips first; a window whose
        # placement or camera fails is replaced by the next one (up to CANDIDATES)
        candidates: list[Window] = []
        exclude = used_frames if spec.distinct_windows else None
        for split in spec.splits:
            wins = find_windows(clips_root, by_split[split], entry.category, length, model, cache, exclude=exclude)
            candidates += [w for w in wins if w.clip not in used_clips[entry.category]]
            candidates += [w for w in wins if w.clip in used_clips[entry.category]]
        if not candidates:
            log.warning("suite %s: no clip of the %s split has a %d-frame %s window; skipping entry %d",
                        spec.name, split_names, length, entry.category, k)  # fmt: skip
            skipped.append({"entry": k, **asdict(entry), "reason": f"no qualifying {length}-frame {entry.category} window in the {split_names} split"})
            continue
        if entry.room not in rooms:
            rooms[entry.room] = suite_room(entry.room)
        scene = rooms[entry.room]
        scene_name = f"Syn{'Demo' if entry.room == 'demo' else 'Room'}{k + 1:02d}"
        mode = {"walk": "walk", "turn": "walk", "sit": "sit", "idle": "stand"}[entry.category]
        placement = PlacementConfig(mode=mode, target=_target_label(scene, entry.target), strict_seat=True)  # type: ignore[arg-type]
        camera = CameraConfig(occlusion=entry.occlusion)  # type: ignore[arg-type]
        rec_seed = seed + 101 * k
        rec_dir = None
        failures: list[str] = []
        for chosen in candidates[:CANDIDATES]:
            rec_name = f"{scene_name}_{_safe(chosen.subject or chosen.clip.split('/')[0])}_{k + 1:02d}"
            motion = slice_motion(read_amass(clips_root / chosen.file), chosen.start, chosen.stop)
            source = {
                "clip": chosen.clip, "file": chosen.file, "split": chosen.split, "frames": [chosen.start, chosen.stop],
                "category": entry.category, "statistics": chosen.stats,
            }  # fmt: skip
            try:
                rec_dir = synthesize_recording(
                    motion, scene, out_root, rec_name, placement=placement, camera=camera, noise=noise, seed=rec_seed,
                    body_model=model, progress=progress, overwrite=True, attempts=attempts, source=source,
                    calibration=calibration,
                )  # fmt: skip
                sound = gt_physics(rec_dir, out_root / "scenes" / f"{scene_name}.ply", model)
                failed = [c for c in gate_checks if not sound["passed"].get(c, True)]
                if failed:
                    _remove_recording(out_root, rec_name)
                    rec_dir = None
                    raise PlacementError("ground truth not physically sound in the scene: "
                                     + "; ".join(f"{c}: {sound['reasons'].get(c, 'fails')}" for c in failed))  # fmt: skip
                break
            except InputError as exc:
                log.warning("suite: entry %d (%s) could not use %s frames %d-%d: %s", k, entry.category, chosen.clip, chosen.start, chosen.stop, exc)
                failures.append(f"{chosen.clip}[{chosen.start}:{chosen.stop}]: {exc}")
        if rec_dir is None:
            skipped.append({"entry": k, **asdict(entry), "reason": "; ".join(failures)})
            continue
        used_clips[entry.category].add(chosen.clip)
        used_frames.setdefault(chosen.clip, []).append((chosen.start, chosen.stop))
        if chosen.split != spec.splits[0]:
            log.warning("suite: no usable %s window of %d frames in the %s split; used %s clip %s", entry.category, length, spec.splits[0], chosen.split, chosen.clip)
            fallbacks.append({"entry": k, "category": entry.category, "split_used": chosen.split, "clip": chosen.clip})
        gt = load_gt(rec_dir)
        cam = gt["camera_json"]
        achieved = {
            "level": _achieved_level(cam["lower_occluded"]),
            "met": bool(cam.get("occlusion_met", False)),
            "lower_body_fraction": cam["lower_occluded"],
            "upper_body_fraction": cam["upper_occluded"],
            "marker_fraction": float(gt["marker_occluded"].mean()),
            "joint_fraction": float(gt["joint_occluded"].mean()),
        }
        sheet = None
        if contact_sheets:
            from lemo_phys.synth.contact_sheet import contact_sheet_png

            sheet = contact_sheet_png(out_root, rec_name, out_root / "contact_sheets" / f"{rec_name}.png", frames=4)
        records.append({
            "name": rec_name, "scene_name": scene_name, "room": entry.room, "room_scene": scene.name,
            "category": entry.category, "source_clip": chosen.clip, "source_file": chosen.file,
            "split_requested": spec.splits[0], "split_used": chosen.split, "fallback": chosen.split != spec.splits[0],
            "frames": [chosen.start, chosen.stop], "n_frames": chosen.stop - chosen.start, "statistics": chosen.stats,
            "occlusion_requested": entry.occlusion, "occlusion_achieved": achieved,
            "placement": gt["placement_json"], "camera": {k2: v for k2, v in cam.items() if k2 != "config"},
            "seed": rec_seed, "contact_sheet": None if sheet is None else str(sheet.relative_to(out_root)),
            "gt_physics": sound,
        })  # fmt: skip
    if not records:
        raise InputFileError(f"no recording could be made from the {split_names} clips in {clips_root}: no clip window qualifies for any suite entry")
    suite_json = {
        "version": SUITE_VERSION,
        "suite": spec.name,
        "splits": list(spec.splits),
        "distinct_windows": spec.distinct_windows,
        "seed": seed,
        "clips_root": str(clips_root),
        "body_model": model.name,
        "rooms": {
            "demo": {"scene": "demo_room", "loader": "lemo_phys.scene.load_demo_scene"},
            "primitive": {"generator": "lemo_phys.scene.primitives.make_room", "seed": ROOM_SEED, "size": list(ROOM_SIZE), "furniture": list(ROOM_FURNITURE)},
        },
        "entries": [asdict(e) for e in entries],
        "noise": noise.to_json(),
        "gt_physics_gate": {"checks": list(gate_checks), "thresholds": "lemo_phys.physics.checks.CheckConfig defaults"},
        "recordings": records,
        "fallbacks": fallbacks,
        "skipped": skipped,
    }  # fmt: skip
    path = atomic.write_json(out_root / "suite.json", suite_json)
    log.info("suite %s: %d recordings (%d from fallback splits, %d skipped) -> %s", spec.name, len(records), len(fallbacks), len(skipped), path)
    for skip in skipped:
        log.warning("suite %s: entry %d (%s, %s room, %s occlusion) skipped: %s", spec.name, skip["entry"], skip["category"], skip["room"], skip["occlusion"], skip["reason"])
    return path


__all__ = [
    "CATEGORIES", "GATE_CHECKS", "SPLIT_SUITE", "SUITE", "SUITES", "SuiteEntry", "SuiteSpec", "Window", "find_windows", "gt_physics", "suite_room", "synthesize_suite",
    "window_score",
]  # fmt: skip
