"""Run a batch: discover items, skip finished ones, run the rest on an executor, summarise.

Executors:

* ``local``: :class:`concurrent.futures.ProcessPoolExecutor` with ``jobs`` workers and the
  ``spawn`` start method (forking a process that has torch loaded is unsafe). A worker that
  dies (killed, out of memory) breaks the pool; the pool is rebuilt and every item that had
  not finished is resubmitted, each at most ``BatchConfig.max_retries`` more times.
* ``ray``: one Ray task per item (``num_cpus=1``, ``max_retries=BatchConfig.max_retries``:
  Ray reruns a task whose worker process died). ``address`` connects to a running cluster
  (``ray start --head`` / ``ray://...``); without it a private local Ray instance with
  ``jobs`` CPUs is started for this run and shut down after. Ray is an optional dependency.

An item's own exception is never retried: it is an ``error`` row of the summary (the
message; the traceback is in ``<out>/<name>/error.txt``), and the other items go on.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from lemo_phys.app.batch.items import BatchItem, discover_items
from lemo_phys.app.batch.summary import write_summary
from lemo_phys.app.batch.worker import BatchConfig, error_result, process_item, read_done
from lemo_phys.errors import InputError, OptionError

log = logging.getLogger(__name__)

Executor = Literal["local", "ray"]
EXECUTORS: tuple[str, ...] = ("local", "ray")


@dataclass
class BatchResult:
    """What :func:`run_batch` did.

    Attributes:
        results: one result per item (see :func:`lemo_phys.app.batch.worker.process_item`), by name.
        summary_csv, summary_html: the summary files.
    """

    results: list[dict[str, Any]]
    summary_csv: Path
    summary_html: Path

    def count(self, status: str) -> int:
        """Number of items with ``status`` (``pass``, ``fail``, ``error``)."""
        return sum(r["status"] == status for r in self.results)

    @property
    def all_failed(self) -> bool:
        """True when no item finished (every item is an ``error``)."""
        return bool(self.results) and self.count("error") == len(self.results)


def _init_worker(threads: int) -> None:
    import os

    from lemo_phys.utils.procs import die_with_parent

    die_with_parent()  # a driver killed with SIGKILL takes its workers with it
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, str(threads))


def _stop_pool(pool: ProcessPoolExecutor, timeout_s: float = 10.0) -> None:
    """Stop ``pool`` now: cancel what has not started, terminate the workers (SIGTERM, then SIGKILL).

    Used when the driver is interrupted (Ctrl-C, SIGTERM): without it the ``with`` block's
    ``shutdown(wait=True)`` waits for the running items, and a worker that did not get the
    signal itself (SIGTERM goes to the driver only) would run on as an orphan.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        if p.is_alive():
            p.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.join(timeout_s)
        if p.is_alive():
            p.kill()
            p.join(1.0)
    if procs:
        log.warning("stopped %d batch worker process(es); unfinished items rerun next time", len(procs))


def run_local(items: Sequence[BatchItem], out: Path, cfg: BatchConfig, jobs: int, on_result: Callable[[dict], None]) -> None:
    """Run ``items`` in a spawn process pool of ``jobs`` workers (see the module docstring)."""
    ctx = multiprocessing.get_context("spawn")
    attempts = {it.name: 0 for it in items}
    todo = list(items)
    while todo:
        retry: list[BatchItem] = []
        with ProcessPoolExecutor(max_workers=max(1, min(jobs, len(todo))), mp_context=ctx,
                                 initializer=_init_worker, initargs=(cfg.threads_per_worker,)) as pool:  # fmt: skip
            try:
                _run_pool(pool, todo, out, cfg, attempts, retry, on_result)
            except BaseException:  # Ctrl-C, SIGTERM (clitools), a failing on_result: stop the workers now
                _stop_pool(pool)
                raise
        todo = retry


def _run_pool(pool: ProcessPoolExecutor, todo: Sequence[BatchItem], out: Path, cfg: BatchConfig, attempts: dict[str, int],
              retry: list[BatchItem], on_result: Callable[[dict], None]) -> None:  # fmt: skip
    """Submit ``todo`` to ``pool`` and hand each result to ``on_result``; died workers' items go to ``retry``."""
    futures = {pool.submit(process_item, it, out, cfg): it for it in todo}
    pending = set(futures)
    while pending:
        finished, pending = wait(pending, return_when=FIRST_COMPLETED)
        for fut in finished:
            it = futures[fut]
            try:
                on_result(fut.result())
            except BrokenProcessPool:
                attempts[it.name] += 1
                if attempts[it.name] > cfg.max_retries:
                    on_result(error_result(it, f"worker process died {attempts[it.name]} times (killed or out of memory); gave up"))
                else:
                    log.warning("%s: a worker process died; resubmitting (retry %d of %d)", it.name, attempts[it.name], cfg.max_retries)
                    retry.append(it)
            except Exception as exc:  # e.g. the result could not be sent back
                on_result(error_result(it, f"{type(exc).__name__}: {exc}"))


def _ray_module():
    try:
        import ray
    except ImportError:
        raise OptionError("--executor ray needs Ray, which is not installed: pip install 'ray==2.60.1' (or use --executor local)") from None
    return ray


def check_address(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast (:class:`OptionError`) when a ``host:port`` Ray address does not accept TCP connections.

    ``auto`` and ``ray://`` client addresses are left to Ray. Without this check ``ray.init``
    keeps retrying an unreachable address for minutes.
    """
    import socket

    if address == "auto" or "://" in address:
        return
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise OptionError(f"--address {address!r}: give HOST:PORT of the Ray head (e.g. 127.0.0.1:6379), 'auto' or ray://HOST:PORT")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise OptionError(f"no Ray cluster answers at {address} ({exc}); start one with `ray start --head --port={port}` or leave out --address") from None


def run_ray(items: Sequence[BatchItem], out: Path, cfg: BatchConfig, jobs: int, address: str | None, on_result: Callable[[dict], None]) -> None:
    """Run ``items`` as Ray tasks (see the module docstring)."""
    ray = _ray_module()
    started = False
    if not ray.is_initialized():
        try:
            if address:
                check_address(address)
                ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
            else:
                ray.init(num_cpus=max(1, jobs), include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
        except InputError:
            raise
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = f"the Ray cluster at {address}" if address else "a local Ray instance"
            raise OptionError(f"cannot start or connect to {where}: {exc}; start one with `ray start --head` or leave out --address") from None
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=cfg.max_retries, retry_exceptions=False)(process_item)
        refs = {task.remote(it, out, cfg): it for it in items}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                it = refs[ref]
                try:
                    on_result(ray.get(ref))
                except ray.exceptions.RayError as exc:  # worker died more often than max_retries, ...
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    on_result(error_result(it, f"{type(exc).__name__}: {first}"))
    finally:
        if started:
            ray.shutdown()


def run_batch(
    root: str | Path,
    out: str | Path,
    *,
    executor: Executor = "local",
    jobs: int = 1,
    address: str | None = None,
    config: BatchConfig = BatchConfig(),
    scene: str | Path | None = None,
    progress: bool = True,
) -> BatchResult:
    """Process every item under ``root`` into ``out`` and write the summary.

    Args:
        root: PROX-layout root (``recordings/*``) or a folder of motion ``.npz`` files.
        out: output folder: ``<name>/`` per item, ``summary.csv``, ``summary.html``.
        executor: ``local`` (process pool) or ``ray``.
        jobs: worker processes (local) / CPUs of a private Ray instance (ray without address).
        address: Ray cluster address (``127.0.0.1:6379``, ``ray://host:10001``, ``auto``).
        config: per-item settings.
        scene: scene mesh for every motion item (motion roots; recordings use their own).
        progress: show a tqdm bar over items.

    Raises:
        InputError: bad root, executor, jobs, or Ray missing / unreachable.
    """
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise OptionError(f"unknown executor {executor!r}; choose one of {', '.join(EXECUTORS)}")
    if jobs < 1:
        raise OptionError(f"--jobs must be >= 1, got {jobs}")
    if executor == "ray":
        _ray_module()  # fail before any work when Ray is missing or the cluster unreachable
        if address:
            check_address(address)
    items = discover_items(root, scene)
    if items[0].kind == "motion" and not config.physics and not config.robot:
        raise OptionError("motion files with --no-physics and no --robot: nothing to do; drop --no-physics or give --robot")
    out = Path(out).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    todo: list[BatchItem] = []
    for it in items:
        done = read_done(out / it.name, config.key(it.kind))
        if done is not None:
            results[it.name] = {**done, "skipped": True}
        else:
            todo.append(it)
    log.info("%d items under %s: %d already finished, %d to run on %s", len(items), root, len(results), len(todo), executor)
    bar = tqdm(total=len(items), initial=len(results), desc="batch", unit="item", disable=None if progress else True)

    def on_result(res: dict[str, Any]) -> None:
        results[res["name"]] = res
        bar.update(1)
        bar.set_postfix_str(f"{res['name']}: {res['status']}")

    try:
        if todo:
            if executor == "local":
                run_local(todo, out, config, jobs, on_result)
            else:
                run_ray(todo, out, config, jobs, address, on_result)
    finally:
        bar.close()
        ordered = [results[it.name] for it in items if it.name in results]
        csv_path, html_path = write_summary(ordered, out)
    res = BatchResult(ordered, csv_path, html_path)
    log.info("batch done: %d pass, %d fail, %d error -> %s", res.count("pass"), res.count("fail"), res.count("error"), html_path)
    return res
