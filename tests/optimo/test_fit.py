"""Personalisation: the likelihood gradient, the M-step blocks, hard EM and parameter recovery."""

import numpy as np
import pytest

import datasets
import optimo
from optimo import em, population
from optimo.params import PERSONAL

from optimo_cases import MODERATE, random_evidence


@pytest.mark.parametrize("params", [MODERATE, MODERATE.replace(w_tb=0.02, b_c=0.001, k_c=2000.0),
                                    MODERATE.replace(w_ib=-20.0, w_it=30.0, o_c=0.0)])
def test_likelihood_gradient_matches_finite_differences(params):
    ev = random_evidence(np.random.default_rng(7), 30)
    backend = optimo.HistogramBackend(bins=150)
    _, grad = em.loglik_gradient([ev], params, backend, noise=True)
    for n, name in ((10, "sigma_t"), (11, "sigma_f")):
        value = getattr(params, name)
        h = 1e-6 * value
        f = [optimo.OPTIMo(params.replace(**{name: x}), backend).filter(ev).loglik
             for x in (value + h, value - h)]
        assert grad[n] == pytest.approx((f[0] - f[1]) / (2 * h), rel=1e-5), name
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


def test_m_step_uses_the_prior_performance_for_the_first_step():
    # with p_prev0 the first step's change in performance is p_1 - p_prev0, as in the likelihood
    rng = np.random.default_rng(5)
    K = 200
    p = rng.uniform(size=K).round(1)
    p_prev = np.concatenate([[0.3], p[:-1]])
    steps = 0.001 + 0.002 * p + 0.01 * (p - p_prev) + rng.normal(0, 0.005, K)
    t = 0.5 + np.concatenate([[0.0], np.cumsum(steps)])
    t = 0.5 + (t - t.mean()) * 0.3 / np.ptp(t)
    ev = optimo.Evidence.from_arrays(p)
    X = np.column_stack([np.ones(K), p, p - p_prev])
    ref, *_ = np.linalg.lstsq(X, np.diff(t), rcond=None)
    new = em.m_step([ev], [t], MODERATE, p_prev0=0.3)
    np.testing.assert_allclose([new.w_tb, new.w_tp, new.w_td], ref, rtol=1e-5, atol=1e-8)
    old = em.m_step([ev], [t], MODERATE)
    assert abs(old.w_td - ref[2]) > 1e-6


@pytest.fixture(scope="module")
def sampled_user():
    user = datasets.sample_user(datasets.synthetic.cohort_base(), window_s=3.0, sessions=10,
                                session_s=60.0, seed=3)
    return user, user.evidence.sessions(0, 5), user.evidence.sessions(5, 10)


def exact_loglik(params, ev, bins=300):
    seqs = [ev] if isinstance(ev, optimo.Evidence) else ev
    return sum(optimo.OPTIMo(params, optimo.HistogramBackend(bins)).filter(s).loglik
               for s in seqs)


def test_hard_em_is_deterministic_and_reports_its_winners_likelihood(sampled_user):
    _, train, _ = sampled_user
    a = optimo.fit(train, restarts=2, seed=4, method="hard", max_iter=15, bins=100)
    b = optimo.fit(train, restarts=2, seed=4, method="hard", max_iter=15, bins=100)
    assert a.params == b.params
    assert a.summary["method"] == "hard" and len(a.summary["restart_objectives"]) == 2
    assert a.summary["population"] == "none" and a.summary["log_prior"] == 0.0
    assert a.summary["loglik"] == pytest.approx(exact_loglik(a.params, train, 100), rel=1e-9)


def test_map_fit_reports_its_objective_and_is_a_local_maximum(sampled_user):
    # the objective is the exact likelihood plus the population's log density, recomputed here
    # from the returned parameters; no coordinate step of the natural scale improves on it
    _, train, _ = sampled_user
    pop = optimo.default_population()
    model = optimo.fit(train, restarts=3, seed=2, bins=120, coarse_bins=40)
    u = population.to_natural(model.params.vector())

    def objective(x):
        params = model.params.with_vector(population.from_natural(x))
        return exact_loglik(params, train, 120) + float(pop.log_density(x)[0])

    best = objective(u)
    assert model.summary["objective"] == pytest.approx(best, rel=1e-9)
    assert model.summary["loglik"] == pytest.approx(exact_loglik(model.params, train, 120),
                                                    rel=1e-9)
    for j in range(len(u)):
        for step in (-0.01, 0.01):
            x = u.copy()
            x[j] += step
            assert objective(x) <= best + 1e-6, optimo.PERSONAL[j]
    assert len(model.summary["restart_params"]) == 3


def test_side_by_side_restarts_are_deterministic(sampled_user):
    # the restarts climb in lockstep threads; nothing about the result may depend on timing
    _, train, _ = sampled_user
    kw = dict(restarts=5, seed=2, window_s=3.0, bins=120, coarse_bins=40,
              prior_sd={"k_c": 1000.0})
    a, b = optimo.fit(train, **kw), optimo.fit(train, **kw)
    assert a.params == b.params
    assert a.summary["restart_objectives"] == b.summary["restart_objectives"]
    assert a.summary["restarts"] == 5 and len(a.summary["refined_objectives"]) <= 2
    # the reported objective includes the raw-scale prior on k_c
    u = population.to_natural(a.params.vector())
    expected = (exact_loglik(a.params, train, 120) - 0.5 * (a.params.k_c / 1000.0) ** 2
                + float(optimo.default_population().log_density(u)[0]))
    assert a.summary["objective"] == pytest.approx(expected, rel=1e-9)


def test_hard_em_then_ascent_reports_the_exact_objective(sampled_user):
    _, train, _ = sampled_user
    both = optimo.fit(train, restarts=2, seed=4, method="hard+ml", max_iter=8, bins=100,
                      coarse_bins=None, population=None)
    assert both.summary["method"] == "hard+ml" and both.summary["restarts"] == 2
    assert both.summary["loglik"] == pytest.approx(exact_loglik(both.params, train, 100),
                                                   rel=1e-9)
    assert both.summary["objective"] == both.summary["loglik"]


def test_pooled_fit_and_map_prior(sampled_user):
    _, train, test = sampled_user
    pooled = optimo.fit([train, test], restarts=1, seed=1, coarse_bins=None, bins=100,
                        max_ml_iter=40, population=None)
    assert exact_loglik(pooled.params, [train, test], 100) == pytest.approx(
        pooled.summary["loglik"], rel=1e-9)
    assert pooled.summary["sequences"] == 2
    strong = {n: 1e-4 for n in ("w_ib", "w_it", "w_id", "w_ie")}
    shrunk = optimo.fit(train, restarts=1, seed=1, coarse_bins=None, bins=100, max_ml_iter=40,
                        prior_sd=strong, population=None)
    assert max(abs(shrunk.params.w_ib), abs(shrunk.params.w_it), abs(shrunk.params.w_id),
               abs(shrunk.params.w_ie)) < 1e-2


def test_one_window_per_session_fits_with_long_windows():
    # Table 5-2's coarse model: one 150-s window per 60-s session
    user = datasets.sample_user(datasets.synthetic.cohort_base(), window_s=3.0, sessions=8,
                                seed=1)
    ev = optimo.windows(user.frames, window_s=150.0)
    assert len(ev) == 8
    model = optimo.fit(ev, restarts=3, seed=0, window_s=150.0, bins=100, coarse_bins=40)
    assert model.window_s == 150.0
    assert np.isfinite(model.summary["loglik"])
    # the random starts were drawn inside the bounds, which a window of 150 s scales past
    assert all(abs(p["w_tp"]) <= 1.0 for p in model.summary["restart_params"])
    assert abs(em.random_params(np.random.default_rng(0), window_s=150.0).w_tp) <= 1.0


def test_fit_rejects_bad_arguments(sampled_user):
    _, train, _ = sampled_user
    with pytest.raises(ValueError, match="method"):
        optimo.fit(train, method="soft")
    with pytest.raises(ValueError, match="prior_sd"):
        optimo.fit(train, prior_sd={"w_xx": 1.0})
    with pytest.raises(ValueError, match="non-empty"):
        optimo.fit([])
    with pytest.raises(ValueError, match="sigma_t"):
        optimo.fit(train, init=[MODERATE.replace(sigma_t=0.01)])
    with pytest.raises(ValueError, match="windows"):
        optimo.fit(train, population=optimo.default_population(3.0), window_s=6.0)
    with pytest.raises(ValueError, match="hard EM"):
        optimo.fit(train, method="hard", population=optimo.default_population())
    with pytest.raises(ValueError, match="population"):
        optimo.fit(train, population="cohort")


def test_noise_scales_fitted_with_theta():
    # trust that wanders with sigma_t = 0.04: the fitted scale lands near it, not at 0.005. One
    # user's critiques and interventions see trust changes only relative to their own offsets
    # and slopes, so the scale is pinned by the feedback: three users' twelve reports, pooled
    base = datasets.synthetic.cohort_base().replace(sigma_t=0.04)
    ev = [u.evidence for u in datasets.sample_cohort(3, seed=2, base=base, sessions=4)]
    model = optimo.fit(ev, restarts=3, seed=0, sigma_t="fit", bins=100, coarse_bins=40)
    assert model.summary["noise_fitted"] == ["sigma_t"] and model.summary["engine"] == "grouped"
    assert 0.02 < model.params.sigma_t < 0.08 and model.params.sigma_f == pytest.approx(0.1)
    pop = optimo.default_population(3.0, 0.005, 0.1)
    u = population.to_natural(np.concatenate([model.params.vector(), [model.params.sigma_t,
                                                                       model.params.sigma_f]]))
    free = np.array([True] * 11 + [False])
    expected = exact_loglik(model.params, ev, 100) + float(pop.log_density(u, free)[0])
    assert model.summary["objective"] == pytest.approx(expected, rel=1e-9)


def test_objective_gradient_in_the_noise_coordinates():
    from optimo.fitting import Objective

    ev = datasets.sample_user(MODERATE, sessions=2, seed=6).evidence
    pop = optimo.default_population()
    obj = Objective([ev], 80, 0.01, 0.08, None, pop, {}, fit_noise=(True, True))
    u = obj.point(MODERATE.replace(sigma_t=0.01, sigma_f=0.08))
    value, grad, _ = obj(u[None])
    for j in (0, 4, 8, 10, 11):
        h = 1e-5
        up, down = u.copy(), u.copy()
        up[j] += h
        down[j] -= h
        numeric = (obj(up[None])[0][0] - obj(down[None])[0][0]) / (2 * h)
        assert grad[0, j] == pytest.approx(numeric, rel=1e-4, abs=1e-6), j
    # and the value is the exact backend's likelihood plus the population's log density
    params = obj.params(u)
    assert params.sigma_t == pytest.approx(0.01) and params.sigma_f == pytest.approx(0.08)
    assert value[0] == pytest.approx(exact_loglik(params, ev, 80)
                                     + float(pop.log_density(u)[0]), rel=1e-9)


def test_the_likelihood_ceiling_bounds_every_likelihood():
    # the climbs skip points whose prior alone puts them below reach; that relies on this bound
    from optimo.fitting import Objective

    rng = np.random.default_rng(11)
    ev = random_evidence(rng, 20, pf=0.5)
    obj = Objective([ev], 60, 0.005, 0.1, None, None, {}, fit_noise=(True, True))
    lo, hi = population.natural_bounds(12)
    points = lo + (hi - lo) * rng.uniform(size=(40, 12))
    points[:20] = optimo.default_population().sample(rng, 20, 12)    # ordinary ones too
    ceiling = obj.ceiling(population.from_natural(points))
    for u, top in zip(points, ceiling):
        try:
            ll = exact_loglik(obj.params(u), ev, 60)
        except optimo.ImpossibleEvidenceError:
            continue
        assert ll <= top, obj.params(u)


def test_no_reversion_is_not_reported_as_a_bound():
    from optimo.fitting import on_bounds
    from optimo.population import NAMES, natural_bounds

    lo, hi = natural_bounds(len(NAMES))
    u = 0.5 * (lo + hi)
    j = NAMES.index("w_tr")
    u[j] = lo[j]                       # w_tr = 0: the thesis's model
    assert on_bounds(u) == []
    u[j] = hi[j]
    assert on_bounds(u) == ["w_tr"]
    u[0] = lo[0]
    assert on_bounds(u) == [NAMES[0], "w_tr"]
