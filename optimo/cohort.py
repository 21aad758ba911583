"""Cohort fits: a population over Θ learned from many users, and every user personalised
under it (§7.2).

:func:`fit_cohort` fits the hierarchical model

    u_j ~ N(mu, diag(tau^2))          (user j's parameters on the natural scale)
    evidence_j ~ OPTIMo(Θ(u_j))

and returns every user's maximum a posteriori Θ under the learned population. Its steps:

1. **The centre.** One Θ for all users (:func:`optimo.fit_pooled`: the MAP under the
   hyperprior, refined by maximum likelihood) is the population's mean mu. Every user is
   fitted from it, so their climbs start near their optima.
2. **The spread.** tau is a multiple of the hyperprior's spread, chosen by forward chaining
   inside the training sessions (``spread="cv"``, the default; :func:`inner_errors`,
   :func:`spread_by_rule`): the centre and every user are fitted again to the first half of
   their sessions under each multiple of :data:`SPREADS`, each user forecasts the reports of
   the rest, and the narrowest multiple within one standard error of the best wins.
3. **The users**, all at once on the grouped engine (:func:`optimo.many.fit_many`), at
   ``coarse_bins``, then polished at :data:`~optimo.fitting.REFINE_BINS`; their models predict at
   ``bins``.

**Why not empirical Bayes alone.** ``spread="eb"`` learns tau (and moves mu) by empirical Bayes:
rounds of the users' fits, a quadratic picture of each user's log-likelihood at their optimum
(the gradient from the exact forward-backward pass, the Hessian by central differences; flat or
upward-bending directions carry nothing), and one EM step of the pictures' closed-form
(Laplace) marginal likelihood under a weak hyperprior (:func:`_em_step`). On short sequences
the marginal likelihood says little about tau: on the VR data (five reports per user) the EM
rounds moved the spreads by a few per cent a round, so the result was the starting spread
(started at a tenth of the hyperprior's, the users forecast the test reports at 0.0627; at
the hyperprior's, 0.0713; the pooled fit 0.0636), and maximising the closed form outright
(:func:`_empirical_bayes`) extrapolated the local pictures to the bounds of the noise scales
and spreads of 1e-6. Forward chaining asks the question that matters -- which spread forecasts
best -- and its answer can be checked.

``CohortFit.alone`` holds every user fitted under the hyperprior alone, with restarts;
``CohortFit.pooled`` the centre. ``jobs`` sets the likelihood engine's threads; the result is
the same for any number.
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

from .beliefs import ImpossibleEvidenceError
from .evidence import Evidence
from .fitting import (
    POLISH_STALL,
    REFINE_BINS,
    fit,
    fit_pooled,
    resolve_advice,
    resolve_population,
    resolve_reversion,
)
from .histogram import HistogramBackend
from .many import ManyObjective, fit_many, template_objective
from .model import OPTIMo
from .params import PERSONAL
from .population import NAMES, Population, from_natural, natural_bounds

log = logging.getLogger(__name__)

_SIZE = len(PERSONAL)
#: Spreads (multiples of the hyperprior's) among which ``spread="cv"`` chooses.
SPREADS = (0.1, 0.25, 0.5, 1.0)
#: The spread (a multiple of the hyperprior's) from which ``spread="eb"`` starts its rounds.
EB_START = 0.25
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


@dataclass(frozen=True, eq=False)
class Setup:
    """A cohort fit's resolved options, shared with :mod:`optimo.archetypes` and
    :mod:`optimo.candidates`: the hyperprior, the base population (the hyperprior with the
    fixed w_tr and w_ti the users share), the options every user's fit takes, the rounds'
    resolution ``work`` and the coordinates (:class:`optimo.fitting.Objective`) at it."""

    hyper: Population
    base: Population
    options: dict
    work: int
    template: object
    window_s: float
    fit_noise: tuple
    fit_reversion: bool
    fit_advice: bool
    fixed: tuple               # sigma_t, sigma_f, w_tr, w_ti as fixed or as starting values

    @classmethod
    def of(cls, seqs, population, window_s, sigma_t, sigma_f, w_tr, w_ti, prior, prior_sd,
           bins, coarse_bins) -> Setup:
        fit_noise = (sigma_t == "fit", sigma_f == "fit")
        hyper, window_s, start_t, start_f = resolve_population(population, window_s, sigma_t,
                                                               sigma_f)
        fit_reversion, start_r = resolve_reversion(w_tr, hyper)
        fit_advice, start_a = resolve_advice(w_ti, hyper)
        options = dict(window_s=window_s, sigma_t="fit" if fit_noise[0] else start_t,
                       sigma_f="fit" if fit_noise[1] else start_f, prior=prior,
                       w_tr="fit" if fit_reversion else start_r,
                       w_ti="fit" if fit_advice else start_a, prior_sd=dict(prior_sd or {}))
        # the users' populations carry a fixed reversion rate and intervention change
        base = hyper
        if (hyper.w_tr, hyper.w_ti) != (start_r, start_a):
            base = dataclasses.replace(hyper, w_tr=start_r, w_ti=start_a)
        work = coarse_bins if coarse_bins is not None and coarse_bins < bins else bins
        template, _, _ = template_objective(seqs[:1], base, **_template_options(options),
                                            bins=work)
        return cls(hyper, base, options, work, template, window_s, fit_noise, fit_reversion,
                   fit_advice, (start_t, start_f, start_r, start_a))


def fit_cohort(train: Mapping, restarts: int = 10, seed: int | None = 0, jobs: int = 1, *,
               population: Population | str = "default", window_s: float | None = None,
               sigma_t: float | str | None = None, sigma_f: float | str | None = None,
               bins: int = 300, coarse_bins: int | None = 60, max_rounds: int = 10,
               tol: float = 0.05,
               pooled: bool = True, prior=None, progress: bool = False,
               w_tr: float | str | None = None, w_ti: float | str | None = None,
               prior_sd: dict[str, float] | None = None, alone: bool = True,
               spread: str | float = "cv", centre: OPTIMo | None = None,
               stall: tuple[int, float] | None = (10, 1e-4)) -> CohortFit:
    """Learn a population from a cohort and personalise every user under it (empirical Bayes).

    Parameters
    ----------
    train : mapping
        User -> training :class:`~optimo.Evidence`.
    restarts : int
        Random restarts of the pooled fit and of each user's fit alone.
    seed : int or None
        Seed of the restarts (the pooled fit's generator is built from it; user j's restarts
        alone use a child of ``SeedSequence(seed)`` spawned in the mapping's order).
    jobs : int
        Threads the likelihood engine spreads users over. The result is the same for every
        value.
    population : Population or "default"
        The hyperprior: the default population for the window, or another population (e.g.
        from an earlier study). The population mean has the hyperprior's distribution, and
        each log spread a unit Gaussian around the hyperprior's.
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
        Histogram bins. The rounds run at ``coarse_bins`` (``bins`` when None); the pooled fit,
        the users alone and the users' final models climb at ``bins``.
    max_rounds : int
        Cap on rounds of personalisation and empirical-Bayes updates.
    tol : float
        The rounds stop when every user's optimum moved by less than ``tol`` posterior standard
        deviations since the round before, and the population mean by less than ``tol``
        population standard deviations.
    pooled : bool
        Keep the pooled fit as ``CohortFit.pooled`` (it is always made: it starts the rounds).
    prior : Belief, optional
        Prior over t_0 of every sequence.
    progress : bool
        Log each round at INFO level (the rounds are batched over users).
    alone : bool
        Also fit every user under the hyperprior alone, with restarts (``CohortFit.alone``).
    spread : "cv", "eb" or float
        How wide the population is around its centre (the pooled fit), as a multiple of the
        hyperprior's spread: ``"cv"`` chooses the multiple among :data:`SPREADS` by how well
        the users fitted under it forecast the reports of their later training sessions from
        the earlier ones (forward chaining, :data:`INNER_FOLD`; never the test sessions);
        ``"eb"`` learns the spread of every parameter by empirical Bayes (module docstring); a
        number fixes it.
    centre : OPTIMo, optional
        The pooled fit of these users with these options (:func:`optimo.fit_pooled`), when
        already made (a comparison shares it between variants).
    stall : (int, float) or None
        Early stopping of the users' climbs (:func:`optimo.fitting._ascend_steps`).

    Returns
    -------
    CohortFit
    """
    check_train(train)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
    if isinstance(max_rounds, bool) or not isinstance(max_rounds, int) or max_rounds < 1:
        raise ValueError(f"max_rounds must be a positive integer, got {max_rounds!r}")
    began = time.perf_counter()
    users = list(train)
    seqs = [train[u] for u in users]
    setup = Setup.of(seqs, population, window_s, sigma_t, sigma_f, w_tr, w_ti, prior,
                     prior_sd, bins, coarse_bins)
    hyper, base, options, work = setup.hyper, setup.base, setup.options, setup.work
    window_s, fit_noise = setup.window_s, setup.fit_noise
    fit_reversion, fit_advice = setup.fit_reversion, setup.fit_advice
    start_t, start_f, start_r, start_a = setup.fixed
    from threadpoolctl import threadpool_limits

    # 1. one Θ for everyone: where the rounds start (on one BLAS thread, as every fit here, so
    # that the result does not depend on jobs)
    with threadpool_limits(limits=1):
        pooled_model = centre if centre is not None else fit_pooled(
            seqs, restarts, seed, population=hyper, bins=bins, coarse_bins=coarse_bins,
            threads=jobs, **options)
    pooled_seconds = time.perf_counter() - began
    template = setup.template
    size = template.size
    free = template.free
    u_pool = template.point(pooled_model.params)
    alone_models = {}
    if alone:
        solo = fit_many(seqs, restarts=restarts, seed=seed, population=hyper, bins=bins,
                        coarse_bins=coarse_bins, threads=jobs, **options)
        alone_models = dict(zip(users, solo.models))
    mean = base.mean.copy()
    mean[:size] = np.where(free, u_pool, base.mean[:size])
    history: list[dict] = []
    pictures: list[_Picture] = []
    rounds = 0
    choice: dict = {}
    tools = dict(seqs=seqs, template=template, base=base, options=options, work=work,
                 stall=stall, jobs=jobs)
    if spread == "eb":
        pop, fits, pictures, history, rounds = _rounds(
            Population(mean, base.sd * EB_START, window_s, base.sigma_t, base.sigma_f,
                       len(users), "cohort", {}, base.w_tr, base.w_ti),
            dataclasses.replace(base, mean=mean), max_rounds, tol, progress, **tools)
        scale = None
    else:
        if spread == "cv":
            scale, choice = _choose_spread(train, users, restarts, seed, hyper, coarse_bins,
                                           bins, pooled=pooled_model, **tools)
        elif (isinstance(spread, (int, float)) and not isinstance(spread, bool)
              and math.isfinite(spread) and spread > 0):
            scale = float(spread)
        else:
            raise ValueError(f"spread must be 'cv', 'eb' or a positive number, got {spread!r}")
        pop = Population(mean, base.sd * scale, window_s, base.sigma_t, base.sigma_f,
                         len(users), "cohort", {}, base.w_tr, base.w_ti)
        fits = fit_many(seqs, priors=[pop] * len(seqs), starts=[[u_pool] for _ in seqs],
                        population=base, bins=work, coarse_bins=None, stall=stall,
                        threads=jobs, **options)
        pictures = _pictures(seqs, [template.point(m.params) for m in fits.models], pop,
                             template, work, prior, jobs)
    centre = from_natural(pop.mean)
    sigma_t = float(centre[10]) if fit_noise[0] else start_t
    sigma_f = float(centre[11]) if fit_noise[1] else start_f
    w_tr = float(centre[12]) if fit_reversion else start_r
    w_ti = float(centre[13]) if fit_advice else start_a
    converged = bool(not history or (history[-1]["users_moved"] < tol
                                      and history[-1]["mean_shift"] < tol))
    pop = Population(pop.mean, pop.sd, window_s, sigma_t, sigma_f, len(users), "cohort", {
        "mean_se": _mean_se(pictures, pop, hyper).tolist(),
        "centre": "pooled", "spread": "eb" if scale is None else scale, "spread_choice": choice,
        "rounds": rounds, "converged": converged,
        "history": history, "w_tr_fitted": fit_reversion, "w_ti_fitted": fit_advice,
    }, w_tr, w_ti)
    # 3. every user's model: one short climb under the learned population at REFINE_BINS (the
    # model predicts at ``bins``)
    final = fit_many(seqs, priors=[pop] * len(seqs),
                     starts=[[template.point(m.params)] for m in fits.models],
                     population=base, bins=max(work, min(REFINE_BINS, bins)), coarse_bins=None,
                     stall=POLISH_STALL if work < bins else stall, threads=jobs,
                     backend=HistogramBackend(bins), **options)
    user_models = dict(zip(users, final.models))
    summary = {
        "users": len(users),
        "steps": {str(u): len(train[u]) for u in users},
        "window_s": window_s, "sigma_t": sigma_t, "sigma_f": sigma_f,
        "noise_fitted": [n for n, f in zip(("sigma_t", "sigma_f"), fit_noise) if f],
        "w_tr": w_tr, "w_tr_fitted": fit_reversion,
        "w_ti": w_ti, "w_ti_fitted": fit_advice, "prior_sd": dict(prior_sd or {}),
        "bins": bins, "round_bins": work, "restarts": restarts, "rounds": rounds,
        "converged": pop.summary["converged"],
        "history": history,
        "hyperprior": hyper.source,
        "centre": "pooled", "spread": "eb" if scale is None else scale,
        "spread_choice": choice,
        "on_bounds": {str(u): m.summary["on_bounds"] for u, m in user_models.items()
                      if m.summary.get("on_bounds")},
        "pooled_seconds": pooled_seconds,
        "seconds": time.perf_counter() - began,
    }
    if scale is None and not summary["converged"]:
        log.warning("the cohort fit stopped after %d rounds without meeting tol=%g", rounds, tol)
    return CohortFit(pop, user_models, pooled_model if pooled else None, summary, alone_models)


def _rounds(pop, hyper, max_rounds, tol, progress, *, seqs, template, base, options, work,
            stall, jobs):
    """Empirical Bayes (``spread="eb"``): rounds of the users' MAP fits under the population,
    their pictures and one EM step, until neither the users nor the population move."""
    size = template.size
    starts = [pop.mean[:size].copy() for _ in seqs]
    history, previous, pictures = [], [], []
    step = np.ones(size)
    last = np.zeros(size)
    rounds, fits = 0, None
    for rounds in range(1, max_rounds + 1):  # noqa: B007 (returned)
        round_began = time.perf_counter()
        fits = fit_many(seqs, priors=[pop] * len(seqs), starts=[[u] for u in starts],
                        population=base, bins=work, coarse_bins=None, stall=stall,
                        threads=jobs, **options)
        optima = [template.point(m.params) for m in fits.models]
        pictures = _pictures(seqs, optima, pop, template, work, options["prior"], jobs)
        moved = (max(_mahalanobis(p.u, q.u, p.curv, pop) for p, q in zip(pictures, previous))
                 if previous else math.inf)
        previous = pictures
        new, predicted = _em_step(pictures, pop, hyper, step)
        moves = (new.mean[:size] - pop.mean[:size]) / pop.sd[:size]
        shift = float(np.max(np.abs(moves)))
        # a coordinate whose mean turned back takes half steps from now on
        step = np.where(moves * last < 0, 0.5 * step, step)
        last = moves
        history.append({"round": rounds, "users_moved": moved, "mean_shift": shift,
                        "loglik": float(sum(p.loglik for p in pictures)),
                        "seconds": time.perf_counter() - round_began})
        log.log(logging.INFO if progress else logging.DEBUG,
                "cohort round %d: users moved up to %.3g posterior sd, population mean "
                "%.3g sd (%.1f s)", rounds, moved, shift, history[-1]["seconds"])
        pop = new
        starts = [np.clip(u, *template.bounds()) for u in predicted]
        if moved < tol and shift < tol:
            break
    return pop, fits, pictures, history, rounds


def _choose_spread(train, users, restarts, seed, hyper, coarse_bins, bins, *, seqs, template,
                   base, options, work, stall, jobs, pooled=None) -> tuple[float, dict]:
    """The spread of :data:`SPREADS` whose users forecast their later training sessions best
    (:func:`inner_errors`, :func:`spread_by_rule`); :data:`EB_START` when fewer than three
    users can be scored."""
    scores = inner_errors(train, users, pooled, template=template, base=base, options=options,
                          work=work, stall=stall, jobs=jobs)
    if scores is None:
        return EB_START, {"fold": "none", "reason": "fewer than 3 users with a later session "
                                                    "to forecast"}
    return spread_by_rule(scores)


def spread_by_rule(scores: dict) -> tuple[float, dict]:
    """The spread by the one-standard-error rule from :func:`inner_errors`' scores: the spread
    with the least total error wins, unless a narrower one is within one standard error of it
    (of the per-user differences). The differences between spreads are small against the noise
    of a few reports per user, and the narrower population is the one that cannot be far worse
    than the pooled fit."""
    errors, reports = scores["errors"], scores["reports"]
    spreads = sorted(k for k in errors if k > 0)
    total = {k: float(v.sum()) for k, v in errors.items()}
    best = min(spreads, key=lambda x: (total[x], x))
    chosen = best
    for scale in spreads:            # narrowest first
        diff = errors[scale] - errors[best]
        se = float(np.std(diff, ddof=1) * math.sqrt(diff.size)) if diff.size > 1 else 0.0
        if total[scale] <= total[best] + se:
            chosen = scale
            break
    return chosen, {"fold": INNER_FOLD, "users": len(errors[0.0]),
                    "reports": reports,
                    "rmse": {str(k): math.sqrt(v / reports) if math.isfinite(v) else None
                             for k, v in total.items()},
                    "best": best, "chosen": chosen, "rule": "one standard error"}


#: How the inner fold splits a user's training sessions: "half" fits the first ceil(S / 2) and
#: forecasts the rest (as the comparison fits its first sessions and forecasts the rest);
#: "last" fits all but the last and forecasts that one.
INNER_FOLD = "half"


def inner_split(train: Mapping, users, fold: str | None = None) -> tuple[list, list, list]:
    """The inner fold of forward chaining (:data:`INNER_FOLD`): each user's earlier sessions
    (``inner``), the later ones (``held``, None for a user with one session) and the users
    that can be scored (a later session with a report)."""
    fold = INNER_FOLD if fold is None else fold
    if fold not in ("half", "last"):
        raise ValueError(f"fold must be 'half' or 'last', got {fold!r}")
    inner, held = [], []
    for u in users:
        ev = train[u]
        n = len(ev.session_ids)
        if n >= 2:
            cut = n - 1 if fold == "last" else (n + 1) // 2
            inner.append(ev.sessions(0, cut))
            held.append(ev.sessions(cut))
        else:
            inner.append(ev)
            held.append(None)
    scored = [n for n, h in enumerate(held) if h is not None and np.isfinite(h.f).any()]
    return inner, held, scored


def inner_errors(train, users, pooled, *, template, base, options, work, stall, jobs,
                 spreads=SPREADS) -> dict | None:
    """Per-user squared errors of the forecasts of each user's later training sessions, by the
    pooled fit (key 0.0) and by users fitted under populations of each spread (keys
    ``spreads``), everything fitted to the sessions before (:func:`inner_split`).

    The inner pooled fit climbs (maximum likelihood, at the rounds' resolution) from
    ``pooled``, the fit to every training session: its hill is found with the held-out
    session in view, but it climbs to the inner sessions' own optimum. None when fewer than
    three users can be scored."""
    inner, held, scored = inner_split(train, users)
    if len(scored) < 3:
        return None
    fixed = {n: getattr(pooled.params, n) for n in _EXTRA if options.get(n) != "fit"}
    inner_pooled = fit(inner, restarts=0, population=None, init=[pooled.params], bins=work,
                       coarse_bins=None, threads=jobs, stall=stall, **{**options, **fixed})
    u_pool = template.point(inner_pooled.params)
    mean = base.mean.copy()
    mean[:template.size] = np.where(template.free, u_pool, base.mean[:template.size])
    errors = {0.0: _forecast_errors([inner_pooled] * len(inner), inner, held, scored)}
    pops = [Population(mean, base.sd * scale, base.window_s, base.sigma_t, base.sigma_f,
                       len(users), "cohort", {}, base.w_tr, base.w_ti) for scale in spreads]
    # every spread's users in one batch
    fits = fit_many(inner * len(pops), priors=[p for p in pops for _ in inner],
                    starts=[[u_pool]] * (len(inner) * len(pops)), population=base, bins=work,
                    coarse_bins=None, stall=stall, threads=jobs, **options)
    for n, scale in enumerate(spreads):
        models = fits.models[n * len(inner):(n + 1) * len(inner)]
        errors[scale] = _forecast_errors(models, inner, held, scored)
    reports = sum(int(np.count_nonzero(np.isfinite(held[n].f))) for n in scored)
    return {"errors": errors, "reports": reports, "inner_pooled": inner_pooled,
            "inner": inner, "held": held, "scored": scored}


def _forecast_errors(models, inner, held, scored) -> np.ndarray:
    """Per scored user, the summed squared error of the predictive mean of their held-out
    reports, forecast from their filtered belief at the end of their inner sessions (inf
    where the model calls the evidence impossible)."""
    out = np.empty(len(scored))
    for n, u in enumerate(scored):
        model, ev = models[u], held[u]
        try:
            last = model.filter(inner[u]).last
            pred = model.predict(ev, "f", prior=last)
        except ImpossibleEvidenceError:
            out[n] = math.inf
            continue
        seen = np.isfinite(ev.f)
        mean = pred.probs[seen] @ pred.outcomes
        out[n] = float(np.sum((mean - ev.f[seen]) ** 2))
    return out


def _template_options(options: dict) -> dict:
    return {k: options[k] for k in ("window_s", "sigma_t", "sigma_f", "w_tr", "w_ti",
                                    "prior_sd", "prior")}


def _pictures(seqs, optima, pop: Population, template, bins: int, prior,
              threads: int) -> list[_Picture]:
    """Every user's picture (:class:`_Picture`) at their optimum: the gradient and curvature,
    by central differences of the exact gradient in one batched evaluation, of the user's own
    objective without the population (the log-likelihood and any ``prior_sd`` terms)."""
    n = optima[0].size
    lo, hi = template.bounds()
    steps = np.eye(n) * _H_STEP
    points, gids = [], []
    for g, u in enumerate(optima):
        points.append(np.vstack([u, np.clip(u + steps, lo, hi), np.clip(u - steps, lo, hi)]))
        gids.append(np.full(2 * n + 1, g))
    points, gids = np.vstack(points), np.concatenate(gids)
    objective = ManyObjective(seqs, bins, template, [pop] * len(seqs), prior, threads)
    _, grad, ll = objective(points, gids)
    grad = grad - pop.log_density(points, template.free)[1]
    out = []
    for g, u in enumerate(optima):
        rows = slice(g * (2 * n + 1), (g + 1) * (2 * n + 1))
        out.append(_curvature(u, points[rows], grad[rows], float(ll[rows][0])))
    return out


def _picture(objective, u: np.ndarray) -> _Picture:
    """One user's picture at ``u`` from an :class:`optimo.fitting.Objective` (its own
    objective without its population: the log-likelihood and any ``prior_sd`` terms)."""
    n = u.size
    lo, hi = objective.bounds()
    steps = np.eye(n) * _H_STEP
    points = np.vstack([u, np.clip(u + steps, lo, hi), np.clip(u - steps, lo, hi)])
    _, grad, ll = objective(points)
    if objective.population is not None:
        grad = grad - objective.population.log_density(points, objective.free)[1]
    return _curvature(u, points, grad, float(ll[0]))


def _curvature(u: np.ndarray, points: np.ndarray, grad: np.ndarray, loglik: float) -> _Picture:
    """A picture from the gradients at u and at u +- one step along each coordinate."""
    n = u.size
    width = (points[1:n + 1] - points[n + 1:]).diagonal()
    hess = (grad[1:n + 1] - grad[n + 1:]) / np.where(width > 0, width, 1.0)[:, None]
    hess = np.where(np.isfinite(hess), hess, 0.0)
    hess = 0.5 * (hess + hess.T)
    # Where the log-likelihood is flat or bends upwards, a quadratic would extrapolate its
    # slope without end; the picture says there what is known locally -- nothing -- and keeps
    # curvature and slope in the directions the data inform.
    vals, vecs = np.linalg.eigh(-hess)
    keep = vals > 1e-9 * max(1.0, float(vals.max()))
    basis = vecs[:, keep]
    curv = (basis * vals[keep]) @ basis.T
    slope = np.where(np.isfinite(grad[0]), grad[0], 0.0)
    return _Picture(u=u.copy(), grad=basis @ (basis.T @ slope), curv=curv, loglik=loglik)


def _stacked(pictures: list[_Picture]) -> tuple[np.ndarray, ...]:
    """The pictures as arrays: curvatures C_j (n, S, S), optima u_j and gradients g_j (n, S),
    and C_j u_j."""
    curv = np.stack([p.curv for p in pictures])
    u = np.stack([p.u for p in pictures])
    return curv, u, np.stack([p.grad for p in pictures]), np.einsum("nij,nj->ni", curv, u)


def check_train(train) -> None:
    """A cohort's training data: a non-empty mapping of user -> non-empty Evidence."""
    if not isinstance(train, Mapping) or not train:
        raise ValueError("train must be a non-empty mapping of user -> Evidence")
    bad = [u for u, ev in train.items() if not isinstance(ev, Evidence) or len(ev) == 0]
    if bad:
        raise ValueError(f"train must map users to non-empty Evidence; not so for {bad[:5]}")


def _empirical_bayes(pictures: list[_Picture], pop: Population, hyper: Population,
                     step: np.ndarray | None = None):
    """The population that maximises the users' Laplace marginal likelihood under the
    hyperprior outright, and each user's predicted optimum (posterior mean) under it: the
    fixed point of :func:`_em_step`, which the rounds take one step at a time (see there why).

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
    curv, u, g, cu = _stacked(pictures)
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


#: The range of a population's spreads, on the log scale.
LOG_TAU = (math.log(1e-6), math.log(1e6))


def log_spread(n, spread, log_sd0, start=None, bounds=LOG_TAU) -> np.ndarray:
    """The log tau maximising -n log tau - spread / (2 tau^2) - (log tau - log_sd0)^2 / 2 in
    ``bounds``, per coordinate (the M step of a spread: n users' weight, their summed squared
    deviations plus posterior variances, a log-normal hyperprior of unit width).

    At the maximum, x = log tau solves spread e^(-2x) = n + x - log_sd0. Newton's method runs on
    the logarithm of that equation, log spread - 2x - log(n + x - log_sd0) = 0, which is nearly
    linear in x (on the equation itself, a step from the right of the root jumps far to the left
    where e^(-2x) overflows -- a 1000-user cohort's did -- and climbs back half a unit a step),
    inside a bracket kept from the sign of the derivative, bisecting where a step would leave it.
    """
    spread = np.maximum(np.asarray(spread, dtype=float), 1e-300)
    shape = spread.shape
    n = np.broadcast_to(np.asarray(n, dtype=float), shape)
    c = np.broadcast_to(np.asarray(log_sd0, dtype=float), shape)
    lo, hi = np.full(shape, bounds[0]), np.full(shape, bounds[1])

    def rising(x):          # the objective's derivative is positive: the root lies right of x
        return spread * np.exp(-2.0 * x) > n + x - c

    below, above = ~rising(lo), rising(hi)          # the root is outside the bounds
    if start is None:
        start = 0.5 * np.log(spread / np.maximum(n, 1.0))
    x = np.clip(np.broadcast_to(start, shape), lo, hi).astype(float)
    log_s = np.log(spread)
    for _ in range(100):
        up = rising(x)
        lo, hi = np.where(up, x, lo), np.where(up, hi, x)
        z = n + x - c
        safe = np.where(z > 0, z, 1.0)
        step = x - (log_s - 2.0 * x - np.log(safe)) / (-2.0 - 1.0 / safe)
        step = np.where((z > 0) & (step >= lo) & (step <= hi), step, 0.5 * (lo + hi))
        moved = np.max(np.abs(step - x), initial=0.0)
        x = step
        if moved <= 1e-12 * (1.0 + np.max(np.abs(x), initial=0.0)):
            break
    return np.where(below, bounds[0], np.where(above, bounds[1], x))


def _em_step(pictures: list[_Picture], pop: Population, hyper: Population,
             step: np.ndarray | None = None):
    """One EM step of the users' Laplace marginal likelihood of the population (mu, tau) under
    the hyperprior, and each user's predicted optimum (posterior mean) under the new population.

    With a quadratic picture q_j(u) = l_j + g_j.(u - u_j) - (u - u_j)' C_j (u - u_j) / 2 and
    u ~ N(mu, diag(tau^2)), user j's posterior is Gaussian with precision A_j = C_j + P
    (P = diag(1 / tau^2)) and mean m_j = A_j^-1 (C_j u_j + g_j + P mu). The E step takes them
    under the current population; the M step sets

        mu_k = (sum_j m_jk / tau_k^2 + mean0_k / sd0_k^2) / (n / tau_k^2 + 1 / sd0_k^2)

    and maximises -n log tau_k - S_k / (2 tau_k^2) - (log tau_k - log sd0_k)^2 / 2 over
    log tau_k, with S_k = sum_j (m_jk - mu_k)^2 + (A_j^-1)_kk (a concave function: Newton's
    method), alternating the two to convergence; the hyperprior is the default population's,
    mu_k ~ N(mean0_k, sd0_k^2) and log tau_k ~ N(log sd0_k, 1), so a parameter no user's data
    inform stays where the hyperprior puts it.

    Each step raises the marginal likelihood of the pictures, and the steps converge to its
    maximum (the tests check both). One step per round, with the pictures drawn again at the
    users' new optima in between, keeps the update where the pictures hold: maximising the
    closed form of the marginal outright extrapolates the local pictures far beyond the users'
    optima, and on short sequences (five reports per user) it sent the population to the
    bounds of the noise scales and to spreads of 1e-6.

    ``step`` (per coordinate, in (0, 1]) moves (mu, log tau) only that fraction of the way from
    the current population: a coordinate whose update turned back between rounds is damped.
    """
    n, size = len(pictures), pictures[0].u.size
    mu0, sd0 = hyper.mean[:size], hyper.sd[:size]
    curv, u, g, cu = _stacked(pictures)
    lo, hi = natural_bounds(size)

    def posterior(mu, tau):
        prec = 1.0 / tau**2
        a = curv + prec[None, :, None] * np.eye(size)[None]
        cov = _inverse(a, prec.min())
        m = np.einsum("nij,nj->ni", cov, cu + g + prec * mu)
        return m, cov

    mu_old, tau_old = pop.mean[:size].copy(), pop.sd[:size].copy()
    m, cov = posterior(mu_old, tau_old)
    m = np.clip(m, lo, hi)
    var = np.einsum("nii->ni", cov)
    mu, tau = mu_old.copy(), tau_old.copy()
    for _ in range(50):
        prec = 1.0 / tau**2
        mu_new = np.clip((prec * m.sum(axis=0) + mu0 / sd0**2) / (n * prec + 1.0 / sd0**2),
                         lo, hi)
        spread = np.sum((m - mu_new) ** 2 + var, axis=0)
        tau_new = np.exp(log_spread(n, spread, np.log(sd0), np.log(tau)))
        done = np.all(np.abs(mu_new - mu) <= 1e-12 * (1 + np.abs(mu))) and np.all(
            np.abs(tau_new - tau) <= 1e-12 * tau)
        mu, tau = mu_new, tau_new
        if done:
            break
    log_tau = np.log(tau)
    if step is not None:
        mu = mu_old + step * (mu - mu_old)
        log_tau = np.log(tau_old) + step * (log_tau - np.log(tau_old))
    tau = np.exp(log_tau)
    # the pictures are local: a predicted optimum more than three population spreads from
    # where a user was fitted is taken that far only, and the next round refreshes the picture
    reach = 3.0 * tau
    means = np.clip(np.clip(posterior(mu, tau)[0], u - reach, u + reach), lo, hi)
    mean, sd = pop.mean.copy(), pop.sd.copy()
    mean[:size], sd[:size] = mu, tau
    new = Population(mean, sd, pop.window_s, pop.sigma_t, pop.sigma_f, n, "cohort", {},
                     pop.w_tr, pop.w_ti)
    return new, list(means)


def _laplace_marginal(pictures: list[_Picture], pop: Population, hyper: Population) -> float:
    """The users' Laplace marginal log-likelihood of ``pop`` plus the hyperprior's log density,
    up to a constant: what :func:`_em_step` climbs and :func:`_empirical_bayes` maximises."""
    size = pictures[0].u.size
    mu, tau = pop.mean[:size], pop.sd[:size]
    prec = 1.0 / tau**2
    total = 0.0
    for p in pictures:
        a = p.curv + np.diag(prec)
        b = p.curv @ p.u + p.grad + prec * mu
        m = _inverse(a, prec.min()) @ b
        total += (p.loglik - p.grad @ p.u - 0.5 * p.u @ p.curv @ p.u - 0.5 * mu @ (prec * mu)
                  + 0.5 * b @ m + 0.5 * np.sum(np.log(prec)) - 0.5 * np.linalg.slogdet(a)[1])
    mu0, sd0 = hyper.mean[:size], hyper.sd[:size]
    return total - 0.5 * np.sum(((mu - mu0) / sd0) ** 2 + (np.log(tau) - np.log(sd0)) ** 2)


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
