"""Personalising OPTIMo: Θ for one user (or one pooled group) under a population (§5.2.3-5.2.4).

:func:`fit` maximises the log posterior

    log P(evidence | Θ) + log N(u(Θ); population mean, population sd)

over the natural coordinates u of :mod:`optimo.population` (``population=None`` drops the second
term: plain maximum likelihood). A user fitted alone is fitted against
:func:`~optimo.population.default_population`, a weakly-informative population built from scale
arguments; a user of a cohort against the population :func:`optimo.fit_cohort` learned.

**Why not maximum likelihood.** With about a hundred windows and five trust reports, the critique
and intervention factors depend on the trust *change* only relative to their own offsets and
slopes, so a steeper drift that makes the latent path nearly deterministic given the performance
scores higher on the training sessions and far worse on held-out ones (see the issue tracker's
generalisation study and the tests). The population keeps the drift where supervisors' drifts lie.

**How.** The restarts start from draws of the population and climb side by side: their L-BFGS-B
searches run in lockstep (:mod:`optimo.lockstep`) and each round's points are evaluated together
by :class:`optimo.batched.BatchedLikelihood`, which gives the exact histogram likelihood and
gradient for many parameter vectors in one pass (and refuses, for the exact backend to answer, any
it cannot certify). Every restart first climbs on a coarse histogram; the best distinct results
climb again on the full one. The thesis's hard EM remains available (``method="hard"``, in
:mod:`optimo.em`).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from .batched import BatchedLikelihood
from .em import _em, loglik_gradient
from .evidence import Evidence
from .histogram import HistogramBackend
from .lockstep import lockstep, lockstep_steps
from .model import OPTIMo
from .params import BOUNDS, PERSONAL, Params
from .population import (
    NAMES,
    Population,
    default_population,
    from_natural,
    jacobian,
    natural_bounds,
    to_natural,
)

log = logging.getLogger(__name__)

#: Early stopping of the climb that polishes a fit at full resolution after ``refine_bins``:
#: it stops once five iterations have added less than 0.001 nats.
POLISH_STALL = (5, 1e-3)
#: Whether climbs stop when they stall (``stall=`` of :func:`fit` and the fits built on it).
#: False runs every climb to the optimiser's own convergence: what the tests compare against.
EARLY_STOPPING = True
#: The resolution at which many users' fits are polished (:func:`optimo.fit_cohort`,
#: :func:`optimo.fit_archetypes`): their models then predict at full resolution. On the VR data
#: ("adv" family, 100 users) the users' test rmse_f was the same to five decimals (0.06321)
#: whether they were polished at 100 or 300 bins or not at all after 60, and the polish at
#: 300 bins took 6.5 s against 0.9 s at 100.
REFINE_BINS = 100


@dataclass(frozen=True)
class Climb:
    """One restart's ascent: its best point and how it got there."""

    u: np.ndarray           # natural coordinates of the best point
    value: float            # log posterior there (log-likelihood + log prior)
    loglik: float           # log-likelihood there
    iterations: int
    converged: bool
    history: tuple[float, ...] = ()
    #: "" for a climb that ended by itself, else why it was stopped ("trailing", "duplicate")
    abandoned: str = ""


class Objective:
    """The log posterior of natural points, for a batch of points at once.

    Parameters
    ----------
    seqs : sequence of Evidence
        The evidence (log-likelihoods add up over the sequences).
    bins : int
        Histogram bins of the likelihood.
    sigma_t, sigma_f : float
        The noise scales: fixed, or the starting values of those in ``fit_noise``.
    prior : Belief, optional
        Prior over t_0 of every sequence.
    population : Population or None
        The Gaussian over the natural coordinates (None: no prior, maximum likelihood).
    prior_sd : dict
        Extra zero-mean Gaussian penalties on named parameters on their own scale.
    fit_noise : (bool, bool)
        Whether sigma_t and sigma_f are estimated with Θ. Points then have the 12 coordinates
        of Θ and the noise scales (a fixed scale is pinned by its bounds), else the ten of Θ.
    engine : {"auto", "banded", "grouped", "dense", "exact"}
        The likelihood engine: :class:`~optimo.batched.BatchedLikelihood` (banded, fixed noise
        scales, eq 5.1 without reversion; fastest on long sequences),
        :class:`~optimo.grouped.GroupedLikelihood` (compiled, every model of the package, its
        points spread over ``threads``), :class:`~optimo.dense.DenseLikelihood` (full grid in
        numpy and BLAS, batched over sequences) or ``"exact"``, one forward-backward pass of
        :class:`~optimo.HistogramBackend` per point (:func:`optimo.em.loglik_gradient`; one
        point at a time). ``"auto"`` takes the banded engine for the thesis's transition at
        fixed noise scales on few or long sequences, and the grouped engine otherwise: when a
        noise scale, reversion rate or intervention change is fitted (or a fixed rate or
        change is not 0), or the evidence is many short sequences (at least 8, of 20 steps or
        fewer on average). (The dense and exact engines stay as references; on one VR user's
        five trials with reversion and the intervention change, a point took 0.27 ms on the
        grouped engine against 2.8 ms on the dense one at 60 bins, 7.7 ms against 24 ms at
        300; ``benchmarks/optimo_grouped_bench.py``.)
    threads : int
        Threads of the grouped engine (the results do not depend on it).
    w_tr : float
        The reversion rate (:class:`optimo.cpds.RevertingPropagation`): fixed, or the starting
        value if ``fit_reversion``.
    fit_reversion : bool
        Whether w_tr is estimated with Θ. Points then have the first 13 coordinates of
        :data:`~optimo.population.NAMES` (fixed noise scales pinned by their bounds).
    w_ti, fit_advice : float, bool
        The intervention's trust change (:mod:`optimo.advice`), fixed or the starting value,
        and whether it is estimated with Θ (points then have all 14 coordinates). With
        ``w_ti`` fitted or not 0, ``w_id`` is tied to ``-w_it`` (the intervention likelihood
        on t_{k-1}; its coordinate is pinned and the gradient in w_it takes both terms); the
        engines are chosen as for reversion (the banded one has neither).

    The banded engine relies on the transition's bin mass depending on the bin difference
    alone, which mean reversion breaks; a reverting objective therefore runs on the dense
    engine, which builds the reverting transition over the whole grid, or on the exact backend,
    which tabulates it over (source, destination) pairs on its windows.
    """

    def __init__(self, seqs: Sequence[Evidence], bins: int, sigma_t: float, sigma_f: float,
                 prior, population: Population | None, prior_sd: dict[str, float],
                 fit_noise: tuple[bool, bool] = (False, False), engine: str = "auto",
                 w_tr: float = 0.0, fit_reversion: bool = False, w_ti: float = 0.0,
                 fit_advice: bool = False, threads: int = 1):
        self.seqs, self.prior = list(seqs), prior
        self._reports = int(sum(np.count_nonzero(~np.isnan(x.f)) for x in self.seqs))
        self.template = Params(sigma_t=sigma_t, sigma_f=sigma_f, w_tr=w_tr, w_ti=w_ti)
        self.population = population
        self.prior_sd = np.array([prior_sd.get(n, np.inf) for n in PERSONAL])
        self.fit_noise = (bool(fit_noise[0]), bool(fit_noise[1]))
        self.fit_reversion = bool(fit_reversion)
        self.fit_advice = bool(fit_advice)
        self.size = (len(NAMES) if self.fit_advice else len(PERSONAL) + 3 if self.fit_reversion
                     else len(PERSONAL) + 2 if any(self.fit_noise) else len(PERSONAL))
        self.free = np.array([True] * len(PERSONAL) + list(self.fit_noise)
                             + [self.fit_reversion, self.fit_advice])[:self.size]
        #: whether the intervention enters the transition (w_ti fitted or not 0): w_id = -w_it
        self.advised = self.fit_advice or self.template.w_ti != 0.0
        if self.advised:
            self.free[PERSONAL.index("w_id")] = False
        #: whether the likelihood has the reverting transition (w_tr fitted or not 0)
        self.reverting = self.fit_reversion or self.template.w_tr != 0.0
        if engine not in ("auto", "banded", "grouped", "dense", "exact"):
            raise ValueError(f"engine must be 'auto', 'banded', 'grouped', 'dense' or 'exact', "
                             f"got {engine!r}")
        self.threads = threads
        if self.advised and engine == "banded":
            raise ValueError("the banded engine has no intervention in the transition (w_ti); "
                             "use 'dense' or 'exact'")
        if self.advised and any(np.isnan(x.i).any() for x in self.seqs):
            raise ValueError("a fit with w_ti needs every intervention observed; the "
                             "evidence has gaps in i")
        if engine == "auto":
            short = len(self.seqs) >= 8 and np.mean([len(x) for x in self.seqs]) <= 20
            wide = self.reverting or self.advised or any(self.fit_noise)
            engine = "grouped" if wide or short else "banded"
        if engine == "banded" and any(self.fit_noise):
            raise ValueError("the banded engine keeps the noise scales fixed; use 'dense'")
        if engine == "banded" and self.reverting:
            raise ValueError("the banded engine has no mean reversion (w_tr); use 'dense'")
        self.engine = engine
        self._build(bins)

    def _build(self, bins: int) -> None:
        self.bins = int(bins)
        if self.engine == "dense":
            from .dense import DenseLikelihood

            self._lik = DenseLikelihood(self.seqs, self.bins, self.prior, advice=self.advised)
        elif self.engine == "grouped":
            from .grouped import GroupedLikelihood

            terms = ("trust", "i")[:2 if self.advised else 1 if self.reverting else 0]
            self._lik = GroupedLikelihood(self.seqs, np.zeros(len(self.seqs), dtype=np.int64),
                                          self.bins, self.prior, terms, self.threads)
        elif self.engine == "exact":
            self._lik = None
        else:
            self._lik = BatchedLikelihood(self.seqs, self.bins, self.template.sigma_t,
                                          self.template.sigma_f, self.prior)
        self._exact = HistogramBackend(bins=self.bins)

    def with_bins(self, bins: int) -> Objective:
        """The same objective on another histogram."""
        out = object.__new__(Objective)
        out.__dict__.update(self.__dict__)
        out._build(bins)
        return out

    def point(self, params: Params) -> np.ndarray:
        """The natural coordinates of ``params`` (its noise scales and reversion rate included
        if the points have them)."""
        theta = np.concatenate([params.vector(), [params.sigma_t, params.sigma_f, params.w_tr,
                                                  params.w_ti]])
        return to_natural(theta[:self.size])

    def params(self, u: np.ndarray) -> Params:
        """The parameters at natural point ``u``; those the objective keeps fixed are the
        template's exactly (not their round trip through the natural scale)."""
        theta = from_natural(u)
        extra = {name: float(theta[len(PERSONAL) + j])
                 for j, name in enumerate(("sigma_t", "sigma_f", "w_tr", "w_ti"))
                 if self.size > len(PERSONAL) + j and self.free[len(PERSONAL) + j]}
        values = dict(zip(PERSONAL, theta[:len(PERSONAL)].tolist()))
        if self.advised:
            values["w_id"] = -values["w_it"]
        return self.template.replace(**values, **extra)

    def _rows(self, thetas: np.ndarray) -> np.ndarray:
        """The dense engine's parameter rows of points' parameters (R, size): Θ and the noise
        scales, and the reversion rate where the likelihood has it."""
        fixed = [self.template.sigma_t, self.template.sigma_f, self.template.w_tr,
                 self.template.w_ti]
        width = len(PERSONAL) + (4 if self.advised else 3 if self.reverting else 2)
        rows = np.hstack([thetas, np.tile(fixed[thetas.shape[1] - len(PERSONAL):],
                                          (len(thetas), 1))])[:, :width]
        if self.advised:     # the intervention likelihood on t_(k-1): w_id = -w_it, as params()
            rows[:, PERSONAL.index("w_id")] = -rows[:, PERSONAL.index("w_it")]
        return rows

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Natural bounds of the points; a fixed noise scale is pinned to its value."""
        lo, hi = natural_bounds(self.size)
        fixed = self.point(self.template)
        return np.where(self.free, lo, fixed), np.where(self.free, hi, fixed)

    def log_prior(self, u: np.ndarray, population=...) -> tuple[np.ndarray, np.ndarray]:
        """Log prior density (R,) and its natural gradient (R, n) of natural points (R, n),
        under the objective's population or the one given (anything with ``log_density``: a
        :class:`~optimo.Population` or a mixture of them), plus the ``prior_sd`` terms."""
        u = np.atleast_2d(u)
        population = self.population if population is ... else population
        if population is None:
            value, grad = np.zeros(len(u)), np.zeros_like(u)
        else:
            value, grad = population.log_density(u, self.free)
        if np.isfinite(self.prior_sd).any():
            theta = from_natural(u)[:, :len(PERSONAL)]
            pen = np.zeros_like(u)
            pen[:, :len(PERSONAL)] = theta / self.prior_sd**2 * jacobian(u)[:, :len(PERSONAL)]
            value = value - 0.5 * np.sum((theta / self.prior_sd) ** 2, axis=1)
            grad = grad - pen
        return value, grad

    def __call__(self, us: np.ndarray,
                 floor: float = -math.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Log posterior (R,), its natural gradient (R, n) and the log-likelihood (R,).

        A point the engine refuses is recomputed by the exact backend. If its log posterior
        lies below ``floor`` (the climbs pass 1000 nats below the best value any of them has
        reached) it only tells a line search to step back: it gets its value, from the dense
        engine's own estimate or the exact filter, with a zero gradient, and the exact
        gradient (a smoothing pass, slow at such points) is not computed.
        """
        us = np.atleast_2d(np.asarray(us, dtype=float))
        thetas = from_natural(us)
        lp, glp = self.log_prior(us)
        # a point whose prior alone puts it below the floor, whatever the data, is not computed:
        # it gets the likelihood's upper bound, and the prior's gradient leads the search back
        ll, grad = self.ceiling(thetas), np.zeros((len(us), self.size))
        ok = np.ones(len(us), dtype=bool)
        estimate = np.full(len(us), -math.inf)
        live = np.flatnonzero(lp + ll >= floor)
        if live.size and self.engine in ("dense", "grouped"):
            rows = self._rows(thetas)[live]
            if self.engine == "dense":
                ll[live], g, ok[live] = self._lik(rows)
            else:
                ll[live], g, ok[live] = self._lik(rows, np.zeros(len(rows), dtype=np.int64))
            grad[live] = g[:, :self.size]
            estimate[live] = self._lik.estimate
        elif live.size and self.engine == "exact":
            for n in live.tolist():
                ll[n], grad[n] = self._exact_point(us[n])
        elif live.size:
            ll[live], grad[live], ok[live] = self._lik(thetas[live])
        for n in np.flatnonzero(~ok).tolist():
            if estimate[n] + lp[n] < floor:
                ll[n], grad[n] = estimate[n], 0.0
            else:
                ll[n], grad[n] = self._exact_point(us[n], floor - lp[n])
        if self.advised:     # w_id = -w_it: the likelihood moves with w_it through both
            it, id_ = PERSONAL.index("w_it"), PERSONAL.index("w_id")
            grad[:, it] -= grad[:, id_]
        grad_u = np.where(self.free, grad * jacobian(us), 0.0)
        return ll + lp, grad_u + glp, ll

    def ceiling(self, thetas: np.ndarray) -> np.ndarray:
        """An upper bound (R,) on the log-likelihood of each parameter row (R, n).

        Every factor of eqs 5.1-5.3 is a probability (at most 1); the feedback density of
        eq 5.4 is at most 1 / (sigma_f sqrt(2 pi) (Phi(1 / sigma_f) - 1/2)), its truncation
        to [0, 1] keeping at least that mass.
        """
        sigma_f = (thetas[:, 11] if self.size > len(PERSONAL)
                   else np.full(len(thetas), self.template.sigma_f))
        peak = -np.log(sigma_f * math.sqrt(2 * math.pi)) - np.log(ndtr(1.0 / sigma_f) - 0.5)
        return self._reports * np.maximum(peak, 0.0)

    def _exact_point(self, u: np.ndarray,
                     floor: float = -math.inf) -> tuple[float, np.ndarray]:
        """The exact backend's log-likelihood and gradient (noise scales included if fitted);
        only the log-likelihood, with a zero gradient, where it lies below ``floor``."""
        params = self.params(u)
        try:
            if floor > -math.inf:
                model = OPTIMo(params, self._exact)
                ll = sum(model.filter(s, prior=self.prior).loglik for s in self.seqs)
                if ll < floor:
                    return ll, np.zeros(self.size)
            ll, grad = loglik_gradient(self.seqs, params, self._exact, self.prior,
                                       noise=self.size > len(PERSONAL),
                                       reversion=self.size > len(PERSONAL) + 2,
                                       advice=self.size > len(PERSONAL) + 3)
        except ValueError:   # evidence impossible under these parameters
            return -math.inf, np.zeros(self.size)
        except FloatingPointError as exc:   # beyond what doubles hold; a point to step back from
            log.warning("exact likelihood failed at %s: %s", self.params(u), exc)
            return -math.inf, np.zeros(self.size)
        return ll, grad


def fit(ev: Evidence | Sequence[Evidence], restarts: int = 10, seed: int | None = 0, *,
        population: Population | str | None = "default", window_s: float | None = None,
        sigma_t: float | str | None = None, sigma_f: float | str | None = None, backend=None,
        init: Sequence[Params] = (), method: str = "ml", max_iter: int = 100,
        tol_theta: float = 1e-3, tol_loglik: float = 1e-6, max_ml_iter: int = 400,
        prior_sd: dict[str, float] | None = None, prior=None, bins: int = 300,
        coarse_bins: int | None = 60, refine: int = 2, engine: str = "auto",
        w_tr: float | str | None = None, w_ti: float | str | None = None, threads: int = 1,
        stall: tuple[int, float] | None = None, refine_bins: int | None = None,
        family: str | None = None) -> OPTIMo:
    """Personalise OPTIMo to one user's evidence (or to a pooled group) under a population.

    Parameters
    ----------
    ev : Evidence or sequence of Evidence
        Training evidence; a sequence fits one Θ to all of them (each starts from ``prior``).
    restarts : int
        Number of climbs from starting points drawn from the population (plus one per entry
        of ``init``).
    seed : int or None
        Seed of the ``numpy.random.Generator`` that draws the starting points.
    population : Population, "default" or None
        The prior over Θ: ``"default"`` is :func:`~optimo.population.default_population` for
        the window length; a :class:`~optimo.Population` (e.g. from :func:`optimo.fit_cohort`)
        personalises a new user against a cohort; None maximises the likelihood alone. The
        starting points are drawn from it (from the default population when None).
    window_s : float, optional
        Window length W of the evidence (the population's if omitted, else 3 s); it scales the
        default population and is stored in the model.
    sigma_t, sigma_f : float or "fit", optional
        The noise scales of eqs 5.1 and 5.4: a number keeps it fixed (the thesis's 0.005 and
        0.1 for 3-s windows when omitted with the default population; the population's own
        otherwise); ``"fit"`` estimates it with Θ, under the population's distribution of its
        logarithm (the default's: centred on 0.005 sqrt(W / 3) and 0.1, one and a half and one
        natural units wide).
    w_tr : float or "fit", optional
        The trust reversion rate of :class:`optimo.cpds.RevertingPropagation` (not in the
        thesis): trust relaxes toward a performance-dependent level at this rate per window.
        Omitted, it is the population's (0 for the default population: the thesis's
        transition, eq 5.1); a number in [0, 1] keeps it fixed; ``"fit"`` estimates it with
        Θ, under the population's distribution of it (the default's: centred on 0, with the
        spread 1 - exp(-W / 30 s); see :mod:`optimo.population`). A fit with reversion runs on
        the dense likelihood engine.
    w_ti : float or "fit", optional
        The trust change of a window with an intervention (:mod:`optimo.advice`; not in the
        thesis): the intervention then moves trust as well as revealing it, and its likelihood
        (eq 5.2) is conditioned on t_{k-1}, ``w_id = -w_it``. Omitted, it is the population's
        (0 for the default population); ``"fit"`` estimates it under the population's
        distribution of it (the default's: centred on 0 with the spread 0.05). Such a fit runs
        on the dense or exact engine (as with reversion), by ``method="ml"``, and needs every
        intervention observed.
    backend : belief backend, optional
        Backend of the returned model (``HistogramBackend(bins)`` by default). The fit itself
        always computes exact histogram likelihoods on ``bins`` bins.
    init : sequence of Params
        Extra starting points, climbed before the drawn ones; their noise scales and reversion
        rate must equal the fit's fixed ones (a fitted one starts from theirs).
    method : {"ml", "hard", "hard+ml"}
        ``"ml"`` (default) climbs the log posterior itself with a bounded quasi-Newton method
        (exact gradient by Fisher's identity). ``"hard"`` is the thesis's hard EM alone
        (:mod:`optimo.em`; it takes ``prior_sd`` but no population, which then only seeds the
        starting points). ``"hard+ml"`` runs hard EM first and climbs from its results.
    max_iter, tol_theta, tol_loglik :
        Hard EM's iteration cap and convergence tests (see :mod:`optimo.em`).
    max_ml_iter : int
        Cap on quasi-Newton iterations of each climb.
    prior_sd : dict, optional
        Standard deviations of extra zero-mean Gaussian priors on named parameters, on the
        parameter's own scale (added to the population's).
    prior : Belief, optional
        Prior over t_0 for every sequence (uniform by default).
    bins : int
        Histogram bins of the likelihood (the thesis's B = 300).
    coarse_bins, refine : int
        Every climb first runs to convergence on a ``coarse_bins`` histogram; the ``refine``
        best distinct results climb again at ``bins`` and the best of those wins.
        ``coarse_bins=None`` climbs at ``bins`` throughout.
    refine_bins : int, optional
        The ``refine`` best climb again at this resolution instead of ``bins``, and the best
        of them then takes one climb at ``bins`` that stops when it stalls (``stall``, else
        :data:`POLISH_STALL`): the optimum moves little between resolutions, and a climb at
        300 bins costs about nine times one at 100.
    engine : {"auto", "banded", "grouped", "dense", "exact"}
        The likelihood engine (see :class:`Objective`).
    threads : int
        Threads of the grouped engine; the result is the same for any number.
    stall : (int, float), optional
        Early stopping of the climbs at ``bins`` (the refinement, or every climb without a
        coarse stage): a climb whose best value rose by less than ``stall[1]`` nats over its
        last ``stall[0]`` evaluations stops there.
    family : str, optional
        A transition family of :data:`optimo.auto.FAMILIES` by name (``"thesis"``, ``"rev"``,
        ``"adv"``: it sets ``sigma_t``, ``sigma_f``, ``w_tr``, ``w_ti`` and ``prior_sd``, which
        must then be left unset), or ``"auto"``: each family is fitted to the earlier half of
        the training sessions, forecasts the reports of the later half, and the family with
        the least squared error is fitted to all of them (:func:`optimo.auto.fit_family`;
        ``model.summary["family"]`` says which and why).

    Returns
    -------
    OPTIMo
        The winning model; ``model.summary`` holds the log-likelihood, the log prior, every
        restart's result and parameters, and the parameters that ended on a bound.
    """
    if family is not None:
        options = {k: v for k, v in locals().items() if k not in ("ev", "family")}
        from .auto import fit_family

        return fit_family(ev, family, **options)
    seqs = [ev] if isinstance(ev, Evidence) else list(ev)
    if not seqs or any(not isinstance(s, Evidence) or len(s) == 0 for s in seqs):
        raise ValueError("ev must be a non-empty Evidence or a non-empty list of them")
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0 or (
            restarts == 0 and not init):
        raise ValueError(f"restarts must be a non-negative integer (> 0 without init), "
                         f"got {restarts!r}")
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be a positive integer, got {threads!r}")
    if max_iter < 1 or max_ml_iter < 1:
        raise ValueError(f"max_iter and max_ml_iter must be >= 1, got {max_iter}, {max_ml_iter}")
    if method not in ("hard+ml", "hard", "ml"):
        raise ValueError(f"method must be 'hard+ml', 'hard' or 'ml', got {method!r}")
    fit_noise = (sigma_t == "fit", sigma_f == "fit")
    pop, window_s, sigma_t, sigma_f = resolve_population(population, window_s, sigma_t, sigma_f)
    fit_reversion, w_tr = resolve_reversion(w_tr, pop)
    fit_advice, w_ti = resolve_advice(w_ti, pop)
    if method != "ml" and (fit_advice or w_ti != 0.0):
        raise ValueError("a model with the intervention in the transition (w_ti) is fitted "
                         "by method='ml' only")
    if method == "hard" and isinstance(population, Population):
        raise ValueError("hard EM takes no population; use method='ml' or 'hard+ml'")
    if method != "ml" and any(fit_noise):
        raise ValueError("noise scales are fitted by method='ml' only")
    if method != "ml" and fit_reversion:
        raise ValueError("the reversion rate w_tr is fitted by method='ml' only")
    prior_sd = dict(prior_sd or {})
    unknown = set(prior_sd) - set(PERSONAL)
    if unknown or any(not v > 0 for v in prior_sd.values()):
        raise ValueError(f"prior_sd must map parameter names {PERSONAL} to positive numbers; "
                         f"got {prior_sd}")
    for n, p in enumerate(init):
        fixed = [(getattr(p, name), value) for name, value, free in
                 (("sigma_t", sigma_t, fit_noise[0]), ("sigma_f", sigma_f, fit_noise[1]),
                  ("w_tr", w_tr, fit_reversion), ("w_ti", w_ti, fit_advice))
                 if not free] if isinstance(p, Params) else [(None, 0)]
        if any(a != b for a, b in fixed):
            raise ValueError(f"init[{n}] must be Params with the fit's fixed sigma_t={sigma_t}, "
                             f"sigma_f={sigma_f}, w_tr={w_tr} and w_ti={w_ti} (those not "
                             f"fitted)")
    backend = HistogramBackend(bins=bins) if backend is None else backend
    rng = np.random.default_rng(seed)
    seeding = pop if pop is not None else default_population(window_s or 3.0, sigma_t, sigma_f)
    staged = method != "hard" and coarse_bins is not None and coarse_bins < bins
    objective = Objective(seqs, coarse_bins if staged else bins, sigma_t, sigma_f, prior,
                          None if method == "hard" else pop, prior_sd, fit_noise, engine,
                          w_tr, fit_reversion, w_ti, fit_advice, threads)
    lo, hi = objective.bounds()
    starts = [objective.point(p) for p in init]
    starts += [np.clip(u, lo, hi) for u in seeding.sample(rng, restarts, objective.size)]
    began = time.perf_counter()
    if method == "ml":
        runs = [Climb(u, -math.inf, -math.inf, 0, True) for u in starts]
    else:
        runs = [_from_hard(_em(seqs, objective.params(u), HistogramBackend(objective.bins),
                               max_iter, tol_theta, tol_loglik, prior_sd, prior), objective)
                for u in starts]
    if method != "hard":
        # a coarse stage only has to find the hill that the fine stage will climb
        tols = {"ftol": 1e-8, "gtol": 1e-3} if staged else {"stall": stall}
        runs = climb(objective, runs, max_ml_iter, abandon=staged, **tols)
    for n, run in enumerate(runs):
        log.info("restart %d/%d: log posterior %.4f after %d iterations%s%s (%d bins)", n + 1,
                 len(starts), run.value, run.iterations,
                 "" if run.converged else " (not converged)",
                 f" (abandoned: {run.abandoned})" if run.abandoned else "", objective.bins)
    first = runs
    if staged:
        order = np.argsort([-r.value for r in first], kind="stable")
        chosen: list[Climb] = []
        for n in order:    # distinct optima only: skip restarts that landed on the same point
            if first[n].abandoned == "duplicate":
                continue
            if all(abs(first[n].value - c.value) > 1e-3 for c in chosen):
                chosen.append(first[n])
            if len(chosen) == refine:
                break
        middle = refine_bins if refine_bins is not None and refine_bins < bins else bins
        objective = objective.with_bins(middle)
        # the candidates start on their hills, so one still 5 nats behind after 40
        # evaluations is on a lower one
        runs = climb(objective, [Climb(r.u, -math.inf, -math.inf, r.iterations, False)
                                 for r in chosen], max_ml_iter, abandon=True, late=(40, 5.0),
                     stall=stall if middle == bins else None)
        for run in runs:
            log.info("refined at %d bins: log posterior %.4f", middle, run.value)
        if middle < bins:
            # the optimum moves little between resolutions: one climb polishes the best
            top = max(runs, key=lambda r: r.value)
            objective = objective.with_bins(bins)
            runs = climb(objective, [Climb(top.u, -math.inf, -math.inf, top.iterations, False)],
                         max_ml_iter, stall=stall or POLISH_STALL)
            log.info("polished at %d bins: log posterior %.4f", bins, runs[0].value)
    best = max(runs, key=lambda r: r.value)
    params = objective.params(best.u)
    summary = {
        "method": method + ("+MAP" if prior_sd else ""),
        "population": "none" if pop is None or method == "hard" else pop.source,
        "loglik": float(best.loglik),
        "log_prior": float(best.value - best.loglik),
        "objective": float(best.value),
        "steps": int(sum(len(s) for s in seqs)),
        "sequences": len(seqs),
        "restarts": len(starts),
        "restart_objectives": [float(r.value) for r in first],
        "restart_params": [objective.params(r.u).as_dict() for r in first],
        "refined_objectives": [float(r.value) for r in runs] if staged else [],
        "refine_bins": refine_bins,
        "iterations": best.iterations,
        "converged": best.converged,
        "on_bounds": on_bounds(best.u, objective.free),
        "noise_fitted": [name for name, free in zip(("sigma_t", "sigma_f"), fit_noise) if free],
        "w_tr_fitted": fit_reversion,
        "w_ti_fitted": fit_advice,
        "engine": objective.engine,
        "seconds": time.perf_counter() - began,
        "prior_sd": prior_sd,
        "bins": bins,
    }
    if summary["on_bounds"]:
        log.warning("the fit ended on the bounds of %s", summary["on_bounds"])
    return OPTIMo(params, backend, window_s, summary,
                  None if method == "hard" else pop)


def fit_pooled(seqs: Sequence[Evidence], restarts: int = 10, seed: int | None = 0, *,
               population: Population | str = "default", ml: bool = True, bins: int = 300,
               coarse_bins: int | None = 60, refine_bins: int | None = REFINE_BINS,
               threads: int = 1, **options) -> OPTIMo:
    """One Θ for many users' sequences: the MAP under ``population`` (restarts, as
    :func:`fit`), then refined by maximum likelihood from there (``ml``).

    The population is a prior for *one* user's Θ on the window's scale; the pooled likelihood
    holds every user's data, and where windows are the trials of a turn-based study that scale
    is wrong too (on the VR data the refinement took the test rmse_f of the "adv" family's
    pooled fit from 0.081 to 0.064). What the MAP fit keeps fixed stays fixed. Both stages
    climb at ``refine_bins`` and are polished at ``bins`` (:data:`POLISH_STALL`); the model's
    summary keeps the MAP fit's under ``"map"``.
    """
    seqs = [seqs] if isinstance(seqs, Evidence) else list(seqs)
    mid = bins if refine_bins is None else min(refine_bins, bins)
    start = fit(seqs, restarts=restarts, seed=seed, population=population, bins=bins,
                coarse_bins=coarse_bins, refine_bins=mid, threads=threads, **options)
    if not ml:
        return start
    fixed = {n: getattr(start.params, n) for n in ("sigma_t", "sigma_f", "w_tr", "w_ti")
             if options.get(n) != "fit"}
    climbed = fit(seqs, restarts=0, population=None, init=[start.params], bins=mid,
                  coarse_bins=None, threads=threads, **{**options, **fixed})
    if mid < bins:           # the optimum moves little between resolutions: a short polish
        climbed = fit(seqs, restarts=0, population=None, init=[climbed.params], bins=bins,
                      coarse_bins=None, threads=threads, stall=POLISH_STALL,
                      **{**options, **fixed})
    return OPTIMo(climbed.params, climbed.backend, climbed.window_s,
                  {**climbed.summary, "map": start.summary}, start.population)


def resolve_population(population, window_s, sigma_t, sigma_f):
    """The population a fit uses and the window and noise scales that go with it.

    A noise scale given as ``"fit"`` comes back as its starting value (the population's).
    """
    for name, value in (("sigma_t", sigma_t), ("sigma_f", sigma_f)):
        if value is None or value == "fit":
            continue
        if isinstance(value, str) or not (isinstance(value, (int, float, np.floating))
                                          and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number or 'fit', got {value!r}")
    if isinstance(population, str):
        if population != "default":
            raise ValueError(f"population must be a Population, 'default' or None, got "
                             f"{population!r}")
        window_s = 3.0 if window_s is None else window_s
        st = 0.005 * math.sqrt(window_s / 3.0) if sigma_t == "fit" else sigma_t or 0.005
        sf = 0.1 if sigma_f == "fit" else sigma_f or 0.1
        return default_population(window_s, st, sf), window_s, st, sf
    if population is None:
        per = math.sqrt((window_s or 3.0) / 3.0)
        return (None, window_s, 0.005 * per if sigma_t in (None, "fit") else sigma_t,
                0.1 if sigma_f in (None, "fit") else sigma_f)
    if not isinstance(population, Population):
        raise ValueError(f"population must be a Population, 'default' or None, got "
                         f"{type(population).__name__}")
    if window_s is not None and not math.isclose(window_s, population.window_s, rel_tol=1e-9):
        raise ValueError(f"the population describes {population.window_s:g}-s windows, not "
                         f"window_s={window_s:g}")
    sigma_t = population.sigma_t if sigma_t in (None, "fit") else sigma_t
    sigma_f = population.sigma_f if sigma_f in (None, "fit") else sigma_f
    return population, population.window_s, sigma_t, sigma_f


def resolve_reversion(w_tr, population: Population | None) -> tuple[bool, float]:
    """Whether a fit estimates the reversion rate, and its fixed or starting value.

    None is the population's (0 without one: the thesis's transition); ``"fit"`` starts from
    it; a number in [0, 1] is taken as it is.
    """
    return _resolve_extra("w_tr", w_tr, population)


def resolve_advice(w_ti, population: Population | None) -> tuple[bool, float]:
    """Whether a fit estimates the intervention's trust change, and its fixed or starting value
    (as :func:`resolve_reversion`; bounds [-1, 1])."""
    return _resolve_extra("w_ti", w_ti, population)


def _resolve_extra(name: str, value, population: Population | None) -> tuple[bool, float]:
    base = 0.0 if population is None else getattr(population, name)
    if value is None:
        return False, base
    lo, hi = BOUNDS[name]
    if isinstance(value, str):
        if value != "fit":
            raise ValueError(f"{name} must be a number in [{lo}, {hi}] or 'fit', got {value!r}")
        return True, base
    if (isinstance(value, bool) or not isinstance(value, (int, float, np.floating))
            or not lo <= value <= hi):
        raise ValueError(f"{name} must be a number in [{lo}, {hi}] or 'fit', got {value!r}")
    return False, float(value)


def on_bounds(u: np.ndarray, free: np.ndarray | None = None,
              margin: float = 1e-6) -> list[str]:
    """Names of the (free) natural coordinates within ``margin`` of their bounds (w_tr at 0
    is not one: no reversion is the thesis's model, not a parameter pressed against a wall)."""
    lo, hi = natural_bounds(len(u))
    span = hi - lo
    near = (u - lo < margin * span) | (hi - u < margin * span)
    if len(u) > NAMES.index("w_tr"):
        j = NAMES.index("w_tr")
        near[j] = hi[j] - u[j] < margin * span[j]
    if free is not None:
        near &= free
    return [NAMES[j] for j in np.flatnonzero(near)]


def _from_hard(run, objective: Objective) -> Climb:
    u = objective.point(run.params)
    return Climb(u, run.loglik, run.loglik, run.iterations, run.converged, run.history)


def climb(objective: Objective, runs: Sequence[Climb], max_iter: int, abandon: bool = False,
          **tols) -> list[Climb]:
    """Ascend the log posterior from every run at once, their evaluations batched.

    The restarts' L-BFGS-B searches run in lockstep (:func:`optimo.lockstep.lockstep`); each
    round evaluates all their points in one call of ``objective``. With ``abandon``, a restart
    learns each round the best value of the others and the optima already reached, so it can
    stop a climb it cannot win (see :func:`_ascend`).
    """
    best = [r.value for r in runs]
    finished: dict[int, Climb] = {}

    def evaluate(live, points):
        reached = [b for b in best if np.isfinite(b)]
        floor = max(reached) - 1000.0 if reached else -math.inf
        value, grad, ll = objective(np.stack(points), floor=floor)
        for n, r in enumerate(live):
            best[r] = max(best[r], value[n])
        replies = []
        for n, r in enumerate(live):
            if not abandon:
                replies.append((value[n], grad[n], ll[n], -math.inf, []))
                continue
            leader = max((b for m, b in enumerate(best) if m != r), default=-math.inf)
            # optima reached: finished converged restarts, and (to break ties) live ones
            # listed earlier
            known = [f.value for f in finished.values() if f.converged]
            known += [best[m] for m in live if m < r]
            replies.append((value[n], grad[n], ll[n], leader, known))
        return replies

    return _run_searches(runs, max_iter, objective.bounds(), tols, evaluate, finished)


def _run_searches(runs, max_iter, bounds, tols, evaluate, finished) -> list[Climb]:
    """Every run's :func:`_ascend_steps` in lockstep: as generators in this thread where
    scipy's L-BFGS-B routine can be driven directly (:mod:`optimo.lbfgsb`), else one thread
    per search (the same rounds and results); ``finished`` gets each climb as it ends."""
    from .lbfgsb import usable

    if usable():
        def record(n, out):
            finished[n] = out

        return lockstep_steps([_ascend_steps(r, max_iter, bounds, **tols) for r in runs],
                              evaluate, record)

    def search(n):
        def run(request):
            out = _ascend(request, runs[n], max_iter, bounds, **tols)
            finished[n] = out
            return out
        return run

    return lockstep([search(n) for n in range(len(runs))], evaluate)


def _ascend(request, run: Climb, max_iter: int, bounds, **options) -> Climb:
    """:func:`_ascend_steps` driven by ``request(u)``, one point at a time (for a search in a
    thread of its own)."""
    gen = _ascend_steps(run, max_iter, bounds, **options)
    try:
        point = next(gen)
        while True:
            point = gen.send(request(point))
    except StopIteration as done:
        return done.value


def _ascend_steps(run: Climb, max_iter: int, bounds, patience: int = 40,
                  margin: float = 20.0,
                  ftol: float = 1e-10, gtol: float = 1e-5, maxcor: int = 30,
                  late: tuple[int, float] = (80, 5.0),
                  stall: tuple[int, float] | None = None):
    """Bounded quasi-Newton ascent of the log posterior from ``run.u`` (natural coordinates),
    as a generator: it yields each point it wants evaluated and is sent (log posterior, its
    gradient, log-likelihood, the leader, the known optima); it ends with a :class:`Climb`.

    A restart that after ``patience`` evaluations still trails the leader (the best
    value of the other restarts) by more than ``margin`` nats, or after ``late[0]`` evaluations
    by more than ``late[1]``, is abandoned: it is climbing a hill it cannot win on. (On sampled
    users, the restarts that ended best trailed by up to 20 nats after 30 evaluations but by
    at most 3.2 after 60.) So is one that has crept (less than 0.05 nats in 10 evaluations)
    to within 0.05 nats of a known optimum: it is finishing a climb that another restart
    already made.

    With ``stall = (n, tol)`` a climb whose best value rose by less than ``tol`` nats over its
    last ``n`` iterations stops there (``abandoned="stalled"``, counted as converged): the
    polishing steps of a quasi-Newton method that cannot change a forecast.

    The search is scipy's L-BFGS-B (:func:`optimo.lbfgsb.steps`, the loop of
    ``scipy.optimize.minimize``), minimising minus the log posterior.
    """
    from .lbfgsb import steps

    lo, hi = bounds
    history = list(run.history)
    best = [run.value, run.u, run.loglik]
    start = len(history)
    trail: list[float] = []
    z0 = np.clip(run.u, lo, hi)
    counter = [0]
    search = steps(z0, lo, hi, maxiter=max_iter, ftol=ftol, gtol=gtol, maxcor=maxcor,
                   counter=counter)
    by_iteration: list[float] = []        # the best value when each iteration began
    why = ""
    try:
        z = next(search)
        while True:
            value, g, ll, leader, known = yield z
            if not np.isfinite(value):       # evidence impossible under these parameters
                z = search.send((1e300, np.zeros_like(z)))
                continue
            history.append(value)
            if value > best[0]:
                best[:] = [value, z.copy(), ll]
            spent = len(history) - start
            if (spent >= patience and best[0] < leader - margin) or (
                    spent >= late[0] and best[0] < leader - late[1]):
                why = "trailing"
                break
            trail.append(best[0])
            if len(trail) > 10 and trail[-1] - trail[-11] < 0.05 and any(
                    abs(best[0] - other) < 0.05 for other in known):
                why = "duplicate"
                break
            if stall is not None and EARLY_STOPPING:
                while len(by_iteration) <= counter[0]:
                    by_iteration.append(best[0])
                if len(by_iteration) > stall[0] and (
                        by_iteration[-1] - by_iteration[-1 - stall[0]] < stall[1]):
                    why = "stalled"
                    break
            z = search.send((-value, -g))
    except StopIteration as done:
        _, _, nit, success, _ = done.value
        if best[1] is None or not np.isfinite(best[0]):
            return Climb(z0, -math.inf, -math.inf, run.iterations + nit, False, tuple(history))
        return Climb(best[1], best[0], best[2], run.iterations + nit, success, tuple(history))
    log.info("restart abandoned (%s) at log posterior %.2f", why, best[0])
    return Climb(best[1], best[0], best[2], run.iterations + len(history) - start,
                 why == "stalled", tuple(history), why)


__all__ = ["Climb", "Objective", "climb", "fit", "fit_pooled", "resolve_advice",
           "resolve_population", "resolve_reversion"]
