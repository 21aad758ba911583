"""Cohort fits: the empirical-Bayes step against the Gaussian marginal likelihood, determinism
over processes, populations as files, and a new user personalised from a population."""

import numpy as np
import pytest
from scipy import optimize

import datasets
import optimo
from optimo import population as natural
from optimo.cohort import _empirical_bayes, _Picture

N = len(optimo.PERSONAL)


def _quadratic_users(seed: int, n: int = 800, central: bool = False):
    # users whose log-likelihoods are exactly quadratic: y_j observed with precision c_j around
    # u_j ~ N(mu, tau^2), so y_j ~ N(mu, tau^2 + 1/c_j) and (mu, tau) has a marginal likelihood
    # that scipy can maximise directly (``central``: every y_j well inside the natural bounds)
    rng = np.random.default_rng(seed)
    mu, tau = rng.uniform(-4, -1, N), rng.uniform(0.5, 2.0, N)   # inside the natural bounds
    c = rng.uniform(0.2, 5.0, (n, N))
    if central:
        lo, hi = natural.natural_bounds(N)
        mu = np.clip((lo + hi) / 2, -5, 5) + rng.uniform(-0.5, 0.5, N)
        tau, c = rng.uniform(0.3, 1.0, N), rng.uniform(1.0, 5.0, (n, N))
    y = mu + rng.normal(size=(n, N)) * np.sqrt(tau**2 + 1 / c)
    pictures = [_Picture(u=y[j], grad=np.zeros(N), curv=np.diag(c[j]), loglik=0.0)
                for j in range(n)]
    return pictures, y, c


def test_empirical_bayes_maximises_the_gaussian_marginal_likelihood():
    pictures, y, c = _quadratic_users(0)
    hyper = optimo.Population(np.zeros(12), np.full(12, 5.0))
    pop, predicted = _empirical_bayes(pictures, hyper, hyper)
    for k in range(N):
        def nll(x, k=k):
            var = np.exp(2 * x[1]) + 1 / c[:, k]
            # the hyperprior: mu ~ N(0, 5^2), log tau ~ N(log 5, 1)
            hyperprior = 0.5 * (x[0] / 5.0) ** 2 + 0.5 * (x[1] - np.log(5.0)) ** 2
            return 0.5 * np.sum(np.log(var) + (y[:, k] - x[0]) ** 2 / var) + hyperprior
        best = optimize.minimize(nll, [0.0, 0.0], method="Nelder-Mead",
                                 options={"xatol": 1e-8, "fatol": 1e-10}).x
        assert pop.mean[k] == pytest.approx(best[0], abs=1e-4)
        assert pop.sd[k] == pytest.approx(np.exp(best[1]), rel=1e-4)
    # each user's predicted optimum is the Gaussian posterior mean, taken at most three
    # population spreads from where the user's picture was drawn (pictures are local), and
    # inside the natural bounds
    posterior = (c * y + pop.mean[:N] / pop.sd[:N] ** 2) / (c + 1 / pop.sd[:N] ** 2)
    reach = 3 * pop.sd[:N]
    lo, hi = natural.natural_bounds(N)
    want = np.clip(np.clip(posterior, y - reach, y + reach), lo, hi)
    np.testing.assert_allclose(np.stack(predicted), want, rtol=1e-6, atol=1e-9)
    capped = np.abs(posterior - y) > reach
    assert 0 < capped.sum() < 0.05 * capped.size     # the cap binds, and only rarely


def test_em_steps_climb_the_marginal_likelihood_and_rest_at_its_maximum():
    from optimo.cohort import _em_step, _laplace_marginal

    pictures, y, _ = _quadratic_users(1, n=300, central=True)
    lo, hi = natural.natural_bounds(N)
    assert np.all((y > lo + 1) & (y < hi - 1))
    hyper = optimo.Population(np.zeros(12), np.full(12, 5.0))
    pop, value = hyper, _laplace_marginal(pictures, hyper, hyper)
    for _ in range(20):                 # from the hyperprior, every step climbs
        pop, _ = _em_step(pictures, pop, hyper)
        after = _laplace_marginal(pictures, pop, hyper)
        assert after > value
        value = after
    top, _ = _empirical_bayes(pictures, hyper, hyper)
    assert _laplace_marginal(pictures, top, hyper) >= value
    rest, _ = _em_step(pictures, top, hyper)     # the maximum is a fixed point
    np.testing.assert_allclose(rest.mean[:N], top.mean[:N], atol=2e-5)
    np.testing.assert_allclose(rest.sd[:N], top.sd[:N], rtol=2e-5)


def test_one_step_moves_no_further_than_the_pictures_hold():
    # users whose quadratic pictures, read literally, put the population far away (a slope
    # that keeps rising): one step goes to the users' posterior means, not to the closed
    # form's distant maximum
    pictures = [_Picture(u=np.zeros(N), grad=np.full(N, 5.0), curv=np.eye(N) * 1e-3,
                         loglik=0.0) for _ in range(20)]
    pop = optimo.Population(np.zeros(12), np.full(12, 1.0))
    from optimo.cohort import _em_step

    new, predicted = _em_step(pictures, pop, pop)
    assert np.all(np.abs(new.mean[:N]) < 6.0)
    assert np.all(np.abs(np.stack(predicted)) <= 3 * new.sd[:N] + 1e-9)


def test_the_hyperprior_keeps_uninformed_parameters_where_it_puts_them():
    # no user's data says anything about the last coordinates: they stay at the hyperprior
    n = 5
    curv = np.diag([1.0] * 7 + [0.0] * 3)
    pictures = [_Picture(u=np.full(N, float(j)), grad=np.zeros(N), curv=curv, loglik=0.0)
                for j in range(n)]
    hyper = optimo.default_population()
    pop, _ = _empirical_bayes(pictures, hyper, hyper)
    np.testing.assert_allclose(pop.mean[7:10], hyper.mean[7:10], atol=1e-5)
    np.testing.assert_allclose(pop.sd[7:10], hyper.sd[7:10], rtol=1e-5)
    # the informed ones move from the hyperprior's centre towards the users' average of 2
    assert np.all(np.abs(pop.mean[:7] - 2.0) < np.abs(hyper.mean[:7] - 2.0))


@pytest.fixture(scope="module")
def small_cohort():
    users = datasets.sample_cohort(3, seed=5, window_s=3.0, sessions=4)
    return {u.user: u.evidence for u in users}


def test_cohort_fit_is_the_same_for_any_number_of_processes_at_the_default_bins():
    # 300 bins: matrix products large enough for BLAS to split over threads; the users are
    # fitted on one BLAS thread in this process and in the workers alike (without that, the
    # populations differed in the last digits)
    users = datasets.sample_cohort(3, seed=1, sessions=4, session_s=30.0)
    train = {u.user: optimo.windows(u.frames, 3.0).sessions(0, 3) for u in users}
    kw = dict(restarts=1, seed=1, max_rounds=1, pooled=False)
    one = optimo.fit_cohort(train, jobs=1, **kw)
    two = optimo.fit_cohort(train, jobs=2, **kw)
    np.testing.assert_array_equal(one.population.mean, two.population.mean)
    for user in train:
        assert one.models[user].params == two.models[user].params


def test_cohort_fit_is_the_same_for_any_number_of_processes(small_cohort):
    kw = dict(restarts=2, seed=1, bins=60, coarse_bins=30, max_rounds=3, pooled=False)
    one = optimo.fit_cohort(small_cohort, jobs=1, **kw)
    two = optimo.fit_cohort(small_cohort, jobs=2, **kw)
    np.testing.assert_array_equal(one.population.mean, two.population.mean)
    np.testing.assert_array_equal(one.population.sd, two.population.sd)
    for user in small_cohort:
        assert one.models[user].params == two.models[user].params
    assert set(one.table().index) == set(small_cohort)
    assert one.population.source == "cohort" and one.population.users == 3
    assert len(one.population.summary["mean_se"]) == N


def test_population_files_round_trip(tmp_path):
    pop = optimo.default_population(6.0).widened(0.5)
    pop.save(tmp_path / "pop.json")
    back = optimo.Population.load(tmp_path / "pop.json")
    np.testing.assert_array_equal(back.mean, pop.mean)
    np.testing.assert_array_equal(back.sd, pop.sd)
    assert back.window_s == 6.0 and back.centre() == pop.centre()
    (tmp_path / "bad.json").write_text('{"format": "optimo-population", "version": 99}')
    with pytest.raises(ValueError, match="version"):
        optimo.Population.load(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="sd"):
        optimo.Population(np.zeros(12), np.zeros(12))
    model = optimo.OPTIMo.from_population(pop)
    assert model.params == pop.centre() and model.window_s == 6.0
    model.save(tmp_path / "model.json")
    assert optimo.OPTIMo.load(tmp_path / "model.json").population.window_s == 6.0


def test_natural_scale_round_trips_and_its_jacobian():
    rng = np.random.default_rng(2)
    u = optimo.default_population().sample(rng, 50, 12)
    theta = natural.from_natural(u)
    np.testing.assert_allclose(natural.to_natural(theta), u, rtol=1e-9, atol=1e-9)
    h = 1e-6
    numeric = (natural.from_natural(u + h) - natural.from_natural(u - h)) / (2 * h)
    lo, hi = natural.natural_bounds(12)
    inside = (u > lo + 2 * h) & (u < hi - 2 * h)      # draws are clipped into the bounds
    np.testing.assert_allclose(natural.jacobian(u)[inside], numeric[inside], rtol=1e-5,
                               atol=1e-12)
    # the misclick rate never reaches 0, where an observed critique could be impossible
    lo, hi = natural.natural_bounds(10)
    assert natural.from_natural(lo)[9] > 0


def test_standard_error_of_the_population_mean_in_closed_form():
    # independent coordinates: the mean's information is sum_j 1 / (tau^2 + 1 / c_j) plus the
    # hyperprior's 1 / sd0^2
    from optimo.cohort import _mean_se

    rng = np.random.default_rng(0)
    c = rng.uniform(0.5, 3, (7, N))
    pictures = [_Picture(np.zeros(N), np.zeros(N), np.diag(cj), 0.0) for cj in c]
    pop = optimo.Population(np.zeros(12), np.full(12, 1.5))
    hyper = optimo.Population(np.zeros(12), np.full(12, 4.0))
    want = 1 / np.sqrt((1 / (1.5**2 + 1 / c)).sum(axis=0) + 1 / 16)
    np.testing.assert_allclose(_mean_se(pictures, pop, hyper), want, rtol=1e-12)
    # a correlation within users widens it: a user who only sees u_0 + u_1 says nothing
    # about u_0 alone
    both = np.zeros((N, N))
    both[:2, :2] = 5.0
    wide = _mean_se([_Picture(np.zeros(N), np.zeros(N), both, 0.0)] * 7, pop, hyper)
    narrow = _mean_se([_Picture(np.zeros(N), np.zeros(N), np.diag([5.0] * 2 + [0] * 8), 0.0)]
                      * 7, pop, hyper)
    assert wide[0] > 1.5 * narrow[0]


def test_posterior_covariances_stay_positive_when_curvatures_span_many_decades():
    # a weight the data pin down (curvature 1e17) beside ones they ignore: a plain inverse
    # fails or returns non-positive variances; every variance must lie in (0, 1 / precision]
    from optimo.cohort import _inverse

    rng = np.random.default_rng(1)
    failures = 0
    for _ in range(100):
        v = rng.normal(size=(N, 3))
        a = (v * [1e17, 1e9, 1.0]) @ v.T + np.diag(np.full(N, 1e-2))
        try:
            failures += bool((np.diag(np.linalg.inv(a)) <= 0).any())
        except np.linalg.LinAlgError:
            failures += 1
        var = np.diag(_inverse(a, 1e-2))
        assert np.all(var > 0) and np.all(var <= 100 * (1 + 1e-9))
    assert failures > 0          # the case is a real one for the plain inverse


@pytest.mark.parametrize("n, spread, centre, start", [
    (1000.0, 1.0, 0.0, 0.0),          # an unguarded Newton step from here overflowed
    (1000.0, 1e-14, -2.0, 5.0),       # the root below the lower bound
    (3.0, 1e14, 0.5, -10.0),          # and above the upper
    (5.0, 2.0, -1.0, None), (1e-9, 1e-8, 0.5, 0.0), (40.0, 0.3, -3.0, 10.0)])
def test_the_spread_update_maximises_its_objective_at_any_scale(n, spread, centre, start):
    from optimo.cohort import LOG_TAU, log_spread

    x = log_spread(n, np.array([spread]), np.array([centre]),
                   None if start is None else np.array([start]))[0]

    def minus(v):
        return n * v + spread * np.exp(-2.0 * v) / 2 + (v - centre) ** 2 / 2

    best = optimize.minimize_scalar(minus, bounds=LOG_TAU, method="bounded",
                                    options={"xatol": 1e-11})
    assert np.isfinite(x) and LOG_TAU[0] <= x <= LOG_TAU[1]
    assert minus(x) <= minus(best.x) + 1e-9 * (1 + abs(minus(best.x)))
