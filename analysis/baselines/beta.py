"""Beta-distribution trust after Guo & Yang (2021), per person with a population prior.

Guo & Yang ("Modeling and predicting trust dynamics in human-robot teaming: a Bayesian inference
approach", Int J Soc Robotics 13, 2021) model trust after k experiences as

    t_k ~ Beta(alpha_k, beta_k),  alpha_k = alpha_0 + w_s S_k,  beta_k = beta_0 + w_f F_k,

where S_k and F_k are the robot's cumulative successes and failures. Here the experience unit is
the report interval (:mod:`._intervals`: the frames after one trust report up to the next; a
session of a frame log, a trial of the hybrid VR data): an interval contributes its success
fraction (mean ``agent_ok``) to S and the rest to F, so a VR trial adds 1 to one of them and a
session of a frame log splits one unit between them. S and F count from the start of the user's
log; an ``initial_f`` is a report with S = F = 0.

The four parameters theta = (alpha_0, beta_0, w_s, w_f) are fitted on the log scale
(:data:`LOG_BOUNDS` keeps them finite) with L-BFGS-B and exact gradients. Each report is scored by
the Beta log-density after clipping it to [eps, 1 - eps] (a report of exactly 0 or 1 has
density 0 or infinity under most Betas); ``eps`` defaults to 0.01, one feedback grid bin.

* ``prior=None``: maximum likelihood per person. A user without a training report gets the
  pooled fit (one theta for all users' reports).
* ``prior="population"`` (default): empirical Bayes, kept simple. The prior on log theta is a
  normal with mean the pooled fit and, per coordinate, the standard deviation of the users'
  maximum-likelihood log-parameters (users with at least two reports), clipped to
  :data:`PRIOR_SD_RANGE`; :data:`DEFAULT_PRIOR_SD` when fewer than three users qualify. Each user
  then gets the maximum a posteriori theta (the prior mean when the user has no report).

The point forecast is the Beta mean alpha / (alpha + beta): the value with the least expected
squared error, which is what RMSE_f scores (the mode is undefined for alpha or beta below 1).
``probs`` is the Beta's mass on each bin of :data:`~analysis.baselines.base.GRID` (differences
of :func:`scipy.stats.beta.cdf` at the bin edges below the median, of its survival function
above, :func:`bin_masses`), so CRPS and log-loss apply. Fitting raises
:class:`NotApplicable` when no split holds a training report.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import optimize, special, stats

from ._intervals import check_splits, report_intervals
from .base import GRID, Forecast, NotApplicable, UserSplit

PRIORS = ("population", None)
#: Box on each log-parameter (alpha_0, beta_0, w_s, w_f between e^-6 and e^6 ~ 403).
LOG_BOUNDS = (-6.0, 6.0)
#: Range of the population prior's standard deviation on each log-parameter.
PRIOR_SD_RANGE = (0.25, 2.0)
#: Prior standard deviation when too few users have their own fit.
DEFAULT_PRIOR_SD = 1.0
PARAMS = ("alpha_0", "beta_0", "w_s", "w_f")


def _experience(split: UserSplit) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cumulative (S, F) at every report (initial first), the training reports, and whether
    each report is a test target."""
    iv = report_intervals(split)
    tab = iv.table
    succ = 1.0 - tab["fail"].to_numpy(dtype=float)
    S, F = np.cumsum(succ), np.cumsum(1.0 - succ)
    f = tab["f"].to_numpy(dtype=float)
    test = (tab["part"] == "test").to_numpy()
    if split.initial_f is not None:
        S, F = np.concatenate([[0.0], S]), np.concatenate([[0.0], F])
        f = np.concatenate([[float(split.initial_f)], f])
        test = np.concatenate([[False], test])
    return S, F, f, test


def _alpha_beta(logp: np.ndarray, S: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, ...]:
    a0, b0, ws, wf = np.exp(logp)
    return a0 + ws * S, b0 + wf * F


def neg_loglik(logp: np.ndarray, S: np.ndarray, F: np.ndarray, f: np.ndarray
               ) -> tuple[float, np.ndarray]:
    """Negative Beta log-likelihood of reports ``f`` (already clipped) and its gradient in
    log theta."""
    a0, b0, ws, wf = np.exp(logp)
    al, be = a0 + ws * S, b0 + wf * F
    lf, l1f = np.log(f), np.log1p(-f)
    nll = -np.sum((al - 1) * lf + (be - 1) * l1f - special.betaln(al, be))
    dig = special.digamma(al + be)
    da = -(lf - special.digamma(al) + dig)  # d nll / d alpha_k
    db = -(l1f - special.digamma(be) + dig)
    grad = np.array([a0 * da.sum(), b0 * db.sum(), ws * (da * S).sum(), wf * (db * F).sum()])
    return float(nll), grad


class BetaTrust:
    """Beta trust model (see the module docstring).

    Parameters
    ----------
    prior : {"population", None}
        Empirical-Bayes MAP per user under a population prior, or maximum likelihood per user.
    eps : float
        Reports are clipped to [eps, 1 - eps] before scoring (0 < eps < 0.5).

    Attributes (after :meth:`fit`)
    ------------------------------
    pooled_ : (4,) array
        log theta of the pooled fit.
    prior_mean_, prior_sd_ : (4,) arrays
        The population prior on log theta (``prior="population"`` only).
    log_params_ : dict
        User -> (4,) log theta used for forecasts.
    """

    def __init__(self, prior: str | None = "population", eps: float = 0.01) -> None:
        if prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
        if not 0.0 < eps < 0.5:
            raise ValueError(f"eps must lie in (0, 0.5), got {eps!r}")
        self.prior = prior
        self.eps = float(eps)
        self.name = "Beta_population" if prior == "population" else "Beta_person"

    def _minimise(self, data: list, start: np.ndarray, mean: np.ndarray | None = None,
                  sd: np.ndarray | None = None) -> np.ndarray:
        """log theta minimising the NLL of the (S, F, f) triples ``data`` (the reports of one user
        or, pooled, of several) plus the Gaussian prior when given."""
        S, F, f = (np.concatenate([d[i] for d in data]) for i in range(3))

        def objective(logp: np.ndarray) -> tuple[float, np.ndarray]:
            total, grad = neg_loglik(logp, S, F, f)
            if mean is not None:
                z = (logp - mean) / sd
                total += 0.5 * float(z @ z)
                grad = grad + z / sd
            return total, grad

        res = optimize.minimize(objective, np.clip(start, *LOG_BOUNDS), jac=True,
                                method="L-BFGS-B", bounds=[LOG_BOUNDS] * 4)
        return np.clip(res.x, *LOG_BOUNDS)

    def fit(self, splits: Sequence[UserSplit]) -> BetaTrust:
        """Pooled fit, then per-user maximum likelihood or MAP under the population prior."""
        splits = check_splits(splits)
        data = {}
        for s in splits:
            S, F, f, test = _experience(s)
            keep = ~test
            data[s.user] = (S[keep], F[keep], np.clip(f[keep], self.eps, 1 - self.eps))
        reports = np.concatenate([d[2] for d in data.values()])
        if not reports.size:
            raise NotApplicable(f"{self.name} needs training reports; no split has one")
        # start: a Beta with the reports' mean, concentration from their variance, unit weights
        m, v = float(reports.mean()), float(reports.var())
        kappa = min(max(m * (1 - m) / v - 1 if v > 0 else 10.0, 0.5), 100.0)
        start = np.log([m * kappa, (1 - m) * kappa, 1.0, 1.0])
        used = [d for d in data.values() if d[2].size]
        self.pooled_ = self._minimise(used, start)
        own = {u: self._minimise([d], self.pooled_) for u, d in data.items() if d[2].size}
        if self.prior is None:
            self.log_params_ = {u: own.get(u, self.pooled_) for u in data}
            return self
        several = [own[u] for u, d in data.items() if d[2].size >= 2]
        if len(several) >= 3:
            sd = np.clip(np.std(several, axis=0, ddof=1), *PRIOR_SD_RANGE)
        else:
            sd = np.full(4, DEFAULT_PRIOR_SD)
        self.prior_mean_, self.prior_sd_ = self.pooled_, sd
        self.log_params_ = {u: self._minimise([d], self.pooled_, self.pooled_, sd)
                            if d[2].size else self.pooled_ for u, d in data.items()}
        return self

    def params(self, user: object) -> dict[str, float]:
        """theta of ``user`` by name (natural scale)."""
        return dict(zip(PARAMS, map(float, np.exp(self._logp(user)))))

    def _logp(self, user: object) -> np.ndarray:
        if not hasattr(self, "log_params_"):
            raise RuntimeError(f"{self.name}.predict called before fit")
        if user not in self.log_params_:
            raise ValueError(f"{self.name} was not fitted to user {user!r}")
        return self.log_params_[user]

    def predict(self, split: UserSplit) -> Forecast:
        """The Beta at each test report: its mean and its mass on the GRID bins."""
        logp = self._logp(split.user)
        S, F, _, test = _experience(split)
        al, be = _alpha_beta(logp, S[test], F[test])
        probs = bin_masses(al, be)
        total = probs.sum(axis=1, keepdims=True)
        probs = np.divide(probs, total, out=np.full_like(probs, 1.0 / GRID.size),
                          where=total > 0)
        return Forecast(point=al / (al + be), probs=probs)


def bin_masses(al: np.ndarray, be: np.ndarray) -> np.ndarray:
    """Mass (n, len(GRID)) of Beta(al, be) on each bin of GRID: differences of the CDF below
    the median and of the survival function above it. A difference of two CDF values near 1
    cancels (a mass below 1e-16 there would come out 0, and its report "impossible")."""
    edges = np.linspace(0.0, 1.0, GRID.size + 1)
    args = (edges[None, :], al[:, None], be[:, None])
    lower = np.diff(stats.beta.cdf(*args), axis=1)
    sf = stats.beta.sf(*args)
    upper = -np.diff(sf, axis=1)
    return np.maximum(np.where(sf[:, :-1] < 0.5, upper, lower), 0.0)


__all__ = ["BetaTrust", "DEFAULT_PRIOR_SD", "LOG_BOUNDS", "PRIOR_SD_RANGE", "bin_masses",
           "neg_loglik"]
