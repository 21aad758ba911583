"""The grouped engine (each row over its own group of sequences) against the exact histogram
backend, the dense engine's numpy path, brute-force enumeration and central differences, for the
thesis's transition, reversion and the intervention as a cause; and the many-user fit built on it
against fitting the users one by one."""

import itertools
import warnings

import numpy as np
import pytest
from scipy import optimize, special, stats

import optimo
from optimo.cpds import build_network
from optimo.dense import ADVISED, DenseLikelihood
from optimo.grouped import GroupedLikelihood

from optimo_cases import EXTREME, MODERATE, contradictory_evidence, random_evidence

TERMS = {12: (), 13: ("trust",), 14: ("trust", "i")}


def _row(params: optimo.Params, width: int = 12) -> np.ndarray:
    return np.array([getattr(params, n) for n in ADVISED[:width]])


def _params(row: np.ndarray) -> optimo.Params:
    return optimo.Params(**dict(zip(ADVISED[:row.size], row.tolist())))


def _exact(seqs, row, bins, prior=None) -> float:
    """Sum over sequences of the histogram backend's log-likelihood (numpy path)."""
    params, backend = _params(row), optimo.HistogramBackend(bins, compiled=False)
    p_prev0 = None if prior is None else prior.p
    return sum(backend.filter(build_network(params, s, p_prev0), prior).loglik for s in seqs)


def _brute_force(ev, row, bins) -> float:
    """log P(evidence) over every path of bin centres (uniform t_0, p_0 = p_1), each factor
    written from eqs 5.1-5.4 with scipy.stats; the mean has the reversion and intervention
    terms of the row's last columns."""
    prm = _params(row)
    centres = (np.arange(bins) + 0.5) / bins
    edges = np.arange(bins + 1) / bins
    t, dt = centres[None, :], centres[None, :] - centres[:, None]
    prev = np.concatenate([[ev.p[0]], ev.p[:-1]])
    factors = []
    for k in range(len(ev)):
        mu = ((1 - prm.w_tr) * centres + prm.w_tb + prm.w_tp * ev.p[k]
              + prm.w_td * (ev.p[k] - prev[k]) + prm.w_ti * np.nan_to_num(ev.i[k]))
        dist = stats.truncnorm(-mu[:, None] / prm.sigma_t, (1 - mu[:, None]) / prm.sigma_t,
                               loc=mu[:, None], scale=prm.sigma_t)
        value = dist.cdf(edges[None, 1:]) - dist.cdf(edges[None, :-1])
        if not np.isnan(ev.i[k]):
            s = special.expit(prm.w_ib + prm.w_it * t + prm.w_id * dt + prm.w_ie * ev.e[k])
            value = value * (s if ev.i[k] == 1 else 1 - s)
        if not np.isnan(ev.c[k]):
            up = prm.b_c + (1 - 3 * prm.b_c) * special.expit(prm.k_c * (dt - prm.o_c))
            dn = prm.b_c + (1 - 3 * prm.b_c) * special.expit(prm.k_c * (-dt - prm.o_c))
            value = value * {1.0: up, -1.0: dn, 0.0: 1 - up - dn}[float(ev.c[k])]
        if not np.isnan(ev.f[k]):
            value = value * stats.truncnorm.pdf(ev.f[k], -t / prm.sigma_f, (1 - t) / prm.sigma_f,
                                                loc=t, scale=prm.sigma_f)
        factors.append(value)
    like = sum(np.prod([factors[k][path[k], path[k + 1]] for k in range(len(ev))]) / bins
               for path in itertools.product(range(bins), repeat=len(ev) + 1))
    return float(np.log(like))


def _users(rng, n, lengths=(1, 8), observed_i=False):
    return [[random_evidence(rng, int(rng.integers(lengths[0], lengths[1] + 1)), pc=0.5, pf=0.5,
                             pi_missing=0.0 if observed_i else 0.2)
             for _ in range(int(rng.integers(1, 3)))] for _ in range(n)]


def _flat(users):
    seqs = [s for u in users for s in u]
    groups = [g for g, u in enumerate(users) for _ in u]
    return seqs, groups


#: Rows of each width: moderate weights, Table 5-1 (w_id = -9887, k_c = 1277), a drift past 1,
#: a steep intervention curve; reversion at two rates; the intervention as a cause (w_id tied).
def _rows(width: int) -> np.ndarray:
    base = [MODERATE, optimo.table_5_1(), MODERATE.replace(w_tb=0.25, w_tp=0.15),
            MODERATE.replace(w_ib=-20.0, w_it=30.0, w_id=-3000.0)]
    noises = [(0.005, 0.03), (0.05, 0.1), (0.3, 0.05)]
    rows = []
    for n, (p, (st, sf)) in enumerate(itertools.product(base, noises)):
        p = p.replace(sigma_t=st, sigma_f=sf)
        if width >= 13:
            p = p.replace(w_tr=(0.05, 0.4, 1.0)[n % 3])
        if width == 14:
            p = p.replace(w_ti=(-0.1, 0.03, 0.0)[n % 3] or 0.02, w_id=-p.w_it)
        rows.append(_row(p, width))
    return np.stack(rows)


@pytest.mark.parametrize("width", [12, 13, 14])
def test_each_row_equals_the_dense_engine_on_its_own_group(width):
    rng = np.random.default_rng(width)
    users = _users(rng, 5, observed_i=width == 14)
    seqs, groups = _flat(users)
    rows = _rows(width)
    row_group = np.arange(len(rows)) % len(users)
    lik = GroupedLikelihood(seqs, groups, 30, terms=TERMS[width])
    ll, grad, ok = lik(rows, row_group)
    assert ok.sum() >= len(rows) - 2
    for n, row in enumerate(rows):
        own = users[row_group[n]]
        ref_ll, ref_grad, ref_ok = DenseLikelihood(own, 30, compiled=False,
                                                   advice=width == 14)(row[None])
        if ok[n] and ref_ok[0]:
            assert ll[n] == pytest.approx(ref_ll[0], rel=1e-10, abs=1e-10), n
            # (rows whose means lie far past 1 differ in the seventh digit: both are rounding)
            np.testing.assert_allclose(grad[n], ref_grad[0], rtol=1e-6, atol=1e-7)
        if ok[n]:
            assert ll[n] == pytest.approx(_exact(own, row, 30), rel=1e-10, abs=1e-10), n


@pytest.mark.parametrize("width", [12, 13, 14])
def test_loglik_equals_brute_force_enumeration(width):
    rng = np.random.default_rng(40 + width)
    seqs = [random_evidence(rng, 3, pc=0.6, pf=0.6) for _ in range(3)]
    rows = _rows(width)[[0, 2, 7]]
    rows[:, 10] = (0.2, 0.3, 0.15)         # noise wide enough for 5 bins to hold paths
    rows[:, 11] = (0.2, 0.1, 0.3)
    lik = GroupedLikelihood(seqs, [0, 1, 2], 5, terms=TERMS[width])
    ll, _, ok = lik(rows, [0, 1, 2])
    assert ok.all()
    for n in range(3):
        assert ll[n] == pytest.approx(_brute_force(seqs[n], rows[n], 5), rel=1e-10)


@pytest.mark.parametrize("width", [12, 13, 14])
def test_gradient_matches_central_differences_of_the_exact_loglik(width):
    rng = np.random.default_rng(7 + width)
    seqs = [random_evidence(rng, 6, pc=0.5, pf=0.5)]
    row = _rows(width)[1]
    ll, grad, ok = GroupedLikelihood(seqs, [0], 40, terms=TERMS[width])(row[None], [0])
    assert ok.all()
    for n in range(width):
        if width == 14 and n == 5:        # w_id is tied to -w_it with w_ti
            continue
        h = 1e-6 * max(1e-3, abs(row[n]))
        up, down = row.copy(), row.copy()
        up[n] += h
        down[n] -= h
        if width == 14 and n == 4:
            up[5], down[5] = -up[4], -down[4]
            fd = (_exact(seqs, up, 40) - _exact(seqs, down, 40)) / (2 * h)
            assert grad[0, 4] - grad[0, 5] == pytest.approx(fd, rel=1e-5, abs=1e-6)
            continue
        fd = (_exact(seqs, up, 40) - _exact(seqs, down, 40)) / (2 * h)
        assert grad[0, n] == pytest.approx(fd, rel=1e-5, abs=1e-6), ADVISED[n]


def test_a_pooled_group_equals_the_dense_engine_over_all_sequences():
    rng = np.random.default_rng(3)
    seqs, _ = _flat(_users(rng, 6))
    rows = _rows(13)[:6]
    ll, grad, ok = GroupedLikelihood(seqs, [0] * len(seqs), 24, terms=("trust",))(
        rows, [0] * len(rows))
    ref_ll, ref_grad, ref_ok = DenseLikelihood(seqs, 24, compiled=False)(rows)
    both = ok & ref_ok
    assert both.sum() >= 4
    np.testing.assert_allclose(ll[both], ref_ll[both], rtol=1e-10)
    np.testing.assert_allclose(grad[both], ref_grad[both], rtol=1e-6, atol=1e-7)


def test_results_do_not_depend_on_the_number_of_threads():
    import numba

    rng = np.random.default_rng(11)
    seqs, groups = _flat(_users(rng, 8))
    rows = _rows(13)
    row_group = np.arange(len(rows)) % 8
    lik = GroupedLikelihood(seqs, groups, 30, terms=("trust",))
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = lik(rows, row_group)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = lik(rows, row_group)
    finally:
        numba.set_num_threads(before)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)


def test_a_prior_with_a_performance_starts_every_sequence():
    rng = np.random.default_rng(5)
    seqs = [random_evidence(rng, 4, pf=0.5) for _ in range(2)]
    centres = (np.arange(20) + 0.5) / 20
    prior = optimo.Belief(centres, np.exp(-((centres - 0.7) / 0.1) ** 2), p=0.2)
    row = _row(MODERATE.replace(w_td=0.2, sigma_t=0.05))
    ll, _, ok = GroupedLikelihood(seqs, [0, 0], 20, prior=prior)(row[None], [0])
    assert ok.all()
    assert ll[0] == pytest.approx(_exact(seqs, row, 20, prior), rel=1e-10)


def test_extreme_weights_and_contradictory_evidence_are_exact_or_refused():
    seqs = [contradictory_evidence(k, 2) for k in (1, 3, 6)]
    noises = ((0.005, 0.01), (0.05, 0.1), (0.3, 0.02))
    rows = np.stack([_row(p.replace(sigma_t=st, sigma_f=sf)) for p in EXTREME
                     for st, sf in noises])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ll, grad, ok = GroupedLikelihood(seqs, [0, 0, 0], 40)(rows, [0] * len(rows))
    assert ok[[1, 4, 5]].all()
    for n, row in enumerate(rows):
        if ok[n]:
            assert ll[n] == pytest.approx(_exact(seqs, row, 40), rel=1e-10), n
        else:
            assert ll[n] == -np.inf and not grad[n].any()
    assert np.isfinite(grad).all()


def test_a_report_far_from_the_belief_with_sharp_feedback_noise_is_exact():
    """Feedback noise 0.01 and a report 0.8 away from a narrow belief: the report's factor is
    below e^-3000 where the belief is, which the log-scaled feedback keeps exact."""
    ev = optimo.Evidence.from_arrays(np.ones(6), i=np.zeros(6), f=[0.1, np.nan, np.nan, 0.9,
                                                                    np.nan, 0.15])
    row = _row(MODERATE.replace(w_tb=0.0, w_tp=0.0, sigma_t=0.02, sigma_f=0.01))
    ll, grad, ok = GroupedLikelihood([ev], [0], 60)(row[None], [0])
    assert ok.all()
    assert ll[0] == pytest.approx(_exact([ev], row, 60), rel=1e-10)
    assert ll[0] < -100


def test_impossible_evidence_is_refused_not_nan():
    seqs = [optimo.Evidence.from_arrays([1.0, 0.5], c=[0.0, 1.0]),
            random_evidence(np.random.default_rng(0), 4)]
    rows = np.stack([_row(MODERATE.replace(o_c=0.0, b_c=0.0)), _row(MODERATE)])
    ll, grad, ok = GroupedLikelihood(seqs, [0, 1], 20)(rows, [0, 1])
    assert ok.tolist() == [False, True]
    assert ll[0] == -np.inf and not grad[0].any()
    assert ll[1] == pytest.approx(_exact([seqs[1]], rows[1], 20), rel=1e-10)


def test_bad_input_names_what_is_wrong():
    ev = random_evidence(np.random.default_rng(1), 3)
    with pytest.raises(ValueError, match="groups"):
        GroupedLikelihood([ev, ev], [0, 2], 10)
    with pytest.raises(ValueError, match="unknown terms"):
        GroupedLikelihood([ev], [0], 10, terms=("speed",))
    with pytest.raises(ValueError, match="intervention observed"):
        GroupedLikelihood([random_evidence(np.random.default_rng(2), 9, pi_missing=0.5)], [0],
                          10, terms=("trust", "i"))
    lik = GroupedLikelihood([ev], [0], 10)
    with pytest.raises(ValueError, match="shape"):
        lik(np.zeros((2, 10)), [0, 0])
    row = _row(MODERATE)
    with pytest.raises(ValueError, match="rows\\[1\\]: parameter sigma_t"):
        lik(np.stack([row, np.where(np.arange(12) == 10, 0.0, row)]), [0, 0])
    with pytest.raises(ValueError, match="row_group"):
        lik(row[None], [1])


# --------------------------------------------------------------------- L-BFGS-B as a generator


def _drive(gen, fun):
    point = next(gen)
    while True:
        try:
            point = gen.send(fun(point))
        except StopIteration as done:
            return done.value


@pytest.mark.parametrize("n", [2, 5, 9])
def test_the_generator_search_reproduces_scipy_minimize_exactly(n):
    from optimo.lbfgsb import steps

    rng = np.random.default_rng(n)
    x0 = rng.uniform(-1.5, 1.5, n)
    lo, hi = np.full(n, -1.0), np.full(n, 2.0)
    lo[0] = hi[0] = x0[0] = 0.5                          # a pinned coordinate, as fits have

    def fun(x):
        return optimize.rosen(x), optimize.rosen_der(x)

    ref = optimize.minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                            options={"maxcor": 30, "ftol": 1e-10, "gtol": 1e-5, "maxiter": 50})
    x, fx, nit, success, _ = _drive(steps(x0, lo, hi, maxiter=50, ftol=1e-10, gtol=1e-5,
                                          maxcor=30), fun)
    np.testing.assert_array_equal(x, ref.x)
    assert (fx, nit, success) == (ref.fun, ref.nit, ref.success)


def test_generator_rounds_equal_threaded_rounds():
    from optimo.lbfgsb import steps
    from optimo.lockstep import lockstep, lockstep_steps

    starts = [np.array([-1.2, 1.0]), np.array([2.0, 2.0]), np.array([0.5, -0.5])]
    lo, hi = np.full(2, -3.0), np.full(2, 3.0)
    log_a, log_b = [], []

    def evaluate(log):
        def run(idx, pts):
            log.append(list(idx))
            return [(optimize.rosen(p), optimize.rosen_der(p)) for p in pts]
        return run

    def threaded(x0):
        def run(request):
            return _drive(steps(x0, lo, hi), request)
        return run

    a = lockstep([threaded(x0) for x0 in starts], evaluate(log_a))
    b = lockstep_steps([steps(x0, lo, hi) for x0 in starts], evaluate(log_b))
    assert log_a == log_b
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[0], y[0])


# --------------------------------------------------------------------------- many users at once


def test_many_users_fitted_at_once_equal_the_same_fits_one_by_one():
    """The batched fit of several users (restarts, coarse stage, refinement) climbs exactly the
    searches a fit of each user alone on the grouped engine climbs, so it ends where they do."""
    from optimo.many import fit_many

    users = datasets_users()
    together = fit_many(users, restarts=3, seed=4, bins=40, coarse_bins=20)
    seeds = np.random.SeedSequence(4).spawn(len(users))
    for n, ev in enumerate(users):
        alone = fit_many([ev], restarts=0, starts=[list(
            optimo.default_population(3.0).sample(np.random.default_rng(seeds[n]), 3))],
            bins=40, coarse_bins=20)
        assert together.models[n].params == alone.models[0].params
        assert together.models[n].summary["objective"] == alone.models[0].summary["objective"]


def test_many_users_agree_with_optimo_fit():
    """Against :func:`optimo.fit` on its own engines: the same optimum to a small fraction of a
    nat (the engines' last bits differ, and so the searches' paths)."""
    from optimo.many import fit_many

    users = datasets_users()
    seeds = np.random.SeedSequence(1).spawn(len(users))
    many = fit_many(users, restarts=4, seed=1, bins=40, coarse_bins=20,
                    sigma_t="fit", w_tr="fit")
    for n, ev in enumerate(users):
        one = optimo.fit(ev, restarts=4, seed=np.random.default_rng(seeds[n]), bins=40,
                         coarse_bins=20, sigma_t="fit", w_tr="fit")
        assert many.models[n].summary["objective"] == pytest.approx(
            one.summary["objective"], abs=0.05)


def datasets_users():
    import datasets

    return [optimo.windows(u.frames, 3.0) for u in
            datasets.sample_cohort(3, seed=2, sessions=2, session_s=30.0)]
