"""The online estimator: live trust inference for a robot, one W-second window at a time.

:meth:`optimo.OPTIMo.online` returns an :class:`OnlineEstimator`; each ``update`` consumes one
window and returns the filtered mean and standard deviation of trust (eq 5.6).

With the histogram backend an update is one step of the batch filter's forward pass
(:class:`optimo.histogram.Stepper`): the same windows, the same window-cut certificate and the
same arithmetic, with the pieces of the factor cached across updates by the numbers that
determine them (the shift of the trust mean, the observed values), so an update costs one
windowed step once the configurations that recur have been seen.

What a live estimator cannot do is run its past again. A batch filter that finds that mass cut
by its windows at earlier steps could hold more than 1e-12 of a later step's likelihood reruns
the whole sequence with its widest windows (see :mod:`optimo.histogram`). The estimator keeps
the same running bound over its updates, and at the update where the batch filter over the
windows seen so far would rerun, it replays the windows it has kept with the widest windows and
continues with those. Its belief and log-likelihood after every update therefore equal
``model.filter`` on the windows consumed so far. Updates returned before such a replay were
certified step by step (each cut below 1e-18 of its step's mass, and below 1e-12 of every later
step's likelihood up to then). The windows are kept only while a replay can still happen.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from . import advice
from .beliefs import Belief, moments
from .evidence import Evidence
from .histogram import HistogramBackend, Stepper

if TYPE_CHECKING:
    from .model import OPTIMo


class OnlineEstimator:
    """Live trust inference, one W-second window at a time.

    ``update`` runs the batch filter's step on the new window, so a sequence of updates equals
    ``model.filter`` on the same windows step for step; with the histogram backend the estimator
    replays its windows with the widest windows where the batch filter would (see the module
    docstring; ``widened`` tells whether it has).

    Attributes
    ----------
    belief : Belief
        The filtered belief after the last update (the prior before the first).
    steps : int
        Windows consumed.
    loglik : float
        Log-likelihood of the windows consumed.
    widened : bool
        Histogram backend: True once the estimator has switched to the widest windows.
    """

    def __init__(self, model: OPTIMo, prior: Belief | None = None) -> None:
        from .model import as_belief

        self.model = model
        self._prior = as_belief(prior)
        self.belief = model.backend.prior(self._prior)
        self.steps = 0
        self.loglik = 0.0
        self.widened = False
        self._stepper: Stepper | None = None
        self._kept: list | None = None
        if isinstance(model.backend, HistogramBackend):
            self._stepper = model.backend.stepper(self._prior)
            self._kept = [] if self._stepper.can_widen else None

    def update(self, p: float, i: float, e: float = 0.0, c: float = math.nan,
               f: float = math.nan) -> tuple[float, float]:
        """Consume one window (eq 5.6); return the filtered mean and standard deviation."""
        ev = Evidence.from_arrays([p], i=[i], e=[e], c=[c], f=[f],
                                  start=[self.steps * (self.model.window_s or 1.0)])
        self.steps += 1
        if self._stepper is None:     # particle backend: its filter continues from the belief
            result = self.model.filter(ev, prior=self.belief)
            self.belief = result.last
            self.loglik += result.loglik
            return float(result.mean[0]), float(result.std[0])
        if advice.needed(self.model.params, ev):
            # a hidden intervention that moves trust: one step of the full-grid path
            result = advice.filter(self.model.params, ev, self._stepper.backend.bins,
                                   self.belief)
            alpha, loglik = result.probs[-1], result.loglik
            self._stepper.alpha = alpha
        else:
            alpha, loglik = self._stepper.step(self.model.network(ev, self.belief))
        self.loglik += loglik
        if self._kept is not None:
            self._kept.append((p, i, e, c, f))
        if self._stepper.wants_widest:
            alpha = self._replay()
        backend = self._stepper.backend
        self.belief = Belief(backend.centres, alpha, "histogram", float(ev.p[0]))
        mean, std = moments(backend.centres, alpha)
        return float(mean), float(std)

    def _replay(self) -> np.ndarray:
        """Filter the kept windows again with the widest windows and continue with those."""
        wide = type(self.model)(self.model.params, self.model.backend.widest(),
                                self.model.window_s)
        p, i, e, c, f = (np.array(col, dtype=float) for col in zip(*self._kept))
        result = wide.filter(Evidence.from_arrays(p, i, e, c, f), prior=self._prior)
        self.loglik = result.loglik
        self._stepper = Stepper(wide.backend, result.probs[-1])
        self._kept = None
        self.widened = True
        return result.probs[-1]

    @property
    def mean(self) -> float:
        return self.belief.mean

    @property
    def std(self) -> float:
        return self.belief.std
