"""The exact histogram likelihood peaks at the parameters that generated the data.

Evidence is drawn by ``independent_sampler`` (eqs 5.1-5.4 written without optimo.cpds) from one
Θ for five users of 200 windows each. For each parameter θ_j the log-likelihood of the
histogram backend (300 bins, the thesis's setting) is evaluated along a one-dimensional slice
through the truth, the other parameters held at their true values. With those known, the
likelihood-ratio statistic 2 (max over the slice - value at the truth) is asymptotically
chi-square with one degree of freedom; evaluating it on a grid of the slice only lowers it. A
check fails when it exceeds the chi-square quantile at ALPHA = 1e-3, so each slice raises a
false alarm with probability at most about 1e-3 (10 slices: 1 %).

The grid is laid out in units of the slice's standard error, 1 / sqrt(curvature) from a second
difference at the truth: -3, -1.5, +1.5, +3. A CPD of optimo.cpds written wrongly makes the
likelihood peak elsewhere; where it moves the peak by more than about 3.5 standard errors the
check fails. Tried on purpose, these fail: the sign of w_td or of w_id flipped, p_{k-1} for p_k
in the w_tp term, the critique buttons swapped, the offset o_c added instead of subtracted, the
sigmoids of eq 5.3 scaled by 1 - 2 b_c instead of 1 - 3 b_c. Dropping the truncation normaliser
of eq 5.1 or 5.4 moves no slice's peak that far; test_batched.py catches both. At B = 300 the
statistics differ from those at 600 bins by at most 0.65 (measured on this design), far below
the 10.8 of the quantile.
"""

import numpy as np
import pytest
from scipy import stats

import optimo
from optimo.params import PERSONAL

import independent_sampler as ind

ALPHA = 1e-3
PARAMS = ind.BASE
STEPS = (-3.0, -1.5, 1.5, 3.0)


@pytest.fixture(scope="module")
def users():
    return [ind.sample_evidence(PARAMS, rng=40 + j)[0] for j in range(5)]


@pytest.fixture(scope="module")
def at_truth(users):
    return loglik(PARAMS, users)


def loglik(params: optimo.Params, users) -> float:
    model = optimo.OPTIMo(params)
    return sum(model.filter(ev).loglik for ev in users)


@pytest.mark.parametrize("name", PERSONAL)
def test_likelihood_slice_peaks_at_the_truth(name, users, at_truth):
    theta = PARAMS.vector()
    j = PERSONAL.index(name)

    def at(value):
        point = theta.copy()
        point[j] = value
        return loglik(PARAMS.with_vector(point), users)

    h = 1e-3 * abs(theta[j])
    curvature = -(at(theta[j] + h) - 2 * at_truth + at(theta[j] - h)) / h**2
    assert curvature > 0, f"{name}: the likelihood is not peaked at the truth"
    se = 1 / np.sqrt(curvature)
    lo, hi = optimo.BOUNDS[name]
    grid = [theta[j] + a * se for a in STEPS if lo <= theta[j] + a * se <= hi]
    assert len(grid) >= 3
    lr = 2 * (max(at(v) for v in grid) - at_truth)
    assert lr < stats.chi2.isf(ALPHA, 1), f"{name}: 2 log LR = {lr:.1f} (se {se:.3g})"
