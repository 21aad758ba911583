"""Cohort fits: a population over Θ learned jointly from many users (empirical Bayes, §7.2).

:func:`fit_cohort` fits the hierarchical model

    u_j ~ N(mu, diag(tau^2))          (user j's parameters on the natural scale)
    evidence_j ~ OPTIMo(Θ(u_j))

by maximising the (Laplace-approximated) marginal likelihood of (mu, tau) -- empirical Bayes --
and personalises every user under the result. The algorithm is EM over the users' parameters:

1. **Personalise.** Every user is fitted (:func:`optimo.fit`, maximum a posteriori) under the
   current population: on the first round with random restarts drawn from it, afterwards as one
   climb from where the previous round's analysis predicted the user's optimum.
2. **Quadratic picture.** At each user's optimum the log-likelihood is replaced by its second-
   order expansion (the gradient from the exact forward-backward pass, the Hessian by central
   differences of it, in one batched evaluation). Directions of negative curvature, where the data
   say nothing locally, are flattened to zero curvature.
3. **Empirical Bayes on the pictures.** With Gaussian pictures the posterior of each u_j is
   Gaussian and (mu, tau) has closed-form EM updates: mu is the average of the users' posterior
   means, tau^2 the average of their squared deviations plus their posterior variances (the
   variance term is what keeps tau from collapsing onto the spread of point estimates). A weak
   hyperprior -- the default population counted as one pseudo-user -- keeps mu and tau defined
   for small cohorts and for parameters no user's data inform (e.g. critiques in a data set
   without them). These updates are iterated to convergence.
4. Back to 1 with the new population, until the users' re-fitted optima agree with the
   predicted ones and the population no longer moves (usually two or three rounds).

Each user's model is the last round's fit; ``CohortFit.pooled`` is one Θ fitted to all users
together under the default population. Users are independent within a round, so ``jobs=N``
spreads them over N processes (joblib) with identical results for every N.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .evidence import Evidence
from .fitting import Objective, fit, resolve_population
from .model import OPTIMo
from .params import PERSONAL
from .population import NAMES, Population, natural_bounds, to_natural

log = logging.getLogger(__name__)

_SIZE = len(PERSONAL)
#: Central-difference step of the Hessian, in natural units.
_H_STEP = 1e-3


@dataclass(frozen=True, eq=False)
class CohortFit:
    """A population learned from a cohort, and one model per user under it.

    Attributes
    ----------
    population : Population
        The learned distribution of Θ (on the natural scale; ``population.describe()``).
    models : dict
        User -> personalised :class:`~optimo.OPTIMo` (maximum a posteriori under the population).
    pooled : OPTIMo
        One Θ fitted to all users' evidence together.
    summary : dict
        What a methods section needs: users, steps, settings, rounds, how the population moved,
        per-user log-likelihoods, fits that ended on a bound, seconds.
    """

    population: Population
    models: dict
    pooled: OPTIMo
    summary: dict = field(default_factory=dict)

    def table(self) -> pd.DataFrame:
        """One row per user: the personalised Θ, its training log-likelihood and log prior."""
        rows = []
        for user, model in self.models.items():
            rows.append({"user": user, **{n: getattr(model.params, n) for n in PERSONAL},
                         "loglik": model.summary.get("loglik"),
                         "log_prior": model.summary.get("log_prior")})
        return pd.DataFrame(rows).set_index("user")


@dataclass(frozen=True)
class _Picture:
    """A user's optimum under one population and the quadratic expansion of the log-likelihood."""

    u: np.ndarray          # optimum (natural coordinates)
    grad: np.ndarray       # gradient of the log-likelihood there
    curv: np.ndarray       # minus its Hessian, made positive semi-definite
    loglik: float


def fit_cohort(train: Mapping, restarts: int = 10, seed: int | None = 0, jobs: int = 1, *,
               population: Population | str = "default", window_s: float | None = None,
               sigma_t: float | None = None, sigma_f: float | None = None, bins: int = 300,
               coarse_bins: int | None = 60, max_rounds: int = 6, tol: float = 0.05,
               pooled: bool = True, prior=None, progress: bool = False) -> CohortFit:
    """Learn a population from a cohort and personalise every user under it (empirical Bayes).

    Parameters
    ----------
    train : mapping
        User -> training :class:`~optimo.Evidence`.
    restarts : int
        Random restarts of each user's first fit.
    seed : int or None
        Seed of the restarts (user j's restarts use a child of ``SeedSequence(seed)`` spawned
        in the mapping's order).
    jobs : int
        Processes over which users are spread (1: in this process). The result is the same for
        every value.
    population : Population or "default"
        The hyperprior and starting point: the default population for the window, or another
        population (e.g. from an earlier study), which then counts as one pseudo-user.
    window_s, sigma_t, sigma_f :
        As in :func:`optimo.fit` (the noise scales are shared by the cohort and kept fixed).
    bins, coarse_bins :
        Histogram bins of the fits, as in :func:`optimo.fit`.
    max_rounds : int
        Cap on rounds of personalisation and empirical-Bayes updates.
    tol : float
        The rounds stop when every user's re-fitted optimum lies within ``tol`` posterior standard
        deviations of the predicted one and the population mean moved by less than ``tol``
        population standard deviations.
    pooled : bool
        Also fit one Θ to all users together (``CohortFit.pooled``; None when False).
    prior : Belief, optional
        Prior over t_0 of every sequence.
    progress : bool
        Show a progress bar per round (tqdm).

    Returns
    -------
    CohortFit
    """
    if not isinstance(train, Mapping) or not train:
        raise ValueError("train must be a non-empty mapping of user -> Evidence")
    bad = [u for u, ev in train.items() if not isinstance(ev, Evidence) or len(ev) == 0]
    if bad:
        raise ValueError(f"train must map users to non-empty Evidence; not so for {bad[:5]}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
    if isinstance(max_rounds, bool) or not isinstance(max_rounds, int) or max_rounds < 1:
        raise ValueError(f"max_rounds must be a positive integer, got {max_rounds!r}")
    hyper, window_s, sigma_t, sigma_f = resolve_population(population, window_s, sigma_t,
                                                           sigma_f)
    began = time.perf_counter()
    users = list(train)
    seqs = [train[u] for u in users]
    seeds = np.random.SeedSequence(seed).spawn(len(users))
    options = dict(window_s=window_s, sigma_t=sigma_t, sigma_f=sigma_f, bins=bins, prior=prior)
    pop = hyper
    history = []
    models: list[OPTIMo] = []
    pictures: list[_Picture] = []
    predicted: list[np.ndarray] | None = None
    rounds = 0
    for rounds in range(1, max_rounds + 1):  # noqa: B007 (reported after the loop)
        tasks = []
        for j, ev in enumerate(seqs):
            if predicted is None:
                kw = dict(restarts=restarts, seed=np.random.default_rng(seeds[j]),
                          coarse_bins=coarse_bins)
            else:   # one climb, at full resolution, from the predicted optimum
                start = pop.centre().with_vector(_theta(predicted[j]))
                kw = dict(restarts=0, init=[start], coarse_bins=None)
            tasks.append((ev, pop, {**options, **kw}))
        out = _run(tasks, jobs, progress, f"cohort round {rounds}")
        models = [m for m, _ in out]
        pictures = [p for _, p in out]
        if predicted is not None:
            moved = max(_mahalanobis(p.u, q, pic.curv, pop) for p, q, pic in
                        zip(pictures, predicted, pictures))
        else:
            moved = math.inf
        new, predicted = _empirical_bayes(pictures, pop, hyper)
        shift = float(np.max(np.abs(new.mean[:_SIZE] - pop.mean[:_SIZE]) / pop.sd[:_SIZE]))
        history.append({"round": rounds, "refit_vs_predicted": moved, "mean_shift": shift,
                        "loglik": float(sum(p.loglik for p in pictures))})
        log.info("cohort round %d: re-fits within %.3g posterior sd of the prediction, "
                 "population mean moved %.3g sd", rounds, moved, shift)
        converged = moved < tol and shift < tol
        pop = new
        if converged:
            break
    pop = Population(pop.mean, pop.sd, window_s, sigma_t, sigma_f, len(users), "cohort", {
        "rounds": rounds, "converged": bool(history[-1]["refit_vs_predicted"] < tol
                                            and history[-1]["mean_shift"] < tol),
        "history": history,
    })
    # each user's model is the last round's fit; its prior was the population before the last
    # update, which the rounds' stopping rule makes indistinguishable from the final one
    user_models = {u: m for u, m in zip(users, models)}
    pooled_model = None
    if pooled:
        pooled_model = fit(seqs, restarts=max(2, restarts // 3), seed=seed, population=hyper,
                           init=[pop.centre()], **options)
    summary = {
        "users": len(users),
        "steps": {str(u): len(train[u]) for u in users},
        "window_s": window_s, "sigma_t": sigma_t, "sigma_f": sigma_f,
        "bins": bins, "restarts": restarts, "rounds": rounds,
        "converged": pop.summary["converged"],
        "history": history,
        "hyperprior": hyper.source,
        "on_bounds": {str(u): m.summary["on_bounds"] for u, m in user_models.items()
                      if m.summary.get("on_bounds")},
        "seconds": time.perf_counter() - began,
    }
    if not summary["converged"]:
        log.warning("the cohort fit stopped after %d rounds without meeting tol=%g", rounds, tol)
    return CohortFit(pop, user_models, pooled_model, summary)


def _theta(u: np.ndarray) -> np.ndarray:
    from .population import from_natural

    return from_natural(u)[:_SIZE]


def _run(tasks, jobs: int, progress: bool, desc: str):
    """Personalise every (evidence, population, options) task, in order."""
    if jobs == 1 or len(tasks) == 1:
        it = tasks
        if progress:
            from tqdm import tqdm

            it = tqdm(tasks, desc=desc, unit="user", leave=False)
        return [_personalise(*t) for t in it]
    from joblib import Parallel, delayed

    return Parallel(n_jobs=min(jobs, len(tasks)), verbose=0)(
        delayed(_personalise)(*t) for t in tasks)


def _personalise(ev: Evidence, pop: Population, options: dict) -> tuple[OPTIMo, _Picture]:
    """One user's MAP fit under ``pop`` and the quadratic picture of its log-likelihood."""
    model = fit(ev, population=pop, **options)
    u = to_natural(model.params.vector())
    objective = Objective([ev], options["bins"], model.params.sigma_t, model.params.sigma_f,
                          options.get("prior"), pop, {})
    return model, _picture(objective, u)


def _picture(objective: Objective, u: np.ndarray) -> _Picture:
    """Gradient and curvature of the log-likelihood at ``u`` (central differences, one batch)."""
    n = u.size
    lo, hi = natural_bounds(n)
    steps = np.eye(n) * _H_STEP
    points = np.vstack([u, np.clip(u + steps, lo, hi), np.clip(u - steps, lo, hi)])
    value, grad, ll = objective(points)
    prior_grad = objective.log_prior(points)[1]
    g = grad - prior_grad                                   # log-likelihood gradients
    width = (points[1:n + 1] - points[n + 1:]).diagonal()
    hess = (g[1:n + 1] - g[n + 1:]) / np.where(width > 0, width, 1.0)[:, None]
    hess = np.where(np.isfinite(hess), hess, 0.0)
    hess = 0.5 * (hess + hess.T)
    vals, vecs = np.linalg.eigh(-hess)
    curv = (vecs * np.maximum(vals, 0.0)) @ vecs.T
    return _Picture(u=u.copy(), grad=np.where(np.isfinite(g[0]), g[0], 0.0), curv=curv,
                    loglik=float(ll[0]))


def _empirical_bayes(pictures: list[_Picture], pop: Population, hyper: Population,
                     iterations: int = 500):
    """EM for (mu, tau) given the users' quadratic pictures; returns the population and each
    user's predicted optimum under it."""
    n = len(pictures)
    lo, hi = natural_bounds(_SIZE)
    mu, var = pop.mean[:_SIZE].copy(), pop.sd[:_SIZE].copy() ** 2
    mu0, var0 = hyper.mean[:_SIZE], hyper.sd[:_SIZE] ** 2
    # q_j(u) = loglik + g.(u - u_j) - (u - u_j)' C (u - u_j) / 2: its maximiser under N(mu, var)
    # solves (C + P) u = C u_j + g + P mu
    means = np.empty((n, _SIZE))
    variances = np.empty((n, _SIZE))
    for _ in range(iterations):
        precision = 1.0 / var
        for j, pic in enumerate(pictures):
            a = pic.curv + np.diag(precision)
            cov = np.linalg.inv(a)
            means[j] = np.clip(cov @ (pic.curv @ pic.u + pic.grad + precision * mu), lo, hi)
            variances[j] = np.minimum(np.diag(cov), var)
        new_mu = (mu0 + means.sum(axis=0)) / (1 + n)
        new_var = (var0 + (mu0 - new_mu) ** 2
                   + ((means - new_mu) ** 2 + variances).sum(axis=0)) / (1 + n)
        done = (np.max(np.abs(new_mu - mu) / np.sqrt(var)) < 1e-8
                and np.max(np.abs(np.log(new_var / var))) < 1e-8)
        mu, var = new_mu, new_var
        if done:
            break
    mean = pop.mean.copy()
    sd = pop.sd.copy()
    mean[:_SIZE], sd[:_SIZE] = mu, np.sqrt(var)
    new = Population(mean, sd, pop.window_s, pop.sigma_t, pop.sigma_f, n, "cohort")
    return new, list(means)


def _mahalanobis(u: np.ndarray, predicted: np.ndarray, curv: np.ndarray,
                 pop: Population) -> float:
    """Largest distance between a re-fitted and a predicted optimum, per coordinate, in units
    of the posterior standard deviation under ``pop``."""
    cov = np.linalg.inv(curv + np.diag(1.0 / pop.sd[:_SIZE] ** 2))
    return float(np.max(np.abs(u - predicted) / np.sqrt(np.diag(cov))))


__all__ = ["CohortFit", "NAMES", "fit_cohort"]
