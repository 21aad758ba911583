"""OPTIMo evidence drawn straight from the thesis equations, independently of ``optimo.cpds``.

The project's own sampler (``datasets.synthetic``) and several test oracles build on
``optimo.cpds``; a mistake there would be shared by the data and by the model that explains
it, and go unnoticed. This module writes eqs 5.1-5.4 out again with scipy and plain formulas
and never imports ``optimo.cpds``, ``optimo.histogram`` or ``datasets.synthetic``. It only
borrows the containers ``optimo.Evidence``, ``optimo.Params`` and ``optimo.Belief`` and the
bounds ``optimo.BOUNDS``.

What it offers:

* the four CPDs as plain functions of numbers: :func:`transition_mean`,
  :func:`log_transition_mass` and :func:`log_transition_density` (eq 5.1),
  :func:`intervention_prob` and :func:`log_intervention` (eq 5.2), :func:`critique_probs` and
  :func:`log_critique` (eq 5.3), :func:`log_feedback` (eq 5.4);
* :func:`grid_loglik`, the log-likelihood of the B-bin histogram model (the discretisation of
  §5.2.4 the package uses: truncated-normal mass of each destination bin from a source bin's
  centre, observations at bin centres), a full-grid forward recursion in log space;
* :func:`sample_evidence`, one user's window-level evidence and true trust;
* :func:`sample_cohort`, several users with parameters perturbed around a base.

The performance process is this module's own: each session s gets a difficulty d_s drawn
uniformly from ``fail_frac``; each of its windows is failed (p = 0) with probability d_s^2,
flawless (p = 1) with probability (1 - d_s)^2 and otherwise mixed, with p uniform on (0, 1).
The expected failing fraction of a window is then d_s.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special
from scipy.stats import truncnorm

import optimo

#: Window length in seconds that the start times assume (the thesis's W = 3 s).
WINDOW_S = 3.0


def _log1mexp(x: np.ndarray) -> np.ndarray:
    """log(1 - e^x) for x <= 0, by the branch that keeps its precision."""
    x = np.asarray(x, dtype=float)
    with np.errstate(divide="ignore"):
        near = np.log(-np.expm1(np.minimum(x, -1e-300)))
        far = np.log1p(-np.exp(np.minimum(x, 0.0)))
    return np.where(x == 0.0, -np.inf, np.where(x > -math.log(2.0), near, far))


def _log_phi_interval(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """log(Phi(hi) - Phi(lo)) of the standard normal, for lo <= hi.

    An interval on the positive side is reflected to the negative side, where both ends are
    lower tails that ``log_ndtr`` holds accurately.
    """
    lo, hi = np.broadcast_arrays(np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))
    mirror = lo > 0.0
    a = np.where(mirror, -hi, lo)
    b = np.where(mirror, -lo, hi)
    log_b, log_a = special.log_ndtr(b), special.log_ndtr(a)
    with np.errstate(invalid="ignore"):
        gap = np.where(b > a, log_a - log_b, -np.inf)
    return np.where(b > a, log_b + _log1mexp(np.minimum(gap, 0.0)), -np.inf)


# ---------------------------------------------------------------------------------- the CPDs

def transition_mean(params: optimo.Params, t_prev, p, p_prev) -> np.ndarray:
    """Untruncated mean of t_k (eq 5.1): t_{k-1} + w_tb + w_tp p_k + w_td (p_k - p_{k-1}),
    with trust pulled back by w_tr t_{k-1} when the parameters have a reversion rate w_tr (the
    project's extension; 0 is the thesis)."""
    p = np.asarray(p, dtype=float)
    t_prev = np.asarray(t_prev, dtype=float)
    return (t_prev - params.w_tr * t_prev + params.w_tb + params.w_tp * p
            + params.w_td * (p - np.asarray(p_prev, dtype=float)))


def log_transition_mass(params: optimo.Params, lo, hi, t_prev, p, p_prev) -> np.ndarray:
    """log P(lo <= t_k < hi | t_{k-1}) under eq 5.1, the normal truncated to [0, 1]."""
    mu, s = transition_mean(params, t_prev, p, p_prev), params.sigma_t
    return (_log_phi_interval((np.asarray(lo) - mu) / s, (np.asarray(hi) - mu) / s)
            - _log_phi_interval(-mu / s, (1.0 - mu) / s))


def log_transition_density(params: optimo.Params, t, t_prev, p, p_prev) -> np.ndarray:
    """log density of t_k given t_{k-1} under eq 5.1 (-inf outside [0, 1])."""
    mu, s = transition_mean(params, t_prev, p, p_prev), params.sigma_t
    return truncnorm.logpdf(t, -mu / s, (1.0 - mu) / s, loc=mu, scale=s)


def intervention_prob(params: optimo.Params, t, dt, e) -> np.ndarray:
    """P(i_k = 1 | t_k, Δt_k, e_k) = S(w_ib + w_it t_k + w_id Δt_k + w_ie e_k) (eq 5.2)."""
    return special.expit(_intervention_logit(params, t, dt, e))


def _intervention_logit(params, t, dt, e):
    return (params.w_ib + params.w_it * np.asarray(t, dtype=float)
            + params.w_id * np.asarray(dt, dtype=float) + params.w_ie * np.asarray(e, dtype=float))


def log_intervention(params: optimo.Params, i, t, dt, e) -> np.ndarray:
    """log P(i_k = i | t_k, Δt_k, e_k) of eq 5.2, without overflow for steep weights."""
    x = _intervention_logit(params, t, dt, e)
    return special.log_expit(np.where(np.asarray(i) > 0.5, x, -x))


def critique_probs(params: optimo.Params, dt) -> np.ndarray:
    """P(c_k = -1), P(c_k = 0), P(c_k = +1) given Δt_k (eq 5.3), shape (..., 3)."""
    return np.exp(np.stack([log_critique(params, v, dt) for v in (-1.0, 0.0, 1.0)], axis=-1))


def log_critique(params: optimo.Params, c, dt) -> np.ndarray:
    """log P(c_k = c | Δt_k) of eq 5.3, stable for a step-like k_c and at b_c = 0 or 1/3.

    P(+1) = b + (1 - 3b) S(k (Δt - o)) and P(-1) the same at -Δt. For "unchanged" the
    remainder is b + (1 - 3b) [S(x) - S(y)] with x = -k (Δt - o), y = -k (Δt + o), and
    S(x) - S(y) = e^x (1 - e^(y - x)) / ((1 + e^x)(1 + e^y)), where y - x = -2 k o.
    """
    dt, c = np.asarray(dt, dtype=float), np.asarray(c, dtype=float)
    b, k, o = params.b_c, params.k_c, params.o_c
    log_b = math.log(b) if b > 0 else -np.inf
    log_rest = math.log1p(-3.0 * b) if b < 1.0 / 3.0 else -np.inf
    x, y = -k * (dt - o), -k * (dt + o)
    gap = (x + _log1mexp(np.asarray(-2.0 * k * o)) - np.logaddexp(0.0, x)
           - np.logaddexp(0.0, y))
    log_up = special.log_expit(k * (dt - o))
    log_down = special.log_expit(k * (-dt - o))
    inner = np.where(c > 0.5, log_up, np.where(c < -0.5, log_down, gap))
    return np.logaddexp(log_b, log_rest + inner)


def log_feedback(params: optimo.Params, f, t) -> np.ndarray:
    """log density of f_k given t_k (eq 5.4): a normal around t_k truncated to [0, 1]."""
    t, s = np.asarray(t, dtype=float), params.sigma_f
    return truncnorm.logpdf(f, -t / s, (1.0 - t) / s, loc=t, scale=s)


# ------------------------------------------------------------------- the histogram likelihood

def grid_loglik(params: optimo.Params, ev: optimo.Evidence, bins: int,
                prior: optimo.Belief | None = None) -> float:
    """log P(evidence | Θ) of the B-bin histogram model, by a full-grid log-space recursion.

    Trust lives on B equal bins of [0, 1] with centres c_b. Step k moves source bin j to
    destination bin b with the eq 5.1 mass of bin b from t_{k-1} = c_j, times the factors of
    eqs 5.2-5.4 observed on step k, evaluated at (c_b, c_j). ``prior`` (default uniform over
    the bins) is read as bin probabilities; its ``p`` is p_0, else p_0 := p_1. Returns -inf
    when the evidence has probability zero.
    """
    centre = (np.arange(bins) + 0.5) / bins
    edge = np.arange(bins + 1) / bins
    if prior is None:
        log_alpha, p_prev = np.full(bins, -math.log(bins)), float(ev.p[0])
    else:
        w = _as_bins(prior, bins)
        with np.errstate(divide="ignore"):
            log_alpha = np.log(w / w.sum())
        p_prev = float(ev.p[0]) if prior.p is None else float(prior.p)
    src, dst = centre[:, None], centre[None, :]
    total = 0.0
    for k in range(len(ev)):
        log_m = log_transition_mass(params, edge[None, :-1], edge[None, 1:], src, ev.p[k], p_prev)
        if not np.isnan(ev.i[k]):
            log_m = log_m + log_intervention(params, ev.i[k], dst, dst - src, ev.e[k])
        if not np.isnan(ev.c[k]):
            log_m = log_m + log_critique(params, ev.c[k], dst - src)
        if not np.isnan(ev.f[k]):
            log_m = log_m + log_feedback(params, ev.f[k], dst)
        log_pred = special.logsumexp(log_alpha[:, None] + log_m, axis=0)
        step = special.logsumexp(log_pred)
        if not np.isfinite(step):
            return -np.inf
        total += float(step)
        log_alpha = log_pred - step
        p_prev = float(ev.p[k])
    return total


def _as_bins(prior: optimo.Belief, bins: int) -> np.ndarray:
    """A prior's probabilities on ``bins`` equal bins (histograms must already have B bins)."""
    if prior.kind == "histogram":
        if prior.points.size != bins:
            raise ValueError(f"prior has {prior.points.size} bins, the grid {bins}")
        return np.asarray(prior.weights, dtype=float)
    which = np.minimum((prior.points * bins).astype(int), bins - 1)
    return np.bincount(which, weights=prior.weights, minlength=bins)


# ------------------------------------------------------------------------------- the samplers

def sample_evidence(params: optimo.Params, sessions: int = 10, windows_per_session: int = 20,
                    rng: np.random.Generator | int = 0, t0: float | None = None,
                    fail_frac: tuple[float, float] = (0.0, 0.8), prompt_prob: float = 0.5,
                    switch_prob: float = 0.05) -> tuple[optimo.Evidence, np.ndarray]:
    """One user's window-level evidence and true trust, drawn from eqs 5.1-5.4.

    Parameters
    ----------
    params : optimo.Params
        Θ and the noise scales.
    sessions, windows_per_session : int
        S sessions (labelled 0..S-1) of equally many windows; K = S * windows_per_session.
    rng : numpy.random.Generator or int
        Source of all randomness (an int is a seed).
    t0 : float in [0, 1] or None
        Trust before the first window; None draws it uniformly.
    fail_frac : (lo, hi)
        Range of the session difficulties d_s (see the module notes), 0 <= lo <= hi <= 1.
    prompt_prob : float in [0, 1]
        Chance that a window holds a critique prompt (c_k is NaN otherwise).
    switch_prob : float in [0, 1]
        Chance that a window holds an external cause (e_k = 1).

    Returns
    -------
    (Evidence, trust)
        ``trust`` has shape (K + 1,): t_0 .. t_K. Every window has an observed i_k; f_k is
        observed on the last window of each session; ``start`` is the window's index within
        its session times 3 s.
    """
    sessions = _count("sessions", sessions)
    per = _count("windows_per_session", windows_per_session)
    lo, hi = (float(v) for v in fail_frac)
    if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"fail_frac must be (lo, hi) with 0 <= lo <= hi <= 1, got {fail_frac!r}")
    for name, value in (("prompt_prob", prompt_prob), ("switch_prob", switch_prob)):
        if not 0.0 <= float(value) <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    if t0 is not None and not 0.0 <= float(t0) <= 1.0:
        raise ValueError(f"t0 must be None or in [0, 1], got {t0!r}")
    rng = np.random.default_rng(rng)
    n = sessions * per

    difficulty = np.repeat(rng.uniform(lo, hi, sessions), per)
    u = rng.random(n)
    p = np.where(u < difficulty**2, 0.0,
                 np.where(u > 1.0 - (1.0 - difficulty) ** 2, 1.0, rng.random(n)))
    e = (rng.random(n) < switch_prob).astype(float)

    trust = np.empty(n + 1)
    trust[0] = rng.random() if t0 is None else float(t0)
    step = rng.random(n)
    for k in range(n):
        mu = float(transition_mean(params, trust[k], p[k], p[max(k - 1, 0)]))
        trust[k + 1] = truncated_normal_draw(mu, params.sigma_t, step[k])
    t, dt = trust[1:], np.diff(trust)

    i = (rng.random(n) < intervention_prob(params, t, dt, e)).astype(float)
    cum = np.cumsum(critique_probs(params, dt), axis=1)
    draw = rng.random(n)
    c = np.where(draw < cum[:, 0], -1.0, np.where(draw < cum[:, 1], 0.0, 1.0))
    c[rng.random(n) >= prompt_prob] = np.nan
    f = np.full(n, np.nan)
    last = np.arange(1, sessions + 1) * per - 1
    sf = params.sigma_f
    f[last] = truncnorm.rvs(-t[last] / sf, (1.0 - t[last]) / sf, loc=t[last], scale=sf,
                            random_state=rng)
    ev = optimo.Evidence(p=p, i=i, e=e, c=c, f=f, session=np.repeat(np.arange(sessions), per),
                         start=np.tile(np.arange(per) * WINDOW_S, sessions))
    return ev, trust


def truncated_normal_draw(mu: float, sigma: float, u: float) -> float:
    """The u-quantile (0 < u < 1) of N(mu, sigma) truncated to [0, 1], so a uniform u gives a
    draw of eq 5.1's transition (about 100 times faster than ``truncnorm.rvs`` per call).

    The standardised interval [a, b] is mirrored, if need be, so that its centre is at or below
    0; then both ends are lower tails, whose logarithms ``log_ndtr`` keeps accurate, and the
    quantile is inverted by ``ndtri_exp``. The final clamp to [0, 1] only absorbs rounding.
    """
    a, b = -mu / sigma, (1.0 - mu) / sigma
    sign = 1.0
    if a + b > 0.0:                      # the mirror image's (1 - u)-quantile
        a, b, sign, u = -b, -a, -1.0, 1.0 - u
    log_a, log_b = special.log_ndtr(a), special.log_ndtr(b)
    z = special.ndtri_exp(log_b + math.log(u + (1.0 - u) * math.exp(log_a - log_b)))
    return min(max(mu + sign * sigma * float(z), 0.0), 1.0)


def _count(name: str, value) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


#: Centre of :func:`sample_cohort`: trust rises by 0.007 per flawless window and falls by
#: 0.009 per failed one (break-even at p = 0.56); interventions are even odds at t = 0.5.
BASE = optimo.Params(w_tb=-0.009, w_tp=0.016, w_td=0.003, w_ib=5.0, w_it=-10.0, w_id=-150.0,
                     w_ie=2.5, o_c=0.003, k_c=350.0, b_c=0.03)


def perturb(rng: np.random.Generator, base: optimo.Params | None = None,
            spread: float = 0.25, tries: int = 100) -> optimo.Params:
    """One user's Θ around ``base``, on scales where the CPDs keep their meaning.

    The drift per flawless window (w_tb + w_tp > 0) and per failed window (w_tb < 0) are
    scaled by log-normal factors exp(spread z) each, so trust can always rise and fall; so
    are w_td, the trust slope w_it, w_id, w_ie, o_c and k_c. The trust at which an
    intervention is even odds, -w_ib / w_it, moves by 0.5 spread z and must stay in
    [0.2, 0.8]; 3 b_c moves by spread z on the logit scale. A draw outside
    :data:`optimo.BOUNDS` or those limits is drawn again.
    """
    base = BASE if base is None else base
    if not (math.isfinite(spread) and spread >= 0):
        raise ValueError(f"spread must be a finite number >= 0, got {spread!r}")
    if spread == 0:
        return base
    up, down = base.w_tb + base.w_tp, base.w_tb
    if not (up > 0 > down and base.w_it < 0 and 0 < base.b_c < 1 / 3):
        raise ValueError("base must let trust rise on flawless and fall on failed windows, "
                         "have w_it < 0 and 0 < b_c < 1/3")
    even0 = -base.w_ib / base.w_it
    for _ in range(tries):
        z = rng.standard_normal(10)
        g = np.exp(spread * z)
        w_it = base.w_it * g[3]
        even = even0 + 0.5 * spread * z[4]
        values = dict(w_tb=down * g[0], w_tp=up * g[1] - down * g[0], w_td=base.w_td * g[2],
                      w_it=w_it, w_ib=-even * w_it, w_id=base.w_id * g[5],
                      w_ie=base.w_ie * g[6], o_c=base.o_c * g[7], k_c=base.k_c * g[8],
                      b_c=special.expit(special.logit(3 * base.b_c) + spread * z[9]) / 3)
        inside = all(optimo.BOUNDS[n][0] <= v <= optimo.BOUNDS[n][1] for n, v in values.items())
        if inside and 0.2 <= even <= 0.8:
            return base.replace(**values)
    raise ValueError(f"no draw within {tries} tries met the limits; lower spread ({spread})")


def sample_cohort(n_users: int, seed: int, base: optimo.Params | None = None,
                  spread: float = 0.25, **kwargs
                  ) -> list[tuple[optimo.Params, optimo.Evidence, np.ndarray]]:
    """``n_users`` users, each ``(params, evidence, trust)``.

    User j draws from the j-th child of ``SeedSequence(seed)``: first Θ by :func:`perturb`,
    then :func:`sample_evidence` (``kwargs`` are passed on). A larger cohort with the same seed
    starts with the same users.
    """
    if isinstance(n_users, bool) or int(n_users) != n_users or n_users < 0:
        raise ValueError(f"n_users must be a non-negative integer, got {n_users!r}")
    if "rng" in kwargs:
        raise ValueError("sample_cohort seeds each user itself; do not pass rng")
    out = []
    for child in np.random.SeedSequence(seed).spawn(int(n_users)):
        rng = np.random.default_rng(child)
        params = perturb(rng, base, spread)
        ev, trust = sample_evidence(params, rng=rng, **kwargs)
        out.append((params, ev, trust))
    return out
