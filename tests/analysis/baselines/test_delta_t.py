"""ΔT: events, post-event windows, eq 4.1's quantised changes and the stepwise fit by hand."""

import numpy as np
import pandas as pd
import pytest

from analysis.baselines._intervals import report_intervals
from analysis.baselines.base import NotApplicable
from analysis.baselines.delta_t import (
    ChangeModel,
    DeltaT,
    fit_changes,
    interval_metrics,
    post_event_mask,
    quantised_change,
    screen,
)

SESSION = 100  # frames (10 s at 10 frames/s)


def test_post_event_windows_by_hand(make_log, make_split):
    a = {"ok": [1, 1, 0, 0, 1, 1, 1, 1, 0, 0], "intervening": [0, 0, 0, 1, 1, 0, 0, 0, 0, 0],
         "feedback": 0.5}
    # starts failing: an event although the previous frame (end of a) failed too
    b = {"ok": [0, 0, 1, 1, 1, 1, 1, 1, 1, 1], "feedback": 0.6}
    # no failure; a task switch (external) at frame 5; nothing carried over from b
    c = {"ok": [1] * 10, "external": [0, 0, 0, 0, 0, 1, 1, 0, 0, 0],
         "intervening": [0] * 6 + [1] * 4, "feedback": 0.4}
    d = {"ok": [1] * 10, "intervening": [1] * 5 + [0] * 5, "feedback": 0.5}  # no event at all
    log = make_log([a, b, c, d])
    mask = post_event_mask(log, 0.25)  # frames t_e, t_e + 0.1, t_e + 0.2
    want = np.zeros(40, dtype=bool)
    want[[2, 3, 4, 8, 9, 10, 11, 12, 25, 26, 27]] = True
    np.testing.assert_array_equal(mask, want)
    X = interval_metrics(report_intervals(make_split(log, 4)), 0.25, accuracy=False)
    np.testing.assert_allclose(X["fail_post"], [4 / 5, 2 / 3, 0, 0])
    np.testing.assert_allclose(X["int_post"], [2 / 5, 0, 2 / 3, 0.5])  # d: no event: all
    np.testing.assert_allclose(X["fail_all"], [0.4, 0.2, 0, 0])
    np.testing.assert_allclose(X["int_all"], [0.2, 0, 0.4, 0.5])


def test_quantised_change():
    f_prev, f = np.array([0.2, 0.5, 0.9]), np.array([0.55, 0.5, 0.1])
    # Q = 4: round(2.2) - round(0.8) = 1; 2 - 2 = 0; round(0.4) - round(3.6) = -4
    np.testing.assert_allclose(quantised_change(f, f_prev, 4), [0.25, 0.0, -1.0])


def _change_log(make_log, rng, sessions, f0, user, accuracy=False, drift_after=None):
    """Sessions whose reports change by 0.1 - 0.2 fail_post(W=2) + 0.3 int_all
    (+ 0.2 acc_all - 0.1 with accuracy): all multiples of 1/500, so Q = 500 quantises
    nothing."""
    specs, truth, f = [], [], f0
    for k in range(sessions):
        L = int(rng.choice([0, 5, 10, 15, 25, 35, 50]))  # failing frames from frame 30
        R = 2 * int(rng.integers(0, 16))                 # intervening frames from frame 60
        ok = np.ones(SESSION)
        ok[30:30 + L] = 0
        interv = np.zeros(SESSION)
        interv[60:60 + R] = 1
        fail_post = 0.0 if L == 0 else min(L, 20) / 20  # W = 2 s: frames 30-49
        change = 0.1 - 0.2 * fail_post + 0.3 * R / SESSION
        spec = {"ok": ok, "intervening": interv}
        if accuracy:
            p, q = rng.integers(0, 51, 2) / 50
            spec["extra"] = {"accuracy": np.r_[np.full(50, p), np.full(50, q)]}
            change += 0.2 * (p + q) / 2 - 0.1
        f = f + change
        assert 0 <= f <= 1
        truth.append(f)
        spec["feedback"] = f + (0.1 if drift_after is not None and k >= drift_after else 0.0)
        specs.append(spec)
    return make_log(specs, user=user), np.array(truth)


def _check_model(model, extra=None, intercept=0.1):
    coef = dict(model.coef)
    assert model.intercept == pytest.approx(intercept, abs=1e-9)
    assert coef.pop("fail_post") == pytest.approx(-0.2, abs=1e-9)
    assert coef.pop("int_all") == pytest.approx(0.3, abs=1e-9)
    for name, value in (extra or {}).items():
        assert coef.pop(name) == pytest.approx(value, abs=1e-9)
    for name, value in coef.items():  # a term of no effect may be kept, with weight 0
        assert value == pytest.approx(0.0, abs=1e-9), name


def test_online_recovers_weights_window_and_level(make_log, make_split):
    rng = np.random.default_rng(4)
    log, truth = _change_log(make_log, rng, 14, 0.5, "u", drift_after=12)
    split = make_split(log, 12, initial_f=0.5)
    model = DeltaT("online", windows=(1.0, 2.0, 5.0), levels=(11, 500)).fit([split])
    assert (model.window_, model.level_) == (2.0, 500)
    assert model.cv_.set_index(["window", "level"]).loc[(2.0, 500), "rmse"] < 1e-9
    _check_model(model.models_["u"])
    # forecasts sum predicted changes from the last training report, not the test reports
    np.testing.assert_allclose(model.predict(split).point, truth[12:], atol=1e-9)


def test_aggr_pools_users_and_gt_reads_accuracy(make_log, make_split):
    rng = np.random.default_rng(6)
    splits, truths = [], []
    for j in range(3):
        log, truth = _change_log(make_log, rng, 8, 0.4, f"u{j}")
        splits.append(make_split(log, 6, initial_f=0.4))
        truths.append(truth)
    model = DeltaT("aggr", windows=(1.0, 2.0, 5.0), levels=(500,)).fit(splits)
    assert model.window_ == 2.0
    _check_model(model.models_["u1"])
    assert model.models_["u0"] is model.models_["u2"]
    for s, truth in zip(splits, truths):
        np.testing.assert_allclose(model.predict(s).point, truth[6:], atol=1e-9)
    # gt: accuracy enters
    log, truth = _change_log(make_log, rng, 16, 0.1, "g", accuracy=True)
    split = make_split(log, 14, initial_f=0.1)
    model = DeltaT("gt", windows=(2.0,), levels=(500,)).fit([split])
    _check_model(model.models_["g"], {"acc_all": 0.2}, intercept=0.0)
    np.testing.assert_allclose(model.predict(split).point, truth[14:], atol=1e-9)
    with pytest.raises(NotApplicable, match="accuracy"):
        DeltaT("gt").fit(splits)


def test_screening_and_fallbacks():
    X = pd.DataFrame({"fail_post": [0, 1, 1, 0, 1.0], "int_post": [0.0] * 5,
                      "fail_all": [0, 1, 1, 0, 1.0], "int_all": [0.2, 0.1, 0.5, 0.3, 0.0]})
    y = np.array([0.1, -0.2, -0.1, 0.05, -0.3])
    # constant int_post and the duplicate of fail_post go; at most n - 2 = 3 terms anyway
    assert screen(X, y) == ["fail_post", "int_all"]
    assert screen(X[:3], y[:3]) == ["fail_post"]  # three points: one predictor
    m = fit_changes(X[:2], y[:2])
    assert m.kind == "mean" and m.intercept == pytest.approx(-0.05) and not m.coef
    m = fit_changes(X[:0], y[:0])
    assert m.kind == "none" and m.predict(X).tolist() == [0.0] * 5


def test_forecast_is_a_clipped_running_sum(make_log, make_split):
    ok = [np.ones(10)] * 3 + [np.ones(10), np.ones(10), np.zeros(10)]
    split = make_split(make_log([{"ok": o, "feedback": 0.8} for o in ok]), 3)
    model = DeltaT("online", windows=(2.0,), levels=(31,)).fit([split])
    # a hand-set change model: +0.5 per interval, -1 per unit of failure rate
    model.models_["u"] = ChangeModel(0.5, {"fail_all": -1.0}, "stepwise")
    # 0.8 + 0.5 -> 1 (clipped), 1 + 0.5 -> 1, then 1 + 0.5 - 1 = 0.5 from the clipped state
    np.testing.assert_allclose(model.predict(split).point, [1.0, 1.0, 0.5])


def test_short_and_silent_users(make_log, make_split):
    rng = np.random.default_rng(8)
    log, truth = _change_log(make_log, rng, 5, 0.5, "u")
    one = make_split(log, 1)                    # no training interval: no change
    model = DeltaT("online").fit([one])
    assert model.models_["u"].kind == "none"
    np.testing.assert_allclose(model.predict(one).point, [truth[0]] * 4)
    assert model.cv_["n"].eq(0).all() and (model.window_, model.level_) == (2.0, 31)
    two = make_split(log, 3)                    # two intervals: their mean change
    model = DeltaT("online").fit([two])
    assert model.models_["u"].kind == "mean"
    step = np.mean(quantised_change(truth[1:3], truth[:2], model.level_))
    np.testing.assert_allclose(model.predict(two).point,
                               np.clip(truth[2] + step * np.arange(1, 3), 0, 1))
    with pytest.raises(ValueError, match="not fitted"):
        model.predict(one.__class__("v", one.train, one.test))
    with pytest.raises(ValueError, match="folds"):
        DeltaT(folds=1)
    with pytest.raises(ValueError, match="windows"):
        DeltaT(windows=(0.0,))
    with pytest.raises(ValueError, match="levels"):
        DeltaT(levels=(2.5,))


def test_cohorts_and_vr(check_forecasts, cohort_splits, reputation_splits, vr_splits):
    for variant in ("online", "aggr"):
        check_forecasts(DeltaT(variant), cohort_splits)
        check_forecasts(DeltaT(variant), reputation_splits)
        model = DeltaT(variant)
        check_forecasts(model, vr_splits[:25])
        # one-frame trials: every window gives the same predictors, so W costs nothing
        assert model.cv_.groupby("level")["rmse"].nunique().eq(1).all()
