"""The work of one batch item, run inside a worker process (process pool or Ray task).

:func:`process_item` never raises for a failing item: any exception becomes an ``error``
result (message in the result, full traceback in ``<out>/<name>/error.txt``). A finished
item gets ``<out>/<name>/DONE.json`` (written atomically, last) holding its key metrics and
the hash of the settings that produced it; a rerun with the same settings skips it.

Per item outputs (``<out>/<name>/``):

* recording items: ``fit/`` (``stage*.npz``, ``fit.json``; resumable per window),
  ``metrics.json`` (:func:`lemo_phys.fit.evaluate.evaluate_fit` of the last stage),
  ``physics/`` (``report.json``, ``report.html`` of the stage files side by side);
* motion items: ``physics/`` (report of the motion), ``retarget/`` (with ``--robot``).

World frame z-up, metres, seconds; rotations axis-angle in the motion files, quaternions
(in the physics/retarget outputs) **wxyz**.
"""

from __future__ import annotations

import json
import logging
import os
import resource
import signal
import time
import traceback
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from lemo_phys.app.batch.items import BatchItem
from lemo_phys.app.runs import run_physics, run_retarget
from lemo_phys.app.validate import read_motion_checked
from lemo_phys.body import load_body_model
from lemo_phys.errors import ConfigError
from lemo_phys.fit.evaluate import EvalConfig, evaluate_fit, write_metrics
from lemo_phys.fit.pipeline import FitConfig, fit_recording
from lemo_phys.fit.scene_field import load_scene_field
from lemo_phys.utils.atomic import json_default, write_json, write_text
from lemo_phys.utils.hashing import hash_arrays

log = logging.getLogger(__name__)

DONE_FILE = "DONE.json"
ERROR_FILE = "error.txt"

#: summary metrics of the physics report copied into an item's result (report key -> result key)
PHYSICS_METRICS: tuple[str, ...] = (
    "mean_penetration_m", "max_penetration_m", "median_ghost_force", "median_ghost_torque_m",
    "skating_ratio", "floating_ratio", "unbalanced_ratio", "mean_tracking_error_m",
)  # fmt: skip
#: fit metrics (:func:`lemo_phys.fit.evaluate.evaluate_motion`) copied into a recording item's result
FIT_METRICS: tuple[str, ...] = ("MPJPE_m", "PSKL_J_PA", "PSKL_J_AP", "NonColl", "2DJE_px")


@dataclass(frozen=True)
class BatchConfig:
    """Settings of one batch run (the same for every item).

    Attributes:
        stages: fit stages of recording items (1, 1,2 or 1,2,3); overrides ``fit_config.stages``.
        fit_config: the fit settings of recording items (tests pass a few-iteration one).
        evaluate: score the last fit stage against the recording (MPJPE with ground truth,
            PSKL-J, NonColl, 2DJE) into ``metrics.json``.
        physics: run the physics checks (recording: on the stage files; motion: on the file).
        simulate: also run the PD-tracking simulation check of the physics checks.
        frames_to_render: rendered frames per motion in each physics report (0 = none; needs
            an OpenGL context when > 0).
        robot: retarget motion items to this robot (``g1``, ``t1``, ...); None = no retargeting.
        max_retries: how often an item whose worker process died is rerun (Ray task retries;
            the local pool is rebuilt and the item resubmitted).
        threads_per_worker: torch / BLAS threads in each worker process.
        crash_once_marker: testing only: if set and the file does not exist, the first item to
            see that creates it and SIGKILLs its own worker process (exercises the retries).
    """

    stages: tuple[int, ...] = (1, 2, 3)
    fit_config: FitConfig = field(default_factory=FitConfig)
    evaluate: bool = True
    physics: bool = True
    simulate: bool = True
    frames_to_render: int = 0
    robot: str | None = None
    max_retries: int = 2
    threads_per_worker: int = 1
    crash_once_marker: str | None = None

    def __post_init__(self) -> None:
        fit = replace(self.fit_config, stages=tuple(self.stages))  # validates the stages
        object.__setattr__(self, "fit_config", fit)
        object.__setattr__(self, "stages", fit.stages)
        if self.max_retries < 0:
            raise ConfigError(f"max_retries must be >= 0, got {self.max_retries}")
        if self.frames_to_render < 0:
            raise ConfigError(f"frames_to_render must be >= 0, got {self.frames_to_render}")

    def key(self, kind: str) -> str:
        """Hash of the settings that decide an item's outputs (16 hex digits)."""
        if kind == "recording":
            parts: dict[str, Any] = {"fit": asdict(self.fit_config), "evaluate": self.evaluate}
        else:
            parts = {"robot": self.robot}
        parts.update(kind=kind, physics=self.physics, simulate=self.simulate, frames=self.frames_to_render)
        return hash_arrays([], json.dumps(parts, sort_keys=True, default=json_default))[:16]


def read_done(item_dir: Path, key: str) -> dict[str, Any] | None:
    """The DONE.json record of ``item_dir`` if it exists and was made with settings ``key``."""
    path = Path(item_dir) / DONE_FILE
    if not path.is_file():
        return None
    try:
        done = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return done if done.get("config_key") == key else None


def error_result(item: BatchItem, message: str, seconds: float = 0.0) -> dict[str, Any]:
    """An ``error`` result of ``item`` (for the summary) with ``message``."""
    return {"name": item.name, "kind": item.kind, "path": str(item.path), "status": "error", "seconds": seconds,
            "metrics": {}, "checks_failed": [], "error": message}  # fmt: skip


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MiB (``ru_maxrss``; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


_THREADS_SET = False


def _set_threads(n: int) -> None:
    global _THREADS_SET
    if _THREADS_SET:
        return
    import torch

    torch.set_num_threads(max(1, int(n)))
    _THREADS_SET = True


def _maybe_crash(marker: str | None) -> None:
    if not marker:
        return
    path = Path(marker)
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    log.warning("fault injection: killing worker process %d mid-task", os.getpid())
    os.kill(os.getpid(), signal.SIGKILL)


def _finite(value: Any) -> Any:
    """NaN/inf -> None (JSON-safe); other values unchanged."""
    import math

    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _physics_summary(report_json: Path, label: str) -> tuple[dict[str, Any], list[str]]:
    doc = json.loads(Path(report_json).read_text(encoding="utf-8"))
    motion = doc["motions"][label]
    summary = motion.get("summary", {})
    metrics = {k: summary.get(k) for k in PHYSICS_METRICS if k in summary}
    failed = sorted(k for k, ok in motion.get("passed", {}).items() if not ok)
    return metrics, failed


def _run_recording(item: BatchItem, item_dir: Path, cfg: BatchConfig) -> tuple[dict[str, Any], list[str], dict[str, str]]:
    model = load_body_model("anny")
    fit_dir = item_dir / "fit"
    fit_recording(item.path, fit_dir, item.scene, config=cfg.fit_config, model=model)
    _maybe_crash(cfg.crash_once_marker)
    stage_files = [fit_dir / f"stage{s}.npz" for s in cfg.stages]
    final = stage_files[-1]
    metrics: dict[str, Any] = {}
    failed: list[str] = []
    outputs = {"fit": str(fit_dir)}
    if cfg.evaluate:
        sdf = load_scene_field(item.scene) if item.scene is not None else None
        res = evaluate_fit(fit_dir, item.path, sdf, model, EvalConfig(files=(final.name,), include_gt=False))
        write_metrics(res, item_dir / "metrics.json")
        row = res["stages"][final.stem]
        metrics.update({k: row[k] for k in FIT_METRICS if k in row})
        outputs["metrics"] = str(item_dir / "metrics.json")
    if cfg.physics:
        phys = run_physics(stage_files, item.scene, item_dir / "physics", simulate=cfg.simulate, frames_to_render=cfg.frames_to_render)
        m, failed = _physics_summary(phys["report_json"], final.stem)
        metrics.update(m)
        outputs["physics"] = str(phys["report_html"])
    return metrics, failed, outputs


def _run_motion(item: BatchItem, item_dir: Path, cfg: BatchConfig) -> tuple[dict[str, Any], list[str], dict[str, str]]:
    metrics: dict[str, Any] = {}
    failed: list[str] = []
    outputs: dict[str, str] = {}
    _maybe_crash(cfg.crash_once_marker)

    read_motion_checked(item.path)  # metres, float storage, Anny betas in [0, 1], sane rotations
    if cfg.physics:
        phys = run_physics([item.path], item.scene, item_dir / "physics", simulate=cfg.simulate, frames_to_render=cfg.frames_to_render)
        m, failed = _physics_summary(phys["report_json"], item.path.stem)
        metrics.update(m)
        outputs["physics"] = str(phys["report_html"])
    if cfg.robot:
        checks = run_retarget(item.path, cfg.robot, item_dir / "retarget", scene=item.scene, video=False)
        for k, v in (checks.get("summary") or {}).items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                metrics[f"robot_{k}"] = v
        failed += sorted(f"robot_{k}" for k, ok in (checks.get("passed") or {}).items() if not ok)
        outputs["retarget"] = str(item_dir / "retarget")
    return metrics, failed, outputs


def process_item(item: BatchItem, out_root: str | Path, cfg: BatchConfig) -> dict[str, Any]:
    """Run ``item``'s pipeline into ``<out_root>/<item.name>/`` and return its result.

    Returns:
        ``{"name", "kind", "path", "status": "pass"|"fail"|"error"|..., "seconds", "metrics",
        "checks_failed", "error", "peak_rss_mb", "skipped"}``; ``pass`` = finished and every
        check passed, ``fail`` = finished with a failed check, ``error`` = an exception
        (message here, traceback in ``error.txt``). Metrics are SI (metres, N/(m g) ratios as
        defined in ``docs/physics_checks.md``).
    """
    _set_threads(cfg.threads_per_worker)
    item_dir = Path(out_root) / item.name
    key = cfg.key(item.kind)
    done = read_done(item_dir, key)
    if done is not None:
        return {**done, "skipped": True}
    item_dir.mkdir(parents=True, exist_ok=True)
    (item_dir / DONE_FILE).unlink(missing_ok=True)  # made with other settings: no longer finished
    t0 = time.perf_counter()
    try:
        if item.kind == "recording":
            metrics, failed, outputs = _run_recording(item, item_dir, cfg)
        else:
            metrics, failed, outputs = _run_motion(item, item_dir, cfg)
    except Exception as exc:  # one item's failure never stops the batch
        seconds = time.perf_counter() - t0
        message = f"{type(exc).__name__}: {exc}"
        write_text(item_dir / ERROR_FILE, f"{item.path}\n{message}\n\n{traceback.format_exc()}")
        log.error("%s failed after %.1f s: %s", item.name, seconds, message)
        return {**error_result(item, message, seconds), "peak_rss_mb": peak_rss_mb(), "skipped": False}
    seconds = time.perf_counter() - t0
    metrics = {k: _finite(v) for k, v in metrics.items()}
    result = {
        "name": item.name, "kind": item.kind, "path": str(item.path), "scene": None if item.scene is None else str(item.scene),
        "status": "fail" if failed else "pass", "seconds": seconds, "metrics": metrics, "checks_failed": failed,
        "error": None, "outputs": outputs, "peak_rss_mb": peak_rss_mb(), "config_key": key,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }  # fmt: skip
    (item_dir / ERROR_FILE).unlink(missing_ok=True)
    write_json(item_dir / DONE_FILE, result)  # last: its presence means the item is finished
    log.info("%s: %s in %.1f s", item.name, result["status"], seconds)
    return {**result, "skipped": False}
