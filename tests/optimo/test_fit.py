"""Personalisation: the likelihood gradient, the M-step blocks, hard EM and parameter recovery."""

import numpy as np
import pytest

import datasets
import optimo
from optimo import em
from optimo.params import PERSONAL

from optimo_cases import MODERATE, random_evidence


@pytest.mark.parametrize("params", [MODERATE, MODERATE.replace(w_tb=0.02, b_c=0.001, k_c=2000.0),
                                    MODERATE.replace(w_ib=-20.0, w_it=30.0, o_c=0.0)])
def test_likelihood_gradient_matches_finite_differences(params):
    ev = random_evidence(np.random.default_rng(7), 30)
    backend = optimo.HistogramBackend(bins=150)
    _, grad = em.loglik_gradient([ev], params, backend)
    theta = params.vector()
    for n, name in enumerate(PERSONAL):
        h = 1e-6 * max(abs(theta[n]), 1e-2)
        up, down = theta.copy(), theta.copy()
        up[n] += h
        down[n] = max(down[n] - h, optimo.BOUNDS[name][0])
        f_up = optimo.OPTIMo(params.with_vector(up), backend).filter(ev).loglik
        f_dn = optimo.OPTIMo(params.with_vector(down), backend).filter(ev).loglik
        numeric = (f_up - f_dn) / (up[n] - down[n])
        assert grad[n] == pytest.approx(numeric, rel=1e-4, abs=1e-6), name


def test_intervention_m_step_equals_logistic_regression():
    sm = pytest.importorskip("statsmodels.api")
    rng = np.random.default_rng(1)
    K = 400
    t = np.clip(0.5 + 0.1 * np.cumsum(rng.normal(0, 0.05, K + 1)), 0.01, 0.99)
    e = (rng.uniform(size=K) < 0.2).astype(float)
    X = np.column_stack([np.ones(K), t[1:], t[1:] - t[:-1], e])
    z = X @ np.array([1.0, -3.0, -40.0, 1.5])
    i = (rng.uniform(size=K) < 1 / (1 + np.exp(-z))).astype(float)
    ev = optimo.Evidence.from_arrays(np.ones(K), i=i, e=e)
    new = em.m_step([ev], [t], MODERATE)
    ref = sm.Logit(i, X).fit(disp=0).params
    got = [new.w_ib, new.w_it, new.w_id, new.w_ie]
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-3)


def test_transition_m_step_equals_least_squares_away_from_bounds():
    rng = np.random.default_rng(2)
    K = 300
    p = rng.uniform(size=K).round(1)
    p_prev = np.concatenate([[p[0]], p[:-1]])
    steps = -0.002 + 0.004 * p + 0.003 * (p - p_prev) + rng.normal(0, 0.005, K)
    t = 0.5 + np.concatenate([[0.0], np.cumsum(steps)])
    t = 0.5 + (t - t.mean()) * 0.3 / np.ptp(t)        # keep the path well inside [0, 1]
    ev = optimo.Evidence.from_arrays(p)
    new = em.m_step([ev], [t], MODERATE)
    X = np.column_stack([np.ones(K), p, p - p_prev])
    ref, *_ = np.linalg.lstsq(X, np.diff(t), rcond=None)
    np.testing.assert_allclose([new.w_tb, new.w_tp, new.w_td], ref, rtol=1e-5, atol=1e-8)


@pytest.fixture(scope="module")
def sampled_user():
    user = datasets.sample_user(datasets.synthetic.cohort_base(), window_s=3.0, sessions=10,
                                session_s=60.0, seed=3)
    return user, user.evidence.sessions(0, 5), user.evidence.sessions(5, 10)


def test_hard_em_runs_and_is_deterministic(sampled_user):
    _, train, _ = sampled_user
    a = optimo.fit(train, restarts=2, seed=4, method="hard", max_iter=15, bins=100)
    b = optimo.fit(train, restarts=2, seed=4, method="hard", max_iter=15, bins=100)
    assert a.params == b.params
    assert a.summary["method"] == "hard" and len(a.summary["restart_logliks"]) == 2
    assert a.summary["loglik"] == max(a.summary["restart_logliks"])
    # the winner's likelihood is that of its parameters
    assert optimo.OPTIMo(a.params, optimo.HistogramBackend(100)).filter(train).loglik == (
        pytest.approx(a.summary["loglik"], rel=1e-9))


def test_personalised_model_reaches_true_likelihood_and_predicts_like_it(sampled_user):
    """The issue's recovery check: 10 sessions of 60 s at W = 3 s, fit on the first five."""
    user, train, test = sampled_user
    fitted = optimo.fit(train, restarts=10, seed=0, window_s=3.0)
    truth = optimo.OPTIMo(user.params)
    assert fitted.filter(train).loglik >= truth.filter(train).loglik - 0.5
    got, ref = optimo.evaluate(fitted, train, test), optimo.evaluate(truth, train, test)
    assert got.acc_i >= ref.acc_i - 0.05
    assert got.logloss_i <= ref.logloss_i + 0.15
    assert got.acc_c >= ref.acc_c - 0.15
    assert got.rmse_f <= ref.rmse_f + 0.1


def test_side_by_side_restarts_are_deterministic_and_their_winner_is_exact(sampled_user):
    # the restarts climb in lockstep threads; nothing about the result may depend on timing
    _, train, _ = sampled_user
    kw = dict(restarts=5, seed=2, window_s=3.0, bins=120, coarse_bins=40,
              prior_sd={"k_c": 1000.0})
    a, b = optimo.fit(train, **kw), optimo.fit(train, **kw)
    assert a.params == b.params
    assert a.summary["restart_logliks"] == b.summary["restart_logliks"]
    assert a.summary["restarts"] == 5 and len(a.summary["refined_logliks"]) <= 2
    # the reported objective is the exact backend's likelihood plus the prior's log density
    exact = optimo.OPTIMo(a.params, optimo.HistogramBackend(120)).filter(train).loglik
    assert a.summary["loglik"] == pytest.approx(exact - 0.5 * (a.params.k_c / 1000.0) ** 2,
                                                rel=1e-9)


def test_hard_em_then_likelihood_ascent(sampled_user):
    _, train, _ = sampled_user
    hard = optimo.fit(train, restarts=2, seed=4, method="hard", max_iter=8, bins=100)
    both = optimo.fit(train, restarts=2, seed=4, method="hard+ml", max_iter=8, bins=100,
                      coarse_bins=None)
    assert both.summary["method"] == "hard+ml" and both.summary["restarts"] == 2
    # the ascent starts from each hard-EM result, so it can only climb
    assert both.summary["loglik"] >= hard.summary["loglik"] - 1e-9
    exact = optimo.OPTIMo(both.params, optimo.HistogramBackend(100)).filter(train).loglik
    assert both.summary["loglik"] == pytest.approx(exact, rel=1e-9)


def test_pooled_fit_and_map_prior(sampled_user):
    _, train, test = sampled_user
    pooled = optimo.fit([train, test], restarts=1, seed=1, coarse_bins=None, bins=100,
                        max_ml_iter=40)
    total = sum(optimo.OPTIMo(pooled.params, optimo.HistogramBackend(100)).filter(s).loglik
                for s in (train, test))
    assert total == pytest.approx(pooled.summary["loglik"], rel=1e-9)
    assert pooled.summary["sequences"] == 2
    strong = {n: 1e-4 for n in ("w_ib", "w_it", "w_id", "w_ie")}
    shrunk = optimo.fit(train, restarts=1, seed=1, coarse_bins=None, bins=100, max_ml_iter=40,
                        prior_sd=strong)
    assert max(abs(shrunk.params.w_ib), abs(shrunk.params.w_it), abs(shrunk.params.w_id),
               abs(shrunk.params.w_ie)) < 1e-2


def test_fit_rejects_bad_arguments(sampled_user):
    _, train, _ = sampled_user
    with pytest.raises(ValueError, match="method"):
        optimo.fit(train, method="soft")
    with pytest.raises(ValueError, match="prior_sd"):
        optimo.fit(train, prior_sd={"w_xx": 1.0})
    with pytest.raises(ValueError, match="non-empty"):
        optimo.fit([])
