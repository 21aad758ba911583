"""The reverting transition (optimo.cpds.RevertingPropagation, Params.w_tr): its CPD against
scipy.stats.truncnorm, beliefs against brute-force enumeration and the dense reference, the
likelihood engines against each other and against the independent sampler's grid likelihood,
the gradient in w_tr against finite differences, recovery of w_tr from data sampled with it, and
w_tr = 0 as the thesis's model exactly."""

import itertools
import json

import numpy as np
import pytest
from scipy import special, stats

import datasets
import optimo
from optimo import compiled, population
from optimo.cpds import RevertingPropagation, TrustPropagation, build_network
from optimo.dense import DenseLikelihood
from optimo.em import loglik_gradient
from optimo.fitting import Objective
from optimo.reference import dense_filter, dense_smooth

import independent_sampler as ind
from optimo_cases import MODERATE, random_evidence

PATHS = [False, pytest.param(True, marks=pytest.mark.skipif(not compiled.usable(),
                                                            reason="numba not installed"))]
ROW = list(optimo.PERSONAL) + ["sigma_t", "sigma_f", "w_tr"]


def _row(params: optimo.Params) -> np.ndarray:
    return np.array([getattr(params, n) for n in ROW])


def _mass(dist, lo, hi, mu):
    """scipy's truncated-normal mass of [lo, hi], from the tail on the far side of the mean
    (a difference of two upper tails above it, of two lower tails below it)."""
    above = lo >= mu
    return np.where(above, dist.sf(lo) - dist.sf(hi), dist.cdf(hi) - dist.cdf(lo))


# ------------------------------------------------------------------------------------ the CPD

@pytest.mark.parametrize("rate", [0.0, 0.07, 0.5, 1.0])
def test_mass_and_density_are_scipy_truncnorm_around_the_reverting_mean(rate):
    rng = np.random.default_rng(1)
    shift = rng.uniform(-0.3, 0.3, 6)
    sigma = 0.04
    cpd = RevertingPropagation(shift, sigma, rate)
    t_prev = rng.uniform(size=50)
    k = rng.integers(0, 6, 50)
    mu = (1 - rate) * t_prev + shift[k]
    dist = stats.truncnorm(-mu / sigma, (1 - mu) / sigma, loc=mu, scale=sigma)
    lo = rng.uniform(size=50) * 0.9
    hi = lo + rng.uniform(size=50) * 0.1
    np.testing.assert_allclose(np.exp(cpd.log_mass(lo, hi, t_prev, k)),
                               _mass(dist, lo, hi, mu), rtol=1e-7, atol=1e-300)
    t = rng.uniform(size=50)
    np.testing.assert_allclose(cpd.log_density(t, t_prev, k), dist.logpdf(t), rtol=1e-10)
    # the bin masses the histogram uses equal the masses at the bins' edges
    B = 40
    dest = np.broadcast_to(np.arange(B), (3, B, B))
    steps = np.array([0, 3, 5])
    centres = (np.arange(B) + 0.5) / B
    mu = (1 - rate) * centres[None, :, None] + shift[steps][:, None, None]
    want = _mass(stats.truncnorm(-mu / sigma, (1 - mu) / sigma, loc=mu, scale=sigma),
                 np.arange(B) / B, np.arange(1, B + 1) / B, mu)
    np.testing.assert_allclose(np.exp(cpd.log_bin_mass(B, dest, steps)), want, rtol=1e-7,
                               atol=1e-300)
    # the window holds all but the tail; draws follow the distribution
    centre, half = cpd.window(t_prev, k, 1e-12)
    inside = dist.cdf(np.minimum(centre + half, 1)) - dist.cdf(np.maximum(centre - half, 0))
    assert np.all(inside > 1 - 1e-11)
    draws = cpd.sample(np.full(4000, 0.8), np.full(4000, 2), np.random.default_rng(3))
    m = (1 - rate) * 0.8 + shift[2]
    ref = stats.truncnorm(-m / sigma, (1 - m) / sigma, loc=m, scale=sigma)
    assert stats.kstest(draws, ref.cdf).pvalue > 1e-3


def test_a_zero_rate_is_the_thesis_transition_and_the_network_picks_it():
    rng = np.random.default_rng(2)
    shift, sigma = rng.uniform(-0.1, 0.1, 4), 0.02
    thesis, zero = TrustPropagation(shift, sigma), RevertingPropagation(shift, sigma, 0.0)
    t_prev, k = rng.uniform(size=30), rng.integers(0, 4, 30)
    lo = rng.uniform(size=30) * 0.9
    np.testing.assert_array_equal(zero.log_mass(lo, lo + 0.05, t_prev, k),
                                  thesis.log_mass(lo, lo + 0.05, t_prev, k))
    np.testing.assert_array_equal(zero.log_density(lo, t_prev, k),
                                  thesis.log_density(lo, t_prev, k))
    dest = np.broadcast_to(np.arange(30), (2, 30, 30))
    np.testing.assert_allclose(zero.log_bin_mass(30, dest, np.array([0, 2])),
                               thesis.log_bin_mass(30, dest, np.array([0, 2])), rtol=1e-11,
                               atol=1e-12)
    ev = random_evidence(rng, 5)
    assert type(build_network(MODERATE, ev).transition) is TrustPropagation
    net = build_network(MODERATE.replace(w_tr=0.2), ev)
    assert type(net.transition) is RevertingPropagation and net.transition.rate == 0.2
    with pytest.raises(ValueError, match="w_tr"):
        optimo.Params(w_tr=1.5)
    with pytest.raises(ValueError, match="w_tr"):
        optimo.Params(w_tr=-0.1)


# -------------------------------------------------------------------------------- the beliefs

def _brute_force(params, ev, bins):
    """Every path t_0..t_K over the bin centres, factors from scipy; mean (1 - w_tr) t + shift."""
    centres = (np.arange(bins) + 0.5) / bins
    edges = np.arange(bins + 1) / bins
    K = len(ev)
    p_prev = np.concatenate([[ev.p[0]], ev.p[:-1]])
    tables = []
    for k in range(K):
        mu = ((1 - params.w_tr) * centres + params.w_tb + params.w_tp * ev.p[k]
              + params.w_td * (ev.p[k] - p_prev[k]))[:, None]
        dist = stats.truncnorm(-mu / params.sigma_t, (1 - mu) / params.sigma_t, loc=mu,
                               scale=params.sigma_t)
        m = dist.cdf(edges[None, 1:]) - dist.cdf(edges[None, :-1])
        t, dt = centres[None, :], centres[None, :] - centres[:, None]
        if not np.isnan(ev.i[k]):
            s = special.expit(params.w_ib + params.w_it * t + params.w_id * dt
                              + params.w_ie * ev.e[k])
            m = m * (s if ev.i[k] == 1 else 1 - s)
        if not np.isnan(ev.f[k]):
            m = m * stats.truncnorm.pdf(ev.f[k], -t / params.sigma_f, (1 - t) / params.sigma_f,
                                        loc=t, scale=params.sigma_f)
        tables.append(m)
    smoothed, last = np.zeros((K + 1, bins)), np.zeros(bins)
    total = 0.0
    for path in itertools.product(range(bins), repeat=K + 1):
        w = np.prod([tables[k][path[k], path[k + 1]] for k in range(K)]) / bins
        total += w
        for k, b in enumerate(path):
            smoothed[k, b] += w
        last[path[-1]] += w
    return smoothed / total, last / total, np.log(total)


@pytest.mark.parametrize("compiled_path", PATHS)
def test_filter_and_smoother_equal_brute_force_enumeration(compiled_path):
    rng = np.random.default_rng(4)
    params = MODERATE.replace(sigma_t=0.25, w_tb=0.1, w_tp=0.2, w_id=-5.0, w_tr=0.6)
    ev = random_evidence(rng, 4, pc=0.0, pf=0.5)
    smoothed, last, loglik = _brute_force(params, ev, bins=4)
    model = optimo.OPTIMo(params, optimo.HistogramBackend(bins=4, compiled=compiled_path))
    f, s = model.filter(ev), model.smooth(ev)
    assert f.loglik == pytest.approx(loglik, abs=1e-11)
    np.testing.assert_allclose(f.probs[-1], last, atol=1e-12)
    np.testing.assert_allclose(s.probs, smoothed[1:], atol=1e-12)
    np.testing.assert_allclose(s.initial.weights, smoothed[0], atol=1e-12)


@pytest.mark.parametrize("compiled_path", PATHS)
@pytest.mark.parametrize("params", [MODERATE.replace(w_tr=0.05),
                                    MODERATE.replace(w_tr=0.3, w_tb=0.15, sigma_t=0.01),
                                    MODERATE.replace(w_tr=1.0, w_tb=0.4, w_tp=0.3,
                                                     sigma_t=0.05)])
def test_long_sequences_equal_the_dense_reference(params, compiled_path):
    rng = np.random.default_rng(5)
    ev = random_evidence(rng, 40, pi_missing=0.2)
    args = (ev.p, ev.i, ev.e, ev.c, ev.f)
    model = optimo.OPTIMo(params, optimo.HistogramBackend(bins=120, compiled=compiled_path))
    f, s = model.filter(ev), model.smooth(ev)
    ref, ref_ll, _ = dense_filter(params, *args, bins=120)
    ref_s, _ = dense_smooth(params, *args, bins=120)
    assert f.loglik == pytest.approx(ref_ll, abs=1e-9)
    np.testing.assert_allclose(f.probs, ref, atol=1e-12)
    np.testing.assert_allclose(s.probs, ref_s[1:], atol=1e-11)
    # the online estimator runs the same steps
    live = model.online()
    for k in range(len(ev)):
        live.update(ev.p[k], ev.i[k], ev.e[k], ev.c[k], ev.f[k])
    assert live.loglik == pytest.approx(f.loglik, abs=1e-9)


def test_the_particle_backend_follows_the_reverting_histogram_filter():
    # the particle backend only draws from and weighs by the transition; Monte Carlo error
    # over five seeds, against how far the thesis's transition would put the belief
    rng = np.random.default_rng(5)
    ev = random_evidence(rng, 30)
    params = MODERATE.replace(w_tr=0.3, w_tb=0.15, sigma_t=0.03)
    exact = optimo.OPTIMo(params).filter(ev)
    thesis = optimo.OPTIMo(params.replace(w_tr=0.0)).filter(ev)
    errors = [np.mean(np.abs(optimo.OPTIMo(params, optimo.ParticleBackend(
        particles=2000, seed=seed)).filter(ev).mean - exact.mean) / exact.std)
        for seed in range(5)]
    assert np.mean(errors) < 0.15
    assert np.mean(np.abs(thesis.mean - exact.mean) / exact.std) > 3.0


def test_saved_models_keep_the_rate_and_old_files_still_load(tmp_path):
    model = optimo.OPTIMo(MODERATE.replace(w_tr=0.25), window_s=3.0)
    model.save(tmp_path / "m.json")
    data = json.loads((tmp_path / "m.json").read_text())
    assert data["version"] == 2 and data["theta"]["w_tr"] == 0.25
    assert optimo.OPTIMo.load(tmp_path / "m.json").params == model.params
    # a model without reversion is written as before (version 1, no w_tr), which still loads
    optimo.OPTIMo(MODERATE).save(tmp_path / "old.json")
    data = json.loads((tmp_path / "old.json").read_text())
    assert data["version"] == 1 and "w_tr" not in data["theta"]
    assert optimo.OPTIMo.load(tmp_path / "old.json").params.w_tr == 0.0
    data["theta"]["w_tr"] = 0.3                 # version 1 never had it: not silently taken
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="w_tr"):
        optimo.OPTIMo.load(tmp_path / "bad.json")
    # a population file of version 1 (12 coordinates) gets the default prior of w_tr
    pop = optimo.default_population(6.0)
    old = pop.to_dict()
    old.update(version=1, names=old["names"][:12], mean=old["mean"][:12], sd=old["sd"][:12])
    del old["scales"]["w_tr"], old["w_tr"]
    (tmp_path / "pop.json").write_text(json.dumps(old))
    back = optimo.Population.load(tmp_path / "pop.json")
    np.testing.assert_array_equal(back.mean, pop.mean)
    np.testing.assert_array_equal(back.sd, pop.sd)
    assert back.w_tr == 0.0
    fitted = optimo.Population(pop.mean, pop.sd, 6.0, w_tr=0.1)
    fitted.save(tmp_path / "new.json")
    assert optimo.Population.load(tmp_path / "new.json").centre().w_tr == 0.1


def test_default_prior_of_the_rate():
    # centred on the thesis (0), spread 1 - exp(-W / 30 s) on the rate's own scale
    for w in (3.0, 60.0):
        pop = optimo.default_population(w)
        lo95 = population.from_natural(pop.mean - 1.96 * pop.sd)[12]
        hi95 = population.from_natural(pop.mean + 1.96 * pop.sd)[12]
        assert pop.centre().w_tr == 0.0 and lo95 == 0.0
        assert hi95 == pytest.approx(min(1.0, 1.96 * -np.expm1(-w / 30.0)), rel=1e-12)
    # a 12-coordinate population gets it appended for its window
    pop = optimo.Population(np.zeros(12), np.ones(12), window_s=3.0)
    assert pop.mean[12] == 0.0 and pop.sd[12] == pytest.approx(-np.expm1(-0.1) / 0.01)


# ----------------------------------------------------------------------------- the likelihood

def _sequences(rng, n=5):
    return [random_evidence(rng, int(rng.integers(1, 6)), pc=0.4, pf=0.5) for _ in range(n)]


@pytest.mark.parametrize("rate", [0.0, 0.15, 0.9])
def test_engines_equal_the_independent_grid_likelihood(rate):
    rng = np.random.default_rng(6)
    seqs = _sequences(rng)
    params = MODERATE.replace(w_tr=rate, sigma_t=0.03)
    want = sum(ind.grid_loglik(params, s, 40) for s in seqs)
    exact = sum(optimo.OPTIMo(params, optimo.HistogramBackend(40)).filter(s).loglik
                for s in seqs)
    assert exact == pytest.approx(want, abs=1e-9)
    for path in (False, True) if compiled.usable() else (False,):
        ll, _, ok = DenseLikelihood(seqs, 40, compiled=path)(_row(params)[None])
        assert ok[0] and ll[0] == pytest.approx(want, abs=1e-9)
    ll_exact, _ = loglik_gradient(seqs, params, optimo.HistogramBackend(40), reversion=True)
    assert ll_exact == pytest.approx(want, abs=1e-9)


def test_at_zero_rate_the_reverting_engines_equal_the_thesis_engines():
    rng = np.random.default_rng(7)
    seqs = _sequences(rng)
    params = MODERATE.replace(sigma_t=0.03)
    dense = DenseLikelihood(seqs, 40, compiled=False)
    ll12, g12, _ = dense(_row(params)[None, :12])
    ll13, g13, _ = dense(_row(params)[None])
    assert ll13[0] == pytest.approx(ll12[0], abs=1e-11)
    np.testing.assert_allclose(g13[0, :12], g12[0], rtol=1e-9, atol=1e-9)
    be = optimo.HistogramBackend(40)
    ll_t, g_t = loglik_gradient(seqs, params, be, noise=True)
    ll_r, g_r = loglik_gradient(seqs, params, be, reversion=True)
    assert ll_r == ll_t
    np.testing.assert_allclose(g_r[:12], g_t, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("rate", [0.0, 0.2])
def test_gradient_in_the_rate_matches_finite_differences(rate):
    rng = np.random.default_rng(8)
    seqs = _sequences(rng)
    params = MODERATE.replace(w_tr=rate, sigma_t=0.04)

    def loglik(**change):
        return sum(ind.grid_loglik(params.replace(**change), s, 40) for s in seqs)

    h = 1e-6
    if rate == 0.0:      # on the bound: one-sided, second order
        numeric = (-3 * loglik() + 4 * loglik(w_tr=h) - loglik(w_tr=2 * h)) / (2 * h)
    else:
        numeric = (loglik(w_tr=rate + h) - loglik(w_tr=rate - h)) / (2 * h)
    by_mean = (loglik(w_tb=params.w_tb + h) - loglik(w_tb=params.w_tb - h)) / (2 * h)
    by_sigma = (loglik(sigma_t=0.04 + h) - loglik(sigma_t=0.04 - h)) / (2 * h)
    _, g = loglik_gradient(seqs, params, optimo.HistogramBackend(40), reversion=True)
    assert g[12] == pytest.approx(numeric, rel=1e-5, abs=1e-6)
    assert g[0] == pytest.approx(by_mean, rel=1e-5, abs=1e-6)
    assert g[10] == pytest.approx(by_sigma, rel=1e-5, abs=1e-6)
    for path in (False, True) if compiled.usable() else (False,):
        _, gd, ok = DenseLikelihood(seqs, 40, compiled=path)(_row(params)[None])
        assert ok[0]
        assert gd[0, 12] == pytest.approx(numeric, rel=1e-5, abs=1e-6)
        assert gd[0, 0] == pytest.approx(by_mean, rel=1e-5, abs=1e-6)
        assert gd[0, 10] == pytest.approx(by_sigma, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("engine", ["grouped", "dense", "exact"])
def test_objective_gradient_in_the_rate_coordinate(engine):
    rng = np.random.default_rng(9)
    seqs = _sequences(rng, 3)
    pop = optimo.default_population()
    obj = Objective(seqs, 40, 0.03, 0.1, None, pop, {}, (False, True), engine, 0.0, True)
    assert obj.size == 13 and obj.engine == engine
    u = obj.point(MODERATE.replace(sigma_t=0.03, w_tr=0.12))
    value, grad, _ = obj(u[None])
    for j in (0, 11, 12):
        up, down = u.copy(), u.copy()
        up[j] += 1e-5
        down[j] -= 1e-5
        numeric = (obj(up[None])[0][0] - obj(down[None])[0][0]) / 2e-5
        assert grad[0, j] == pytest.approx(numeric, rel=1e-5, abs=1e-7), j
    assert grad[0, 10] == 0.0          # sigma_t is fixed: pinned
    params = obj.params(u)
    assert params.w_tr == pytest.approx(0.12) and params.sigma_t == 0.03
    want = sum(ind.grid_loglik(params, s, 40) for s in seqs) + float(
        pop.log_density(u, obj.free)[0])
    assert value[0] == pytest.approx(want, rel=1e-10)


# --------------------------------------------------------------------------------- the fits

def _blind(ev):
    """Interventions and critiques removed: the rate is learned from performance and reports."""
    nan = np.full(len(ev), np.nan)
    return optimo.Evidence(p=ev.p, i=nan, e=ev.e, c=nan, f=ev.f, session=ev.session,
                           start=ev.start)


def _reverting_users(rate, seed, n=100):
    # 100 users x 6 one-window sessions with a report after each, drawn by the independent
    # sampler; the level (w_tb + w_tp p) / w_tr runs from 0.2 (failures) to 0.8 (flawless)
    base = optimo.Params(w_ib=4.0, w_it=-8.0, w_id=-30.0, w_ie=1.0, o_c=0.005, k_c=200.0,
                         b_c=0.03, sigma_t=0.05, sigma_f=0.05)
    truth = (base.replace(w_tr=rate, w_tb=0.2 * rate, w_tp=0.6 * rate) if rate
             else base.replace(w_tb=-0.02, w_tp=0.04))
    rng = np.random.default_rng(seed)
    return truth, [_blind(ind.sample_evidence(truth, sessions=6, windows_per_session=1, rng=rng,
                                              prompt_prob=0.0)[0]) for _ in range(n)]


@pytest.mark.parametrize("rate,seed", [(0.15, 0), (0.15, 1), (0.15, 2), (0.0, 3)])
def test_the_rate_is_recovered_from_data_sampled_with_it(rate, seed):
    truth, seqs = _reverting_users(rate, seed)
    start = optimo.default_population().centre().replace(sigma_t=0.05, sigma_f=0.05)
    model = optimo.fit(seqs, restarts=0, init=[start], population=None, sigma_t=0.05,
                       sigma_f=0.05, w_tr="fit", bins=30, coarse_bins=None)
    assert model.summary["w_tr_fitted"] and model.summary["engine"] == "grouped"
    assert model.params.w_tr == pytest.approx(rate, abs=0.03)
    # the level it reverts to under flawless performance
    if rate:
        level = (model.params.w_tb + model.params.w_tp) / model.params.w_tr
        assert level == pytest.approx(0.8, abs=0.05)


def test_fit_and_cohort_api():
    truth, seqs = _reverting_users(0.3, 4, n=6)
    train = {f"u{n}": s for n, s in enumerate(seqs)}
    with pytest.raises(ValueError, match="w_tr"):
        optimo.fit(seqs, w_tr="yes")
    with pytest.raises(ValueError, match="w_tr"):
        optimo.fit(seqs, w_tr=1.5)
    with pytest.raises(ValueError, match="w_tr"):
        optimo.fit(seqs, w_tr=True)
    with pytest.raises(ValueError, match="method='ml'"):
        optimo.fit(seqs, w_tr="fit", method="hard+ml", population=None)
    with pytest.raises(ValueError, match="banded"):
        optimo.fit(seqs, w_tr=0.2, engine="banded")
    with pytest.raises(ValueError, match="w_tr"):
        optimo.fit(seqs, w_tr=0.2, init=[optimo.Params()], restarts=0)
    fixed = optimo.fit(seqs, w_tr=0.2, restarts=1, bins=30, coarse_bins=None)
    assert fixed.params.w_tr == 0.2 and not fixed.summary["w_tr_fitted"]
    cohort = optimo.fit_cohort(train, restarts=1, w_tr="fit", sigma_t=0.05, sigma_f=0.05,
                               bins=30, coarse_bins=None, max_rounds=2)
    centre = population.from_natural(cohort.population.mean)[12]
    assert cohort.summary["w_tr_fitted"] and cohort.population.w_tr == pytest.approx(centre)
    assert cohort.pooled.params.w_tr > 0 and cohort.pooled.summary["w_tr_fitted"]
    rates = [m.params.w_tr for m in cohort.models.values()]
    assert all(0 <= r <= 1 for r in rates) and len(set(rates)) > 1
    assert optimo.OPTIMo.from_population(cohort.population).params.w_tr == centre
    assert "w_tr" in cohort.population.describe().index and "w_tr" in cohort.table()
    assert "w_tr" not in optimo.default_population().describe().index


def test_the_synthetic_sampler_draws_reverting_trust():
    # a level of 0.5 whatever the performance: trust settles there instead of rising to 1
    params = datasets.synthetic.cohort_base().replace(w_tb=0.1, w_tp=0.0, w_td=0.0,
                                                      sigma_t=0.01, w_tr=0.2)
    user = datasets.sample_user(params, sessions=2, seed=0)
    assert np.abs(user.trust[20:] - 0.5).max() < 0.06
    drifting = datasets.sample_user(params.replace(w_tr=0.0), sessions=2, seed=0)
    assert drifting.trust[20:].min() > 0.95
