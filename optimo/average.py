"""Predictions that know what the data did not say: averaging OPTIMo over its parameters Θ.

A personalised Θ is a point estimate from about a hundred windows. :class:`ModelAverage` replaces
it by a mixture of M models whose parameters are draws from the posterior of Θ given the training
evidence, each with a weight; beliefs and predictions are the weighted mixtures of the
components' (eqs 5.6-5.8 per component). :meth:`ModelAverage.laplace` builds the mixture from the
Laplace approximation of the posterior on the natural scale of :mod:`optimo.population`: a
Gaussian at the maximum a posteriori whose precision is the curvature of the log-likelihood (the
exact gradient differenced centrally) plus the population's, with M draws in antithetic pairs and
equal weights.

**What was chosen and why.** On 6 users sampled from the model (seeds 123 and 7; train on
sessions 1-5, predict 6-10; 16 draws), the Laplace mixture against the MAP point estimate:
intervention log-loss 0.36 against 0.52 (true parameters 0.30), feedback CRPS 0.055 against 0.079
(true 0.042), RMSE of the predictive-mean feedback 0.093 against 0.128 (true 0.072); the thesis's
MLE-based accuracies hardly moved (acc_i 0.825 against 0.837, rmse_f 0.134 against 0.138).
Importance-weighting the same draws by posterior over Gaussian density (effective sample size
about 8 of 16) scored worse than equal weights on every proper score (CRPS 0.075, log-loss 0.47),
so the weights stay equal: the Gaussian is wider than the posterior in the drift directions where
the likelihood is overconfident, and that width is what generalises. On three further cohorts of
six users (seed 3 of ``benchmarks/optimo_generalisation.py``) the gains were small or absent
(CRPS 0.085 against 0.085, 0.058 against 0.063, 0.090 against 0.096) and the MLE-based rmse_f was
worse on the in-model one (0.180 against 0.160): the MLE of a wide mixture is a poor point
forecast. Hence an option, not the default.

The weights are fixed: evidence after training moves each component's belief over trust, not the
weights (re-fit to learn Θ from new sessions). The mixture costs M times a single model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.special import logsumexp

from .beliefs import Belief, BeliefResult, Prediction
from .evidence import Evidence
from .files import check_format, read_json, write_json
from .model import OPTIMo, as_belief

FORMAT = "optimo-average"
FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class MixtureBelief:
    """One belief over trust per component of a :class:`ModelAverage`, with the weights."""

    parts: tuple
    weights: np.ndarray

    @property
    def p(self) -> float | None:
        return self.parts[0].p

    @property
    def mean(self) -> float:
        return float(self.weights @ np.array([b.mean for b in self.parts]))

    @property
    def std(self) -> float:
        second = np.array([b.std**2 + b.mean**2 for b in self.parts])
        return float(np.sqrt(max(self.weights @ second - self.mean**2, 0.0)))

    def marginal(self, bins: int = 300) -> Belief:
        """The mixture as one histogram over trust (what a single model can start from)."""
        probs = sum(w * b.histogram(bins) for w, b in zip(self.weights, self.parts))
        return Belief((np.arange(bins) + 0.5) / bins, probs, "histogram", self.p)


class ModelAverage:
    """A weighted mixture of OPTIMo models with the inference API of :class:`~optimo.OPTIMo`.

    Parameters
    ----------
    models : sequence of OPTIMo
        The components (same window length).
    weights : array, optional
        Non-negative weights (normalised); equal by default.
    point : OPTIMo, optional
        The point estimate the mixture was built around (its ``params`` and ``summary`` are
        shown as the model's own); the first component by default.
    """

    def __init__(self, models: Sequence[OPTIMo], weights=None, point: OPTIMo | None = None):
        models = list(models)
        if not models or not all(isinstance(m, OPTIMo) for m in models):
            raise ValueError("models must be a non-empty sequence of optimo.OPTIMo")
        w = np.full(len(models), 1.0) if weights is None else np.asarray(weights, dtype=float)
        if w.shape != (len(models),) or not np.all(np.isfinite(w)) or np.any(w < 0) or (
                w.sum() <= 0):
            raise ValueError(f"weights must be {len(models)} non-negative numbers, not all 0")
        self.models = models
        self.weights = w / w.sum()
        self.point = models[0] if point is None else point

    @property
    def params(self):
        return self.point.params

    @property
    def window_s(self):
        return self.point.window_s

    @property
    def summary(self) -> dict:
        return self.point.summary

    @property
    def population(self):
        return self.point.population

    def __repr__(self) -> str:
        return f"ModelAverage({len(self.models)} components around {self.point!r})"

    # inference --------------------------------------------------------------------------------

    def _priors(self, prior):
        if prior is None or not isinstance(prior, MixtureBelief):
            return [as_belief(prior)] * len(self.models)
        if len(prior.parts) != len(self.models):
            raise ValueError(f"the mixture prior has {len(prior.parts)} parts, the model "
                             f"{len(self.models)} components")
        return list(prior.parts)

    def _beliefs(self, results: list[BeliefResult]) -> BeliefResult:
        w = self.weights
        mean = w @ np.stack([r.mean for r in results])
        second = w @ np.stack([r.std**2 + r.mean**2 for r in results])
        probs = None
        if all(r.probs is not None and r.probs.shape == results[0].probs.shape
               for r in results):
            probs = np.tensordot(w, np.stack([r.probs for r in results]), axes=1)
        initial = None
        if all(r.initial is not None for r in results):
            initial = MixtureBelief(tuple(r.initial for r in results), w)
        return BeliefResult(mean=mean, std=np.sqrt(np.maximum(second - mean**2, 0.0)),
                            loglik=self._loglik([r.loglik for r in results]),
                            last=MixtureBelief(tuple(r.last for r in results), w),
                            smoothed=results[0].smoothed, probs=probs, initial=initial)

    def _loglik(self, logliks) -> float:
        """log of the mixture's likelihood: sum_m w_m P(evidence | Θ_m)."""
        with np.errstate(divide="ignore"):
            return float(logsumexp(np.log(self.weights) + np.asarray(logliks, dtype=float)))

    def filter(self, ev: Evidence, prior=None) -> BeliefResult:
        """Mixture of the components' filtered beliefs (eq 5.6); ``last`` is a MixtureBelief."""
        return self._beliefs([m.filter(ev, prior=p) for m, p in zip(self.models,
                                                                     self._priors(prior))])

    def smooth(self, ev: Evidence, prior=None) -> BeliefResult:
        """Mixture of the components' smoothed beliefs (eq 5.7)."""
        return self._beliefs([m.smooth(ev, prior=p) for m, p in zip(self.models,
                                                                     self._priors(prior))])

    def predict(self, ev: Evidence, target: str, prior=None) -> Prediction:
        """Mixture of the components' predictive distributions of ``target`` (eq 5.8)."""
        preds = [m.predict(ev, target, prior=p) for m, p in zip(self.models,
                                                                 self._priors(prior))]
        probs = np.tensordot(self.weights, np.stack([q.probs for q in preds]), axes=1)
        if target == "i":
            mle = (probs > 1.0 - probs).astype(float)
        else:
            mle = preds[0].outcomes[np.argmax(probs, axis=1)]
        return Prediction(target=target, outcomes=preds[0].outcomes, probs=probs, mle=mle,
                          loglik=self._loglik([q.loglik for q in preds]))

    def online(self, prior=None) -> MixtureOnline:
        """An estimator that consumes one window at a time, every component alongside."""
        return MixtureOnline(self, prior)

    # construction -----------------------------------------------------------------------------

    @classmethod
    def laplace(cls, model: OPTIMo, ev: Evidence | Sequence[Evidence], draws: int = 16,
                seed: int | None = 0, bins: int = 300, prior=None) -> ModelAverage:
        """The Laplace approximation of the posterior of Θ given ``ev`` around ``model``.

        ``model`` should be the maximum a posteriori fit to ``ev`` (:func:`optimo.fit`); its
        ``population`` is the prior (a model without one gets the curvature of the likelihood
        alone, with a tiny ridge). ``draws`` (even) components in antithetic pairs.
        """
        from .cohort import _picture
        from .fitting import Objective
        from .population import from_natural, natural_bounds, to_natural

        if not isinstance(model, OPTIMo):
            raise ValueError(f"model must be an optimo.OPTIMo, got {type(model).__name__}")
        if isinstance(draws, bool) or not isinstance(draws, int) or draws < 2 or draws % 2:
            raise ValueError(f"draws must be an even integer >= 2, got {draws!r}")
        if model.params.w_ti != 0.0:
            raise ValueError("the Laplace average does not take a model whose interventions "
                             "move trust (w_ti != 0) yet")
        seqs = [ev] if isinstance(ev, Evidence) else list(ev)
        objective = Objective(seqs, bins, model.params.sigma_t, model.params.sigma_f, prior,
                              model.population, {}, w_tr=model.params.w_tr)
        u = to_natural(model.params.vector())
        picture = _picture(objective, u)
        if model.population is None:
            precision = picture.curv + 1e-6 * np.eye(u.size)
        else:
            precision = picture.curv + np.diag(1.0 / model.population.sd[:u.size] ** 2)
        vals, vecs = np.linalg.eigh(0.5 * (precision + precision.T))
        root = vecs / np.sqrt(np.maximum(vals, 1e-12))          # cov = root @ root.T
        z = np.random.default_rng(seed).standard_normal((draws // 2, u.size))
        lo, hi = natural_bounds(u.size)
        points = np.clip(u + np.vstack([z, -z]) @ root.T, lo, hi)
        models = [OPTIMo(model.params.with_vector(from_natural(x)), model.backend,
                         model.window_s, {}, model.population) for x in points]
        return cls(models, point=model)

    # persistence ------------------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {"format": FORMAT, "version": FORMAT_VERSION, "weights": self.weights.tolist(),
                "point": self.point.to_dict(), "components": [m.to_dict() for m in self.models]}

    def save(self, path: str | Path) -> None:
        """Write the mixture as JSON (its point model and every component)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> ModelAverage:
        """Read a mixture written by :meth:`save`; a malformed file raises ``ValueError``."""
        return read_json(path, "OPTIMo model-average", cls.from_dict)

    @classmethod
    def from_dict(cls, data: dict) -> ModelAverage:
        check_format(data, FORMAT, FORMAT_VERSION)
        return cls([OPTIMo.from_dict(d) for d in data["components"]], data["weights"],
                   OPTIMo.from_dict(data["point"]))


class MixtureOnline:
    """Live inference for a :class:`ModelAverage`: one online estimator per component."""

    def __init__(self, model: ModelAverage, prior=None) -> None:
        self.model = model
        self._parts = [m.online(prior=p) for m, p in zip(model.models, model._priors(prior))]
        self.steps = 0

    def update(self, p: float, i: float, e: float = 0.0, c: float = float("nan"),
               f: float = float("nan")) -> tuple[float, float]:
        """Consume one window in every component; return the mixture's mean and sd of trust."""
        for part in self._parts:
            part.update(p, i, e, c, f)
        self.steps += 1
        return self.mean, self.std

    @property
    def belief(self) -> MixtureBelief:
        return MixtureBelief(tuple(part.belief for part in self._parts), self.model.weights)

    @property
    def mean(self) -> float:
        return self.belief.mean

    @property
    def std(self) -> float:
        return self.belief.std

    @property
    def loglik(self) -> float:
        return self.model._loglik([part.loglik for part in self._parts])


__all__ = ["MixtureBelief", "MixtureOnline", "ModelAverage"]
