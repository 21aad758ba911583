"""The thesis's hard EM for OPTIMo (§5.2.3), and the exact likelihood gradient.

Hard EM (``optimo.fit(..., method="hard")``) repeats:

1. **E-step** -- runs the smoother under the current Θ and takes the expected smoothed trust
   t̂_k = E[bel_s(t_k)] for k = 0..K as the hard assignment of the latent path;
2. **M-step** -- maximises log P(t̂_{1:K}, i, c | Θ, t̂_0) over Θ within :data:`~optimo.BOUNDS`.
   The objective splits into three independent bounded problems, each solved with
   ``scipy.optimize.minimize(method="L-BFGS-B")``: the truncated-Gaussian propagation weights
   (eq 5.1, analytic gradient), the logistic intervention weights (eq 5.2, convex, analytic
   gradient) and the three critique parameters (eq 5.3).

Iterations stop when Θ and the observed-data log-likelihood have both settled, or after
``max_iter``. Hard EM does not raise the observed-data likelihood monotonically, so each run keeps
its best iterate by that likelihood. An optional Gaussian prior on Θ (``prior_sd``) turns the
M-step into a MAP step, which keeps separable intervention data from driving weights to their
bounds.

How it predicts held-out sessions (``benchmarks/optimo_generalisation.py --hard``, seeds 4 and 5,
twelve users per sampler, train on sessions 1-5, predict 6-10; mean over users):

=====================  ========  =======  =============  ========  =======  ==============
                       project's sampler                 independent sampler
---------------------  --------------------------------  ---------------------------------
model                  acc_i     rmse_f   impossible     acc_i     rmse_f   impossible
=====================  ========  =======  =============  ========  =======  ==============
true parameters        0.911     0.079    0              0.828     0.089    0
hard EM                0.838     0.099    0.08           0.807     0.157    1.17
maximum likelihood     0.871     0.117    0.58           0.796     0.169    2.00
``optimo.fit`` default 0.871     0.083    0              0.818     0.124    0
=====================  ========  =======  =============  ========  =======  ==============

("impossible": test steps per user whose observed outcome the fit gave probability 0, so the
log-loss is infinite.) Hard EM predicts feedback better than maximum likelihood and interventions
worse on the project's sampler; both lose to the fit under a population.

:func:`loglik_gradient` gives the observed-data log-likelihood and its exact gradient from one
forward-backward pass of the histogram backend (Fisher's identity); :mod:`optimo.fitting` climbs
the log posterior with it where the batched engine refuses a point.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize
from scipy.special import expit

from .cpds import Critique, build_network, intervention_logit, mean_shift
from .evidence import Evidence
from .histogram import HistogramBackend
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
    """A random parameter vector spread over plausible values of each weight.

    Propagation weights scale with the window length (trust moves per second, not per step),
    kept inside :data:`~optimo.BOUNDS` for long windows.
    """
    per = (window_s or 3.0) / 3.0

    def drift(lo, hi):
        return float(np.clip(rng.uniform(lo, hi) * per, *BOUNDS["w_tb"]))

    return Params(
        w_tb=drift(-0.02, 0.02), w_tp=drift(-0.02, 0.04),
        w_td=drift(-0.02, 0.02), w_ib=rng.uniform(-5, 5), w_it=rng.uniform(-10, 5),
        w_id=rng.uniform(-200, 200), w_ie=rng.uniform(-3, 5), o_c=rng.uniform(0, 0.01),
        k_c=10 ** rng.uniform(1, 3), b_c=rng.uniform(0, 0.1), sigma_t=sigma_t, sigma_f=sigma_f)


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
        new = m_step(seqs, paths, params, prior_sd,
                     p_prev0=None if prior is None else prior.p)
        moved = max(abs(getattr(new, n) - getattr(params, n)) / _SCALE[n] for n in PERSONAL)
        settled_ll = prev_ll is not None and abs(ll - prev_ll) <= tol_loglik * (1 + abs(ll))
        prev_ll = ll
        params = new
        if moved < tol_theta and settled_ll:
            converged = True
            break
    return Restart(best_params, best_ll, it, converged, tuple(history))


def m_step(seqs: Sequence[Evidence], paths: Sequence[np.ndarray], params: Params,
           prior_sd: dict[str, float] | None = None, p_prev0: float | None = None) -> Params:
    """Maximise log P(t̂, i, c | Θ) over Θ given hard trust paths t̂_0..t̂_K per sequence.

    ``p_prev0`` is the performance of the window before each sequence (the prior belief's
    ``p``), as the likelihood uses it; None repeats each sequence's first performance.
    """
    prior_sd = prior_sd or {}
    p_now, p_prev, t_now, t_prev, e, i, c = [], [], [], [], [], [], []
    for s, path in zip(seqs, paths):
        p_now.append(s.p)
        p_prev.append(np.concatenate([[s.p[0] if p_prev0 is None else p_prev0], s.p[:-1]]))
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
    """Eq 5.1: maximise the truncated-Gaussian log density of t̂_k given t̂_{k-1} (a reversion
    rate ``w_tr`` stays as it is)."""
    sigma = params.sigma_t
    X = np.stack([np.ones_like(p_now), p_now, p_now - p_prev], axis=1)
    base = (1.0 - params.w_tr) * t_prev

    def fun(w):
        mu = base + X @ w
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
                    prior=None, noise: bool = False, reversion: bool = False,
                    advice: bool = False) -> tuple[float, np.ndarray]:
    """Observed-data log-likelihood and its gradient with respect to Θ (in PERSONAL order).

    By Fisher's identity the gradient of log P(evidence | Θ) equals the expected gradient of
    the complete-data log-likelihood under the posterior of the latent pairs (t_{k-1}, t_k),
    which the histogram backend's forward-backward pass provides. Pair posteriors are summed
    over pairs that share every quantity a factor depends on before any factor is evaluated.
    With ``noise`` the gradient has two more entries, d/d sigma_t (the bin masses and their
    normalisers, eq 5.1) and d/d sigma_f (the truncated-normal feedback density, eq 5.4). With
    ``reversion`` it has both of those and a thirteenth, d/d w_tr (the reverting transition of
    :class:`optimo.cpds.RevertingPropagation`, whose mean moves by -t_{k-1} per unit of w_tr).
    With ``advice`` it has all of those and a fourteenth, d/d w_ti (the intervention's trust
    change, :mod:`optimo.advice`, whose mean moves by i_k per unit of w_ti); every intervention
    must then be observed.
    """
    if advice:
        reversion = True
    if reversion:
        noise = True
    advised = advice or params.w_ti != 0.0
    total = 0.0
    grad = np.zeros(len(PERSONAL) + (2 if noise else 0) + (1 if reversion else 0)
                    + (1 if advice else 0))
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
        # the transition's inputs: (p_k, p_{k-1}), and i_k where it moves trust
        columns = [s.p, p_prev] + ([s.i] if advised else [])
        inputs, cfg = np.unique(np.stack(columns, axis=1), axis=0, return_inverse=True)
        cfg = cfg.reshape(-1)
        shift = mean_shift(params, inputs[:, 0], inputs[:, 1],
                           inputs[:, 2] if advised else None)
        sigma = params.sigma_t
        n_cfg = len(inputs)
        if reversion or params.w_tr != 0.0:
            g_cfg, g_sigma, g_rate = _reverting_slopes(cfg[k], j, b, w, shift, params.w_tr,
                                                       sigma, centres, n_cfg)
            if noise:
                grad[10] += g_sigma
            if reversion:
                grad[12] += g_rate
        else:
            w_d = np.bincount(cfg[k] * span + d, weights=w, minlength=n_cfg * span)
            idx = np.flatnonzero(w_d)
            c_, dd = idx // span, idx % span - (B - 1)
            lo = ((dd - 0.5) / B - shift[c_]) / sigma
            hi = ((dd + 0.5) / B - shift[c_]) / sigma
            log_mass = log_normal_mass(lo, hi)
            phi_lo, phi_hi = phi_over_mass(lo, log_mass), phi_over_mass(hi, log_mass)
            g_cfg = np.bincount(c_, weights=w_d[idx] * (phi_lo - phi_hi) / sigma,
                                minlength=n_cfg)
            if noise:   # d lo / d sigma = -lo / sigma, likewise for hi
                grad[10] += np.sum(w_d[idx] * (phi_lo * np.nan_to_num(lo)
                                               - phi_hi * np.nan_to_num(hi))) / sigma
            w_j = np.bincount(cfg[k] * B + j, weights=w, minlength=n_cfg * B)
            idx = np.flatnonzero(w_j)
            c_, jj = idx // B, idx % B
            mu = centres[jj] + shift[c_]
            a0, a1 = -mu / sigma, (1 - mu) / sigma
            log_z = log_normal_mass(a0, a1)
            phi_a0, phi_a1 = phi_over_mass(a0, log_z), phi_over_mass(a1, log_z)
            g_cfg -= np.bincount(c_, weights=w_j[idx] * (phi_a0 - phi_a1) / sigma,
                                 minlength=n_cfg)
            if noise:
                grad[10] -= np.sum(w_j[idx] * (phi_a0 * a0 - phi_a1 * a1)) / sigma
        if noise:
            grad[11] += _feedback_sigma_slope(s, k, b, w, centres, params.sigma_f)
        grad[0:3] += np.stack([np.ones(n_cfg), inputs[:, 0], inputs[:, 0] - inputs[:, 1]]) @ g_cfg
        if advice:
            grad[13] += inputs[:, 2] @ g_cfg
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


def _reverting_slopes(cfg, j, b, w, shift, rate, sigma, centres, n_cfg):
    """The transition's part of the Fisher gradient when the mean is
    mu_j = (1 - rate) c_j + shift (eq 5.1 with reversion): the bin mass then depends on the
    pair through (configuration, j, b), not through b - j alone.

    ``cfg``, ``j``, ``b``, ``w`` are the configuration, source bin, destination bin and posterior
    of each pair. Returns d/d shift per configuration (n_cfg,), d/d sigma_t and d/d rate, where
    d mu / d rate = -c_j.
    """
    B = centres.size
    key, inverse = np.unique((cfg * B + j) * B + b, return_inverse=True)
    wk = np.bincount(inverse.reshape(-1), weights=w, minlength=key.size)
    c_, jj, bb = key // (B * B), (key // B) % B, key % B
    mu = (1.0 - rate) * centres[jj] + shift[c_]
    lo, hi = (bb / B - mu) / sigma, ((bb + 1) / B - mu) / sigma
    log_mass = log_normal_mass(lo, hi)
    phi_lo, phi_hi = phi_over_mass(lo, log_mass), phi_over_mass(hi, log_mass)
    slope = wk * (phi_lo - phi_hi) / sigma                      # w * d log mass / d mu
    g_cfg = np.bincount(c_, weights=slope, minlength=n_cfg)
    g_rate = -float(slope @ centres[jj])
    g_sigma = float(np.sum(wk * (phi_lo * np.nan_to_num(lo) - phi_hi * np.nan_to_num(hi))))
    # the normaliser of eq 5.1, by (configuration, source)
    w_j = np.bincount(cfg * B + j, weights=w, minlength=n_cfg * B)
    idx = np.flatnonzero(w_j)
    c_, jj = idx // B, idx % B
    mu = (1.0 - rate) * centres[jj] + shift[c_]
    a0, a1 = -mu / sigma, (1 - mu) / sigma
    log_z = log_normal_mass(a0, a1)
    phi_a0, phi_a1 = phi_over_mass(a0, log_z), phi_over_mass(a1, log_z)
    slope = w_j[idx] * (phi_a0 - phi_a1) / sigma
    g_cfg -= np.bincount(c_, weights=slope, minlength=n_cfg)
    g_rate += float(slope @ centres[jj])
    g_sigma -= float(np.sum(w_j[idx] * (phi_a0 * a0 - phi_a1 * a1)))
    return g_cfg, g_sigma / sigma, g_rate


def _feedback_sigma_slope(s: Evidence, k, b, w, centres, sigma: float) -> float:
    """d/d sigma_f of eq 5.4's log density, expected under the smoothed beliefs of the steps
    with feedback: z^2 / sigma - 1 / sigma - d log Z(t) / d sigma, z = (f - t) / sigma and
    Z(t) the mass of N(t, sigma) on [0, 1]."""
    seen = ~np.isnan(s.f[k])
    if not seen.any():
        return 0.0
    key = k[seen] * len(centres) + b[seen]
    agg = np.bincount(key, weights=w[seen])
    idx = np.flatnonzero(agg)
    t, f = centres[idx % len(centres)], s.f[idx // len(centres)]
    z = (f - t) / sigma
    b0, b1 = -t / sigma, (1.0 - t) / sigma
    log_z = log_normal_mass(b0, b1)
    dlog_z = (phi_over_mass(b0, log_z) * b0 - phi_over_mass(b1, log_z) * b1) / sigma
    return float(agg[idx] @ ((z * z - 1.0) / sigma - dlog_z))
