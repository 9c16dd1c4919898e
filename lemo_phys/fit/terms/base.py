"""The interface of one fit energy term (the table is in :mod:`lemo_phys.fit.terms`)."""

from __future__ import annotations

from typing import ClassVar

import torch

from lemo_phys.fit.terms.context import EvalContext


class Term:
    """One energy term: its weight's name in :class:`lemo_phys.fit.problem.Weights`, what it
    measures and its units, and its unweighted value on an :class:`EvalContext`.

    A subclass sets the class attributes and :meth:`value`, and :meth:`applies` when the term
    needs something an evaluation may lack (depth images, Stage 3's targets, enough frames).
    """

    #: the weight's field name in ``Weights``, and the key of the term in the energy's terms
    name: ClassVar[str]
    #: the paper's symbol (LEMO/PROX) or a short label
    symbol: ClassVar[str]
    #: units of the unweighted value
    units: ClassVar[str]

    def applies(self, ctx: EvalContext) -> bool:
        """Whether the term can be evaluated here (False: left out of the total and the terms)."""
        return True

    def value(self, ctx: EvalContext) -> torch.Tensor:
        """The unweighted value, a differentiable scalar."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"<term {self.name} ({self.symbol}, {self.units})>"
