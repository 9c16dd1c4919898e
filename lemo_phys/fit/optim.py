"""The optimiser loop the stages share (L-BFGS with strong-Wolfe line search, as PROX)."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import torch

from lemo_phys.errors import FitError

if TYPE_CHECKING:
    from lemo_phys.utils.progress import OptimProgress

log = logging.getLogger(__name__)


def minimise(
    variables: Sequence[torch.Tensor],
    energy: Callable[[], tuple[torch.Tensor, dict[str, float]]],
    iterations: int,
    what: str,
    history_size: int = 20,
    progress: OptimProgress | None = None,
    phase: str | None = None,
) -> dict[str, float]:
    """Minimise ``energy()`` over ``variables`` (leaf tensors, modified in place).

    Args:
        variables: tensors to optimise (``requires_grad`` is set here).
        energy: returns ``(total, terms)``.
        iterations: L-BFGS iterations (each may evaluate the energy several times).
        what: name for messages.
        progress: told every energy evaluation and the phase's end (iterations, energy); it only
            observes, the result is the same without it.
        phase: the phase's name in ``progress`` (default ``what``).

    Returns:
        The terms at the final evaluation.

    Raises:
        FitError: the energy became non-finite (the variables are restored to their last
            finite values first).
    """
    for v in variables:
        v.requires_grad_(True)
    opt = torch.optim.LBFGS(list(variables), lr=1.0, max_iter=iterations, history_size=history_size, line_search_fn="strong_wolfe", tolerance_grad=1e-9, tolerance_change=1e-12)
    last_good = [v.detach().clone() for v in variables]
    state: dict[str, dict[str, float]] = {"terms": {}}
    first = variables[0] if len(variables) else None

    def lbfgs_counts() -> tuple[int, int]:
        st = opt.state.get(first, {}) if first is not None else {}
        return int(st.get("n_iter", 0)), int(st.get("func_evals", 0))

    if progress is not None:
        progress.start_phase(phase or what, iterations)

    def closure() -> torch.Tensor:
        opt.zero_grad(set_to_none=True)
        total, terms = energy()
        if not torch.isfinite(total):
            raise FitError(f"{what}: the energy became non-finite ({terms}); lower the learning rate or check the input")
        total.backward()
        state["terms"] = terms
        if progress is not None:
            progress.evaluation(lbfgs_counts()[0], float(total.detach()))
        return total

    try:
        opt.step(closure)
    except FitError:
        with torch.no_grad():
            for v, good in zip(variables, last_good):
                v.copy_(good)
        raise
    with torch.no_grad():
        total, terms = energy()
    for v in variables:
        v.requires_grad_(False)
    if progress is not None:
        progress.end_phase(*lbfgs_counts(), energy=float(total))
    log.debug("%s: %s", what, {k: round(x, 5) for k, x in terms.items()})
    return terms
