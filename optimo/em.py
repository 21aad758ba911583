"""Personalising OPTIMo: fitting Θ to one user's evidence with random restarts (§5.2.3-5.2.4).

Two estimators share the restart loop. The thesis's **hard EM** (``method="hard"``) repeats:

1. **E-step** -- runs the smoother under the current Θ and takes the expected smoothed trust
   t̂_k = E[bel_s(t_k)] for k = 0..K as the hard assignment of the latent path;
2. **M-step** -- maximises log P(t̂_{1:K}, i, c | Θ, t̂_0) over Θ within :data:`~optimo.BOUNDS`.
   The objective splits into three independent bounded problems, each solved with
   ``scipy.optimize.minimize(method="L-BFGS-B")``: the truncated-Gaussian propagation weights
   (eq 5.1, analytic gradient), the logistic intervention weights (eq 5.2, convex, analytic
   gradient) and the three critique parameters (eq 5.3).

Iterations stop when Θ and the observed-data log-likelihood have both settled, or after
``max_iter``. Hard EM does not raise the observed-data likelihood monotonically, so each restart
keeps its best iterate by that likelihood, and the restart with the highest one wins.

The default, **maximum likelihood** (``method="ml"``), climbs the observed-data log-likelihood
log P(evidence | Θ) directly with L-BFGS-B. Its exact gradient comes from one forward-backward
pass: by Fisher's identity it is the posterior expectation, over the latent pairs
(t_{k-1}, t_k), of the gradient of the complete-data log-likelihood. The restart with the
highest likelihood wins, which is the thesis's selection criterion, now also the objective.

The restarts climb side by side: their L-BFGS-B searches run in lockstep
(:mod:`optimo.lockstep`) and each round's points are evaluated together by
:class:`optimo.batched.BatchedLikelihood`, which gives the exact histogram likelihood and
gradient for many parameter vectors in one pass (and refuses, for the exact backend to answer,
any it cannot certify). Every restart first climbs on a coarse histogram; the best distinct
results climb again on the full one.

Beyond the thesis: an optional Gaussian prior on Θ (``prior_sd``) turns the M-step into a MAP
step, which keeps separable intervention data from driving weights to their bounds; and a list of
evidence sequences fits one Θ for a pooled group of users.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize
from scipy.special import expit

from .batched import BatchedLikelihood
from .cpds import Critique, build_network, intervention_logit, mean_shift
from .evidence import Evidence
from .histogram import HistogramBackend
from .lockstep import lockstep
from .model import OPTIMo
from .numerics import log_normal_mass, log_sigmoid, phi_over_mass
from .params import BOUNDS, PERSONAL, Params

log = logging.getLogger(__name__)

_TRANS = ("w_tb", "w_tp", "w_td")
_INTERV = ("w_ib", "w_it", "w_id", "w_ie")
_CRIT = ("o_c", "k_c", "b_c")
#: Scale of each parameter for convergence tests (a change below tol * scale is "settled").
_SCALE = dict(w_tb=1e-3, w_tp=1e-3, w_td=1e-3, w_ib=1.0, w_it=1.0, w_id=10.0, w_ie=1.0,
              o_c=1e-3, k_c=1.0, b_c=1e-3)


@dataclass(frozen=True)
class Restart:
    """Outcome of one EM run: its best iterate and how it got there."""

    params: Params
    loglik: float
    iterations: int
    converged: bool
    history: tuple[float, ...]
    #: "" for a run that ended by itself, else why it was stopped ("trailing", "duplicate")
    abandoned: str = ""


def random_params(rng: np.random.Generator, sigma_t: float = 0.005, sigma_f: float = 0.1,
                  window_s: float | None = None) -> Params:
    """A random starting point for EM, spread over plausible values of each weight.

    Propagation weights scale with the window length (trust moves per second, not per step).
    """
    per = (window_s or 3.0) / 3.0
    return Params(
        w_tb=rng.uniform(-0.02, 0.02) * per, w_tp=rng.uniform(-0.02, 0.04) * per,
        w_td=rng.uniform(-0.02, 0.02) * per, w_ib=rng.uniform(-5, 5), w_it=rng.uniform(-10, 5),
        w_id=rng.uniform(-200, 200), w_ie=rng.uniform(-3, 5), o_c=rng.uniform(0, 0.01),
        k_c=10 ** rng.uniform(1, 3), b_c=rng.uniform(0, 0.1), sigma_t=sigma_t, sigma_f=sigma_f)


def fit(ev: Evidence | Sequence[Evidence], restarts: int = 10, seed: int | None = 0, *,
        window_s: float | None = None, sigma_t: float = 0.005, sigma_f: float = 0.1,
        backend=None, init: Sequence[Params] = (), method: str = "ml",
        max_iter: int = 100, tol_theta: float = 1e-3, tol_loglik: float = 1e-6,
        max_ml_iter: int = 400, prior_sd: dict[str, float] | None = None,
        prior=None, bins: int = 300, coarse_bins: int | None = 60, refine: int = 2) -> OPTIMo:
    """Personalise OPTIMo to one user's evidence (or to a pooled group) by hard EM.

    Parameters
    ----------
    ev : Evidence or sequence of Evidence
        Training evidence; a sequence fits one Θ to all of them (each starts from ``prior``).
    restarts : int
        Number of EM runs from random starting points (plus one per entry of ``init``).
    seed : int or None
        Seed of the ``numpy.random.Generator`` that draws the starting points.
    window_s : float, optional
        Window length W, stored in the model and used to scale the random starts.
    sigma_t, sigma_f : float
        The fixed noise scales (§5.3.3).
    backend : belief backend, optional
        Backend for the E-step and the returned model; ``HistogramBackend(300)`` by default.
    init : sequence of Params
        Extra starting points, run before the random ones.
    method : {"ml", "hard", "hard+ml"}
        ``"hard"`` is the thesis's hard EM alone. ``"ml"`` (default) runs a bounded
        quasi-Newton ascent of the observed-data log-likelihood itself (exact gradient by
        Fisher's identity) from each starting point, so every restart ends at a stationary
        point of the criterion that picks the winner. ``"hard+ml"`` runs hard EM first and
        ascends from its result. On data sampled from the model, hard EM settles at fixed
        points whose likelihood is well below that of the true parameters (its M-step treats
        the smoothed means as if they were certain, which rewards steep, overconfident
        intervention and critique curves), and ascending from them tends to stay in their
        basin; hence the default.
    max_iter : int
        Cap on hard-EM iterations per restart.
    tol_theta : float
        Θ has settled when every parameter moved less than ``tol_theta`` times its scale.
    tol_loglik : float
        The likelihood has settled when it moved less than ``tol_loglik * (1 + |loglik|)``.
    max_ml_iter : int
        Cap on quasi-Newton iterations of the likelihood ascent.
    prior_sd : dict, optional
        Standard deviations of a zero-mean Gaussian prior on named parameters (MAP
        estimation: the prior's log density is added to every objective).
    prior : Belief, optional
        Prior over t_0 for every sequence (uniform by default).
    bins : int
        Histogram bins of the E-step and likelihood (the thesis's B = 300).
    coarse_bins, refine : int
        With ``"hard+ml"`` or ``"ml"``, every restart first runs to convergence on a
        ``coarse_bins`` histogram (an evaluation there costs about a tenth of one at 300
        bins); the ``refine`` best distinct results are then ascended again at ``bins``, and
        the best of those wins. ``coarse_bins=None`` runs every restart at ``bins``. On
        sampled users, 60 coarse bins found optima as good as 100 did, in less time.

    Returns
    -------
    OPTIMo
        The winning model, with a training summary in ``model.summary``.
    """
    seqs = [ev] if isinstance(ev, Evidence) else list(ev)
    if not seqs or any(not isinstance(s, Evidence) or len(s) == 0 for s in seqs):
        raise ValueError("ev must be a non-empty Evidence or a non-empty list of them")
    if not isinstance(restarts, int) or restarts < 0 or (restarts == 0 and not init):
        raise ValueError(f"restarts must be a non-negative integer (> 0 without init), "
                         f"got {restarts!r}")
    if max_iter < 1 or max_ml_iter < 1:
        raise ValueError(f"max_iter and max_ml_iter must be >= 1, got {max_iter}, {max_ml_iter}")
    if method not in ("hard+ml", "hard", "ml"):
        raise ValueError(f"method must be 'hard+ml', 'hard' or 'ml', got {method!r}")
    prior_sd = dict(prior_sd or {})
    unknown = set(prior_sd) - set(PERSONAL)
    if unknown or any(not v > 0 for v in prior_sd.values()):
        raise ValueError(f"prior_sd must map parameter names {PERSONAL} to positive numbers; "
                         f"got {prior_sd}")
    engine = HistogramBackend(bins=bins)
    backend = engine if backend is None else backend
    rng = np.random.default_rng(seed)
    starts = [p.replace(sigma_t=sigma_t, sigma_f=sigma_f) for p in init]
    starts += [random_params(rng, sigma_t, sigma_f, window_s) for _ in range(restarts)]
    began = time.perf_counter()
    staged = method != "hard" and coarse_bins is not None and coarse_bins < bins
    first = HistogramBackend(bins=coarse_bins) if staged else engine
    if method == "ml":
        runs = [Restart(start, -math.inf, 0, True, ()) for start in starts]
    else:
        runs = [_em(seqs, start, first, max_iter, tol_theta, tol_loglik, prior_sd, prior)
                for start in starts]
    if method != "hard":
        # a coarse stage only has to find the hill that the fine stage will climb
        tols = {"ftol": 1e-8, "gtol": 1e-3} if staged else {}
        runs = _climb(seqs, runs, first.bins, max_ml_iter, prior_sd, prior, abandon=staged,
                      **tols)
    for n, run in enumerate(runs):
        log.info("restart %d/%d: loglik %.4f after %d iterations%s%s (%d bins)", n + 1,
                 len(starts), run.loglik, run.iterations,
                 "" if run.converged else " (not converged)",
                 f" (abandoned: {run.abandoned})" if run.abandoned else "", first.bins)
    coarse = runs
    if staged:
        order = np.argsort([-r.loglik for r in coarse], kind="stable")
        chosen: list[Restart] = []
        for n in order:    # distinct optima only: skip restarts that landed on the same point
            if coarse[n].abandoned == "duplicate":
                continue
            if all(abs(coarse[n].loglik - c.loglik) > 1e-3 for c in chosen):
                chosen.append(coarse[n])
            if len(chosen) == refine:
                break
        # the candidates start on their hills, so one still 5 nats behind after 40
        # evaluations is on a lower one
        runs = _climb(seqs, [Restart(r.params, -math.inf, r.iterations, False, ())
                             for r in chosen], bins, max_ml_iter, prior_sd, prior,
                      abandon=True, late=(40, 5.0))
        for run in runs:
            log.info("refined at %d bins: loglik %.4f", bins, run.loglik)
    best = max(runs, key=lambda r: r.loglik)
    summary = {
        "method": method + ("+MAP" if prior_sd else ""),
        "loglik": float(best.loglik),
        "steps": int(sum(len(s) for s in seqs)),
        "sequences": len(seqs),
        "restarts": len(starts),
        "restart_logliks": [float(r.loglik) for r in coarse],
        "refined_logliks": [float(r.loglik) for r in runs] if staged else [],
        "iterations": best.iterations,
        "converged": best.converged,
        "seconds": time.perf_counter() - began,
        "prior_sd": prior_sd,
    }
    return OPTIMo(best.params, backend, window_s, summary)


def _em(seqs, params, backend, max_iter, tol_theta, tol_loglik, prior_sd, prior) -> Restart:
    best_params, best_ll = params, -math.inf
    history = []
    converged = False
    prev_ll = None
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is reported after the loop)
        model = OPTIMo(params, backend)
        paths, ll = [], 0.0
        for s in seqs:
            sm = model.smooth(s, prior=prior)
            paths.append(np.concatenate([[sm.initial.mean], sm.mean]))
            ll += sm.loglik
        ll -= _penalty(PERSONAL, params.vector(), prior_sd)[0]
        history.append(ll)
        if ll > best_ll:
            best_params, best_ll = params, ll
        new = m_step(seqs, paths, params, prior_sd)
        moved = max(abs(getattr(new, n) - getattr(params, n)) / _SCALE[n] for n in PERSONAL)
        settled_ll = prev_ll is not None and abs(ll - prev_ll) <= tol_loglik * (1 + abs(ll))
        prev_ll = ll
        params = new
        if moved < tol_theta and settled_ll:
            converged = True
            break
    return Restart(best_params, best_ll, it, converged, tuple(history))


#: Parameters ascended on a log scale (their useful values span several decades).
_LOG_SCALED = ("k_c",)
_K_MIN = 1e-2


def _to_free(theta: np.ndarray, scale: np.ndarray, logged: np.ndarray) -> np.ndarray:
    return np.where(logged, np.log(np.maximum(theta, _K_MIN)), theta / scale)


def _from_free(z: np.ndarray, scale: np.ndarray, logged: np.ndarray) -> np.ndarray:
    return np.where(logged, np.exp(np.where(logged, z, 0.0)), z * scale)


class _Abandon(Exception):
    """Raised inside the objective to stop a restart that cannot win; args[0] says why."""


def _climb(seqs, runs: Sequence[Restart], bins: int, max_iter: int, prior_sd, prior,
           abandon: bool = False, **tols) -> list[Restart]:
    """Ascend the log-likelihood from every run at once, their evaluations batched.

    The restarts' L-BFGS-B searches run in lockstep (:func:`optimo.lockstep.lockstep`); each
    round evaluates all their points in one :class:`~optimo.batched.BatchedLikelihood` pass,
    and any point it cannot certify is recomputed by the exact histogram backend. With
    ``abandon``, a restart learns each round the best likelihood of the others and the optima
    already reached, so it can stop a climb it cannot win (see :func:`_ascend`).
    """
    template = runs[0].params
    lik = BatchedLikelihood(seqs, bins, template.sigma_t, template.sigma_f, prior)
    exact = HistogramBackend(bins=bins)
    best = [r.loglik for r in runs]
    finished: dict[int, Restart] = {}

    def evaluate(live, thetas):
        ll, grad, ok = lik(np.stack(thetas))
        for n in np.flatnonzero(~ok).tolist():
            try:
                ll[n], grad[n] = loglik_gradient(seqs, template.with_vector(thetas[n]), exact,
                                                 prior)
            except ValueError:   # evidence impossible under these parameters
                ll[n], grad[n] = -math.inf, 0.0
        penalties = [_penalty(PERSONAL, t, prior_sd) for t in thetas]
        ll = ll - np.array([value for value, _ in penalties])
        grad = grad - np.stack([slope for _, slope in penalties])
        for n, r in enumerate(live):
            best[r] = max(best[r], ll[n])
        replies = []
        for n, r in enumerate(live):
            if not abandon:
                replies.append((ll[n], grad[n], -math.inf, []))
                continue
            leader = max((b for m, b in enumerate(best) if m != r), default=-math.inf)
            # optima reached: finished converged restarts, and (to break ties) live ones
            # listed earlier
            known = [f.loglik for f in finished.values() if f.converged]
            known += [best[m] for m in live if m < r]
            replies.append((ll[n], grad[n], leader, known))
        return replies

    def search(n):
        def run(request):
            out = _ascend(request, runs[n], max_iter, **tols)
            finished[n] = out
            return out
        return run

    return lockstep([search(n) for n in range(len(runs))], evaluate)


def _ascend(request, run: Restart, max_iter: int, patience: int = 40, margin: float = 20.0,
            ftol: float = 1e-10, gtol: float = 1e-5, maxcor: int = 30,
            late: tuple[int, float] = (80, 5.0)) -> Restart:
    """Bounded quasi-Newton ascent of the observed-data log-likelihood from ``run.params``.

    ``request(theta)`` returns (log-likelihood with the prior, its gradient, the leader, the
    known optima). The search runs on rescaled coordinates (each parameter over its typical
    scale; ``k_c`` on a log scale) so that L-BFGS-B sees a reasonably conditioned problem. A
    restart that after ``patience`` evaluations still trails the leader (the best likelihood
    of the other restarts) by more than ``margin`` nats, or after ``late[0]`` evaluations by
    more than ``late[1]``, is abandoned: it is climbing a hill it cannot win on. (On sampled
    users, the restarts that ended best trailed by up to 20 nats after 30 evaluations but by
    at most 3.2 after 60.) So is one that has crept (less than 0.05 nats in 10 evaluations)
    to within 0.05 nats of a known optimum: it is finishing a climb that another restart
    already made.
    """
    scale = np.array([_SCALE[n] for n in PERSONAL])
    logged = np.array([n in _LOG_SCALED for n in PERSONAL])
    lo_t = np.array([BOUNDS[n][0] for n in PERSONAL])
    hi_t = np.array([BOUNDS[n][1] for n in PERSONAL])
    lo = _to_free(np.where(logged, _K_MIN, lo_t), scale, logged)
    hi = _to_free(hi_t, scale, logged)
    template = run.params
    history = list(run.history)
    best = [run.loglik, run.params]
    start = len(history)
    trail: list[float] = []

    def objective(z):
        theta = np.clip(_from_free(z, scale, logged), lo_t, hi_t)
        params = template.with_vector(theta)
        ll, g, leader, known = request(theta)
        if not np.isfinite(ll):       # evidence impossible under these parameters
            return 1e300, np.zeros_like(z)
        history.append(ll)
        if ll > best[0]:
            best[:] = [ll, params]
        spent = len(history) - start
        if (spent >= patience and best[0] < leader - margin) or (
                spent >= late[0] and best[0] < leader - late[1]):
            raise _Abandon("trailing")
        trail.append(best[0])
        if len(trail) > 10 and trail[-1] - trail[-11] < 0.05 and any(
                abs(best[0] - other) < 0.05 for other in known):
            raise _Abandon("duplicate")
        return -ll, -g * np.where(logged, theta, scale)

    z0 = np.clip(_to_free(run.params.vector(), scale, logged), lo, hi)
    try:
        res = optimize.minimize(objective, z0, jac=True, method="L-BFGS-B",
                                bounds=list(zip(lo, hi)),
                                options={"maxiter": max_iter, "ftol": ftol, "gtol": gtol,
                                         "maxcor": maxcor})
    except _Abandon as why:
        log.info("restart abandoned (%s) at loglik %.2f", why.args[0], best[0])
        return Restart(best[1], best[0], run.iterations + len(history) - start, False,
                       tuple(history), why.args[0])
    return Restart(best[1], best[0], run.iterations + int(res.nit), bool(res.success),
                   tuple(history))


def m_step(seqs: Sequence[Evidence], paths: Sequence[np.ndarray], params: Params,
           prior_sd: dict[str, float] | None = None) -> Params:
    """Maximise log P(t̂, i, c | Θ) over Θ given hard trust paths t̂_0..t̂_K per sequence."""
    prior_sd = prior_sd or {}
    p_now, p_prev, t_now, t_prev, e, i, c = [], [], [], [], [], [], []
    for s, path in zip(seqs, paths):
        p_now.append(s.p)
        p_prev.append(np.concatenate([[s.p[0]], s.p[:-1]]))
        t_now.append(path[1:])
        t_prev.append(path[:-1])
        e.append(s.e)
        i.append(s.i)
        c.append(s.c)
    p_now, p_prev, t_now, t_prev, e, i, c = map(np.concatenate,
                                                 (p_now, p_prev, t_now, t_prev, e, i, c))
    new = dict(params.as_dict())
    new.update(_fit_transition(t_now, t_prev, p_now, p_prev, params, prior_sd))
    seen = ~np.isnan(i)
    if seen.any():
        new.update(_fit_intervention(t_now[seen], t_prev[seen], e[seen], i[seen], params,
                                     prior_sd))
    seen = ~np.isnan(c)
    if seen.any():
        new.update(_fit_critique(t_now[seen] - t_prev[seen], c[seen], params, prior_sd))
    return Params(**new)


def _penalty(names, x, prior_sd):
    sd = np.array([prior_sd.get(n, np.inf) for n in names])
    return 0.5 * np.sum((x / sd) ** 2), x / sd**2


def _bounded(names, x0, fun, scale=None):
    scale = np.ones(len(names)) if scale is None else np.asarray(scale, dtype=float)
    bounds = [(BOUNDS[n][0] / s, BOUNDS[n][1] / s) for n, s in zip(names, scale)]
    x0 = np.clip(np.asarray(x0, dtype=float) / scale, [b[0] for b in bounds],
                 [b[1] for b in bounds])

    def scaled(z):
        f, g = fun(z * scale)
        return f, g * scale

    res = optimize.minimize(scaled, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                            options={"maxiter": 500})
    x = np.clip(res.x * scale, [BOUNDS[n][0] for n in names], [BOUNDS[n][1] for n in names])
    return dict(zip(names, x.tolist()))


def _fit_transition(t_now, t_prev, p_now, p_prev, params, prior_sd):
    """Eq 5.1: maximise the truncated-Gaussian log density of t̂_k given t̂_{k-1}."""
    sigma = params.sigma_t
    X = np.stack([np.ones_like(p_now), p_now, p_now - p_prev], axis=1)

    def fun(w):
        mu = t_prev + X @ w
        z = (t_now - mu) / sigma
        a, b = -mu / sigma, (1 - mu) / sigma
        log_z = log_normal_mass(a, b)
        nll = np.sum(0.5 * z * z + log_z)
        # d log Z / d mu = (phi(a) - phi(b)) / (sigma Z)
        dlogz = (np.exp(-0.5 * a * a - 0.5 * np.log(2 * np.pi) - log_z)
                 - np.exp(-0.5 * b * b - 0.5 * np.log(2 * np.pi) - log_z)) / sigma
        g_mu = -z / sigma + dlogz
        pen, g_pen = _penalty(_TRANS, w, prior_sd)
        return nll + pen, X.T @ g_mu + g_pen

    x0 = [getattr(params, n) for n in _TRANS]
    return _bounded(_TRANS, x0, fun, scale=[1e-3, 1e-3, 1e-3])


def _fit_intervention(t_now, t_prev, e, i, params, prior_sd):
    """Eq 5.2: logistic regression of i_k on (1, t̂_k, Δt̂_k, e_k)."""
    X = np.stack([np.ones_like(t_now), t_now, t_now - t_prev, e], axis=1)
    sign = np.where(i > 0.5, 1.0, -1.0)

    def fun(w):
        z = X @ w
        nll = -np.sum(log_sigmoid(sign * z))
        g = X.T @ (expit(z) - (sign > 0))
        pen, g_pen = _penalty(_INTERV, w, prior_sd)
        return nll + pen, g + g_pen

    spread = np.maximum(X.std(axis=0), 1e-6)
    spread[0] = 1.0
    x0 = [getattr(params, n) for n in _INTERV]
    return _bounded(_INTERV, x0, fun, scale=1.0 / spread)


def _fit_critique(dt, c, params, prior_sd):
    """Eq 5.3: the offset, steepness and misclick rate of the critique sigmoids."""
    names = _CRIT

    def nll_of(x):
        cpd = Critique(c, params.replace(o_c=x[0], k_c=x[1], b_c=x[2]))
        lp_down, lp_zero, lp_up = cpd.log_probs(dt)
        ll = np.where(c > 0.5, lp_up, np.where(c < -0.5, lp_down, lp_zero))
        pen, _ = _penalty(names, np.asarray(x), prior_sd)
        out = -np.sum(ll) + pen
        return out if np.isfinite(out) else 1e300

    def fun(z):
        # central differences with steps scaled to each coordinate
        x = np.asarray(z, dtype=float)
        f0 = nll_of(x)
        g = np.empty(3)
        for n in range(3):
            h = 1e-6 * max(abs(x[n]), 1e-3)
            lo, hi = BOUNDS[names[n]]
            xp, xm = x.copy(), x.copy()
            xp[n] = min(x[n] + h, hi)
            xm[n] = max(x[n] - h, lo)
            with np.errstate(over="ignore", invalid="ignore"):
                g[n] = (nll_of(xp) - nll_of(xm)) / max(xp[n] - xm[n], 1e-300)
        g = np.nan_to_num(g, nan=0.0, posinf=1e300, neginf=-1e300)
        return f0, g

    x0 = [getattr(params, n) for n in names]
    return _bounded(names, x0, fun, scale=[1e-3, 10.0, 1e-3])


def loglik_gradient(seqs: Sequence[Evidence], params: Params, backend: HistogramBackend,
                    prior=None) -> tuple[float, np.ndarray]:
    """Observed-data log-likelihood and its gradient with respect to Θ (in PERSONAL order).

    By Fisher's identity the gradient of log P(evidence | Θ) equals the expected gradient of
    the complete-data log-likelihood under the posterior of the latent pairs (t_{k-1}, t_k),
    which the histogram backend's forward-backward pass provides. Pair posteriors are summed
    over pairs that share every quantity a factor depends on before any factor is evaluated.
    """
    total, grad = 0.0, np.zeros(len(PERSONAL))
    centres, B = backend.centres, backend.bins
    span = 2 * B - 1                      # bin differences d = b - j lie in [-(B-1), B-1]
    for s in seqs:
        net = build_network(params, s, None if prior is None else prior.p)
        res, (k, j, b, w) = backend.pair_posteriors(net, prior)
        total += res.loglik
        d = b - j + (B - 1)
        # eq 5.1, differentiated in the mean mu = c_j + shift: the bin mass depends on the pair
        # through (shift, d), the normaliser through (shift, j)
        p_prev = np.concatenate([[s.p[0] if prior is None or prior.p is None else prior.p],
                                 s.p[:-1]])
        inputs, cfg = np.unique(np.stack([s.p, p_prev], axis=1), axis=0, return_inverse=True)
        cfg = cfg.reshape(-1)
        shift = mean_shift(params, inputs[:, 0], inputs[:, 1])
        sigma = params.sigma_t
        n_cfg = len(inputs)
        w_d = np.bincount(cfg[k] * span + d, weights=w, minlength=n_cfg * span)
        idx = np.flatnonzero(w_d)
        c_, dd = idx // span, idx % span - (B - 1)
        lo = ((dd - 0.5) / B - shift[c_]) / sigma
        hi = ((dd + 0.5) / B - shift[c_]) / sigma
        log_mass = log_normal_mass(lo, hi)
        g_cfg = np.bincount(c_, weights=w_d[idx] * (phi_over_mass(lo, log_mass)
                                                    - phi_over_mass(hi, log_mass)) / sigma,
                            minlength=n_cfg)
        w_j = np.bincount(cfg[k] * B + j, weights=w, minlength=n_cfg * B)
        idx = np.flatnonzero(w_j)
        c_, jj = idx // B, idx % B
        mu = centres[jj] + shift[c_]
        a0, a1 = -mu / sigma, (1 - mu) / sigma
        log_z = log_normal_mass(a0, a1)
        g_cfg -= np.bincount(c_, weights=w_j[idx] * (phi_over_mass(a0, log_z)
                                                     - phi_over_mass(a1, log_z)) / sigma,
                             minlength=n_cfg)
        grad[0:3] += np.stack([np.ones(n_cfg), inputs[:, 0], inputs[:, 0] - inputs[:, 1]]) @ g_cfg
        # eq 5.2 depends on the pair through (i, e, b, d); d log S(+-z) / dz = +-S(-+z)
        seen = ~np.isnan(s.i[k])
        if seen.any():
            key = ((s.i[k][seen].astype(int) * 2 + s.e[k][seen].astype(int)) * B
                   + b[seen]) * span + d[seen]
            agg = np.bincount(key, weights=w[seen], minlength=4 * B * span)
            idx = np.flatnonzero(agg)
            ie, rest = idx // (B * span), idx % (B * span)
            t, dt = centres[rest // span], (rest % span - (B - 1)) / B
            sign = np.where(ie // 2 == 1, 1.0, -1.0)
            e = (ie % 2).astype(float)
            z = intervention_logit(params, t, dt, e)
            coef = agg[idx] * sign * expit(-sign * z)
            grad[3:7] += np.stack([np.ones(idx.size), t, dt, e]) @ coef
        # eq 5.3 depends on the pair through (c, d)
        seen = ~np.isnan(s.c[k])
        if seen.any():
            key = (s.c[k][seen].astype(int) + 1) * span + d[seen]
            agg = np.bincount(key, weights=w[seen], minlength=3 * span)
            idx = np.flatnonzero(agg)
            grad[7:10] += Critique(s.c, params).log_prob_gradient(
                (idx % span - (B - 1)) / B, (idx // span - 1).astype(float)) @ agg[idx]
    return total, grad
