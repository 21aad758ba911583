"""Many users personalised at once: every user's climbs in lockstep, their points evaluated in one
pass of the grouped engine (:mod:`optimo.grouped`).

:func:`optimo.fit` climbs one problem (a user, or a pooled group) from several restarts whose
points it evaluates together. A cohort fit, the users fitted alone, and the archetypes of
:mod:`optimo.archetypes` ask for many independent problems at once, each user with their own
prior. :func:`fit_many` runs all of them as one set of lockstep searches
(:func:`optimo.lockstep.lockstep`): each round, every live search posts a point, and the points of
all users go through :class:`~optimo.grouped.GroupedLikelihood` together, each row over its own
user's evidence. The results are those of fitting the users one after another with the same
starts (a test checks it); only the interpreter's overhead and the engine's per-call costs are
shared.

Restarts of one user abandon a climb another of that user's restarts has already won, as in
:func:`optimo.fit`; restarts never look at other users.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from .evidence import Evidence
from .fitting import (
    Climb,
    Objective,
    _run_searches,
    on_bounds,
    resolve_advice,
    resolve_population,
    resolve_reversion,
)
from .grouped import GroupedLikelihood
from .histogram import HistogramBackend
from .model import OPTIMo
from .params import PERSONAL
from .population import Population, default_population, from_natural, jacobian

log = logging.getLogger(__name__)


class ManyObjective:
    """Log posterior of natural points of many groups (users) at once.

    Parameters
    ----------
    groups : sequence of sequences of Evidence
        Each group's evidence (its log-likelihoods add up).
    bins : int
        Histogram bins.
    template : Objective
        The coordinates: which parameters are free, tied or fixed, and at which values (its own
        evidence and engine are not used).
    priors : sequence
        Each group's prior over the natural coordinates (a :class:`~optimo.Population`, a
        mixture with the same ``log_density``, or None for none).
    prior : Belief, optional
        Prior over t_0 of every sequence.
    """

    def __init__(self, groups: Sequence[Sequence[Evidence]], bins: int, template: Objective,
                 priors: Sequence, prior=None, threads: int = 1) -> None:
        self.groups = [[g] if isinstance(g, Evidence) else list(g) for g in groups]
        if len(priors) != len(self.groups):
            raise ValueError(f"{len(priors)} priors for {len(self.groups)} groups")
        self.template, self.priors, self.prior = template, list(priors), prior
        # users often share one prior object (a cohort's population): evaluate it once per call
        self._distinct: list = []
        self._prior_index: list[int] = []
        ids: dict[int, int] = {}
        for p in self.priors:
            if id(p) not in ids:
                ids[id(p)] = len(self._distinct)
                self._distinct.append(p)
            self._prior_index.append(ids[id(p)])
        self.bins = int(bins)
        seqs = [s for g in self.groups for s in g]
        ids = np.array([n for n, g in enumerate(self.groups) for _ in g], dtype=np.int64)
        terms = ("trust", "i")[:2 if template.advised else 1 if template.reverting else 0]
        self.threads = threads
        self.lik = GroupedLikelihood(seqs, ids, self.bins, prior, terms, threads)
        self.reports = np.array([sum(int(np.count_nonzero(~np.isnan(s.f))) for s in g)
                                 for g in self.groups])
        self._exact = HistogramBackend(bins=self.bins)
        self.size, self.free = template.size, template.free

    def with_bins(self, bins: int) -> ManyObjective:
        return ManyObjective(self.groups, bins, self.template, self.priors, self.prior,
                             self.threads)

    def log_prior(self, us: np.ndarray, gids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each row's log prior and its gradient, one evaluation per distinct prior object."""
        value, grad = np.zeros(len(us)), np.zeros_like(us)
        which = np.array([self._prior_index[g] for g in gids.tolist()])
        for n in np.unique(which).tolist():
            rows = np.flatnonzero(which == n)
            value[rows], grad[rows] = self.template.log_prior(us[rows], self._distinct[n])
        return value, grad

    def ceiling(self, thetas: np.ndarray, gids: np.ndarray) -> np.ndarray:
        """An upper bound on each row's log-likelihood (see :meth:`Objective.ceiling`)."""
        sigma_f = (thetas[:, 11] if self.size > len(PERSONAL)
                   else np.full(len(thetas), self.template.template.sigma_f))
        peak = -np.log(sigma_f * math.sqrt(2 * math.pi)) - np.log(ndtr(1.0 / sigma_f) - 0.5)
        return self.reports[gids] * np.maximum(peak, 0.0)

    def __call__(self, us: np.ndarray, gids: np.ndarray, floor: np.ndarray | None = None):
        """Log posterior (R,), its natural gradient (R, n) and log-likelihood (R,) of points
        ``us`` of groups ``gids``; a point whose log posterior lies below its ``floor`` only
        tells a line search to step back (as in :meth:`Objective.__call__`)."""
        us = np.atleast_2d(np.asarray(us, dtype=float))
        gids = np.asarray(gids, dtype=np.int64)
        floor = np.full(len(us), -math.inf) if floor is None else np.asarray(floor, dtype=float)
        thetas = from_natural(us)
        lp, glp = self.log_prior(us, gids)
        ll, grad = self.ceiling(thetas, gids), np.zeros((len(us), self.size))
        live = np.flatnonzero(lp + ll >= floor)
        ok = np.ones(len(us), dtype=bool)
        estimate = np.full(len(us), -math.inf)
        if live.size:
            rows = self.template._rows(thetas[live])
            ll[live], g, ok[live] = self.lik(rows, gids[live])
            grad[live] = g[:, :self.size]
            estimate[live] = self.lik.estimate
        for n in np.flatnonzero(~ok).tolist():
            if estimate[n] + lp[n] < floor[n]:
                ll[n], grad[n] = estimate[n], 0.0
            else:
                ll[n], grad[n] = self._exact_point(us[n], int(gids[n]))
        if self.template.advised:          # w_id = -w_it, as in Objective
            it, id_ = PERSONAL.index("w_it"), PERSONAL.index("w_id")
            grad[:, it] -= grad[:, id_]
        grad_u = np.where(self.free, grad * jacobian(us), 0.0)
        return ll + lp, grad_u + glp, ll

    def _exact_point(self, u: np.ndarray, g: int) -> tuple[float, np.ndarray]:
        from .em import loglik_gradient

        params = self.template.params(u)
        try:
            return loglik_gradient(self.groups[g], params, self._exact, self.prior,
                                   noise=self.size > len(PERSONAL),
                                   reversion=self.size > len(PERSONAL) + 2,
                                   advice=self.size > len(PERSONAL) + 3)
        except (ValueError, FloatingPointError):   # impossible, or beyond what doubles hold
            return -math.inf, np.zeros(self.size)


def climb_many(objective: ManyObjective, runs: Sequence[Climb], gids: Sequence[int],
               max_iter: int, abandon: bool = False, **tols) -> list[Climb]:
    """Ascend the log posterior from every run at once; run n belongs to group ``gids[n]``.

    As :func:`optimo.fitting.climb`, with a restart's rivals (the leader, the optima already
    reached) taken among the runs of its own group only."""
    gids = np.asarray(gids, dtype=np.int64)
    best = [r.value for r in runs]
    finished: dict[int, Climb] = {}
    members = {g: np.flatnonzero(gids == g).tolist() for g in np.unique(gids).tolist()}
    bounds = objective.template.bounds()

    def evaluate(live, points):
        floors = np.empty(len(live))
        for n, r in enumerate(live):
            reached = [best[m] for m in members[gids[r]] if np.isfinite(best[m])]
            floors[n] = max(reached) - 1000.0 if reached else -math.inf
        value, grad, ll = objective(np.stack(points), gids[live], floor=floors)
        for n, r in enumerate(live):
            best[r] = max(best[r], value[n])
        replies = []
        for n, r in enumerate(live):
            if not abandon or len(members[gids[r]]) == 1:
                replies.append((value[n], grad[n], ll[n], -math.inf, []))
                continue
            rivals = [m for m in members[gids[r]] if m != r]
            leader = max((best[m] for m in rivals), default=-math.inf)
            known = [finished[m].value for m in rivals if m in finished
                     and finished[m].converged]
            known += [best[m] for m in live if m < r and gids[m] == gids[r]]
            replies.append((value[n], grad[n], ll[n], leader, known))
        return replies

    return _run_searches(runs, max_iter, bounds, tols, evaluate, finished)


@dataclass(frozen=True)
class ManyFit:
    """What :func:`fit_many` found: per group the winning model and every climb."""

    models: list
    climbs: list          # per group: the climbs of its first stage
    refined: list         # per group: the climbs at full resolution (empty without a stage)
    seconds: float


def template_objective(seqs: Sequence[Evidence], population, window_s=None, sigma_t=None,
                       sigma_f=None, w_tr=None, w_ti=None, prior_sd=None, bins: int = 300,
                       prior=None) -> tuple[Objective, Population | None, float | None]:
    """The coordinates of a fit with :func:`optimo.fit`'s options (an :class:`Objective` on the
    exact engine, which builds nothing), the resolved population and window."""
    fit_noise = (sigma_t == "fit", sigma_f == "fit")
    pop, window_s, sigma_t, sigma_f = resolve_population(population, window_s, sigma_t, sigma_f)
    fit_reversion, w_tr = resolve_reversion(w_tr, pop)
    fit_advice, w_ti = resolve_advice(w_ti, pop)
    prior_sd = dict(prior_sd or {})
    unknown = set(prior_sd) - set(PERSONAL)
    if unknown or any(not v > 0 for v in prior_sd.values()):
        raise ValueError(f"prior_sd must map parameter names {PERSONAL} to positive numbers; "
                         f"got {prior_sd}")
    objective = Objective(seqs, bins, sigma_t, sigma_f, prior, pop, prior_sd, fit_noise,
                          "exact", w_tr, fit_reversion, w_ti, fit_advice)
    return objective, pop, window_s


def fit_many(train: Sequence[Evidence | Sequence[Evidence]], priors: Sequence | None = None,
             starts: Sequence[Sequence] | None = None, restarts: int = 0, seed=0, *,
             population: Population | str | None = "default", window_s: float | None = None,
             sigma_t=None, sigma_f=None, w_tr=None, w_ti=None, prior_sd=None, prior=None,
             bins: int = 300, coarse_bins: int | None = 60, refine: int = 2,
             max_iter: int = 400, stall: tuple[int, float] | None = None,
             backend=None, threads: int = 1, refine_bins: int | None = None) -> ManyFit:
    """Fit many users at once, each under their own prior (maximum a posteriori).

    Parameters
    ----------
    train : sequence
        Per user an :class:`~optimo.Evidence` or a sequence of them.
    priors : sequence, optional
        Per user the prior over the natural coordinates (a Population, anything with its
        ``log_density``, or None for maximum likelihood); ``population`` for every user when
        omitted.
    starts : sequence of sequences, optional
        Per user, starting points: :class:`~optimo.Params` or natural coordinates.
    restarts : int
        Further starts per user drawn from the default population of the window (or
        ``population``), with user j's generator a child of ``SeedSequence(seed)``, as
        :func:`optimo.fit_cohort` seeds its users.
    population, window_s, sigma_t, sigma_f, w_tr, w_ti, prior_sd, prior, bins, coarse_bins,
    refine, max_iter :
        As in :func:`optimo.fit`; ``population`` sets the window, the fixed noise scales and the
        fixed w_tr and w_ti.
    stall : (int, float), optional
        Stop a climb whose best value rose by less than ``stall[1]`` nats over its last
        ``stall[0]`` evaluations (see :func:`optimo.fitting._ascend`).
    backend : belief backend, optional
        Backend of the returned models (``HistogramBackend(bins)`` by default).
    threads : int
        Threads of the engine (the results do not depend on it).
    refine_bins : int, optional
        The refinement after the coarse stage climbs at this resolution instead of ``bins``
        (the models still predict at ``bins``; see :data:`optimo.fitting.REFINE_BINS`).

    Returns
    -------
    ManyFit
        ``models[j]``: user j's :class:`~optimo.OPTIMo`; its ``summary`` as :func:`optimo.fit`
        writes one (log-likelihood, log prior, restarts, parameters on a bound, seconds of the
        whole batch).
    """
    began = time.perf_counter()
    groups = [[t] if isinstance(t, Evidence) else list(t) for t in train]
    if not groups or any(not g or any(not isinstance(s, Evidence) or len(s) == 0 for s in g)
                         for g in groups):
        raise ValueError("train must hold, per user, a non-empty Evidence or list of them")
    template, pop, window_s = template_objective(groups[0], population, window_s, sigma_t,
                                                 sigma_f, w_tr, w_ti, prior_sd, bins, prior)
    priors = [pop] * len(groups) if priors is None else list(priors)
    if len(priors) != len(groups):
        raise ValueError(f"{len(priors)} priors for {len(groups)} users")
    starts = [[] for _ in groups] if starts is None else [list(s) for s in starts]
    if len(starts) != len(groups):
        raise ValueError(f"{len(starts)} lists of starts for {len(groups)} users")
    lo, hi = template.bounds()
    seeding = pop if pop is not None else default_population(window_s or 3.0,
                                                             template.template.sigma_t,
                                                             template.template.sigma_f)
    seeds = np.random.SeedSequence(seed).spawn(len(groups)) if restarts else [None] * len(groups)
    runs, gids = [], []
    for g, (first, ss) in enumerate(zip(starts, seeds)):
        us = [template.point(s) if not isinstance(s, np.ndarray) else np.asarray(s, float)
              for s in first]
        if restarts:
            us += list(seeding.sample(np.random.default_rng(ss), restarts, template.size))
        if not us:
            raise ValueError(f"user {g} has no starting point (give starts or restarts)")
        for u in us:
            runs.append(Climb(np.clip(u, lo, hi), -math.inf, -math.inf, 0, True))
            gids.append(g)
    gids = first_gids = np.array(gids, dtype=np.int64)
    staged = coarse_bins is not None and coarse_bins < bins
    objective = ManyObjective(groups, coarse_bins if staged else bins, template, priors, prior,
                              threads)
    tols = dict(stall=stall)
    if staged:
        tols.update(ftol=1e-8, gtol=1e-3)
    first = climb_many(objective, runs, gids, max_iter, abandon=True, **tols)
    refined_by_group: list[list[Climb]] = [[] for _ in groups]
    final = first
    if staged:
        chosen, cgids = [], []
        for g in range(len(groups)):
            mine = sorted((first[n] for n in np.flatnonzero(gids == g)), key=lambda r: -r.value)
            picked: list[Climb] = []
            for r in mine:
                if r.abandoned == "duplicate":
                    continue
                if all(abs(r.value - c.value) > 1e-3 for c in picked):
                    picked.append(r)
                if len(picked) == refine:
                    break
            for r in picked or mine[:1]:
                chosen.append(Climb(r.u, -math.inf, -math.inf, r.iterations, False))
                cgids.append(g)
        top = bins if refine_bins is None else min(refine_bins, bins)
        objective = objective.with_bins(top)
        cgids = np.array(cgids, dtype=np.int64)
        final = climb_many(objective, chosen, cgids, max_iter, abandon=True,
                           late=(40, 5.0), stall=stall)
        for r, g in zip(final, cgids):
            refined_by_group[g].append(r)
        gids = cgids
    backend = HistogramBackend(bins=bins) if backend is None else backend
    seconds = time.perf_counter() - began
    models, climbs = [], []
    for g in range(len(groups)):
        mine = [final[n] for n in np.flatnonzero(gids == g)]
        best = max(mine, key=lambda r: r.value)
        params = template.params(best.u)
        own = [first[n] for n in np.flatnonzero(first_gids == g)]
        summary = {
            "method": "ml" + ("+MAP" if np.isfinite(template.prior_sd).any() else ""),
            "population": "none" if priors[g] is None else getattr(priors[g], "source",
                                                                   "mixture"),
            "loglik": float(best.loglik), "log_prior": float(best.value - best.loglik),
            "objective": float(best.value),
            "steps": int(sum(len(s) for s in groups[g])), "sequences": len(groups[g]),
            "restarts": len(own),
            "restart_objectives": [float(r.value) for r in own],
            "iterations": best.iterations, "converged": best.converged,
            "on_bounds": on_bounds(best.u, template.free),
            "engine": "grouped", "bins": bins, "seconds": seconds, "batched_users": len(groups),
        }
        models.append(OPTIMo(params, backend, window_s, summary, priors[g]))
        climbs.append(own)
    return ManyFit(models, climbs, refined_by_group, seconds)


__all__ = ["ManyFit", "ManyObjective", "climb_many", "fit_many", "template_objective"]
