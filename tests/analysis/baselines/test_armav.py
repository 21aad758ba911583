"""ARMAV: first-order lag regression recovers the coefficients it was generated with."""

import numpy as np
import pytest

from analysis.baselines.armav import ARMAV
from analysis.baselines.base import NotApplicable

N = 20  # frames per session


def _lag_log(make_log, rng, coef, sessions, t0, user, perf=False, drift=0.0, n_train=None):
    """Sessions whose reports follow the ARMAV equation exactly (test reports shifted by
    ``drift`` after the ``n_train``-th session, which the model must not notice)."""
    a, b0, b1, d0, d1, c = coef
    fails = rng.integers(0, 12, sessions)  # failing frames per session (x up to 0.55)
    perfs = rng.integers(0, N + 1, sessions) / N
    x, y = fails / N, perfs
    t_prev, out, truth = t0, [], []
    for k in range(sessions):
        xl, yl = (x[k - 1], y[k - 1]) if k else (x[0], y[0])
        t = a * t_prev + b0 * x[k] + b1 * xl + c + (d0 * y[k] + d1 * yl if perf else 0.0)
        truth.append(t)
        ok = np.r_[np.zeros(fails[k]), np.ones(N - fails[k])]
        spec = {"ok": rng.permutation(ok),
                "feedback": t + (drift if n_train is not None and k >= n_train else 0.0)}
        if perf:
            spec["extra"] = {"performance": np.full(N, y[k])}
        out.append(spec)
        t_prev = t
    return make_log(out, user=user), np.array(truth), x, y


COEF = (0.6, -0.3, -0.1, 0.0, 0.0, 0.35)
COEF_PERF = (0.5, -0.2, -0.1, 0.15, 0.05, 0.25)


def test_online_recovers_coefficients_and_rolls_its_own_forecasts(make_log, make_split):
    rng = np.random.default_rng(1)
    log, truth, x, _ = _lag_log(make_log, rng, COEF, 14, 0.5, "u", drift=0.05, n_train=10)
    split = make_split(log, 10, initial_f=0.5)
    model = ARMAV("online", ridge=0.0).fit([split])
    got = model.coefficients("u")
    for name, want in zip(("a", "b0", "b1", "c"), (0.6, -0.3, -0.1, 0.35)):
        assert got[name] == pytest.approx(want, abs=1e-9), name
    # test forecasts follow the noiseless trajectory, not the drifted test reports
    np.testing.assert_allclose(model.predict(split).point, truth[10:], atol=1e-9)
    # the default small ridge pulls a little towards persistence (a = 1)
    got = ARMAV("online").fit([split]).coefficients("u")
    assert 0.6 < got["a"] < 0.7 and got["b0"] == pytest.approx(-0.3, abs=0.03)


def test_without_initial_report_the_first_session_is_only_a_lag(make_log, make_split):
    rng = np.random.default_rng(2)
    log, truth, _, _ = _lag_log(make_log, rng, COEF, 9, 0.5, "u")
    split = make_split(log, 6)
    model = ARMAV("online", ridge=0.0).fit([split])
    np.testing.assert_allclose(list(model.coefficients("u").values()), [0.6, -0.3, -0.1, 0.35],
                               atol=1e-9)
    np.testing.assert_allclose(model.predict(split).point, truth[6:], atol=1e-9)


def test_perf_and_aggr(make_log, make_split):
    rng = np.random.default_rng(3)
    splits, truths = [], []
    for j in range(3):
        log, truth, _, _ = _lag_log(make_log, rng, COEF_PERF, 12, 0.4 + 0.1 * j, f"u{j}",
                                    perf=True)
        splits.append(make_split(log, 9, initial_f=0.4 + 0.1 * j))
        truths.append(truth)
    names = ("a", "b0", "b1", "d0", "d1", "c")
    for variant in ("perf", "aggr"):
        model = ARMAV(variant, ridge=0.0).fit(splits)
        assert model.terms_ == names
        for s, truth in zip(splits, truths):
            np.testing.assert_allclose([model.coefficients(s.user)[n] for n in names],
                                       COEF_PERF, atol=1e-9)
            np.testing.assert_allclose(model.predict(s).point, truth[9:], atol=1e-9)
    # without the column: perf is not applicable, aggr falls back to failures only
    bare = [type(s)(s.user, s.train.drop(columns="performance"),
                    s.test.drop(columns="performance"), s.initial_f) for s in splits]
    with pytest.raises(NotApplicable, match="performance"):
        ARMAV("perf").fit(bare)
    assert ARMAV("aggr").fit(bare).terms_ == ("a", "b0", "b1", "c")
    # a test part without the column cannot be forecast by a model that read it in training
    model = ARMAV("perf").fit(splits)
    half = type(splits[0])(splits[0].user, splits[0].train,
                           splits[0].test.drop(columns="performance"), 0.4)
    with pytest.raises(NotApplicable):
        model.predict(half)


def test_aggr_pools_users(make_log, make_split):
    # two users, too short to be fitted alone, together determine the pooled model
    rng = np.random.default_rng(4)
    splits, truths = [], []
    for j in range(2):
        log, truth, _, _ = _lag_log(make_log, rng, COEF, 6, 0.5, f"u{j}")
        splits.append(make_split(log, 4, initial_f=0.5))
        truths.append(truth)
    online = ARMAV("online", ridge=0.0).fit(splits)
    assert set(online.fallback_) == set()  # 4 steps, 4 coefficients: fitted (exactly)
    aggr = ARMAV("aggr", ridge=0.0).fit(splits)
    np.testing.assert_allclose(list(aggr.coefficients("u0").values()), [0.6, -0.3, -0.1, 0.35],
                               atol=1e-9)
    for s, truth in zip(splits, truths):
        np.testing.assert_allclose(aggr.predict(s).point, truth[4:], atol=1e-9)


def test_clipping_and_fallbacks(make_log, make_split):
    # T_k = 0.5 T_{k-1} + 0.5 - 0.8 x_k, fitted exactly on six training sessions
    xs, t, reports = [0.0, 0.5, 0.25, 0.75, 0.1, 0.6], 0.5, []
    for x in xs:
        t = 0.5 * t + 0.5 - 0.8 * x
        reports.append(t)
    sessions = [{"ok": np.r_[np.zeros(round(x * N)), np.ones(N - round(x * N))], "feedback": f}
                for x, f in zip(xs + [1.0, 0.0], reports + [0.5, 0.5])]
    split = make_split(make_log(sessions), 6, initial_f=0.5)
    model = ARMAV("online", ridge=0.0).fit([split])
    np.testing.assert_allclose(list(model.coefficients("u").values()), [0.5, -0.8, 0.0, 0.5],
                               atol=1e-9)
    # 0.5 * 0.272 + 0.5 - 0.8 < 0 is clipped to 0, and 0 (not -0.164) is fed back
    assert 0.5 * reports[-1] + 0.5 - 0.8 < 0
    np.testing.assert_allclose(model.predict(split).point, [0.0, 0.5], atol=1e-9)
    # one training session: no step, persistence
    short = make_split(make_log(sessions), 1, initial_f=None)
    model = ARMAV("online").fit([short])
    assert model.fallback_ == ("u",)
    np.testing.assert_allclose(model.predict(short).point, [reports[0]] * 7)
    # no report at all before the tests: the mean training report of all users (0.5 if none)
    silent = make_split(make_log([{"ok": np.ones(N)}] + sessions[1:]), 1)
    model = ARMAV("aggr").fit([silent])
    assert model.fallback_ == ("u",)
    np.testing.assert_allclose(model.predict(silent).point, [0.5] * 7)
    with pytest.raises(ValueError, match="not fitted"):
        model.predict(make_split(make_log(sessions, user="v"), 2))


def test_bad_arguments():
    with pytest.raises(ValueError, match="variant"):
        ARMAV("offline")
    with pytest.raises(ValueError, match="ridge"):
        ARMAV(ridge=-1)


def test_cohorts_and_vr(check_forecasts, cohort_splits, reputation_splits, vr_splits):
    for variant in ("online", "aggr"):
        check_forecasts(ARMAV(variant), cohort_splits)
        check_forecasts(ARMAV(variant), reputation_splits)
        check_forecasts(ARMAV(variant), vr_splits)
    with pytest.raises(NotApplicable):
        ARMAV("perf").fit(vr_splits)
