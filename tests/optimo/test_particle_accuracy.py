"""Accuracy of the particle backend, at tolerances set by its Monte Carlo error.

Each case runs the particle backend (N = 300, 40 smoother trajectories) with R = 10 seeds and
compares it with an exact reference: the histogram backend at 500 bins for OPTIMo (eqs
5.5-5.8), a Kalman filter and RTS smoother for a Gaussian random walk. For each reported
quantity (filtered and smoothed means, the smoothed t_0, the log-likelihood, the predictive
probabilities of i, c and f) the R errors particle - exact of a step are independent draws of
the Monte Carlo error, so for an unbiased backend t = mean / (sd / sqrt(R)) follows Student's t
with R - 1 degrees of freedom. A check fails when the largest |t| over the K steps of a quantity
exceeds the two-sided quantile at ALPHA / K (Bonferroni, ALPHA = 1e-3).

What that means for a correct backend was measured: over 200 seeds the errors' mean was at most
0.4 of one seed's spread (the O(1/N) bias of self-normalised weights; it fades with N, below two
standard errors of zero at N = 10000), and the errors have heavier tails than a normal. Drawing
20,000 random sets of 10 of those 200 seeds, a check failed 0.03-0.3 % of the time, and any of
the checks of the mid / bound case 0.8 / 0.9 %. The reference is exact enough: 2000 bins move
the means by at most 4e-5, under 10 % of the standard error of a 10-seed mean.

The spread itself is compared with the standard error a weighted mean of N particles is
predicted to have, sd / sqrt(ESS), from each run's own weights (see ``SPREAD``). That
prediction ignores the noise resampling leaves behind, so the observed spread is larger.

The OPTIMo cases use sigma_t = 0.02, not the thesis's 0.005: the reference must be exact to well
below the Monte Carlo error, which at 0.005 needs far finer and slower grids. The evidence comes
from ``independent_sampler`` (eqs 5.1-5.4 without optimo.cpds) with a critique on every step,
so the pairwise intervention and critique factors carry much of what is known about each trust
change. Breaking the backend on purpose makes these checks fail: a smoother whose backward
kernel lacks the intervention and critique factors (t = 62 on the smoothed means of ``bound``),
a transition clipped to [0, 1] instead of truncated (t = 48 on its filtered means), a prior
ignored or mirrored (t = 43 and 1684 on its first filtered mean).

* ``mid``: uniform prior, sessions of varied difficulty, trust in the interior of [0, 1].
* ``bound``: a flawless agent and a prior near 0.96, so trust presses against 1, where a
  transition that clips instead of truncating puts mass on t = 1 itself.
"""

import numpy as np
import pytest
from scipy import stats

import optimo
from optimo.cpds import TrustPropagation, build_network
from optimo.dbn import Network
from optimo.particle import ParticleBackend

import independent_sampler as ind

#: Nominal false-alarm rate of each check (the measured rates are in the module notes).
ALPHA = 1e-3
SEEDS = tuple(range(10))
N, TRAJECTORIES = 300, 40
#: Bounds on observed spread / predicted sd / sqrt(ESS): measured 0.84-4.3 on these cases over
#: 20 blocks of 10 other seeds (below 1 only for the random walk).
SPREAD = (0.5, 8.0)
PARAMS = ind.BASE.replace(sigma_t=0.02)
REFERENCE_BINS = 500
#: Centres of the 100 feedback bins on which f is predicted (§5.2.4).
GRID = (np.arange(100) + 0.5) / 100


def assert_unbiased(errors: np.ndarray, what: str) -> None:
    """Student-t check of (R, K) errors over R seeds, Bonferroni over the K steps."""
    errors = errors.reshape(errors.shape[0], -1)
    r, k = errors.shape
    sd = errors.std(axis=0, ddof=1)
    assert np.all(sd > 0), f"{what}: the seeds gave identical results"
    t = errors.mean(axis=0) / (sd / np.sqrt(r))
    limit = stats.t.ppf(1 - ALPHA / (2 * k), r - 1)
    worst = int(np.argmax(np.abs(t)))
    assert abs(t[worst]) < limit, (f"{what}: step {worst} is off by {errors.mean(0)[worst]:.3g} "
                                   f"(t = {t[worst]:.1f}, limit {limit:.1f})")


def assert_spread_as_predicted(errors: np.ndarray, predicted: np.ndarray, what: str) -> None:
    """The RMS over steps of the seeds' spread, relative to the RMS predicted standard error."""
    ratio = np.sqrt(np.mean(errors.var(axis=0, ddof=1)) / np.mean(predicted**2))
    assert SPREAD[0] < ratio < SPREAD[1], f"{what}: spread / predicted = {ratio:.2f}"


def predicted_se(result) -> np.ndarray:
    """sd / sqrt(ESS) of each step's weighted mean, from the run's own weights."""
    ess = 1.0 / np.sum(result.weights**2, axis=1)
    return result.std / np.sqrt(ess)


def make_case(name: str):
    if name == "mid":
        ev, _ = ind.sample_evidence(PARAMS, sessions=3, windows_per_session=8, rng=5,
                                    prompt_prob=1.0)
        return ev, None
    ev, _ = ind.sample_evidence(PARAMS, sessions=3, windows_per_session=8, rng=6, t0=0.97,
                                fail_frac=(0.0, 0.0), prompt_prob=1.0)
    centres = (np.arange(REFERENCE_BINS) + 0.5) / REFERENCE_BINS
    return ev, optimo.Belief(centres, np.exp(-0.5 * ((centres - 0.96) / 0.02) ** 2))


def run_case(name: str, seeds=SEEDS, targets: str = "icf") -> dict:
    """Errors particle - histogram of every quantity, one row per seed."""
    ev, prior = make_case(name)
    exact = optimo.OPTIMo(PARAMS, backend=optimo.HistogramBackend(REFERENCE_BINS))
    ref = {"filter": exact.filter(ev, prior=prior), "smooth": exact.smooth(ev, prior=prior)}
    ref.update({g: exact.predict(ev, g, prior=prior).probs for g in targets})
    out = {key: [] for key in ("filter", "smooth", "initial", "loglik", "se_filter", "se_smooth",
                               *targets)}
    for seed in seeds:
        model = optimo.OPTIMo(PARAMS, backend=ParticleBackend(
            N, seed=seed, smoother_trajectories=TRAJECTORIES))
        filt, smooth = model.filter(ev, prior=prior), model.smooth(ev, prior=prior)
        out["filter"].append(filt.mean - ref["filter"].mean)
        out["smooth"].append(smooth.mean - ref["smooth"].mean)
        out["initial"].append(smooth.initial.mean - ref["smooth"].initial.mean)
        out["loglik"].append(filt.loglik - ref["filter"].loglik)
        out["se_filter"].append(predicted_se(filt))
        out["se_smooth"].append(predicted_se(smooth))
        for g in targets:
            out[g].append(model.predict(ev, g, prior=prior).probs - ref[g])
    out = {key: np.array(v) for key, v in out.items()}
    if "f" in out:     # the predictive mean of the feedback, one number per step
        out["f"] = out["f"] @ GRID
    return out


@pytest.fixture(scope="module")
def mid_errors():
    return run_case("mid")


@pytest.fixture(scope="module")
def bound_errors():
    return run_case("bound", targets="i")      # the three targets share one code path


@pytest.fixture(params=["mid", "bound"])
def case(request):
    return request.param, request.getfixturevalue(f"{request.param}_errors")


def test_filtered_means_are_unbiased_within_monte_carlo_error(case):
    name, err = case
    assert_unbiased(err["filter"], f"{name} filtered mean")
    assert_spread_as_predicted(err["filter"], err["se_filter"], f"{name} filtered mean")


def test_smoothed_means_are_unbiased_within_monte_carlo_error(case):
    name, err = case
    assert_unbiased(err["smooth"], f"{name} smoothed mean")
    assert_unbiased(err["initial"], f"{name} smoothed t_0")
    assert_spread_as_predicted(err["smooth"], err["se_smooth"], f"{name} smoothed mean")


def test_likelihood_estimate_is_unbiased(case):
    """The product of the incremental weights estimates the likelihood without bias, so its
    logarithm sits about var / 2 below the exact log-likelihood (Jensen)."""
    name, err = case
    d = err["loglik"]
    assert_unbiased(d + d.var(ddof=1) / 2, f"{name} log-likelihood")


def test_predictive_probabilities_are_unbiased(case):
    name, err = case
    assert_unbiased(err["i"], f"{name} P(i = 1)")
    if "c" in err:
        for j, c in enumerate((-1, 0, 1)):
            assert_unbiased(err["c"][:, :, j], f"{name} P(c = {c})")
        assert_unbiased(err["f"], f"{name} predictive mean of f")


def test_model_predict_shapes_with_particles():
    ev, _ = make_case("mid")
    model = optimo.OPTIMo(PARAMS, backend=ParticleBackend(200, seed=2))
    pred = model.predict(ev[:12], "i")
    assert pred.probs.shape == (12,) and np.all((pred.probs >= 0) & (pred.probs <= 1))
    pred = model.predict(ev[:12], "c")
    assert pred.probs.shape == (12, 3) and set(np.unique(pred.mle)) <= {-1.0, 0.0, 1.0}
    np.testing.assert_allclose(pred.probs.sum(axis=1), 1.0, atol=1e-12)
    assert model.predict(ev[:12], "f").probs.shape == (12, 100)


def test_network_built_directly_equals_model_call():
    ev, _ = make_case("mid")
    backend = ParticleBackend(200, seed=5)
    direct = backend.filter(build_network(PARAMS, ev[:10]))
    via_model = optimo.OPTIMo(PARAMS, backend=backend).filter(ev[:10])
    np.testing.assert_array_equal(direct.mean, via_model.mean)


# ---------------------------------------------------------------- a network that is not OPTIMo

class GaussianObservation:
    """y_k ~ N(t_k, r): a non-OPTIMo observation factor (depends on t_k only)."""

    name = "y"
    pairwise = False
    outcomes = np.linspace(0.0, 1.0, 101)

    def __init__(self, values, r):
        self.values = np.asarray(values, dtype=float)
        self.r = r

    def inputs(self):
        return np.zeros((self.values.size, 0))

    def log_factor(self, value, t, t_prev, k):
        z = (np.asarray(value) - np.asarray(t)) / self.r
        return -0.5 * z * z - np.log(self.r * np.sqrt(2 * np.pi))


def kalman_rts(y, q, r, m0, p0):
    """Kalman filter and RTS smoother of a random walk; returns filtered, smoothed, t_0, loglik."""
    m, p, filt, pred, loglik = m0, p0, [], [], 0.0
    for obs in y:
        m_pred, p_pred = m, p + q * q
        pred.append((m_pred, p_pred))
        if np.isnan(obs):
            m, p = m_pred, p_pred
        else:
            s = p_pred + r * r
            loglik += -0.5 * (np.log(2 * np.pi * s) + (obs - m_pred) ** 2 / s)
            gain = p_pred / s
            m, p = m_pred + gain * (obs - m_pred), (1 - gain) * p_pred
        filt.append((m, p))
    filt, pred = np.array(filt), np.array(pred)
    smooth = filt.copy()
    for k in range(len(y) - 2, -1, -1):
        a = filt[k, 1] / pred[k + 1, 1]
        smooth[k, 0] = filt[k, 0] + a * (smooth[k + 1, 0] - pred[k + 1, 0])
        smooth[k, 1] = filt[k, 1] + a * a * (smooth[k + 1, 1] - pred[k + 1, 1])
    a0 = p0 / pred[0, 1]
    initial = m0 + a0 * (smooth[0, 0] - pred[0, 0])
    return filt, smooth, initial, loglik


def kalman_case():
    """A random walk (q = 0.01) observed with noise r = 0.04, from a N(0.5, 0.03) prior."""
    k, q, r, m0, s0 = 30, 0.01, 0.04, 0.5, 0.03
    rng = np.random.default_rng(4)
    y = m0 + np.cumsum(rng.normal(0, q, k)) + rng.normal(0, r, k)
    y[[5, 6, 7, 20]] = np.nan                                   # some steps unobserved
    net = Network(TrustPropagation(np.zeros(k), q), (GaussianObservation(y, r),))
    return net, y, q, r, m0, s0


def kalman_errors(seeds=SEEDS) -> dict:
    """Errors particle - Kalman/RTS, one row per seed; each seed draws its own prior particles,
    so the prior's sampling error is part of the Monte Carlo error being checked."""
    net, y, q, r, m0, s0 = kalman_case()
    filt, smooth, initial, loglik = kalman_rts(y, q, r, m0, s0**2)
    err = {key: [] for key in ("filter", "smooth", "initial", "loglik", "se_filter", "se_smooth")}
    for seed in seeds:
        x0 = np.random.default_rng([7, seed]).normal(m0, s0, N)
        prior = optimo.Belief(x0, np.full(N, 1.0 / N), "particles")
        backend = ParticleBackend(N, seed=seed, smoother_trajectories=TRAJECTORIES)
        f, s = backend.filter(net, prior), backend.smooth(net, prior)
        err["filter"].append(f.mean - filt[:, 0])
        err["smooth"].append(s.mean - smooth[:, 0])
        err["initial"].append(s.initial.mean - initial)
        err["loglik"].append(f.loglik - loglik)
        err["se_filter"].append(predicted_se(f))
        err["se_smooth"].append(predicted_se(s))
    return {key: np.array(v) for key, v in err.items()}


def test_generic_network_matches_kalman_and_rts():
    """The bounds of [0, 1] are more than 8 standard deviations from the random walk, so the
    Kalman filter and RTS smoother are exact for it."""
    err = kalman_errors()
    assert_unbiased(err["filter"], "Kalman filtered mean")
    assert_unbiased(err["smooth"], "RTS smoothed mean")
    assert_unbiased(err["initial"], "RTS smoothed t_0")
    assert_unbiased(err["loglik"] + err["loglik"].var(ddof=1) / 2, "Kalman log-likelihood")
    assert_spread_as_predicted(err["filter"], err["se_filter"], "Kalman filtered mean")
    assert_spread_as_predicted(err["smooth"], err["se_smooth"], "RTS smoothed mean")
