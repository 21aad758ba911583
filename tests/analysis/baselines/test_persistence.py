"""Persistence: the last training report, with random-walk spreads learned from the training."""

import numpy as np
import pytest
from scipy import stats

from analysis.baselines.persistence import DEFAULT_SD, Persistence


def _sessions(reports):
    return [{"ok": np.ones(5), "feedback": f} for f in reports]


def test_forecast_and_spread_by_hand(make_log, make_split):
    a = make_split(make_log(_sessions([0.3, 0.5, 0.6, 0.9, 0.1]), user="a"), 3)
    b = make_split(make_log(_sessions([0.7, 0.2]), user="b"), 1, initial_f=0.4)
    model = Persistence().fit([a, b])
    # training changes: a 0.3->0.5->0.6, b 0.4 (initial) -> 0.7
    sd = np.sqrt((0.2 ** 2 + 0.1 ** 2 + 0.3 ** 2) / 3)
    assert model.step_sd_ == pytest.approx(sd)
    fc = model.predict(a)
    np.testing.assert_allclose(fc.point, [0.6, 0.6])
    edges = np.linspace(0, 1, 101)
    for h, row in enumerate(fc.probs, start=1):
        s = sd * np.sqrt(h)
        ref = np.diff(stats.truncnorm.cdf(edges, (0 - 0.6) / s, (1 - 0.6) / s, loc=0.6, scale=s))
        np.testing.assert_allclose(row, ref, atol=1e-10)
    np.testing.assert_allclose(model.predict(b).point, [0.7])


def test_users_without_reports(make_log, make_split):
    silent = make_split(make_log([{"ok": np.ones(5)}, {"ok": np.ones(5), "feedback": 0.8}],
                                 user="s"), 1)
    talk = make_split(make_log(_sessions([0.2, 0.4, 0.9]), user="t"), 2)
    model = Persistence().fit([silent, talk])
    # the silent user starts at the mean of all training reports
    np.testing.assert_allclose(model.predict(silent).point, [0.3])
    # nothing reported anywhere: 0.5 and the default spread
    model = Persistence().fit([silent])
    assert model.step_sd_ == DEFAULT_SD
    fc = model.predict(silent)
    np.testing.assert_allclose(fc.point, [0.5])
    # the initial report alone is a start
    only_initial = make_split(make_log(_sessions([0.9]), user="i"), 0, initial_f=0.25)
    np.testing.assert_allclose(Persistence().fit([only_initial]).predict(only_initial).point,
                               [0.25])


def test_no_targets(make_log, make_split):
    s = make_split(make_log(_sessions([0.3, 0.5]) + [{"ok": np.ones(5)}]), 2)
    fc = Persistence().fit([s]).predict(s)
    assert fc.point.shape == (0,) and fc.probs.shape == (0, 100)


def test_bad_input():
    with pytest.raises(ValueError, match="at least one"):
        Persistence().fit([])
    with pytest.raises(RuntimeError, match="before fit"):
        Persistence().predict(None)


def test_cohorts_and_vr(check_forecasts, cohort_splits, reputation_splits, vr_splits, rmse_of):
    check_forecasts(Persistence(), cohort_splits)
    check_forecasts(Persistence(), reputation_splits)
    model = Persistence()
    check_forecasts(model, vr_splits)
    # the number the comparison is measured against on the VR data
    assert rmse_of(model, vr_splits) == pytest.approx(0.0925, abs=0.002)
