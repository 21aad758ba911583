"""Beta trust (after Guo & Yang 2021): the update, the likelihood and the fits by hand."""

import numpy as np
import pytest
from scipy import integrate, optimize, stats

from analysis.baselines.base import NotApplicable
from analysis.baselines.beta import LOG_BOUNDS, BetaTrust, bin_masses, neg_loglik


def test_likelihood_against_scipy():
    rng = np.random.default_rng(0)
    S, F = np.cumsum(rng.random(8)), np.cumsum(rng.random(8))
    f = rng.uniform(0.05, 0.95, 8)
    logp = np.log([1.5, 2.5, 0.7, 1.3])
    a0, b0, ws, wf = np.exp(logp)
    nll, grad = neg_loglik(logp, S, F, f)
    assert nll == pytest.approx(-stats.beta.logpdf(f, a0 + ws * S, b0 + wf * F).sum())
    num = optimize.approx_fprime(logp, lambda v: neg_loglik(v, S, F, f)[0], 1e-7)
    np.testing.assert_allclose(grad, num, rtol=1e-4, atol=1e-5)


def _trial_log(make_log, outcomes, reports):
    """One session per outcome (one frame like a VR trial, or a list of frames), each ending in
    its report."""
    return make_log([{"ok": np.atleast_1d(np.asarray(ok, dtype=float)), "feedback": f}
                     for ok, f in zip(outcomes, reports)])


def test_bin_masses_by_quadrature_in_both_tails():
    # concentrated Betas whose far bins hold 1e-20 .. 1e-100 of the mass: CDF differences
    # near 1 cancel to 0 there (the report would be "impossible"); quadrature of the density
    # over each bin is the oracle
    al, be = np.array([2000.0, 3.0, 40.0]), np.array([10.0, 900.0, 40.0])
    masses = bin_masses(al, be)
    assert masses.shape == (3, 100) and np.allclose(masses.sum(axis=1), 1.0)
    for r, j in [(0, 95), (0, 90), (1, 3), (1, 5), (2, 30), (2, 50), (2, 80)]:
        want = integrate.quad(stats.beta(al[r], be[r]).pdf, j / 100, (j + 1) / 100,
                              epsabs=0, epsrel=1e-10)[0]
        assert want > 1e-120
        assert masses[r, j] == pytest.approx(want, rel=1e-7, abs=0), (r, j)


def test_update_and_forecast_by_hand(make_log, make_split):
    # sessions of 4 frames: success fractions 1, 0.5, 0.25, then tests 0.75 and 0
    oks = [[1, 1, 1, 1], [1, 0, 1, 0], [0, 0, 1, 0], [1, 1, 0, 1], [0, 0, 0, 0]]
    split = make_split(_trial_log(make_log, oks, [0.8, 0.6, 0.4, 0.9, 0.1]), 3, initial_f=0.7)
    model = BetaTrust(prior=None).fit([split])
    p = model.params("u")
    # cumulative successes and failures at the two test reports (training sessions included)
    S = np.array([1 + 0.5 + 0.25 + 0.75, 1 + 0.5 + 0.25 + 0.75 + 0])
    F = np.array([0 + 0.5 + 0.75 + 0.25, 0 + 0.5 + 0.75 + 0.25 + 1])
    al, be = p["alpha_0"] + p["w_s"] * S, p["beta_0"] + p["w_f"] * F
    fc = model.predict(split)
    np.testing.assert_allclose(fc.point, al / (al + be))
    # bin masses: integrate the density over a few bins
    for j in (0, 37, 99):
        mass = integrate.quad(lambda t: stats.beta.pdf(t, al[1], be[1]), j / 100, (j + 1) / 100)
        assert fc.probs[1, j] == pytest.approx(mass[0], rel=1e-6, abs=1e-12)
    # the fit is a maximum of the clipped-report likelihood: no other optimiser does better
    S_tr, F_tr = np.array([0, 1, 1.5, 1.75]), np.array([0, 0, 0.5, 1.25])
    f_tr = np.array([0.7, 0.8, 0.6, 0.4])
    best = neg_loglik(np.log(list(p.values())), S_tr, F_tr, f_tr)[0]
    rng = np.random.default_rng(1)
    for x0 in rng.uniform(-2, 2, (5, 4)):
        res = optimize.minimize(lambda v: neg_loglik(np.clip(v, *LOG_BOUNDS), S_tr, F_tr, f_tr)[0],
                                x0, method="Nelder-Mead", options={"maxiter": 4000,
                                                                   "xatol": 1e-8, "fatol": 1e-10})
        assert best <= res.fun + 1e-6


def test_maximum_likelihood_recovers_parameters(make_log, make_split):
    # one VR-like user with many trials whose reports are drawn from the model
    rng = np.random.default_rng(5)
    truth = np.array([3.0, 2.0, 0.4, 0.8])
    oks = rng.random(400) < 0.6
    S, F = np.cumsum(oks), np.cumsum(~oks)
    f = rng.beta(truth[0] + truth[2] * S, truth[1] + truth[3] * F)
    split = make_split(_trial_log(make_log, oks.astype(float), f), 390)
    got = np.array(list(BetaTrust(prior=None, eps=1e-6).fit([split]).params("u").values()))
    np.testing.assert_allclose(got, truth, rtol=0.25)


def test_population_prior_is_a_map(make_log, make_split):
    rng = np.random.default_rng(7)
    splits = []
    for j in range(6):
        oks = rng.random(12) < 0.5
        S, F = np.cumsum(oks), np.cumsum(~oks)
        f = rng.beta(2 + 0.5 * S, 2 + 0.5 * F)
        log = make_log([{"ok": [float(o)], "feedback": v} for o, v in zip(oks, f)], user=j)
        splits.append(make_split(log, 2 if j == 0 else 8))  # user 0: two reports only
    pop = BetaTrust("population").fit(splits)
    ml = BetaTrust(None).fit(splits)
    np.testing.assert_allclose(pop.prior_mean_, ml.pooled_, atol=1e-6)
    assert np.all((pop.prior_sd_ >= 0.25) & (pop.prior_sd_ <= 2.0))
    # user 0's MAP minimises NLL + the Gaussian penalty (checked with another optimiser)
    s0 = splits[0]
    S0 = np.array([s0.train["agent_ok"].iloc[0], s0.train["agent_ok"].sum()])
    F0 = np.array([1 - s0.train["agent_ok"].iloc[0], (1 - s0.train["agent_ok"]).sum()])
    f0 = np.clip(s0.train["feedback"].to_numpy(), 0.01, 0.99)

    def objective(v):
        v = np.clip(v, *LOG_BOUNDS)
        z = (v - pop.prior_mean_) / pop.prior_sd_
        return neg_loglik(v, S0, F0, f0)[0] + 0.5 * z @ z

    ref = optimize.minimize(objective, pop.prior_mean_, method="Nelder-Mead",
                            options={"maxiter": 8000, "xatol": 1e-9, "fatol": 1e-12})
    assert objective(pop.log_params_[0]) <= ref.fun + 1e-6
    # the prior keeps user 0 closer to the population than maximum likelihood does
    assert (np.abs(pop.log_params_[0] - pop.prior_mean_).sum()
            < np.abs(ml.log_params_[0] - pop.prior_mean_).sum())


def test_edges_and_fallbacks(make_log, make_split):
    # reports of exactly 0 and 1 are clipped, so the fit stays finite
    split = make_split(_trial_log(make_log, [1, 0, 1, 1, 0], [1.0, 0.0, 1.0, 1.0, 0.0]), 3,
                       initial_f=1.0)
    fc = BetaTrust(None).fit([split]).predict(split)
    assert np.all(np.isfinite(fc.point)) and np.allclose(fc.probs.sum(axis=1), 1)
    # a user without a training report gets the pooled fit (ML) or the prior mean
    silent = make_split(make_log([{"ok": [1.0]}, {"ok": [0.0], "feedback": 0.3}], user="s"), 1)
    for prior in (None, "population"):
        model = BetaTrust(prior).fit([split, silent])
        np.testing.assert_array_equal(model.log_params_["s"], model.pooled_)
    # no report anywhere: nothing to fit
    with pytest.raises(NotApplicable, match="training reports"):
        BetaTrust().fit([silent])
    with pytest.raises(ValueError, match="prior"):
        BetaTrust(prior="flat")
    with pytest.raises(ValueError, match="eps"):
        BetaTrust(eps=0.0)


def test_cohorts_and_vr(check_forecasts, cohort_splits, reputation_splits, vr_splits):
    for prior in (None, "population"):
        check_forecasts(BetaTrust(prior), cohort_splits)
        check_forecasts(BetaTrust(prior), reputation_splits)
    check_forecasts(BetaTrust("population"), vr_splits[:40])
