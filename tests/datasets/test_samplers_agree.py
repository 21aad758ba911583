"""datasets.sample_user and the tests' independent sampler draw from the same CPDs (eqs 5.1-5.4).

The two share no code: ``sample_user`` builds on optimo.cpds, ``independent_sampler`` on scipy
and the thesis equations. Their performance processes differ by design, so they are compared
on what both condition on, with the same Θ:

* trust increments given (p_k, p_{k-1}): the two least-squares fits of eq 5.1's drift (Wald
  two-sample test), the residual variances (F test) and, for flawless windows after flawless
  windows, the increments themselves (two-sample Kolmogorov-Smirnov);
* trust pressed against the bound 1: each step's probability integral transform under eq 5.1
  (scipy's truncated normal), i.i.d. uniform for a Markov chain drawn from it: each sampler
  against the uniform, and the two against each other;
* interventions given (t_k, Δt_k, e_k): the two logistic regressions (Wald two-sample test),
  and each sampler's counts per trust band against eq 5.2 (chi-square);
* critiques given Δt_k: each sampler's counts per Δt band and outcome against eq 5.3
  (Pearson chi-square);
* feedback given t_k: probability integral transforms under eq 5.4, as for the bound.

Every test rejects at level ALPHA = 1e-3; with the 14 p-values below, a correct pair of
samplers fails this file with probability at most 1.4 % over random seeds (the seeds are
fixed, so the outcome is reproducible).
"""

import numpy as np
import pytest
import statsmodels.api as sm
from scipy import stats

from datasets import sample_user

import independent_sampler as ind

ALPHA = 1e-3
PARAMS = ind.BASE


@pytest.fixture(scope="module")
def samples():
    """2000 windows from each sampler: (evidence, trust) pairs."""
    user = sample_user(PARAMS, seed=31, sessions=10, session_s=600.0)
    ours = ind.sample_evidence(PARAMS, sessions=10, windows_per_session=200, rng=32)
    return {"sample_user": (user.evidence, user.trust), "independent": ours}


def previous(p):
    return np.concatenate([[p[0]], p[:-1]])


def wald_two_sample(a, b) -> float:
    """p-value of equal coefficients for two independent fits (statsmodels results)."""
    d = a.params - b.params
    stat = d @ np.linalg.solve(a.cov_params() + b.cov_params(), d)
    return float(stats.chi2.sf(stat, d.size))


def transition_pit(ev, trust) -> np.ndarray:
    """F(t_k | t_{k-1}, p_k, p_{k-1}) under eq 5.1, by scipy's truncated normal."""
    s = PARAMS.sigma_t
    mu = trust[:-1] + PARAMS.w_tb + PARAMS.w_tp * ev.p + PARAMS.w_td * (ev.p - previous(ev.p))
    return stats.truncnorm.cdf(trust[1:], -mu / s, (1 - mu) / s, loc=mu, scale=s)


def test_trust_increments_given_performance_agree(samples):
    fits, flawless = {}, {}
    for name, (ev, trust) in samples.items():
        inside = (trust[:-1] > 0.1) & (trust[:-1] < 0.9)      # truncation 20 sigma_t away
        x = sm.add_constant(np.column_stack([ev.p, ev.p - previous(ev.p)])[inside])
        fits[name] = sm.OLS(np.diff(trust)[inside], x).fit()
        both = inside & (ev.p == 1) & (previous(ev.p) == 1)
        flawless[name] = np.diff(trust)[both]
        assert both.sum() > 100
    a, b = fits.values()
    assert wald_two_sample(a, b) > ALPHA
    f = a.scale / b.scale
    assert 2 * min(stats.f.cdf(f, a.df_resid, b.df_resid),
                   stats.f.sf(f, a.df_resid, b.df_resid)) > ALPHA
    assert stats.ks_2samp(*flawless.values()).pvalue > ALPHA


def test_trust_at_the_upper_bound_agrees():
    # a flawless agent from t_0 = 0.98: trust presses against 1 for 300 windows
    user = sample_user(PARAMS, seed=33, sessions=1, session_s=900.0, session_fail=[0.0],
                       prior=0.98)
    ours = ind.sample_evidence(PARAMS, sessions=1, windows_per_session=300, rng=34, t0=0.98,
                               fail_frac=(0.0, 0.0))
    pits = []
    for ev, trust in ((user.evidence, user.trust), ours):
        assert np.all(ev.p == 1.0) and np.mean(trust > 0.99) > 0.5
        pits.append(transition_pit(ev, trust))
        assert stats.kstest(pits[-1], "uniform").pvalue > ALPHA
    assert stats.ks_2samp(*pits).pvalue > ALPHA


def test_interventions_given_trust_agree(samples):
    fits = {}
    for name, (ev, trust) in samples.items():
        t, dt = trust[1:], np.diff(trust)
        fits[name] = sm.Logit(ev.i, sm.add_constant(np.column_stack([t, dt, ev.e]))).fit(disp=0)
        # counts per trust band against eq 5.2, evaluated at each window's own t, Δt, e
        prob = ind.intervention_prob(PARAMS, t, dt, ev.e)
        band = np.minimum((t * 5).astype(int), 4)
        chi2 = 0.0
        for b in range(5):
            m = band == b
            chi2 += (ev.i[m].sum() - prob[m].sum()) ** 2 / (prob[m] * (1 - prob[m])).sum()
        assert stats.chi2.sf(chi2, 5) > ALPHA, name
    assert wald_two_sample(*fits.values()) > ALPHA


def test_critique_frequencies_given_trust_change_agree(samples):
    for name, (ev, trust) in samples.items():
        seen = ~np.isnan(ev.c)
        dt, c = np.diff(trust)[seen], ev.c[seen]
        probs = ind.critique_probs(PARAMS, dt)
        band = np.searchsorted(np.quantile(dt, [0.25, 0.5, 0.75]), dt)
        observed = np.array([[np.sum((band == b) & (c == v)) for v in (-1, 0, 1)]
                             for b in range(4)])
        expected = np.array([probs[band == b].sum(axis=0) for b in range(4)])
        assert expected.min() > 5
        chi2 = ((observed - expected) ** 2 / expected).sum()
        assert stats.chi2.sf(chi2, 8) > ALPHA, name
        assert observed[0, 0] > observed[0, 2] and observed[3, 2] > observed[3, 0]


def test_feedback_given_trust_agrees():
    # one window per session, so every window ends a session and carries a report
    user = sample_user(PARAMS, seed=35, sessions=300, session_s=3.0)
    ours = ind.sample_evidence(PARAMS, sessions=300, windows_per_session=1, rng=36)
    s, pits = PARAMS.sigma_f, []
    for ev, trust in ((user.evidence, user.trust), ours):
        t = trust[1:]
        assert not np.isnan(ev.f).any()
        pits.append(stats.truncnorm.cdf(ev.f, -t / s, (1 - t) / s, loc=t, scale=s))
        assert stats.kstest(pits[-1], "uniform").pvalue > ALPHA
    assert stats.ks_2samp(*pits).pvalue > ALPHA
