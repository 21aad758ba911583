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
   differences of it, in one batched evaluation). Directions where the log-likelihood is flat or
   bends upwards, where the data say nothing locally, carry neither curvature nor slope (a
   quadratic would extrapolate the slope without end there).
3. **Empirical Bayes on the pictures.** With Gaussian pictures the marginal likelihood of
   (mu, tau) -- each user's likelihood integrated over the population -- is a closed form, and
   it is maximised directly (its gradient holds the users' posterior means and variances, the
   variance term being what keeps tau from collapsing onto the spread of point estimates). A
   weak hyperprior from the default population keeps mu and tau defined for small cohorts and
   for parameters no user's data inform (e.g. critiques in a data set without them).
4. Back to 1 with the new population, until neither the users' optima nor the population
   move (usually three to six rounds). A
   coordinate of the population mean that turns back between rounds takes half steps from then
   on, so that an update the local pictures overshoot settles instead of swinging. (Longer
   steps for coordinates that keep going one way, as in Rprop, made cohorts diverge.) A weakly
   informed parameter -- on a 20-user cohort, the misclick rate -- can still be sliding by a
   tenth of a spread per round when ``max_rounds`` is reached; the summary then says
   ``converged: False`` and a warning is logged.

Each user's model is the last round's fit; ``CohortFit.pooled`` is one Θ fitted to all users
together under the hyperprior (one climb from the population centre). Users are independent
within a round, so ``jobs=N`` spreads them over N processes (joblib) with identical results for
every N.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .evidence import Evidence
from .fitting import Objective, fit, resolve_advice, resolve_population, resolve_reversion
from .model import OPTIMo
from .params import PERSONAL
from .population import NAMES, Population, from_natural, natural_bounds

log = logging.getLogger(__name__)

_SIZE = len(PERSONAL)
#: The coordinates after Θ's, in the order of :data:`~optimo.population.NAMES`.
_EXTRA = ("sigma_t", "sigma_f", "w_tr", "w_ti")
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
    alone : dict
        User -> the fit of the first round, under the hyperprior alone (with the default
        hyperprior: the single-user default of :func:`optimo.fit`, with the user's own restart
        seed), to compare with what the cohort added.
    summary : dict
        What a methods section needs: users, steps, settings, rounds, how the population moved,
        per-user log-likelihoods, fits that ended on a bound, seconds.
    """

    population: Population
    models: dict
    pooled: OPTIMo
    summary: dict = field(default_factory=dict)
    alone: dict = field(default_factory=dict)

    def table(self) -> pd.DataFrame:
        """One row per user: the personalised Θ (and reversion rate and intervention change,
        where the users have them), its training log-likelihood and log prior."""
        rows = []
        names = PERSONAL + tuple(n for n in ("w_tr", "w_ti")
                                 if any(getattr(m.params, n) for m in self.models.values()))
        for user, model in self.models.items():
            rows.append({"user": user, **{n: getattr(model.params, n) for n in names},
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
               sigma_t: float | str | None = None, sigma_f: float | str | None = None,
               bins: int = 300, coarse_bins: int | None = 60, max_rounds: int = 10,
               tol: float = 0.05,
               pooled: bool = True, prior=None, progress: bool = False,
               w_tr: float | str | None = None, w_ti: float | str | None = None,
               prior_sd: dict[str, float] | None = None) -> CohortFit:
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
        population (e.g. from an earlier study). The population mean has the hyperprior's
        distribution, and each log spread a unit Gaussian around the hyperprior's.
    window_s, sigma_t, sigma_f, w_tr, w_ti :
        As in :func:`optimo.fit`. A fixed noise scale, reversion rate or intervention change is
        shared by the cohort; one given as ``"fit"`` is estimated per user, and its distribution
        learned, like Θ's parameters. With ``w_ti`` every user's ``w_id`` is tied to ``-w_it``
        (:mod:`optimo.params`), so the population's ``w_id`` stays the hyperprior's.
    prior_sd : dict, optional
        As in :func:`optimo.fit`: extra zero-centred Gaussian priors on parameters of Θ, part
        of every user's objective. The empirical Bayes step takes them as part of each user's
        likelihood, so a parameter they hold near 0 (the comparison's "adv" family holds w_it)
        is held there in the population too.
    bins, coarse_bins :
        Histogram bins of the fits, as in :func:`optimo.fit`.
    max_rounds : int
        Cap on rounds of personalisation and empirical-Bayes updates.
    tol : float
        The rounds stop when every user's optimum moved by less than ``tol`` posterior standard
        deviations since the round before, and the population mean by less than ``tol``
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
    fit_noise = (sigma_t == "fit", sigma_f == "fit")
    hyper, window_s, start_t, start_f = resolve_population(population, window_s, sigma_t,
                                                           sigma_f)
    fit_reversion, start_r = resolve_reversion(w_tr, hyper)
    fit_advice, start_a = resolve_advice(w_ti, hyper)
    began = time.perf_counter()
    users = list(train)
    seqs = [train[u] for u in users]
    seeds = np.random.SeedSequence(seed).spawn(len(users))
    options = dict(window_s=window_s, sigma_t="fit" if fit_noise[0] else start_t,
                   sigma_f="fit" if fit_noise[1] else start_f, bins=bins, prior=prior,
                   w_tr="fit" if fit_reversion else start_r,
                   w_ti="fit" if fit_advice else start_a, prior_sd=dict(prior_sd or {}))
    # the rounds' populations carry a fixed reversion rate and intervention change, so their
    # centres start users there
    pop = hyper
    if (hyper.w_tr, hyper.w_ti) != (start_r, start_a):
        pop = dataclasses.replace(hyper, w_tr=start_r, w_ti=start_a)
    history = []
    models: list[OPTIMo] = []
    pictures: list[_Picture] = []
    predicted: list[np.ndarray] | None = None
    previous: list[_Picture] = []
    step = last = None
    rounds = 0
    for rounds in range(1, max_rounds + 1):  # noqa: B007 (reported after the loop)
        round_began = time.perf_counter()
        tasks = []
        for j, ev in enumerate(seqs):
            if predicted is None:
                kw = dict(restarts=restarts, seed=np.random.default_rng(seeds[j]),
                          coarse_bins=coarse_bins)
            else:   # one climb, at full resolution, from the predicted optimum
                start = _params(predicted[j], pop, options)
                kw = dict(restarts=0, init=[start], coarse_bins=None)
            tasks.append((ev, pop, {**options, **kw}))
        out = _run(tasks, jobs, progress, f"cohort round {rounds}")
        models = [m for m, _ in out]
        if predicted is None:
            alone = {u: m for u, m in zip(users, models)}
        pictures = [p for _, p in out]
        if previous:
            moved = max(_mahalanobis(p.u, q.u, p.curv, pop) for p, q in zip(pictures, previous))
        else:
            moved = math.inf
        previous = pictures
        size = pictures[0].u.size
        if step is None:
            step, last = np.ones(size), np.zeros(size)
        new, predicted = _empirical_bayes(pictures, pop, hyper, step)
        moves = (new.mean[:size] - pop.mean[:size]) / pop.sd[:size]
        shift = float(np.max(np.abs(moves)))
        # a coordinate whose mean turned back takes half steps from now on
        step = np.where(moves * last < 0, 0.5 * step, step)
        last = moves
        history.append({"round": rounds, "users_moved": moved, "mean_shift": shift,
                        "loglik": float(sum(p.loglik for p in pictures)),
                        "seconds": time.perf_counter() - round_began})
        log.info("cohort round %d: users moved up to %.3g posterior sd, population mean "
                 "%.3g sd", rounds, moved, shift)
        converged = moved < tol and shift < tol
        pop = new
        if converged:
            break
    centre = from_natural(pop.mean)
    sigma_t = float(centre[10]) if fit_noise[0] else start_t
    sigma_f = float(centre[11]) if fit_noise[1] else start_f
    w_tr = float(centre[12]) if fit_reversion else start_r
    w_ti = float(centre[13]) if fit_advice else start_a
    pop = Population(pop.mean, pop.sd, window_s, sigma_t, sigma_f, len(users), "cohort", {
        "mean_se": _mean_se(pictures, pop, hyper).tolist(),
        "rounds": rounds, "converged": bool(history[-1]["users_moved"] < tol
                                            and history[-1]["mean_shift"] < tol),
        "history": history, "w_tr_fitted": fit_reversion, "w_ti_fitted": fit_advice,
    }, w_tr, w_ti)
    # each user's model is the last round's fit; its prior was the population before the last
    # update, which the rounds' stopping rule makes indistinguishable from the final one
    user_models = {u: m for u, m in zip(users, models)}
    pooled_model = None
    pooled_began = time.perf_counter()
    if pooled:
        # the population centre is a good start: the pooled optimum is nearby (one climb)
        pooled_model = fit(seqs, restarts=0, population=hyper, coarse_bins=None,
                           init=[pop.centre()], **options)
    summary = {
        "users": len(users),
        "steps": {str(u): len(train[u]) for u in users},
        "window_s": window_s, "sigma_t": sigma_t, "sigma_f": sigma_f,
        "noise_fitted": [n for n, f in zip(("sigma_t", "sigma_f"), fit_noise) if f],
        "w_tr": w_tr, "w_tr_fitted": fit_reversion,
        "w_ti": w_ti, "w_ti_fitted": fit_advice, "prior_sd": dict(prior_sd or {}),
        "bins": bins, "restarts": restarts, "rounds": rounds,
        "converged": pop.summary["converged"],
        "history": history,
        "hyperprior": hyper.source,
        "on_bounds": {str(u): m.summary["on_bounds"] for u, m in user_models.items()
                      if m.summary.get("on_bounds")},
        "pooled_seconds": time.perf_counter() - pooled_began,
        "seconds": time.perf_counter() - began,
    }
    if not summary["converged"]:
        log.warning("the cohort fit stopped after %d rounds without meeting tol=%g", rounds, tol)
    return CohortFit(pop, user_models, pooled_model, summary, alone)


def _params(u: np.ndarray, pop: Population, options: dict):
    """Parameters at natural point ``u`` (10, 12, 13 or 14 coordinates); the noise scales,
    reversion rate and intervention change the fits keep fixed are the population's
    (``options`` says which); with an intervention change, ``w_id = -w_it``."""
    theta = from_natural(u)
    values = dict(zip(PERSONAL, theta[:_SIZE].tolist()))
    for j, name in enumerate(_EXTRA):
        if u.size > _SIZE + j and options.get(name) == "fit":
            values[name] = float(theta[_SIZE + j])
    if options.get("w_ti") == "fit" or pop.w_ti != 0.0:
        values["w_id"] = -values["w_it"]
    return pop.centre().replace(**values)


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
    """One user's MAP fit under ``pop`` and the quadratic picture of its log-likelihood.

    On one BLAS thread, in this process or a worker alike: matrix products split over another
    number of threads sum in another order, and the fits would then agree across ``jobs`` only
    to rounding (see :mod:`datasets.studies.parallel`).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        model = fit(ev, population=pop, **options)
        fit_noise = (options["sigma_t"] == "fit", options["sigma_f"] == "fit")
        objective = Objective([ev], options["bins"], model.params.sigma_t, model.params.sigma_f,
                              options.get("prior"), pop, options.get("prior_sd") or {},
                              fit_noise, w_tr=model.params.w_tr,
                              fit_reversion=options.get("w_tr") == "fit",
                              w_ti=model.params.w_ti, fit_advice=options.get("w_ti") == "fit")
        return model, _picture(objective, objective.point(model.params))


def _picture(objective: Objective, u: np.ndarray) -> _Picture:
    """Gradient and curvature at ``u`` (central differences, one batch) of the user's own
    objective without the population: the log-likelihood and any ``prior_sd`` terms."""
    n = u.size
    lo, hi = objective.bounds()
    steps = np.eye(n) * _H_STEP
    points = np.vstack([u, np.clip(u + steps, lo, hi), np.clip(u - steps, lo, hi)])
    value, grad, ll = objective(points)
    if objective.population is not None:
        grad = grad - objective.population.log_density(points, objective.free)[1]
    g = grad
    width = (points[1:n + 1] - points[n + 1:]).diagonal()
    hess = (g[1:n + 1] - g[n + 1:]) / np.where(width > 0, width, 1.0)[:, None]
    hess = np.where(np.isfinite(hess), hess, 0.0)
    hess = 0.5 * (hess + hess.T)
    # Where the log-likelihood is flat or bends upwards, a quadratic would extrapolate its
    # slope without end; the picture says there what is known locally -- nothing -- and keeps
    # curvature and slope in the directions the data inform.
    vals, vecs = np.linalg.eigh(-hess)
    keep = vecs[:, vals > 1e-9 * max(1.0, float(vals.max()))]
    curv = (keep * vals[vals > 1e-9 * max(1.0, float(vals.max()))]) @ keep.T
    slope = np.where(np.isfinite(g[0]), g[0], 0.0)
    return _Picture(u=u.copy(), grad=keep @ (keep.T @ slope), curv=curv, loglik=float(ll[0]))


def _empirical_bayes(pictures: list[_Picture], pop: Population, hyper: Population,
                     step: np.ndarray | None = None):
    """The population that maximises the users' Laplace marginal likelihood under the
    hyperprior, and each user's predicted optimum (posterior mean) under it.

    With a quadratic picture q_j(u) = l_j + g_j.(u - u_j) - (u - u_j)' C_j (u - u_j) / 2 and
    u ~ N(mu, diag(tau^2)), the integral of exp(q_j) over the prior is Gaussian: with
    P = diag(1 / tau^2), A = C_j + P and b = C_j u_j + g_j + P mu,

        log Z_j = l_j - g_j.u_j - u_j' C_j u_j / 2 - mu' P mu / 2 + b' A^-1 b / 2
                  + log|P| / 2 - log|A| / 2,

    whose gradients are the EM quantities: d/dmu = P (m_j - mu) and d/dlog tau_k =
    P_kk ((A^-1)_kk + (m_jk - mu_k)^2) - 1, with m_j = A^-1 b the posterior mean. The
    hyperprior is the default population's: mu_k ~ N(mean_k, sd_k^2) and
    log tau_k ~ N(log sd_k, 1), so a parameter no user's data inform stays where the
    hyperprior puts it. The sum is maximised over (mu, log tau) with L-BFGS-B.

    ``step`` (per coordinate, in (0, 1]) moves (mu, log tau) only that fraction of the way from
    the current population to the maximiser: the pictures are local, and a coordinate whose
    update overshoots would otherwise swing back and forth between rounds.
    """
    from scipy import optimize

    n, size = len(pictures), pictures[0].u.size
    mu0, sd0 = hyper.mean[:size], hyper.sd[:size]
    curv = np.stack([p.curv for p in pictures])                          # (n, S, S)
    u = np.stack([p.u for p in pictures])                                # (n, S)
    g = np.stack([p.grad for p in pictures])
    cu = np.einsum("nij,nj->ni", curv, u)
    lo, hi = natural_bounds(size)

    def posterior(mu, log_tau):
        prec = np.exp(-2.0 * log_tau)
        a = curv + prec[None, :, None] * np.eye(size)[None]
        cov = _inverse(a, prec.min())
        b = cu + g + prec * mu
        m = np.einsum("nij,nj->ni", cov, b)
        return prec, a, cov, b, m

    def objective(x):
        mu, log_tau = x[:size], x[size:]
        prec, a, cov, b, m = posterior(mu, log_tau)
        logdet = np.linalg.slogdet(a)[1]
        value = np.sum(0.5 * np.einsum("ni,ni->n", b, m) - 0.5 * logdet) \
            - 0.5 * n * np.sum(prec * mu**2) + 0.5 * n * np.sum(np.log(prec))
        g_mu = np.sum(prec * (m - mu), axis=0)
        var = np.einsum("nii->ni", cov)
        g_tau = np.sum(prec * (var + (m - mu) ** 2) - 1.0, axis=0)
        # hyperprior
        value -= 0.5 * np.sum(((mu - mu0) / sd0) ** 2 + (log_tau - np.log(sd0)) ** 2)
        g_mu -= (mu - mu0) / sd0**2
        g_tau -= log_tau - np.log(sd0)
        return -value, -np.concatenate([g_mu, g_tau])

    x0 = np.concatenate([pop.mean[:size], np.log(pop.sd[:size])])
    bounds = list(zip(lo, hi)) + [(math.log(1e-6), math.log(1e6))] * size
    res = optimize.minimize(objective, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                            options={"maxiter": 2000, "ftol": 1e-14, "gtol": 1e-9})
    mu, log_tau = res.x[:size], res.x[size:]
    if step is not None:
        mu = x0[:size] + step * (mu - x0[:size])
        log_tau = x0[size:] + step * (log_tau - x0[size:])
    # the pictures are local: a predicted optimum more than three population spreads from
    # where a user was fitted is taken that far only, and the next round refreshes the picture
    reach = 3.0 * np.exp(log_tau)
    means = np.clip(np.clip(posterior(mu, log_tau)[4], u - reach, u + reach), lo, hi)
    mean, sd = pop.mean.copy(), pop.sd.copy()
    mean[:size], sd[:size] = mu, np.exp(log_tau)
    new = Population(mean, sd, pop.window_s, pop.sigma_t, pop.sigma_f, n, "cohort", {},
                     pop.w_tr, pop.w_ti)
    return new, list(means)


def _inverse(a: np.ndarray, floor) -> np.ndarray:
    """Inverse of symmetric matrices (..., n, n) known to have no eigenvalue below ``floor``
    (a curvature plus a prior precision: the precision's smallest entry), by eigendecomposition
    with the eigenvalues kept above it. Curvatures can span fifteen decades (a sharply
    determined weight next to one the data ignore), where rounding in a plain inverse gives
    negative variances."""
    vals, vecs = np.linalg.eigh(0.5 * (a + np.swapaxes(a, -1, -2)))
    vals = np.maximum(vals, np.asarray(floor)[..., None])
    return (vecs / vals[..., None, :]) @ np.swapaxes(vecs, -1, -2)


def _mean_se(pictures: list[_Picture], pop: Population, hyper: Population) -> np.ndarray:
    """Standard error of the population mean per natural coordinate.

    The information the users' marginal likelihood carries about mu is
    sum_j (P - P A_j^-1 P) with P = diag(1 / tau^2) and A_j = C_j + P (in one dimension,
    1 / (tau^2 + 1 / c_j) per user), plus the hyperprior's; correlations between parameters
    within a user are accounted for.
    """
    size = pictures[0].u.size
    prec = np.diag(1.0 / pop.sd[:size] ** 2)
    info = np.diag(1.0 / hyper.sd[:size] ** 2)
    for p in pictures:
        info += prec - prec @ _inverse(p.curv + prec, prec.diagonal().min()) @ prec
    return np.sqrt(np.diag(_inverse(info, 1.0 / hyper.sd[:size].max() ** 2)))


def _mahalanobis(u: np.ndarray, before: np.ndarray, curv: np.ndarray,
                 pop: Population) -> float:
    """Largest distance between a user's optimum and the one before, per coordinate, in units
    of the posterior standard deviation under ``pop``."""
    prec = 1.0 / pop.sd[:u.size] ** 2
    cov = _inverse(curv + np.diag(prec), prec.min())
    return float(np.max(np.abs(u - before) / np.sqrt(np.diag(cov))))


__all__ = ["CohortFit", "NAMES", "fit_cohort"]
