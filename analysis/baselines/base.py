"""The shape every trust model in a comparison shares, and the protocol it is scored under.

The protocol is the thesis's (§5.3.1, §5.4.1), stated for any frame log: each user's sessions are
taken in log order; the first ``train_sessions`` of them train and the rest test. A model learns
in :meth:`TrustModel.fit` from the training sessions of every user (a personalised model uses a
user's own only, an aggregated one pools them all), then :meth:`TrustModel.predict` forecasts
every trust report (``feedback``) of one user's test sessions. It may read every other column of
the test sessions -- the robot's performance, interventions, critiques, extra columns such as a
ground-truth accuracy -- as a live robot would, but never the test reports. A model that needs a
starting trust value starts from the user's last training report
(:meth:`UserSplit.start`).

The unit of scoring is the report: one target per test row whose ``feedback`` is not missing, so
a model that works in windows (OPTIMo), between reports (ARMAV, ΔT) or per session is compared
on the same numbers.

Optional columns beyond the schema of :mod:`datasets.schema`, read when present:

=============== =============================================================================
``performance`` an external performance measure of the robot in [0, 1] per frame (the thesis's
                ARMAV_perf used the fraction of frames with the boundary out of view; 1 = good)
``accuracy``    a ground-truth task accuracy in [0, 1] per frame (e.g. within tolerance of the
                true boundary; the thesis's ΔT_gt used the distance to the ground truth)
=============== =============================================================================

A model that needs such a column raises :class:`NotApplicable` from ``fit`` when the data has
none; a comparison then reports the model as not applicable instead of failing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import pandas as pd
from scipy import special

#: Points at which probabilistic forecasts of feedback are given: the 100 bin centres that
#: OPTIMo's feedback predictions use (``optimo.cpds.FEEDBACK_GRID``).
GRID = (np.arange(100) + 0.5) / 100

#: Optional per-frame columns some models read (see the module docstring).
PERFORMANCE, ACCURACY = "performance", "accuracy"


class NotApplicable(ValueError):
    """The model cannot be fitted to this data (e.g. a column it needs is absent)."""


@dataclass(frozen=True, eq=False)
class UserSplit:
    """One user's frame log split into training and test sessions.

    Attributes
    ----------
    user
        The user's label.
    train, test : DataFrame
        The frame rows (schema columns plus any extra ones) of the training and the test
        sessions, in log order.
    initial_f : float or None
        A trust report made before the first session, when the data has one (the hybrid VR
        data's report before trial 1); None otherwise.
    """

    user: object
    train: pd.DataFrame
    test: pd.DataFrame
    initial_f: float | None = None

    @property
    def targets(self) -> pd.DataFrame:
        """The test rows that hold a trust report: what every model forecasts, in this order."""
        return self.test[self.test["feedback"].notna()]

    def start(self) -> float | None:
        """The last training report (the initial report when training has none), or None."""
        seen = self.train["feedback"].dropna()
        if len(seen):
            return float(seen.iloc[-1])
        return self.initial_f

    def sessions(self, part: str = "train") -> list:
        """Session labels of ``part`` ("train" or "test") in log order."""
        frame = self.train if part == "train" else self.test
        return list(pd.unique(frame["session"]))


@dataclass(frozen=True, eq=False)
class Forecast:
    """A model's forecasts of the targets of one :class:`UserSplit` (n reports).

    Attributes
    ----------
    point : (n,) float array
        The point forecast of each report (for OPTIMo the most probable value, as in the
        thesis). Finite; in [0, 1] when ``scaled``.
    probs : (n, len(GRID)) float array or None
        The predictive distribution over :data:`GRID` (rows sum to 1) for a probabilistic
        model; None for a point model.
    scaled : bool
        False when ``point`` is on an arbitrary scale (AUTC): only its correlation with the
        reports means something, and no error is computed.
    scores : dict
        Model-specific scores of the test sessions beyond the feedback forecasts (OPTIMo's
        intervention and critique accuracies, say); reported beside the common ones.
    """

    point: np.ndarray
    probs: np.ndarray | None = None
    scaled: bool = True
    scores: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        point = np.asarray(self.point, dtype=float).reshape(-1)
        if not np.all(np.isfinite(point)):
            raise ValueError("forecast points must be finite")
        object.__setattr__(self, "point", point)
        if self.probs is not None:
            probs = np.asarray(self.probs, dtype=float)
            if probs.shape != (point.size, GRID.size):
                raise ValueError(f"forecast probs must have shape {(point.size, GRID.size)}, "
                                 f"got {probs.shape}")
            if not (np.all(probs >= 0) and np.allclose(probs.sum(axis=1), 1.0)):
                raise ValueError("each row of forecast probs must be a distribution")
            object.__setattr__(self, "probs", probs)


@runtime_checkable
class TrustModel(Protocol):
    """What a comparison needs of a model (configured in ``__init__``, as in scikit-learn)."""

    #: Name shown in tables (e.g. ``"ARMAV_online"``).
    name: str

    def fit(self, splits: Sequence[UserSplit]) -> TrustModel:
        """Learn from the training sessions of ``splits``; returns self."""

    def predict(self, split: UserSplit) -> Forecast:
        """Forecast the targets of ``split`` (whose user was among those fitted)."""


def truncated_normal_probs(mean: np.ndarray, sd: np.ndarray | float) -> np.ndarray:
    """(n, len(GRID)) probabilities of the GRID bins under N(mean, sd^2) truncated to [0, 1].

    The mass of each bin [j/100, (j+1)/100) is computed from the normal CDF on the log scale, so
    a mean far outside [0, 1] gives the bins nearest to it (never a NaN).
    """
    mean = np.asarray(mean, dtype=float).reshape(-1, 1)
    sd = np.broadcast_to(np.asarray(sd, dtype=float), mean.shape[:1]).reshape(-1, 1)
    if np.any(~(sd > 0)):
        raise ValueError("sd must be positive")
    edges = np.linspace(0.0, 1.0, GRID.size + 1)
    z = (edges[None, :] - mean) / sd
    # log of Phi(b) - Phi(a): from the upper tail for bins above the mean, the lower tail
    # otherwise, so that bins many sds away keep their (relative) mass
    lo, hi = z[:, :-1], z[:, 1:]
    with np.errstate(divide="ignore"):
        left = special.log_ndtr(hi) + np.log1p(-np.exp(np.minimum(
            special.log_ndtr(lo) - special.log_ndtr(hi), 0.0)))
        right = special.log_ndtr(-lo) + np.log1p(-np.exp(np.minimum(
            special.log_ndtr(-hi) - special.log_ndtr(-lo), 0.0)))
    logm = np.where(lo >= 0, right, left)
    logm = logm - logm.max(axis=1, keepdims=True)
    m = np.exp(logm)
    return m / m.sum(axis=1, keepdims=True)


__all__ = ["ACCURACY", "GRID", "PERFORMANCE", "Forecast", "NotApplicable", "TrustModel",
           "UserSplit", "truncated_normal_probs"]
