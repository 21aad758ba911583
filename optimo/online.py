"""The online estimator: live trust inference for a robot, one W-second window at a time.

:meth:`optimo.OPTIMo.online` returns an :class:`OnlineEstimator`; each ``update`` consumes one
window and returns the filtered mean and standard deviation of trust (eq 5.6).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from .beliefs import Belief
from .evidence import Evidence
from .histogram import HistogramBackend

if TYPE_CHECKING:
    from .model import OPTIMo


class OnlineEstimator:
    """Live trust inference, one W-second window at a time.

    ``update`` runs exactly the batch filter's step on the new window, so a sequence of updates
    equals ``model.filter`` on the same windows step for step. With the histogram backend the
    updates use its widest windows: a batch filter that meets surprising evidence reruns the
    whole sequence with them (see :class:`~optimo.HistogramBackend`), which a live estimator
    cannot do after the fact.
    """

    def __init__(self, model: OPTIMo, prior: Belief | None = None) -> None:
        from .model import as_belief

        self.model = model
        if isinstance(model.backend, HistogramBackend):
            model = type(model)(model.params, model.backend.widest(), model.window_s)
        self._stepper = model
        self.belief = model.backend.prior(as_belief(prior))
        self.steps = 0
        self.loglik = 0.0

    def update(self, p: float, i: float, e: float = 0.0, c: float = math.nan,
               f: float = math.nan) -> tuple[float, float]:
        """Consume one window (eq 5.6); return the filtered mean and standard deviation."""
        ev = Evidence.from_arrays([p], i=[i], e=[e], c=[c], f=[f],
                                  start=[self.steps * (self.model.window_s or 1.0)])
        result = self._stepper.filter(ev, prior=self.belief)
        self.belief = result.last
        self.steps += 1
        self.loglik += result.loglik
        return float(result.mean[0]), float(result.std[0])

    @property
    def mean(self) -> float:
        return self.belief.mean

    @property
    def std(self) -> float:
        return self.belief.std
