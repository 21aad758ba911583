"""Lockstep searches give exactly what the same searches give one after another."""

import numpy as np
import pytest
from scipy import optimize

from optimo.lockstep import lockstep


def _rosenbrock(x):
    return optimize.rosen(x), optimize.rosen_der(x)


def _search(x0):
    def run(request):
        return optimize.minimize(request, x0, jac=True, method="L-BFGS-B").x
    return run


def test_batched_rounds_reproduce_sequential_minimisation():
    starts = [np.array([-1.2, 1.0]), np.array([2.0, 2.0, 2.0]), np.array([0.5, -0.5])]
    rounds = []

    def evaluate(indices, points):
        rounds.append(list(indices))
        return [_rosenbrock(x) for x in points]

    got = lockstep([_search(x0) for x0 in starts], evaluate)
    for x0, x in zip(starts, got):
        ref = optimize.minimize(_rosenbrock, x0, jac=True, method="L-BFGS-B").x
        np.testing.assert_array_equal(x, ref)
    # every round holds one point of each search still running, in order
    assert rounds[0] == [0, 1, 2]
    assert all(r == sorted(r) and len(set(r)) == len(r) for r in rounds)
    assert sum(len(r) for r in rounds) == sum(
        optimize.minimize(_rosenbrock, x0, jac=True, method="L-BFGS-B").nfev for x0 in starts)


def test_same_inputs_give_the_same_rounds():
    def run_once():
        rounds = []

        def evaluate(indices, points):
            rounds.append((tuple(indices), tuple(np.round(np.concatenate(points), 12))))
            return [_rosenbrock(x) for x in points]

        lockstep([_search(np.array([v, 1.0])) for v in (-1.0, 0.3, 1.7)], evaluate)
        return rounds

    assert run_once() == run_once()


def test_a_failing_search_is_reraised_after_the_others_finish():
    finished = []

    def good(request):
        out = optimize.minimize(request, np.array([1.5, 1.5]), jac=True, method="L-BFGS-B").x
        finished.append(True)
        return out

    def bad(request):
        request(np.zeros(2))
        raise RuntimeError("search failed")

    with pytest.raises(RuntimeError, match="search failed"):
        lockstep([good, bad], lambda idx, pts: [_rosenbrock(x) for x in pts])
    assert finished == [True]


def test_a_failing_evaluation_ends_every_search_and_is_reraised():
    calls = []

    def evaluate(indices, points):
        calls.append(len(points))
        if len(calls) == 3:
            raise ZeroDivisionError("evaluation failed")
        return [_rosenbrock(x) for x in points]

    with pytest.raises(ZeroDivisionError, match="evaluation failed"):
        lockstep([_search(np.array([-1.0, 2.0])), _search(np.array([3.0, 0.0]))], evaluate)
    assert len(calls) == 3


def test_wrong_number_of_replies_is_an_error():
    with pytest.raises(ValueError, match="replies"):
        lockstep([_search(np.ones(2)), _search(np.zeros(2))], lambda idx, pts: [])


def test_searches_that_never_ask_return_at_once():
    assert lockstep([lambda request: 1, lambda request: 2], lambda i, p: []) == [1, 2]


def test_an_interrupt_during_a_round_unwinds_the_searches():
    # e.g. Ctrl-C: it is re-raised, and no search thread is left blocked behind
    import threading

    calls = []

    def evaluate(indices, points):
        calls.append(len(points))
        if len(calls) == 2:
            raise KeyboardInterrupt
        return [_rosenbrock(x) for x in points]

    before = threading.active_count()
    with pytest.raises(KeyboardInterrupt):
        lockstep([_search(np.array([-1.0, 2.0])), _search(np.array([3.0, 0.0]))], evaluate)
    assert threading.active_count() == before
