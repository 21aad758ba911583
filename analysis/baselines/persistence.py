"""Persistence: trust stays where the user last reported it.

The floor every model in a comparison must beat. Each test report of a user is forecast as the
user's last training report (:meth:`UserSplit.start`: the initial report when training has
none). A user with no report at all before the test sessions starts at the mean of every
training report of the fitted users (0.5 when there is none anywhere).

The forecast is also probabilistic: trust is treated as a random walk between reports, so the
report h steps into the test sessions (h = 1 for the first target) is forecast as a normal
around the start with standard deviation ``s sqrt(h)``, truncated to [0, 1]
(:func:`~analysis.baselines.base.truncated_normal_probs`). ``s`` is the root mean square of the
one-step changes between consecutive training reports (``initial_f`` counts as a report), pooled
over users; it is floored at :data:`MIN_SD` (the width of one feedback grid bin) and is
:data:`DEFAULT_SD` (the thesis's σ_f = 0.1, §5.3) when no user has two training reports.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._intervals import check_splits, pooled_start, start_of, training_reports
from .base import Forecast, UserSplit, truncated_normal_probs

#: Smallest one-step spread: one bin of the feedback grid.
MIN_SD = 0.01
#: One-step spread when the training data holds no change between two reports.
DEFAULT_SD = 0.1


class Persistence:
    """Every test report forecast as the last training report.

    Attributes (after :meth:`fit`)
    ------------------------------
    step_sd_ : float
        The one-step spread ``s`` of the random walk (see the module docstring).
    fallback_start_ : float
        Start of a user without any report before the test sessions.
    """

    name = "persistence"

    def fit(self, splits: Sequence[UserSplit]) -> Persistence:
        """Learn the one-step spread and the fallback start from the training reports."""
        splits = check_splits(splits)
        changes = np.concatenate([np.diff(training_reports(s)) for s in splits])
        if changes.size:
            self.step_sd_ = max(float(np.sqrt(np.mean(changes ** 2))), MIN_SD)
        else:
            self.step_sd_ = DEFAULT_SD
        self.fallback_start_ = pooled_start(splits)
        return self

    def predict(self, split: UserSplit) -> Forecast:
        """The start repeated for every target, with widening truncated normals around it."""
        if not hasattr(self, "step_sd_"):
            raise RuntimeError("Persistence.predict called before fit")
        n = len(split.targets)
        point = np.full(n, start_of(split, self.fallback_start_))
        sd = self.step_sd_ * np.sqrt(np.arange(1, n + 1))
        return Forecast(point=point, probs=truncated_normal_probs(point, sd))


__all__ = ["DEFAULT_SD", "MIN_SD", "Persistence"]
