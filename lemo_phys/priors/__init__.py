"""lemo_phys.priors: LEMO's two learned motion priors (Zhang et al., ICCV 2021, Sec. 3.3-3.4).

* :class:`~lemo_phys.priors.smoothness.SmoothnessPrior` -- marker-based motion smoothness
  prior; ``SmoothnessPrior.load().energy(markers81)`` is ``E_smooth`` (Eq. 3), differentiable
  in the world markers ``(B, T, 81, 3)``.
* :class:`~lemo_phys.priors.infill.MotionInfiller` -- contact-aware motion infiller with
  per-instance fine-tuning; ``MotionInfiller.load().infill(markers67, visible)`` returns the
  infilled world markers ``(T, 67, 3)`` and contact probabilities ``(T, 4)``.
* :mod:`~lemo_phys.priors.canonical` -- the representations both networks read.
* :mod:`~lemo_phys.priors.train` -- training (``lemo-phys train-priors``, ``scripts/train_priors.py``).
* :mod:`~lemo_phys.priors.evaluate` -- evaluation, model cards and LEMO's Table 3
  (``scripts/eval_priors.py``); :mod:`~lemo_phys.priors.marker_fit` fits the body to markers.

Weights ship in ``priors/`` at the repository root (see the model cards there and
``docs/priors.md``). Modules are imported lazily so ``import lemo_phys.priors`` stays cheap.
"""

from __future__ import annotations

__all__ = ["SmoothnessPrior", "MotionInfiller"]


def __getattr__(name: str):
    if name == "SmoothnessPrior":
        from lemo_phys.priors.smoothness import SmoothnessPrior

        return SmoothnessPrior
    if name == "MotionInfiller":
        from lemo_phys.priors.infill import MotionInfiller

        return MotionInfiller
    raise AttributeError(name)
