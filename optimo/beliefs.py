"""Result objects shared by the belief backends."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd


class ImpossibleEvidenceError(ValueError):
    """The evidence has zero probability under the model (every trust hypothesis excluded).

    ``step`` is the index of the first step whose evidence is impossible (None if unknown).
    """

    def __init__(self, message: str, step: int | None = None) -> None:
        super().__init__(message)
        self.step = step


@dataclass(frozen=True, eq=False)
class Belief:
    """A distribution over trust t in [0, 1] at one step.

    Attributes
    ----------
    points : (n,) float array
        Histogram bin centres (``kind == "histogram"``, equal bins) or particle positions.
    weights : (n,) float array
        Probabilities summing to 1.
    kind : str
        ``"histogram"`` or ``"particles"``.
    p : float or None
        Performance of the window this belief belongs to; a filter that continues from this
        belief uses it as p_{k-1} of its first step, so filtering in pieces equals filtering at
        once. None for a belief with no window behind it (a prior).
    """

    points: np.ndarray
    weights: np.ndarray
    kind: str = "histogram"
    p: float | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=float)
        w = np.asarray(self.weights, dtype=float)
        if pts.ndim != 1 or pts.shape != w.shape or pts.size == 0:
            raise ValueError(f"belief points {pts.shape} and weights {w.shape} must be equal, "
                             "non-empty, one-dimensional")
        if self.kind not in ("histogram", "particles"):
            raise ValueError(f"belief kind must be 'histogram' or 'particles', got {self.kind!r}")
        if not (np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0):
            raise ValueError("belief weights must be finite, non-negative and not all zero")
        if np.any((pts < 0) | (pts > 1)):
            raise ValueError("belief points must lie in [0, 1]")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "weights", w / w.sum())

    @property
    def mean(self) -> float:
        return float(self.weights @ self.points)

    @property
    def std(self) -> float:
        m = self.mean
        return float(np.sqrt(max(self.weights @ (self.points - m) ** 2, 0.0)))

    @staticmethod
    def uniform(bins: int = 300) -> Belief:
        return Belief((np.arange(bins) + 0.5) / bins, np.full(bins, 1.0 / bins))

    def histogram(self, bins: int) -> np.ndarray:
        """Probabilities of the ``bins`` equal bins of [0, 1]."""
        if self.kind == "histogram" and self.points.size == bins:
            return self.weights.copy()
        if self.kind == "histogram":  # re-bin a histogram of another resolution by overlap
            edges = np.linspace(0.0, 1.0, self.points.size + 1)
            cdf = np.concatenate([[0.0], np.cumsum(self.weights)])
            new = np.interp(np.linspace(0.0, 1.0, bins + 1), edges, cdf)
            return np.maximum(np.diff(new), 0.0) / max(new[-1], 1e-300)
        idx = np.minimum((self.points * bins).astype(int), bins - 1)
        return np.bincount(idx, weights=self.weights, minlength=bins)


@dataclass(frozen=True, eq=False)
class BeliefResult:
    """Trust beliefs over K steps from a filter or a smoother.

    Attributes
    ----------
    mean, std : (K,) float arrays
        Expected trust and its standard deviation at each step.
    loglik : float
        Observed-data log-likelihood log P(evidence | Θ, prior) (densities for feedback).
    last : Belief
        The belief at the last step, usable as ``prior=`` for the evidence that follows.
    smoothed : bool
        False for filtered beliefs (step k uses evidence up to k only); True for smoothed ones
        (every step uses the whole sequence).
    probs : (K, B) float array or None
        Histogram backend: probabilities of the B bins with centres (b + 0.5) / B.
    initial : Belief or None
        Smoother only: the belief over t_0, the trust before the first step.
    particles, weights : (K, N) float arrays or None
        Particle backend: the particle positions and their normalised weights per step.
    """

    mean: np.ndarray
    std: np.ndarray
    loglik: float
    last: Belief
    smoothed: bool
    probs: np.ndarray | None = None
    initial: Belief | None = None
    particles: np.ndarray | None = None
    weights: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.mean.shape[0])

    def to_frame(self, ev=None) -> pd.DataFrame:
        """One row per step: ``mean`` and ``std`` of trust, plus ``session`` and ``start`` (s)
        when the :class:`~optimo.Evidence` the beliefs belong to is given."""
        table = pd.DataFrame({"step": np.arange(len(self)), "mean": self.mean,
                              "std": self.std})
        return _with_evidence(table, ev)


def _with_evidence(table: pd.DataFrame, ev) -> pd.DataFrame:
    if ev is None:
        return table
    if len(ev) != len(table):
        raise ValueError(f"evidence has {len(ev)} steps, the result {len(table)}")
    table.insert(1, "session", ev.session)
    table.insert(2, "start", ev.start)
    return table


@dataclass(frozen=True, eq=False)
class Prediction:
    """Predictive distribution of one observed factor per step (eq 5.8).

    Attributes
    ----------
    target : str
        ``"i"``, ``"c"`` or ``"f"``.
    outcomes : (O,) float array
        The values the probabilities refer to: (0, 1) for i, (-1, 0, +1) for c, 100 bin
        centres for f.
    probs : array
        ``"i"``: (K,) probability of an intervention; ``"c"``: (K, 3) over -1/0/+1;
        ``"f"``: (K, 100) over the feedback bins.
    mle : (K,) float array
        The most probable outcome per step.
    loglik : float
        Log-likelihood of the evidence with the target factor removed.
    """

    target: str
    outcomes: np.ndarray
    probs: np.ndarray
    mle: np.ndarray
    loglik: float

    def to_frame(self, ev=None) -> pd.DataFrame:
        """One row per step: the MLE and the predictive distribution in a few columns.

        ``"i"``: ``p_intervene``; ``"c"``: ``p_minus``, ``p_zero``, ``p_plus``; ``"f"``: the
        predictive ``mean`` and ``std`` of the feedback over its grid. With the
        :class:`~optimo.Evidence` predicted, also ``session``, ``start`` and the ``observed``
        value (NaN where none).
        """
        table = pd.DataFrame({"step": np.arange(len(self.mle)), "mle": self.mle})
        if self.target == "i":
            table["p_intervene"] = self.probs
        elif self.target == "c":
            for j, name in enumerate(("p_minus", "p_zero", "p_plus")):
                table[name] = self.probs[:, j]
        else:
            mean, std = moments(self.outcomes, self.probs)
            table["mean"], table["std"] = mean, std
        if ev is not None:
            table = _with_evidence(table, ev)
            table["observed"] = getattr(ev, self.target)
        return table


def moments(points: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation along the last axis of weighted ``points``."""
    mean = probs @ points if points.ndim == 1 else np.sum(probs * points, axis=-1)
    var = (probs @ points**2 if points.ndim == 1 else np.sum(probs * points**2, axis=-1)) - mean**2
    return mean, np.sqrt(np.maximum(var, 0.0))
