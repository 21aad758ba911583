"""The batched likelihood equals the exact histogram backend, row by row, or says it cannot.

Two references: the histogram backend (likelihood and gradient, through em.loglik_gradient) and,
for the likelihood, ``independent_sampler.grid_loglik``, a full-grid log-space recursion whose
CPDs are written out from eqs 5.1-5.4 without optimo.cpds. The batched engine and the histogram
backend both build on optimo.cpds, so only the second reference would notice a mistake shared
through it.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import optimo
from optimo import em
from optimo.batched import BatchedLikelihood
from optimo.params import PERSONAL

import independent_sampler as ind
from optimo_cases import MODERATE, random_evidence

#: Parameter sets that stress each part of the engine: moderate ones, Table 5-1's extreme
#: weights, drifts that push the mean far beyond 0 and 1 (mass piles at an end), a step-like
#: critique at the k_c bound, and a steep intervention curve. (With no misclick floor at all,
#: b_c = 0, d loglik / d b_c is unbounded: the two engines then disagree, both rightly so.)
CASES = [
    MODERATE,
    optimo.table_5_1(),
    MODERATE.replace(w_tb=0.25, w_tp=0.15),
    MODERATE.replace(w_tb=-0.4, w_td=-0.3),
    MODERATE.replace(k_c=1e5, b_c=1e-3, o_c=0.02),
    MODERATE.replace(w_id=-20000.0, w_it=300.0),
    MODERATE.replace(w_ib=-20.0, w_it=30.0, o_c=0.0),
]


def _exact(seqs, params, bins, prior=None):
    return em.loglik_gradient(seqs, params, optimo.HistogramBackend(bins), prior)


@pytest.mark.parametrize("bins", [60, 150])
def test_equals_the_exact_backend_on_every_case(bins):
    rng = np.random.default_rng(11)
    seqs = [random_evidence(rng, 40, pi_missing=0.1), random_evidence(rng, 25)]
    lik = BatchedLikelihood(seqs, bins)
    thetas = np.stack([p.vector() for p in CASES])
    ll, grad, ok = lik(thetas)
    assert ok.all()
    for n, params in enumerate(CASES):
        ref_ll, ref_grad = _exact(seqs, params, bins)
        assert ll[n] == pytest.approx(ref_ll, rel=1e-11, abs=1e-9), n
        if bins == 60:
            oracle = sum(ind.grid_loglik(params, ev, bins) for ev in seqs)
            assert ll[n] == pytest.approx(oracle, rel=1e-10, abs=1e-8), n
        # the exact backend drops pair posteriors below 1e-12; agreement is limited by that
        np.testing.assert_allclose(grad[n], ref_grad, rtol=1e-6,
                                   atol=1e-6 * (1 + np.abs(ref_grad).max()), err_msg=str(n))


def test_random_restart_points_and_a_prior_over_t0():
    rng = np.random.default_rng(5)
    ev = random_evidence(rng, 60, pf=0.1)
    prior = optimo.Belief(np.linspace(0.005, 0.995, 100),
                          np.exp(-0.5 * ((np.linspace(0, 1, 100) - 0.7) / 0.1) ** 2), "particles",
                          p=0.4)
    starts = [em.random_params(rng, window_s=3.0) for _ in range(12)]
    lik = BatchedLikelihood([ev], 100, prior=prior)
    ll, grad, ok = lik(np.stack([p.vector() for p in starts]))
    for n, params in enumerate(starts):
        ref_ll, ref_grad = _exact([ev], params, 100, prior)
        assert ok[n]
        assert ll[n] == pytest.approx(ref_ll, rel=1e-11, abs=1e-9)
        if n < 4:   # the prior's p is p_0 of the first step; the oracle reads it the same way
            oracle = ind.grid_loglik(params, ev, 100, prior)
            assert ll[n] == pytest.approx(oracle, rel=1e-10, abs=1e-8)
        np.testing.assert_allclose(grad[n], ref_grad, rtol=1e-6, atol=1e-7)


def test_gradient_matches_finite_differences_of_its_own_likelihood():
    ev = random_evidence(np.random.default_rng(3), 30)
    lik = BatchedLikelihood([ev], 80)
    theta = MODERATE.vector()
    _, grad, _ = lik(theta[None])
    for n, name in enumerate(PERSONAL):
        h = 1e-6 * max(abs(theta[n]), 1e-2)
        up, down = theta.copy(), theta.copy()
        up[n] += h
        down[n] = max(down[n] - h, optimo.BOUNDS[name][0])
        f = lik(np.stack([up, down]))[0]
        assert grad[0, n] == pytest.approx((f[0] - f[1]) / (up[n] - down[n]), rel=1e-4,
                                           abs=1e-6), name


def test_a_row_does_not_depend_on_the_rest_of_the_batch():
    rng = np.random.default_rng(8)
    ev = random_evidence(rng, 50)
    lik = BatchedLikelihood([ev], 100)
    thetas = np.stack([p.vector() for p in CASES])
    together = lik(thetas)
    for n in range(len(CASES)):
        alone = lik(thetas[n:n + 1])
        assert alone[0][0] == pytest.approx(together[0][n], rel=1e-13, abs=1e-12)
        np.testing.assert_allclose(alone[1][0], together[1][n], rtol=1e-10, atol=1e-12)


def test_a_band_it_cannot_certify_is_refused_not_trusted():
    # a step-like critique asks for trust rises far out in the kernel's tail: a narrow band
    # alone cannot hold that mass, and the engine must say so rather than return a number
    ev = random_evidence(np.random.default_rng(4), 40, pc=0.6)
    params = MODERATE.replace(k_c=1e5, b_c=0.0, o_c=0.04)
    narrow = BatchedLikelihood([ev], 150, tails=(1e-16,))
    ll, _, ok = narrow(params.vector()[None])
    ref_ll, _ = _exact([ev], params, 150)
    assert not ok[0] and ll[0] == -np.inf
    # the default sequence of tails widens the band until the bound holds
    ll, _, ok = BatchedLikelihood([ev], 150)(params.vector()[None])
    assert ok[0] and ll[0] == pytest.approx(ref_ll, rel=1e-11)


def test_impossible_evidence_is_not_ok():
    # o_c = 0 and no misclicks make "unchanged" impossible
    ev = optimo.Evidence.from_arrays(p=[1, 1, 1], i=[0, 0, 0], c=[np.nan, 0, np.nan])
    params = MODERATE.replace(o_c=0.0, b_c=0.0)
    ll, grad, ok = BatchedLikelihood([ev], 50)(params.vector()[None])
    assert not ok[0] and ll[0] == -np.inf and np.all(np.isfinite(grad))


def test_rejects_bad_tails():
    ev = random_evidence(np.random.default_rng(0), 5)
    with pytest.raises(ValueError, match="tails"):
        BatchedLikelihood([ev], 50, tails=(0.1,))


def test_sampled_users_and_gradient_against_the_independent_oracle():
    # evidence drawn from the model by the independent sampler, at the true parameters and at
    # points around them; the gradient against central differences of the oracle
    users = ind.sample_cohort(3, seed=21, sessions=2, windows_per_session=15)
    rng = np.random.default_rng(2)
    for params, ev, _ in users:
        points = [params] + [ind.perturb(rng, params, 0.5) for _ in range(3)]
        ll, grad, ok = BatchedLikelihood([ev], 50)(np.stack([p.vector() for p in points]))
        assert ok.all()
        for n, point in enumerate(points):
            assert ll[n] == pytest.approx(ind.grid_loglik(point, ev, 50), rel=1e-10, abs=1e-8)
    params, ev, _ = users[0]
    theta = params.vector()
    grad = BatchedLikelihood([ev], 50)(theta[None])[1][0]
    for n, name in enumerate(PERSONAL):
        h = 1e-5 * abs(theta[n])
        up, down = theta.copy(), theta.copy()
        up[n] += h
        down[n] -= h
        slope = (ind.grid_loglik(params.with_vector(up), ev, 50)
                 - ind.grid_loglik(params.with_vector(down), ev, 50)) / (2 * h)
        assert grad[n] == pytest.approx(slope, rel=1e-6, abs=1e-9), name


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_any_parameters_inside_the_bounds_agree_or_are_refused(seed):
    # parameters drawn over the whole box of BOUNDS (log-uniform magnitudes): the engine must
    # either certify the value of a full-grid log-space recursion or refuse it
    rng = np.random.default_rng(seed)
    ev = random_evidence(rng, 20, pc=0.4)
    thetas = []
    for _ in range(4):
        theta = []
        for name in PERSONAL:
            lo, hi = optimo.BOUNDS[name]
            mag = 10 ** rng.uniform(-4, np.log10(max(abs(lo), abs(hi))))
            theta.append(float(np.clip(rng.choice([-1, 1]) * mag, lo, hi)))
        thetas.append(theta)
    ll, grad, ok = BatchedLikelihood([ev], 40)(np.array(thetas))
    assert np.all(np.isfinite(grad))
    for n, theta in enumerate(thetas):
        ref = ind.grid_loglik(MODERATE.with_vector(np.array(theta)), ev, 40)
        if not np.isfinite(ref):      # impossible evidence: the engine must not certify it
            assert not ok[n]
        elif ok[n]:
            assert ll[n] == pytest.approx(ref, rel=1e-10, abs=1e-8)


def test_a_window_cut_that_later_evidence_favours():
    # Found by the test above: with these extreme parameters windows certified step by step
    # drop mass that the next step favours by about exp(300). The batched engine's first band
    # is refused for it, a wider one certified and right; the histogram backend sees the risk,
    # reruns with its widest windows and agrees too, and so does the online estimator.
    rng = np.random.default_rng(0)
    ev = random_evidence(rng, 20, pc=0.4)
    params = MODERATE.with_vector(np.array([
        0.0647, 0.0003, -0.2878, -0.1112, -0.2743, -61398.9434, -160.5201, 0.0, 5862.4863,
        0.0063]))
    truth = ind.grid_loglik(params, ev, 40)
    assert not BatchedLikelihood([ev], 40, tails=(1e-30,))(params.vector()[None])[2][0]
    ll, _, ok = BatchedLikelihood([ev], 40)(params.vector()[None])
    assert ok[0] and ll[0] == pytest.approx(truth, rel=1e-10)
    model = optimo.OPTIMo(params, optimo.HistogramBackend(40))
    batch = model.filter(ev)
    assert batch.loglik == pytest.approx(truth, rel=1e-10)
    assert model.smooth(ev).loglik == pytest.approx(truth, rel=1e-10)
    online = model.online()
    means = [online.update(*row)[0] for row in zip(ev.p, ev.i, ev.e, ev.c, ev.f)]
    np.testing.assert_allclose(means, batch.mean, rtol=0, atol=1e-12)
    assert online.loglik == pytest.approx(truth, rel=1e-10)
