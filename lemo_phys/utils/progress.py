"""Progress of a long optimisation: a bar on a terminal, periodic log lines elsewhere, a summary table.

An optimisation here is a sequence of *phases* (a Stage-1 weight stage, a Stage-2 window),
each a run of L-BFGS iterations. :class:`OptimProgress` is told every energy evaluation
(:meth:`~OptimProgress.evaluation`, from the optimiser's closure) and every phase's end, and

* on a terminal (stderr is a TTY) draws a tqdm bar over all phases' iterations with the
  phase and the current energy beside it;
* otherwise (a log file, CI, a batch worker) logs one INFO line at most every
  ``interval_s`` seconds (10 s): the phase, the iteration and the energy;
* keeps one row per phase (iterations used of allowed, energy evaluations, energy at the
  first and the last evaluation, seconds) for :meth:`~OptimProgress.table`.

It only observes: the optimiser's numbers are the same with and without it.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger("lemo_phys.progress")

#: seconds between two progress log lines when there is no terminal
LOG_INTERVAL_S = 10.0


@dataclass
class PhaseRow:
    """One finished phase."""

    name: str
    iterations: int
    max_iterations: int
    evaluations: int
    energy_first: float
    energy_last: float
    seconds: float


def _stderr_is_tty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


class OptimProgress:
    """See the module docstring. ``total`` is the sum of all phases' allowed iterations."""

    def __init__(
        self,
        desc: str,
        total: int,
        *,
        interval_s: float = LOG_INTERVAL_S,
        tty: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.desc = desc
        self.total = max(int(total), 0)
        self.interval_s = interval_s
        self.clock = clock
        self.rows: list[PhaseRow] = []
        self._t0 = clock()
        self._last_log = self._t0
        self._done = 0  # allowed iterations of the finished (or skipped) phases
        self._phase: str | None = None
        self._phase_max = 0
        self._phase_t0 = self._t0
        self._first: float | None = None
        self._last: float | None = None
        self._iteration = 0
        self._bar = None
        if tty if tty is not None else _stderr_is_tty():
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=desc, unit="it", leave=False, dynamic_ncols=True, file=sys.stderr)

    # ------------------------------------------------------------------ phases
    def start_phase(self, name: str, max_iterations: int) -> None:
        self._phase, self._phase_max = name, int(max_iterations)
        self._phase_t0 = self.clock()
        self._first = self._last = None
        self._iteration = 0

    def evaluation(self, iteration: int, energy: float) -> None:
        """An energy evaluation during iteration ``iteration`` (0 = before the first step)."""
        if self._first is None:
            self._first = energy
        self._last = energy
        self._iteration = min(max(int(iteration), 0), self._phase_max)
        if self._bar is not None:
            self._bar.n = self._done + self._iteration
            self._bar.set_postfix_str(f"{self._phase} it {self._iteration}/{self._phase_max} E={energy:.4g}", refresh=False)
            self._bar.refresh()
            return
        now = self.clock()
        if now - self._last_log >= self.interval_s:
            self._last_log = now
            log.info("%s: %s iteration %d/%d, energy %.6g (%.0f s, %d/%d iterations in all)",
                     self.desc, self._phase, self._iteration, self._phase_max, energy, now - self._t0,
                     self._done + self._iteration, self.total)  # fmt: skip

    def end_phase(self, iterations: int, evaluations: int, energy: float | None = None) -> PhaseRow:
        """The phase is over after ``iterations`` L-BFGS iterations and ``evaluations`` energy evaluations."""
        last = energy if energy is not None else self._last
        row = PhaseRow(
            self._phase or "", int(iterations), self._phase_max, int(evaluations),
            float("nan") if self._first is None else float(self._first), float("nan") if last is None else float(last),
            self.clock() - self._phase_t0,
        )  # fmt: skip
        self.rows.append(row)
        self.skip(self._phase_max)
        self._phase = None
        return row

    def skip(self, iterations: int) -> None:
        """Count ``iterations`` allowed iterations as done (a finished phase, a resumed window)."""
        self._done = min(self.total, self._done + int(iterations))
        self._iteration = 0
        if self._bar is not None:
            self._bar.n = self._done
            self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    # ------------------------------------------------------------------ summary
    @property
    def seconds(self) -> float:
        return self.clock() - self._t0

    def table(self, title: str | None = None) -> str:
        """The phases as a fixed-width text table, with a title line of totals."""
        its = sum(r.iterations for r in self.rows)
        evals = sum(r.evaluations for r in self.rows)
        head = title or self.desc
        lines = [f"{head}: {len(self.rows)} phases, {its} iterations, {evals} energy evaluations, {self.seconds:.1f} s"]
        width = max([len("phase")] + [len(r.name) for r in self.rows])
        lines.append(f"  {'phase':<{width}}  {'iterations':>10}  {'evals':>5}  {'energy first':>12}  {'energy last':>12}  {'seconds':>7}")
        for r in self.rows:
            lines.append(
                f"  {r.name:<{width}}  {f'{r.iterations}/{r.max_iterations}':>10}  {r.evaluations:>5}  "
                f"{r.energy_first:>12.5g}  {r.energy_last:>12.5g}  {r.seconds:>7.1f}"
            )
        return "\n".join(lines)
