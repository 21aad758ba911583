"""AUTC: the running sum of critiques, from the start of the log, at each test report."""

import numpy as np
import pytest

from analysis.baselines.autc import AUTC


def test_hand_written_sequence(make_log, make_split):
    sessions = [
        {"ok": np.ones(10), "critique": {3: 1, 5: -1, 8: 1}, "feedback": 0.5},
        {"ok": np.ones(10), "critique": {2: 1, 4: 0}, "feedback": 0.6},
        {"ok": np.ones(10), "critique": {1: -1, 6: -1}, "feedback": 0.4},
        # a critique on the report's own frame counts; the one after the last report does not
        {"ok": np.ones(10), "critique": {9: 1}, "feedback": 0.5},
        {"ok": np.ones(10), "critique": {0: 1, 2: 1}},
    ]
    split = make_split(make_log(sessions), 2)
    fc = AUTC().fit([split]).predict(split)
    assert not fc.scaled and fc.probs is None
    # training sum 1 - 1 + 1 + 1 + 0 = 2, then -2 -> 0, then +1 -> 1
    np.testing.assert_array_equal(fc.point, [0.0, 1.0])


def test_no_critiques_is_constant_zero(make_log, make_split):
    split = make_split(make_log([{"ok": np.ones(4), "feedback": 0.5}] * 4), 2)
    fc = AUTC().fit([split]).predict(split)
    np.testing.assert_array_equal(fc.point, [0.0, 0.0])
    # a log without the critique column at all
    bare = type(split)(user="u", train=split.train.drop(columns="critique"),
                       test=split.test.drop(columns="critique"))
    np.testing.assert_array_equal(AUTC().fit([bare]).predict(bare).point, [0.0, 0.0])


def test_bad_input():
    with pytest.raises(ValueError):
        AUTC().fit([])


def test_cohorts_and_vr(check_forecasts, cohort_splits, reputation_splits, vr_splits):
    fcs = check_forecasts(AUTC(), cohort_splits)
    # the sampled supervisors critique: the sums move
    assert any(np.ptp(fc.point) > 0 for fc in fcs)
    check_forecasts(AUTC(), reputation_splits)
    assert all(np.all(fc.point == 0) for fc in check_forecasts(AUTC(), vr_splits))
