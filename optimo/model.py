"""The OPTIMo model object: parameters + a belief backend + the inference API (thesis ch. 5).

``OPTIMo`` binds personalised parameters Θ to a belief backend and exposes filtering (eq 5.6),
smoothing (eq 5.7), prediction (eq 5.8), an online estimator for a live robot, and JSON
persistence. The same object serves offline analyses and the control loop.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from . import advice
from .beliefs import Belief, BeliefResult, Prediction
from .cpds import FEEDBACK_GRID, Feedback, build_network
from .evidence import Evidence
from .files import check_format, read_json, write_json
from .histogram import HistogramBackend
from .params import PERSONAL, Params

FORMAT = "optimo-model"
#: A model with a reversion rate (``w_tr`` != 0) is written as version 2, with ``w_tr`` in
#: ``theta``; one whose interventions move trust (``w_ti`` != 0) as version 3, with ``w_ti``
#: there too; one with neither as before, version 1, which readers of earlier releases still
#: take. All three are read.
FORMAT_VERSION = 3
TARGETS = ("i", "c", "f")


def as_belief(prior) -> Belief | None:
    """A prior as a :class:`Belief`: None stays None; an array of B probabilities is read as a
    histogram on B equal bins of [0, 1]; a mixture (from a :class:`~optimo.ModelAverage`)
    becomes its marginal histogram over trust."""
    if prior is None or isinstance(prior, Belief):
        return prior
    if hasattr(prior, "marginal"):
        return prior.marginal()
    arr = np.asarray(prior, dtype=float)
    if arr.ndim != 1 or arr.size < 2:
        raise ValueError("prior must be a Belief or a 1-D array of bin probabilities, got "
                         f"shape {arr.shape}")
    return Belief((np.arange(arr.size) + 0.5) / arr.size, arr)


def _make_backend(settings: dict):
    kind = settings.get("backend")
    if kind == "histogram":
        return HistogramBackend(bins=int(settings["bins"]))
    if kind == "particles":
        from .particle import ParticleBackend

        return ParticleBackend(**{k: v for k, v in settings.items() if k != "backend"})
    raise ValueError(f"unknown backend {kind!r}")


class OPTIMo:
    """Online Probabilistic Trust Inference Model.

    Parameters
    ----------
    params : Params, optional
        Personalised parameters Θ and the noise scales; all-zero weights by default.
    backend : HistogramBackend or ParticleBackend, optional
        Belief representation; ``HistogramBackend(bins=300)`` by default.
    window_s : float, optional
        Window length W the model was built for (kept for bookkeeping and persistence).
    summary : dict, optional
        Training summary (filled by :func:`optimo.fit`).
    population : Population, optional
        The population Θ was fitted under (its prior), kept so that the model can be
        personalised further or its parameter uncertainty computed (:class:`~optimo.ModelAverage`).
    """

    def __init__(self, params: Params | None = None, backend=None, window_s: float | None = None,
                 summary: dict | None = None, population=None) -> None:
        self.params = Params() if params is None else params
        if not isinstance(self.params, Params):
            raise ValueError(f"params must be an optimo.Params, got {type(self.params).__name__}")
        self.backend = HistogramBackend() if backend is None else backend
        self.window_s = window_s
        self.summary = dict(summary or {})
        self.population = population

    @classmethod
    def from_population(cls, population, backend=None) -> OPTIMo:
        """The model a robot starts with before it has seen its supervisor: Θ at the centre of
        ``population`` (a :class:`~optimo.Population`, e.g. ``fit_cohort(...).population``)."""
        from .population import Population

        if not isinstance(population, Population):
            raise ValueError(f"population must be an optimo.Population, got "
                             f"{type(population).__name__}")
        return cls(population.centre(), backend, population.window_s,
                   {"method": "population centre", "population": population.source},
                   population)

    def __repr__(self) -> str:
        theta = ", ".join(f"{n}={getattr(self.params, n):.4g}" for n in PERSONAL)
        for name in ("w_tr", "w_ti"):
            if getattr(self.params, name) != 0.0:
                theta += f", {name}={getattr(self.params, name):.4g}"
        return f"OPTIMo({theta}; backend={self.backend!r})"

    # inference ------------------------------------------------------------------------------

    def network(self, ev: Evidence, prior: Belief | None = None):
        """The OPTIMo network (Fig. 5-1) bound to ``ev``."""
        if not isinstance(ev, Evidence):
            raise ValueError(f"ev must be an optimo.Evidence, got {type(ev).__name__}")
        return build_network(self.params, ev, None if prior is None else prior.p)

    def _tag(self, result, ev: Evidence):
        p = float(ev.p[-1]) if len(ev) else None
        return dataclasses.replace(result, last=dataclasses.replace(result.last, p=p))

    def filter(self, ev: Evidence, prior: Belief | None = None) -> BeliefResult:
        """Filtered beliefs bel_f(t_k) for k = 1..K (eq 5.6): step k sees evidence up to k."""
        self._nonempty(ev)
        prior = as_belief(prior)
        if advice.needed(self.params, ev):
            return self._tag(advice.filter(self.params, ev, self._grid_bins(), prior), ev)
        return self._tag(self.backend.filter(self.network(ev, prior), prior), ev)

    def smooth(self, ev: Evidence, prior: Belief | None = None) -> BeliefResult:
        """Smoothed beliefs bel_s(t_k) for k = 1..K (eq 5.7): every step sees all evidence."""
        self._nonempty(ev)
        prior = as_belief(prior)
        if advice.needed(self.params, ev):
            return self._tag(advice.smooth(self.params, ev, self._grid_bins(), prior), ev)
        return self._tag(self.backend.smooth(self.network(ev, prior), prior), ev)

    def _grid_bins(self) -> int:
        """Bins of the full-grid path of :mod:`optimo.advice` (the histogram's, else 300)."""
        return int(getattr(self.backend, "bins", 300))

    def predict(self, ev: Evidence, target: str, prior: Belief | None = None) -> Prediction:
        """Predictive distribution of ``target`` ("i", "c" or "f") per step (eq 5.8).

        The target factor is removed from every step before filtering, so each prediction
        uses the other evidence up to and including its own step but never the target itself.
        For "i" the probabilities are P(i_k = 1), shape (K,).
        """
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        self._nonempty(ev)
        prior = as_belief(prior)
        if advice.needed(self.params, ev, target):
            pred = advice.predict(self.params, ev, target, self._grid_bins(), prior)
        else:
            pred = self.backend.predict(self.network(ev, prior), target, prior)
        if target == "i":
            pred = dataclasses.replace(pred, probs=pred.probs[:, 1].copy())
        return pred

    def online(self, prior: Belief | None = None) -> OnlineEstimator:
        """An estimator that consumes one window at a time (for a live robot)."""
        return OnlineEstimator(self, prior)

    def prior_from_feedback(self, f0: float) -> Belief:
        """A prior over t_0 from an initial trust report f0 (eq 5.4 times a uniform prior)."""
        if not (isinstance(f0, (int, float, np.floating)) and 0.0 <= f0 <= 1.0):
            raise ValueError(f"initial feedback must be a number in [0, 1], got {f0!r}")
        base = self.backend.prior(None)
        cpd = Feedback(np.array([f0]), self.params.sigma_f)
        logw = cpd.log_factor(f0, base.points, base.points, 0)
        w = np.exp(logw - logw.max()) * base.weights
        return Belief(base.points, w, base.kind)

    @staticmethod
    def _nonempty(ev: Evidence) -> None:
        if not isinstance(ev, Evidence):
            raise ValueError(f"ev must be an optimo.Evidence, got {type(ev).__name__}")
        if len(ev) == 0:
            raise ValueError("evidence has no steps")

    # persistence ---------------------------------------------------------------------------

    def to_dict(self) -> dict:
        theta = {n: getattr(self.params, n) for n in PERSONAL}
        version = 3 if self.params.w_ti != 0.0 else 2 if self.params.w_tr != 0.0 else 1
        for name in ("w_tr", "w_ti"):
            if getattr(self.params, name) != 0.0:
                theta[name] = getattr(self.params, name)
        return {
            "format": FORMAT,
            "version": version,
            "theta": theta,
            "sigma_t": self.params.sigma_t,
            "sigma_f": self.params.sigma_f,
            "window_s": self.window_s,
            "backend": self.backend.settings(),
            "training": self.summary,
            "population": None if self.population is None else self.population.to_dict(),
        }

    def save(self, path: str | Path) -> None:
        """Write the model as JSON (format version, Θ, sigmas, window, backend, training)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> OPTIMo:
        """Read a model written by :meth:`save`; a malformed file raises ``ValueError``."""
        return read_json(path, "OPTIMo model", cls.from_dict)

    @classmethod
    def from_dict(cls, data: dict) -> OPTIMo:
        check_format(data, FORMAT, tuple(range(1, FORMAT_VERSION + 1)))
        theta = data["theta"]
        missing = [n for n in PERSONAL if n not in theta]
        if missing:
            raise ValueError(f"theta lacks {missing}")
        for name, since in (("w_tr", 2), ("w_ti", 3)):
            if data["version"] < since and name in theta:
                raise ValueError(f"theta has {name}, which format version {data['version']} "
                                 f"does not")
        params = Params(**{n: theta[n] for n in PERSONAL}, sigma_t=data["sigma_t"],
                        sigma_f=data["sigma_f"], w_tr=theta.get("w_tr", 0.0),
                        w_ti=theta.get("w_ti", 0.0))
        window = data.get("window_s")
        if window is not None and not (isinstance(window, (int, float)) and window > 0):
            raise ValueError(f"window_s must be a positive number or null, got {window!r}")
        population = None
        if data.get("population") is not None:
            from .population import Population

            population = Population.from_dict(data["population"])
        return cls(params, _make_backend(data["backend"]), window, data.get("training") or {},
                   population)


# the online estimator lives in its own module; re-exported here for existing imports
from .online import OnlineEstimator  # noqa: E402

__all__ = ["OPTIMo", "OnlineEstimator", "FEEDBACK_GRID"]
