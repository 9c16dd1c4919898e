"""Mocap ingestion: skeleton clips (BVH, DeepMimic) -> body-model motion clips.

For every clip under the source folder: read it (:func:`lemo_phys.mocap.readers.load_mocap`),
resample to 30 fps, take the canonical joints its mapping file names, fit the body model
to them (:func:`lemo_phys.mocap.skeleton_fit.fit_body_to_joints`: one shape per clip, then
every frame's pose), ground it on its stance phases (:mod:`lemo_phys.mocap.grounding`: the
capture floor levelled, slow drift removed, the stance soles at z = 0), and write an
AMASS-style npz with joints, the 81 LEMO markers and foot contact labels. A
``manifest.json`` lists every clip with its subject, split, duration and fit errors;
clips whose fit error exceeds the thresholds are rejected (listed, not written).

Runs are resumable: a clip whose npz and ``.json`` record already exist is skipped.
Every file is written atomically.
"""

from __future__ import annotations

import json
import logging
import os
import re
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np
import yaml

from lemo_phys.errors import InputFileError, LemoError
from lemo_phys.mocap.skeleton_fit import SkeletonFitConfig
from lemo_phys.utils import atomic

log = logging.getLogger(__name__)

TARGET_FPS = 30.0
#: bump when a clip's output changes (resume redoes records of another version);
#: 2: stance-phase grounding (:mod:`lemo_phys.mocap.grounding`)
INGEST_VERSION = 2
SPLITS_FILE = Path(__file__).with_name("splits.yaml")
_DEEPMIMIC_SKIP = {"humanoid3d_character.txt"}


@dataclass
class ClipRecord:
    """What the manifest says about one source clip."""

    clip: str  #: output name, e.g. ``cmu07/07_01``
    source: str  #: path of the source file, relative to the source root
    subject: str
    split: str
    skeleton: str = ""
    frames: int = 0
    duration_s: float = 0.0
    fps: float = TARGET_FPS
    mean_error_m: float = float("nan")
    max_error_m: float = float("nan")
    floor_offset_m: float = 0.0
    #: how the clip was grounded (:meth:`lemo_phys.mocap.grounding.GroundingResult.to_json`):
    #: tilt_deg, offset_m, drift_range_m, residual_median_m / residual_p95_m (|stance sole
    #: height| after grounding), stance_slide_m_per_s, stance_fraction
    grounding: dict[str, float] = field(default_factory=dict)
    accepted: bool = False
    reason: str = ""
    file: str = ""  #: output npz, relative to the output root
    seconds: float = 0.0  #: wall time of the fit
    #: leading frames (at 30 fps, after the resampling) dropped as a lead-in: a reference pose
    #: blending into the motion that the body cannot follow (:class:`SkeletonFitConfig`.max_lead_in_frames)
    lead_in_frames: int = 0
    lead_in: str = ""  #: which frames were dropped and why ('' when none were)
    version: int = 0  #: :data:`INGEST_VERSION` that wrote the record (0: before versions)


def subject_of(rel_path: str) -> str:
    """Subject id of a clip from its path relative to the mocap root (see splits.yaml)."""
    parts = Path(rel_path).parts
    low = [p.lower() for p in parts]
    # CMU's subjects keep their number in every CMU derivative (cmu/, cmu_daz/, ...), so
    # a subject is in one split whichever conversion of it a clip comes from.
    cmu_dirs = [k for k, p in enumerate(low[:-1]) if p == "cmu" or p.startswith("cmu_")]
    if cmu_dirs:
        i = cmu_dirs[0]
        if i + 1 < len(parts) - 1:
            return "cmu" + parts[i + 1]
        m = re.match(r"(\d+)_", Path(rel_path).name)
        return "cmu" + (m.group(1) if m else "unknown")
    if "reactidle" in low:
        m = re.match(r"(\d+)", Path(rel_path).name)
        return "reactidle" + (m.group(1) if m else Path(rel_path).stem)
    if "deepmimic" in low or Path(rel_path).name.startswith("humanoid3d_"):
        return "deepmimic"
    return Path(rel_path).parent.name or Path(rel_path).stem


def load_splits(path: Path = SPLITS_FILE) -> dict[str, str]:
    """Subject -> split for the subjects the split file names (others are ``train``)."""
    data = yaml.safe_load(path.read_text())
    out: dict[str, str] = {}
    for split in ("test", "val"):
        for subject in data.get(split, []) or []:
            out[str(subject)] = split
    return out


def discover_clips(src: Path) -> list[Path]:
    """All mocap files under ``src``: ``*.bvh`` and DeepMimic ``humanoid3d_*.txt`` clips."""
    if not src.is_dir():
        raise InputFileError(f"mocap source folder {src} does not exist")
    files = sorted(p for p in src.rglob("*.bvh"))
    files += sorted(p for p in src.rglob("humanoid3d_*.txt") if p.name not in _DEEPMIMIC_SKIP)
    files += sorted(p for p in src.rglob("*.json") if _looks_like_deepmimic(p))
    if not files:
        raise InputFileError(f"no mocap clips (*.bvh, DeepMimic humanoid3d_*.txt) found under {src}")
    return files


def _looks_like_deepmimic(path: Path) -> bool:
    try:
        head = path.read_text(errors="ignore")[:200]
    except OSError:
        return False
    return '"Frames"' in head


def clip_name(rel_path: str, subject: str) -> str:
    return f"{subject}/{Path(rel_path).stem}"


# ----------------------------------------------------------------------------- worker
_WORKER: dict = {}


def _die_with_parent() -> None:
    """Ask Linux to kill this worker when its parent dies (no orphaned fits after Ctrl-C/kill)."""
    if os.name != "posix":
        return
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):  # not glibc: workers may outlive a killed parent
        log.debug("prctl(PR_SET_PDEATHSIG) unavailable")


def _worker_init(body_model: str, threads: int, subprocess: bool = False) -> None:
    import torch

    if subprocess:
        _die_with_parent()
    torch.set_num_threads(max(1, threads))
    from lemo_phys.body import load_body_model

    _WORKER["model"] = load_body_model(body_model)


def ingest_clip(path: Path, src_root: Path, out_root: Path, split: str, config: SkeletonFitConfig) -> ClipRecord:
    """Ingest one clip (in the current process, with the worker's body model)."""
    from lemo_phys.mocap.skeleton_fit import fit_body_to_joints
    from lemo_phys.io.amass import write_motion_npz
    from lemo_phys.mocap.grounding import ground_params
    from lemo_phys.io.motion import body_motion
    from lemo_phys.mocap.readers import load_mocap
    from lemo_phys.mocap.skeleton import resample
    from lemo_phys.mocap.skeletons import load_mapping, mapped_positions

    model = _WORKER["model"]
    rel = str(path.relative_to(src_root))
    subject = subject_of(rel)
    rec = ClipRecord(clip=clip_name(rel, subject), source=rel, subject=subject, split=split, version=INGEST_VERSION)
    t0 = time.perf_counter()
    motion = load_mocap(path)
    rec.skeleton = motion.skeleton
    motion = resample(motion, TARGET_FPS)
    names, targets, weights = mapped_positions(motion, load_mapping(motion.skeleton))
    fit = fit_body_to_joints(model, targets, names, weights, config)
    rec.frames = fit.params.num_frames
    rec.duration_s = rec.frames / TARGET_FPS
    rec.mean_error_m, rec.max_error_m = fit.mean_error_m, fit.max_error_m
    rec.accepted, rec.reason = fit.accepted, fit.reason
    if fit.lead_in_frames:
        n = fit.lead_in_frames
        rec.lead_in_frames = n
        rec.lead_in = (
            f"dropped lead-in frames 0-{n - 1} of {n + fit.params.num_frames} (the first {n / TARGET_FPS:.2f} s at {TARGET_FPS:g} fps): "
            f"worst joint error {fit.lead_in_max_error_m:.3f} m > {config.reject_max_m} m"
        )
        log.warning("%s: %s", rel, rec.lead_in)
    if fit.accepted:
        params = fit.params
        grounding = ground_params(model, params, TARGET_FPS)
        rec.floor_offset_m, rec.grounding = grounding.offset_m, grounding.to_json()
        clip = body_motion(model, params, TARGET_FPS, floor_z=0.0)
        rec.file = f"clips/{rec.clip}.npz"
        write_motion_npz(out_root / rec.file, clip)
    rec.seconds = time.perf_counter() - t0
    return rec


def _ingest_one(args: tuple) -> ClipRecord:
    path, src_root, out_root, split, config = args
    try:
        return ingest_clip(path, src_root, out_root, split, config)
    except LemoError as exc:
        rel = str(path.relative_to(src_root))
        subject = subject_of(rel)
        return ClipRecord(clip=clip_name(rel, subject), source=rel, subject=subject, split=split, reason=f"error: {exc}", version=INGEST_VERSION)


@dataclass
class IngestSummary:
    records: list[ClipRecord] = field(default_factory=list)
    seconds: float = 0.0

    def table(self) -> dict[str, dict[str, float]]:
        """Per split: clip counts, accepted minutes and fit-error statistics."""
        out: dict[str, dict[str, float]] = {}
        for split in ("train", "val", "test"):
            recs = [r for r in self.records if r.split == split]
            acc = [r for r in recs if r.accepted]
            errs = [r.mean_error_m for r in acc]
            out[split] = {
                "clips": len(recs),
                "accepted": len(acc),
                "minutes": sum(r.duration_s for r in acc) / 60.0,
                "mean_joint_error_m": float(np.mean(errs)) if errs else float("nan"),
                "max_joint_error_m": float(max((r.max_error_m for r in acc), default=float("nan"))),
            }
        return out


def ingest(
    src: Path,
    out: Path,
    jobs: int = 1,
    body_model: str = "anny",
    config: SkeletonFitConfig = SkeletonFitConfig(),
    limit: int | None = None,
    progress: bool = True,
) -> IngestSummary:
    """Ingest every clip under ``src`` into ``out`` (see the module docstring)."""
    src, out = Path(src), Path(out)
    files = discover_clips(src)
    if limit is not None:
        files = files[:limit]
    splits = load_splits()
    out.mkdir(parents=True, exist_ok=True)
    records: dict[str, ClipRecord] = {}
    todo = []
    for path in files:
        rel = str(path.relative_to(src))
        subject = subject_of(rel)
        name = clip_name(rel, subject)
        rec_path = out / "records" / f"{name}.json"
        if rec_path.is_file():
            rec = ClipRecord(**json.loads(rec_path.read_text()))
            if rec.version == INGEST_VERSION and (not rec.accepted or (out / rec.file).is_file()):
                records[name] = rec
                continue
        todo.append((path, src, out, splits.get(subject, "train"), config))
    if len(records):
        log.info("resuming: %d of %d clips already done", len(records), len(files))
    t0 = time.perf_counter()
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc="ingest", unit="clip", disable=not progress)
    threads = max(1, (os.cpu_count() or 1) // max(jobs, 1))

    def done(rec: ClipRecord) -> None:
        records[rec.clip] = rec
        atomic.write_json(out / "records" / f"{rec.clip}.json", asdict(rec))
        if not rec.accepted:
            log.warning("rejected %s: %s", rec.source, rec.reason)
        bar.update(1)
        bar.set_postfix_str(rec.clip)

    if jobs <= 1:
        _worker_init(body_model, threads)
        for args in todo:
            done(_ingest_one(args))
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init, initargs=(body_model, threads, True)) as pool:
            futures = [pool.submit(_ingest_one, a) for a in todo]
            for fut in as_completed(futures):
                done(fut.result())
    bar.close()
    summary = IngestSummary(sorted(records.values(), key=lambda r: r.clip), time.perf_counter() - t0)
    write_manifest(out, summary, body_model, config)
    return summary


def write_manifest(out: Path, summary: IngestSummary, body_model: str, config: SkeletonFitConfig) -> Path:
    """Write ``manifest.json``: every clip record, the split table and the settings."""
    manifest = {
        "version": 1,
        "body_model": body_model,
        "fps": TARGET_FPS,
        "conventions": {"up": "z", "units": "metres", "floor_z": 0.0, "quaternion_order": "wxyz", "rotation": "axis-angle"},
        "fit_config": asdict(config),
        "splits": summary.table(),
        "clips": [asdict(r) for r in summary.records],
    }
    return atomic.write_json(out / "manifest.json", manifest)


def read_manifest(root: Path, split: str | None = None, accepted_only: bool = True) -> list[dict]:
    """Clip entries of ``root/manifest.json`` (optionally one split, accepted only)."""
    path = Path(root) / "manifest.json"
    if not path.is_file():
        raise InputFileError(f"{path} not found: run `lemo-phys ingest --src MOCAP --out {root}` first")
    data = json.loads(path.read_text())
    clips: Iterable[dict] = data["clips"]
    return [c for c in clips if (split is None or c["split"] == split) and (c["accepted"] or not accepted_only)]
