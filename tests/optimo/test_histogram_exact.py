"""The histogram backend against independent references: brute-force path enumeration, a plain
dense transcription of eqs 5.1-5.8, and the Kalman/RTS limit; its compiled loops against its
numpy path."""

import itertools

import numpy as np
import pytest
from scipy import special, stats

import optimo
from optimo import compiled, histogram
from optimo.reference import dense_filter, dense_predict, dense_smooth

from optimo_cases import EXTREME, MODERATE, contradictory_evidence, random_evidence

#: Both ways of running the histogram's steps: numpy (the reference) and the numba loops.
PATHS = [False, pytest.param(True, marks=pytest.mark.skipif(not compiled.usable(),
                                                            reason="numba not installed"))]


def _brute_force(params, ev, bins):
    """Enumerate every path t_0..t_K over the bin centres; factors straight from eqs 5.1-5.4."""
    centres = (np.arange(bins) + 0.5) / bins
    edges = np.arange(bins + 1) / bins
    K = len(ev)
    p_prev = np.concatenate([[ev.p[0]], ev.p[:-1]])

    def pair(k, j, b):
        mu = centres[j] + params.w_tb + params.w_tp * ev.p[k] + params.w_td * (ev.p[k] - p_prev[k])
        dist = stats.truncnorm((0 - mu) / params.sigma_t, (1 - mu) / params.sigma_t, loc=mu,
                               scale=params.sigma_t)
        val = dist.cdf(edges[b + 1]) - dist.cdf(edges[b])
        t, dt = centres[b], centres[b] - centres[j]
        if not np.isnan(ev.i[k]):
            z = params.w_ib + params.w_it * t + params.w_id * dt + params.w_ie * ev.e[k]
            s = special.expit(z)
            val *= s if ev.i[k] == 1 else 1 - s
        if not np.isnan(ev.c[k]):
            up = params.b_c + (1 - 3 * params.b_c) * special.expit(params.k_c * (dt - params.o_c))
            dn = params.b_c + (1 - 3 * params.b_c) * special.expit(params.k_c * (-dt - params.o_c))
            val *= {1.0: up, -1.0: dn, 0.0: 1 - up - dn}[float(ev.c[k])]
        if not np.isnan(ev.f[k]):
            val *= stats.truncnorm.pdf(ev.f[k], -t / params.sigma_f, (1 - t) / params.sigma_f,
                                       loc=t, scale=params.sigma_f)
        return val

    table = [[[pair(k, j, b) for b in range(bins)] for j in range(bins)] for k in range(K)]
    joint = {}
    for path in itertools.product(range(bins), repeat=K + 1):
        w = 1.0 / bins
        for k in range(K):
            w *= table[k][path[k]][path[k + 1]]
        joint[path] = w
    total = sum(joint.values())
    smoothed = np.zeros((K + 1, bins))
    for path, w in joint.items():
        for k, b in enumerate(path):
            smoothed[k, b] += w / total
    # filtered at k: marginalise paths over t_0..t_k only, by summing the joint of prefixes
    filtered = np.zeros((K, bins))
    logliks = []
    for k in range(K):
        for path in itertools.product(range(bins), repeat=k + 2):
            w = 1.0 / bins
            for s in range(k + 1):
                w *= table[s][path[s]][path[s + 1]]
            filtered[k, path[-1]] += w
        logliks.append(np.log(filtered[k].sum()))
        filtered[k] /= filtered[k].sum()
    return filtered, smoothed, logliks[-1]


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_brute_force_enumeration(seed):
    rng = np.random.default_rng(seed)
    params = MODERATE.replace(sigma_t=0.3, w_tb=0.05, w_id=-5.0)  # wide kernel: all bins reachable
    ev = random_evidence(rng, 4, pc=0.6, pf=0.5)
    filtered, smoothed, loglik = _brute_force(params, ev, bins=4)
    for path in (False, True) if compiled.usable() else (False,):
        model = optimo.OPTIMo(params, optimo.HistogramBackend(bins=4, compiled=path))
        f = model.filter(ev)
        s = model.smooth(ev)
        np.testing.assert_allclose(f.probs, filtered, atol=1e-12)
        np.testing.assert_allclose(s.probs, smoothed[1:], atol=1e-12)
        np.testing.assert_allclose(s.initial.weights, smoothed[0], atol=1e-12)
        assert f.loglik == pytest.approx(loglik, abs=1e-10)


CASES = [MODERATE, optimo.table_5_1(),
         optimo.Params(w_tb=0.3, w_ib=1.0, w_it=-2.0, sigma_t=0.05, k_c=10.0, b_c=0.1),
         MODERATE.replace(w_tb=-0.2, sigma_t=0.01, sigma_f=0.05)]


@pytest.mark.parametrize("case", range(len(CASES)))
def test_matches_dense_reference_at_300_bins(case):
    params = CASES[case]
    rng = np.random.default_rng(10 + case)
    ev = random_evidence(rng, 30, pi_missing=0.2)
    args = (ev.p, ev.i, ev.e, ev.c, ev.f)
    ref, ref_ll, _ = dense_filter(params, *args)
    ref_s, _ = dense_smooth(params, *args)
    ref_p = {target: dense_predict(params, target, *args) for target in "icf"}
    centres = (np.arange(300) + 0.5) / 300
    for path in (False, True) if compiled.usable() else (False,):
        model = optimo.OPTIMo(params, optimo.HistogramBackend(compiled=path))
        f = model.filter(ev)
        np.testing.assert_allclose(f.probs, ref, atol=1e-10)
        assert f.loglik == pytest.approx(ref_ll, rel=1e-10)
        np.testing.assert_allclose(f.mean, ref @ centres, atol=1e-10)
        s = model.smooth(ev)
        np.testing.assert_allclose(s.probs, ref_s[1:], atol=1e-10)
        for target in "icf":
            pred = model.predict(ev, target)
            np.testing.assert_allclose(pred.probs, ref_p[target], atol=1e-10)


@pytest.mark.parametrize("path", PATHS)
def test_long_sequence_matches_dense_reference_at_60_bins(path):
    """More steps than one chunk of pieces (256), a non-uniform prior, and every kind of
    observation missing now and then."""
    rng = np.random.default_rng(21)
    ev = random_evidence(rng, 600, pi_missing=0.2, pc=0.4, pf=0.1)
    params = MODERATE.replace(sigma_t=0.02)
    model = optimo.OPTIMo(params, optimo.HistogramBackend(bins=60, compiled=path))
    prior = optimo.Belief(model.backend.centres, rng.uniform(size=60))
    args = (ev.p, ev.i, ev.e, ev.c, ev.f)
    ref, ref_ll, _ = dense_filter(params, *args, bins=60, prior=prior.weights)
    ref_s, _ = dense_smooth(params, *args, bins=60, prior=prior.weights)
    f = model.filter(ev, prior=prior)
    np.testing.assert_allclose(f.probs, ref, atol=1e-11)
    assert f.loglik == pytest.approx(ref_ll, rel=1e-11)
    np.testing.assert_allclose(model.smooth(ev, prior=prior).probs, ref_s[1:], atol=1e-11)


def test_full_grid_step_where_the_window_cannot_hold_the_evidence():
    """A sharp belief at 0.5 meets feedback at 0.58 with sigma_f = 0.002: the feedback grows
    towards the window's open edge, so the step must leave its windows for the full grid (and
    the cut it would have made makes the sequence rerun with the widest windows)."""
    params = MODERATE.replace(sigma_f=0.002)
    prior = optimo.OPTIMo(params.replace(sigma_f=0.01)).prior_from_feedback(0.5)
    f = np.full(6, np.nan)
    f[2], f[4] = 0.58, 0.45
    ev = optimo.Evidence.from_arrays(np.ones(6), i=np.zeros(6), f=f)
    args = (ev.p, ev.i, ev.e, ev.c, ev.f)
    ref, ref_ll, _ = dense_filter(params, *args, prior=prior.weights)
    ref_s, _ = dense_smooth(params, *args, prior=prior.weights)
    backend = optimo.HistogramBackend()
    run = histogram._Run(backend, optimo.OPTIMo(params).network(ev, prior), prior)
    run.forward()
    assert run.dense_steps == {2, 4}
    for path in (False, True) if compiled.usable() else (False,):
        model = optimo.OPTIMo(params, optimo.HistogramBackend(compiled=path))
        result = model.filter(ev, prior=prior)
        np.testing.assert_allclose(result.probs, ref, atol=1e-10)
        assert result.loglik == pytest.approx(ref_ll, rel=1e-10)
        np.testing.assert_allclose(model.smooth(ev, prior=prior).probs, ref_s[1:], atol=1e-10)


# the compiled loops against the numpy path --------------------------------------------------

#: (parameters, evidence, prior, bins): ordinary evidence over two chunks, the extreme weights
#: of Table 5-1 and harsher on contradictory evidence, a step that leaves its windows for the
#: full grid, one that underflows into log space, and a sequence rerun with the widest windows.
def _path_cases():
    sharp = optimo.OPTIMo(MODERATE.replace(sigma_f=0.01)).prior_from_feedback(0.5)
    f = np.full(6, np.nan)
    f[2], f[4] = 0.58, 0.45
    underflow = optimo.Params(w_ib=-5000.0, w_it=10000.0, sigma_f=0.005)
    rng = np.random.default_rng(0)
    found = MODERATE.with_vector(np.array([0.0647, 0.0003, -0.2878, -0.1112, -0.2743,
                                           -61398.9434, -160.5201, 0.0, 5862.4863, 0.0063]))
    return [
        (MODERATE, random_evidence(np.random.default_rng(30), 300, pi_missing=0.1), None, 300),
        (optimo.table_5_1(), contradictory_evidence(120, feedback_every=50), None, 300),
        (EXTREME[1], contradictory_evidence(120, feedback_every=50), None, 300),
        (MODERATE.replace(sigma_f=0.002),
         optimo.Evidence.from_arrays(np.ones(6), i=np.zeros(6), f=f), sharp, 300),
        (underflow, optimo.Evidence.from_arrays([1.0, 1.0, 1.0], i=[1.0, np.nan, 0.0]),
         optimo.OPTIMo(underflow).prior_from_feedback(0.2), 300),
        (found, random_evidence(rng, 20, pc=0.4), None, 40),
    ]


@pytest.mark.skipif(not compiled.usable(), reason="numba not installed")
@pytest.mark.parametrize("case", range(6))
def test_compiled_loops_equal_the_numpy_path(case):
    params, ev, prior, bins = _path_cases()[case]
    ours = optimo.OPTIMo(params, optimo.HistogramBackend(bins, compiled=True))
    ref = optimo.OPTIMo(params, optimo.HistogramBackend(bins, compiled=False))
    # the forward pass adds the same products in the same order: equal to the last bit
    a, b = ours.filter(ev, prior=prior), ref.filter(ev, prior=prior)
    np.testing.assert_array_equal(a.probs, b.probs)
    assert a.loglik == b.loglik
    # the backward sums and the predictive dot products may add in another order
    a, b = ours.smooth(ev, prior=prior), ref.smooth(ev, prior=prior)
    np.testing.assert_allclose(a.probs, b.probs, rtol=0, atol=1e-13)
    for target in "icf":
        pa, pb = ours.predict(ev, target, prior=prior), ref.predict(ev, target, prior=prior)
        np.testing.assert_allclose(pa.probs, pb.probs, rtol=0, atol=1e-13)
        assert pa.loglik == pytest.approx(pb.loglik, rel=1e-14, abs=1e-12)
    # pair posteriors (EM's statistics): the same up to pairs at the 1e-12 threshold
    (_, pa), (_, pb) = (m.backend.pair_posteriors(m.network(ev, prior), prior)
                        for m in (ours, ref))
    keys = [(k * bins + j) * bins + d for k, j, d, _ in (pa, pb)]
    uniq, where = np.unique(np.concatenate(keys), return_inverse=True)
    diff = np.bincount(where, weights=np.concatenate([pa[3], -pb[3]]), minlength=uniq.size)
    assert np.abs(diff).max() < 2e-12


@pytest.mark.skipif(not compiled.usable(), reason="numba not installed")
def test_compiled_window_rims_equal_numpy():
    """The values at the outermost window slots, from which the window-cut bound is computed,
    are the same products on both paths."""
    ev = random_evidence(np.random.default_rng(31), 300, pi_missing=0.1)
    net = optimo.OPTIMo(optimo.table_5_1()).network(ev)
    rims = []
    for path in (True, False):
        backend = optimo.HistogramBackend(compiled=path)
        run = histogram._Run(backend, net, backend.prior(None))
        chunk = run._chunk(256)
        rims.append(run._rims(chunk, 300 - 256))
        m, _, _, _ = run._table(290)
        np.testing.assert_array_equal(rims[-1][290 - 256],
                                      m[:, [0, 1, run.width - 2, run.width - 1]].T)
    np.testing.assert_array_equal(rims[0], rims[1])


def test_a_small_table_budget_gives_the_same_beliefs():
    """Tables and chunks of pieces evicted and built again must not change a result."""
    ev = random_evidence(np.random.default_rng(32), 1300, pi_missing=0.1, pf=0.5)
    params = MODERATE
    big = optimo.OPTIMo(params).smooth(ev)
    small = optimo.OPTIMo(params, optimo.HistogramBackend(table_budget=40_000)).smooth(ev)
    np.testing.assert_array_equal(big.probs, small.probs)


def test_kalman_rts_limit():
    """Away from the bounds, with feedback only, the model is linear-Gaussian."""
    filterpy_kalman = pytest.importorskip("filterpy.kalman")
    params = optimo.Params(w_tb=0.001, sigma_t=0.01, sigma_f=0.03)
    rng = np.random.default_rng(3)
    K = 15
    f = np.clip(0.5 + 0.02 * rng.standard_normal(K), 0, 1)
    ev = optimo.Evidence.from_arrays(np.ones(K), f=f)
    bins = 1000
    model = optimo.OPTIMo(params, optimo.HistogramBackend(bins=bins))
    prior = model.prior_from_feedback(0.5)
    filt = model.filter(ev, prior=prior)
    smooth = model.smooth(ev, prior=prior)

    kf = filterpy_kalman.KalmanFilter(dim_x=1, dim_z=1)
    kf.x = np.array([[0.5]])
    kf.P = np.array([[params.sigma_f**2]])
    kf.F = np.array([[1.0]])
    kf.B = np.array([[1.0]])
    kf.H = np.array([[1.0]])
    kf.Q = np.array([[params.sigma_t**2]])
    kf.R = np.array([[params.sigma_f**2]])
    means, covs = [], []
    for z in f:
        kf.predict(u=np.array([[params.w_tb]]))
        kf.update(np.array([[z]]))
        means.append(kf.x[0, 0])
        covs.append(kf.P[0, 0])
    means, covs = np.array(means), np.array(covs)
    # bin discretisation adds about (1/B)^2/12 of variance; nothing else differs
    np.testing.assert_allclose(filt.mean, means, atol=2e-5)
    np.testing.assert_allclose(filt.std, np.sqrt(covs), rtol=2e-3)
    Fs = np.ones((K, 1, 1))
    Qs = np.full((K, 1, 1), params.sigma_t**2)
    xs, ps, _, _ = kf.rts_smoother(means.reshape(K, 1, 1), covs.reshape(K, 1, 1), Fs, Qs)
    # filterpy's RTS smoother has no control input; add the drift back through the predictions
    xs_manual = means.copy()
    ps_manual = covs.copy()
    for k in range(K - 2, -1, -1):
        pred_m, pred_p = means[k] + params.w_tb, covs[k] + params.sigma_t**2
        gain = covs[k] / pred_p
        xs_manual[k] = means[k] + gain * (xs_manual[k + 1] - pred_m)
        ps_manual[k] = covs[k] + gain**2 * (ps_manual[k + 1] - pred_p)
    np.testing.assert_allclose(ps.reshape(-1), ps_manual, rtol=1e-9)  # same smoother variances
    np.testing.assert_allclose(smooth.mean, xs_manual, atol=2e-5)
    np.testing.assert_allclose(smooth.std, np.sqrt(ps_manual), rtol=2e-3)


def test_a_backward_step_that_underflows_is_redone_in_log_space():
    # a line search's point at the corner of the bounds (w_ib = w_it = -1e4): every term of the
    # compiled backward step at t_0 underflowed and the smoother raised "smoothed belief
    # vanished"; the step is now redone in log space and both paths agree
    import datasets

    user = datasets.sample_cohort(6, seed=7)[5]
    ev = user.evidence.sessions(0, 5)
    params = optimo.Params(w_tb=0.001188271849211325, w_tp=0.0028459854366535277,
                           w_td=0.0012429327107546483, w_ib=-1e4, w_it=-1e4,
                           w_id=-59417.425055713844, w_ie=2.089610830822112,
                           o_c=5.584659600996612e-07, k_c=0.29640130966790923,
                           b_c=0.005925737502087587)
    fast = optimo.OPTIMo(params, optimo.HistogramBackend(60, compiled=True)).smooth(ev)
    plain = optimo.OPTIMo(params, optimo.HistogramBackend(60, compiled=False)).smooth(ev)
    assert fast.loglik == plain.loglik and np.isfinite(fast.loglik)
    np.testing.assert_allclose(fast.probs, plain.probs, atol=1e-12)
