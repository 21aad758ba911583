"""Mechanics of the particle backend: resampling, randomness, priors, persistence, errors."""

import logging
import re

import numpy as np
import pytest
from filterpy.monte_carlo import resampling as fp
from scipy import stats

import optimo
from optimo.particle import SCHEMES, ParticleBackend, resample

import independent_sampler as ind
from optimo_cases import EXTREME, contradictory_evidence

PARAMS = optimo.Params(w_tb=-0.004, w_tp=0.01, w_td=0.005, w_ib=3.0, w_it=-6.0, w_id=-60.0,
                       w_ie=1.5, o_c=0.002, k_c=300.0, b_c=0.02)


def evidence(k=25, seed=0):
    rng = np.random.default_rng(seed)
    p = np.round(rng.random(k) * 10) / 10
    i = (rng.random(k) < 0.3).astype(float)
    c = np.where(np.arange(k) % 4 == 1, rng.integers(-1, 2, k), np.nan)
    f = np.full(k, np.nan)
    f[k // 2] = 0.6
    return optimo.Evidence.from_arrays(p, i, np.zeros(k), c, f)


# resampling ------------------------------------------------------------------------------------

@pytest.mark.parametrize("scheme", SCHEMES)
def test_resampling_schemes_are_unbiased(scheme):
    """Every scheme draws particle j on average N w_j times, and never a zero-weight one."""
    w = np.array([0.31, 0.0, 0.24, 0.18, 0.0, 0.12, 0.09, 0.06])
    rng = np.random.default_rng(1)
    reps = 3000
    counts = np.zeros(w.size)
    for _ in range(reps):
        idx = resample(w, scheme, rng)
        assert idx.shape == (w.size,)
        counts += np.bincount(idx, minlength=w.size)
    expected = w.size * w
    se = np.sqrt(w.size * w * (1 - w) / reps)       # multinomial bound on the spread
    assert np.all(np.abs(counts / reps - expected) <= 5 * se + 1e-12)
    assert counts[1] == 0 and counts[4] == 0


def test_filterpy_residual_is_biased_ours_is_not():
    """filterpy's residual scheme subtracts counts from weights (rlabbe/filterpy#290)."""
    w = np.array([0.5, 0.3, 0.15, 0.05])
    state = np.random.get_state()
    np.random.seed(0)
    theirs = np.mean([np.bincount(fp.residual_resample(w), minlength=4) for _ in range(2000)],
                     axis=0)
    np.random.set_state(state)
    assert theirs[3] < 0.05 < 0.2 - 0.05                  # expected 4 * 0.05 = 0.2
    rng = np.random.default_rng(0)
    ours = np.mean([np.bincount(resample(w, "residual", rng), minlength=4) for _ in range(2000)],
                   axis=0)
    np.testing.assert_allclose(ours, 4 * w, atol=0.05)


@pytest.mark.parametrize("scheme", ["systematic", "stratified"])
def test_resampling_survives_weights_summing_below_one(monkeypatch, scheme):
    """Ten weights of 0.1 have a floating-point cumulative sum of 1 - 1.1e-16; with the largest
    uniform draw the last sampling position is 1.0 and filterpy walks off the end."""
    w = np.full(10, 0.1)
    assert np.cumsum(w)[-1] < 1.0
    top = np.nextafter(1.0, 0.0)
    monkeypatch.setattr(fp, "random", lambda size=None: top if size is None else np.full(size, top))
    func = fp.systematic_resample if scheme == "systematic" else fp.stratified_resample
    with pytest.raises(IndexError):
        func(w)
    idx = resample(w, scheme, np.random.default_rng(0))
    # the positions sit on the rounded cumulative-sum boundaries, so which neighbour wins a tie
    # is rounding; what matters is N valid indices
    assert idx.shape == (10,) and idx.min() >= 0 and idx.max() <= 9
    monkeypatch.undo()
    # unnormalised weights summing well below one are renormalised first; with an ordinary
    # offset equal weights give each particle exactly once
    for seed in range(20):
        idx = resample(w * 0.999, scheme, np.random.default_rng(seed))
        assert sorted(idx.tolist()) == list(range(10))


def test_resample_rejects_bad_weights():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="all zero"):
        resample(np.zeros(4), "systematic", rng)
    with pytest.raises(ValueError, match="finite"):
        resample(np.array([0.5, np.nan]), "systematic", rng)
    with pytest.raises(ValueError, match="resampling"):
        resample(np.ones(3), "bogus", rng)


# randomness -----------------------------------------------------------------------------------

def test_same_seed_same_result_other_seed_different():
    ev = evidence()
    net = optimo.OPTIMo(PARAMS).network(ev)
    a = ParticleBackend(600, seed=4).smooth(net)
    b = ParticleBackend(600, seed=4).smooth(net)
    c = ParticleBackend(600, seed=5).smooth(net)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.particles, b.particles)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert a.loglik == b.loglik
    assert not np.array_equal(a.mean, c.mean)
    # repeated calls on one backend are reproducible too
    backend = ParticleBackend(600, seed=4)
    np.testing.assert_array_equal(backend.filter(net).mean, backend.filter(net).mean)
    # without a seed every call draws fresh randomness
    free = ParticleBackend(600)
    assert not np.array_equal(free.filter(net).mean, free.filter(net).mean)


def test_global_numpy_random_state_is_untouched(caplog):
    ev = evidence()
    model = optimo.OPTIMo(PARAMS, backend=ParticleBackend(500, seed=1, resample_threshold=1.0))
    np.random.seed(12345)
    before = np.random.get_state()
    with caplog.at_level(logging.DEBUG, logger="optimo.particle"):
        model.filter(ev)
        model.smooth(ev)
        model.predict(ev, "c")
    after = np.random.get_state()
    assert before[0] == after[0] and np.array_equal(before[1], after[1])
    assert before[2:] == after[2:]
    counts = [int(m) for m in re.findall(r"(\d+) resamplings", caplog.text)]
    assert counts and min(counts) > 0                   # filterpy was actually called


def test_online_estimator_equals_batch_filter():
    """Each step's draws are keyed by the particles it starts from, so a filter restarted from
    the previous ``last`` belief makes the same draws as the batch filter."""
    ev = evidence(15, seed=3)
    model = optimo.OPTIMo(PARAMS, backend=ParticleBackend(700, seed=8), window_s=3.0)
    batch = model.filter(ev)
    online = model.online()
    means = [online.update(ev.p[k], ev.i[k], ev.e[k], ev.c[k], ev.f[k])[0] for k in range(len(ev))]
    np.testing.assert_allclose(means, batch.mean, rtol=0, atol=1e-12)
    assert online.loglik == pytest.approx(batch.loglik, abs=1e-9)
    # and filtering in two pieces equals filtering at once
    first = model.filter(ev[:7])
    second = model.filter(ev[7:], prior=first.last)
    np.testing.assert_allclose(second.mean, batch.mean[7:], rtol=0, atol=1e-12)


# the two kernels of the algorithm --------------------------------------------------------------

#: False-alarm rate of each statistical check below for a correct backend and a random seed.
ALPHA = 1e-3


@pytest.mark.parametrize("start, p", [(0.995, 1.0), (0.004, 0.0), (0.5, 1.0)])
def test_particles_move_by_exact_truncated_draws(start, p):
    """One step without observations from a cloud at one point: the particles must be draws of
    eq 5.1's normal truncated to [0, 1] (a transition clipped to [0, 1] instead would pile
    particles on the bound itself)."""
    params = PARAMS.replace(sigma_t=0.02)
    n = 4000
    ev = optimo.Evidence.from_arrays([p], i=[np.nan])
    prior = optimo.Belief(np.full(n, start), np.full(n, 1.0 / n), "particles")
    moved = ParticleBackend(n, seed=3).filter(optimo.OPTIMo(params).network(ev), prior)
    x = moved.particles[0]
    mu = float(ind.transition_mean(params, start, p, p))
    s = params.sigma_t
    law = stats.truncnorm(-mu / s, (1 - mu) / s, loc=mu, scale=s)
    assert stats.kstest(x, law.cdf).pvalue > ALPHA
    assert np.mean((x == 0.0) | (x == 1.0)) == 0.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_backward_kernel_is_the_exact_ffbsm_kernel(seed):
    """With one step, the smoothed weights of the prior particles x_0^j average M backward
    kernels b(i, j) ~ w_0^j P(x_1^i | x_0^j) O_i O_c(x_1^i, x_0^j), one for each trajectory's
    end point x_1^i drawn from the filter weights w_1. Their expectation is sum_i w_1^i b(i, j)
    (forward filtering, backward smoothing on the same particles). The kernel is written out
    here from eqs 5.1-5.3; the smoothed mean of t_0 must agree within the Monte Carlo error of
    M draws of i (z-bound at ALPHA). No intervention and a "trust gained" critique both
    favour a rise of trust, so a kernel without those factors is off by about 20 of those
    standard errors."""
    params = PARAMS.replace(sigma_t=0.02, w_id=-150.0, k_c=350.0)
    n, m = 150, 3000
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(0.45, 0.55, n)
    w0 = rng.random(n)
    w0 /= w0.sum()
    prior = optimo.Belief(x0, w0, "particles")
    ev = optimo.Evidence.from_arrays([0.6], i=[0.0], e=[0.0], c=[1.0], f=[0.55])
    backend = ParticleBackend(n, seed=seed, smoother_trajectories=m)
    net = optimo.OPTIMo(params).network(ev)
    filt, smooth = backend.filter(net, prior), backend.smooth(net, prior)
    x1, w1 = filt.particles[0], filt.weights[0]
    np.testing.assert_array_equal(smooth.initial.points, x0)
    dt = x1[:, None] - x0[None, :]
    log_b = (np.log(w0)[None, :]
             + ind.log_transition_density(params, x1[:, None], x0[None, :], 0.6, 0.6)
             + ind.log_intervention(params, 0.0, x1[:, None], dt, 0.0)
             + ind.log_critique(params, 1.0, dt))
    b = np.exp(log_b - log_b.max(axis=1, keepdims=True))
    b /= b.sum(axis=1, keepdims=True)
    g = b @ x0                       # smoothed mean of t_0 given the trajectory ends at x_1^i
    exact = w1 @ g
    se = np.sqrt(w1 @ (g - exact) ** 2 / m)
    z = (smooth.initial.mean - exact) / se
    assert abs(z) < stats.norm.isf(ALPHA / 2), f"t_0 mean {smooth.initial.mean} vs {exact}"
    # the pairwise factors matter here: without them the kernel's answer is far away
    log_plain = (log_b - ind.log_intervention(params, 0.0, x1[:, None], dt, 0.0)
                 - ind.log_critique(params, 1.0, dt))
    plain = np.exp(log_plain - log_plain.max(axis=1, keepdims=True))
    plain /= plain.sum(axis=1, keepdims=True)
    assert abs(w1 @ (plain @ x0) - exact) > 10 * se


# priors ---------------------------------------------------------------------------------------

def test_histogram_prior_is_sampled_by_bin_then_uniformly_inside():
    rng = np.random.default_rng(2)
    bins, n = 40, 40_000
    w = rng.random(bins) ** 3
    hist = optimo.Belief((np.arange(bins) + 0.5) / bins, w)
    prior = ParticleBackend(n, seed=3).prior(hist)
    assert prior.kind == "particles" and prior.points.size == n
    occupancy = np.bincount(np.minimum((prior.points * bins).astype(int), bins - 1),
                            minlength=bins) / n
    expected = w / w.sum()
    assert np.all(np.abs(occupancy - expected) <= 5 * np.sqrt(expected * (1 - expected) / n))
    inside = prior.points * bins - np.floor(prior.points * bins)
    assert stats.kstest(inside, "uniform").pvalue > 1e-3


def test_uniform_and_particle_priors():
    backend = ParticleBackend(20_000, seed=0)
    uni = backend.prior(None)
    assert stats.kstest(uni.points, "uniform").pvalue > 1e-3
    np.testing.assert_allclose(uni.weights, 1 / 20_000)
    small = optimo.Belief(np.array([0.2, 0.5, 0.9]), np.array([0.5, 0.3, 0.2]), "particles")
    drawn = backend.prior(small)
    assert drawn.points.size == 20_000 and set(np.unique(drawn.points)) <= {0.2, 0.5, 0.9}
    frac = np.array([np.mean(drawn.points == v) for v in (0.2, 0.5, 0.9)])
    np.testing.assert_allclose(frac, [0.5, 0.3, 0.2], atol=0.02)
    same = ParticleBackend(3, seed=0).prior(small)                # right size: reused as is
    np.testing.assert_array_equal(same.points, small.points)
    np.testing.assert_allclose(same.weights, small.weights)


def test_prior_from_feedback_with_particles():
    model = optimo.OPTIMo(PARAMS, backend=ParticleBackend(5000, seed=1))
    prior = model.prior_from_feedback(0.8)
    hist = optimo.OPTIMo(PARAMS).prior_from_feedback(0.8)
    assert prior.kind == "particles"
    assert prior.mean == pytest.approx(hist.mean, abs=0.01)
    result = model.filter(evidence(5), prior=prior)
    assert np.isfinite(result.mean).all()


# persistence and settings ---------------------------------------------------------------------

def test_settings_round_trip_through_save_and_load(tmp_path):
    backend = ParticleBackend(900, seed=13, resample_threshold=0.3, resampling="stratified",
                              smoother_trajectories=50)
    model = optimo.OPTIMo(PARAMS, backend=backend, window_s=3.0)
    path = tmp_path / "m.json"
    model.save(path)
    loaded = optimo.OPTIMo.load(path)
    assert isinstance(loaded.backend, ParticleBackend)
    assert loaded.backend.settings() == backend.settings()
    ev = evidence()
    np.testing.assert_array_equal(loaded.smooth(ev).mean, model.smooth(ev).mean)
    assert optimo.ParticleBackend is ParticleBackend


@pytest.mark.parametrize("kwargs, name", [
    ({"particles": 1}, "particles"), ({"particles": 2.5}, "particles"),
    ({"seed": -1}, "seed"), ({"seed": 1.5}, "seed"),
    ({"resample_threshold": 1.5}, "resample_threshold"),
    ({"resampling": "bogus"}, "resampling"), ({"smoother_trajectories": 0}, "smoother_traj"),
])
def test_bad_settings_name_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ParticleBackend(**kwargs)


# numerical safety -----------------------------------------------------------------------------

def test_impossible_evidence_raises_naming_the_step():
    params = optimo.Params(o_c=0.0, b_c=0.0, k_c=50.0)   # P(c = 0) is exactly 0 everywhere
    ev = optimo.Evidence.from_arrays([1.0, 1.0, 1.0, 1.0], c=[np.nan, 1.0, 0.0, np.nan])
    with pytest.raises(optimo.ImpossibleEvidenceError):   # the exact backend agrees
        optimo.OPTIMo(params).filter(ev)
    model = optimo.OPTIMo(params, backend=ParticleBackend(300, seed=0))
    for call in (model.filter, model.smooth, lambda e: model.predict(e, "i")):
        with pytest.raises(optimo.ImpossibleEvidenceError, match="step 2"):
            call(ev)


def test_extreme_parameters_and_contradictory_evidence_stay_finite():
    ev = contradictory_evidence(200, feedback_every=25)
    for params in EXTREME:
        model = optimo.OPTIMo(params, backend=ParticleBackend(500, seed=3,
                                                              smoother_trajectories=40))
        for result in (model.filter(ev), model.smooth(ev)):
            assert np.isfinite(result.mean).all() and np.isfinite(result.std).all()
            assert np.isfinite(result.loglik)
            assert np.isfinite(result.weights).all()
            np.testing.assert_allclose(result.weights.sum(axis=1), 1.0, atol=1e-9)
            assert np.all((result.particles >= 0) & (result.particles <= 1))
        for target in "icf":
            probs = model.predict(ev, target).probs
            assert np.isfinite(probs).all()
