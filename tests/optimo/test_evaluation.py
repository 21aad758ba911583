"""optimo.evaluate against hand-computed cases.

The cases freeze trust: no drift and sigma_t = 1e-4, far below the width of a histogram bin, so
every step keeps trust in its bin and the model is a static latent t. Its posterior is then
Bayes' rule over t alone -- the flat prior times the CPDs of eqs 5.2-5.4 of every observation
the prediction may use -- computed here by quadrature on a fine grid, straight from the
equations.
"""

import math

import numpy as np
import pytest
from scipy import special, stats

import optimo

SIGMA_F = 0.05
FROZEN = optimo.Params(w_tb=0.0, w_tp=0.0, w_td=0.0, w_ib=5.0, w_it=-10.0, w_id=0.0, w_ie=3.0,
                       o_c=0.05, k_c=100.0, b_c=0.02, sigma_t=1e-4, sigma_f=SIGMA_F)
LEVEL = 0.805          # training reports sit on the centre of a feedback bin
GRID = np.linspace(0.0, 1.0, 40001)
CENTRES = (np.arange(100) + 0.5) / 100


def _pinned(n_reports=16):
    """Training evidence: n reports of LEVEL, nothing else."""
    return optimo.Evidence.from_arrays(np.ones(n_reports), f=np.full(n_reports, LEVEL))


def _test_evidence():
    i = np.array([0, 0, 1, 0, 1, 0, 0, 0])
    e = np.array([0, 0, 0, 1, 1, 0, 0, 0])
    c = np.array([0, np.nan, 0, 1, np.nan, -1, 0, np.nan])
    f = np.array([np.nan, 0.7, np.nan, np.nan, 0.9, np.nan, np.nan, 0.805])
    return optimo.Evidence.from_arrays(np.ones(8), i=i, e=e, c=c, f=f)


def _feedback(f, t):
    """Eq 5.4: the truncated-normal density of a report f at trust t."""
    return stats.truncnorm.pdf(f, -t / SIGMA_F, (1 - t) / SIGMA_F, loc=t, scale=SIGMA_F)


def _intervene(t, e):
    """Eq 5.2 at an unchanged trust: P(i = 1 | t, e)."""
    return special.expit(FROZEN.w_ib + FROZEN.w_it * t + FROZEN.w_ie * e)


def _critique_probs():
    """Eq 5.3 at a trust change of 0: P(c = -1), P(c = 0), P(c = +1)."""
    b, k, o = FROZEN.b_c, FROZEN.k_c, FROZEN.o_c
    side = b + (1 - 3 * b) * special.expit(-k * o)
    return np.array([side, 1 - 2 * side, side])


def _posterior(n_reports, ev, step, without):
    """Posterior of the static trust over GRID after training and test steps 0..step, every
    observation but those of ``without``."""
    w = np.prod([_feedback(LEVEL, GRID) for _ in range(n_reports)], axis=0)
    for k in range(step + 1):
        if "i" != without and not np.isnan(ev.i[k]):
            p1 = _intervene(GRID, ev.e[k])
            w = w * (p1 if ev.i[k] == 1 else 1 - p1)
        if "c" != without and not np.isnan(ev.c[k]):
            w = w * _critique_probs()[int(ev.c[k]) + 1]
        if "f" != without and not np.isnan(ev.f[k]):
            w = w * _feedback(ev.f[k], GRID)
    return w / np.trapezoid(w, GRID)


def test_intervention_scores_follow_from_the_trained_belief():
    ev = _test_evidence()
    got = optimo.evaluate(optimo.OPTIMo(FROZEN), _pinned(), ev)
    p1 = np.array([np.trapezoid(_intervene(GRID, ev.e[k]) * _posterior(16, ev, k, "i"), GRID)
                   for k in range(len(ev))])
    np.testing.assert_allclose(got.pred_i.probs, p1, atol=1e-4)
    assert got.acc_i == pytest.approx(np.mean((p1 > 0.5) == ev.i))
    p_obs = np.where(ev.i == 1, p1, 1 - p1)
    assert got.logloss_i == pytest.approx(-np.mean(np.log(p_obs)), rel=1e-3)
    assert got.n_i == 8 and not got.impossible


def test_critique_scores_follow_from_eq_5_3():
    ev = _test_evidence()
    got = optimo.evaluate(optimo.OPTIMo(FROZEN), _pinned(), ev)
    probs = _critique_probs()
    seen = ~np.isnan(ev.c)
    np.testing.assert_allclose(got.pred_c.probs[seen], np.tile(probs, (seen.sum(), 1)), atol=1e-9)
    assert got.acc_c == pytest.approx(np.mean(ev.c[seen] == 0))
    p_obs = probs[(ev.c[seen] + 1).astype(int)]
    assert got.logloss_c == pytest.approx(-np.mean(np.log(p_obs)), rel=1e-9)


def test_feedback_scores_follow_from_eq_5_4():
    ev = _test_evidence()
    got = optimo.evaluate(optimo.OPTIMo(FROZEN), _pinned(), ev)
    seen = np.flatnonzero(~np.isnan(ev.f))
    f = ev.f[seen]
    mle, mean, crps = [], [], []
    for k, report in zip(seen, f):
        post = _posterior(16, ev, k, "f")
        q = np.array([np.trapezoid(_feedback(o, GRID) * post, GRID) for o in CENTRES])
        q /= q.sum()
        mle.append(CENTRES[np.argmax(q)])
        mean.append(q @ CENTRES)
        # CRPS as the integral of (F(x) - 1{x >= f})^2 over [0, 1], F a step function
        x = np.linspace(0.0, 1.0, 200001)
        cdf = np.concatenate([[0.0], np.cumsum(q)])[np.searchsorted(CENTRES, x, side="right")]
        crps.append(np.trapezoid((cdf - (x >= report)) ** 2, x))
    assert got.rmse_f == pytest.approx(math.sqrt(np.mean((np.array(mle) - f) ** 2)), abs=1e-12)
    assert got.rmse_f_mean == pytest.approx(math.sqrt(np.mean((np.array(mean) - f) ** 2)),
                                            abs=1e-4)
    assert got.crps_f == pytest.approx(np.mean(crps), abs=1e-4)
    assert got.n_f == 3
    # every report gets the same MLE, so the correlation is undefined
    assert len(set(mle)) == 1 and got.rho is None


def test_a_uniform_test_prior_would_be_caught():
    # the same test sessions predicted from a flat belief give other probabilities: the
    # evaluation must use the trained belief
    model = optimo.OPTIMo(FROZEN)
    ev = _test_evidence()
    flat = model.predict(ev, "i")
    got = optimo.evaluate(model, _pinned(), ev)
    assert np.max(np.abs(flat.probs - got.pred_i.probs)) > 0.2


def test_impossible_evidence_is_counted_not_fatal():
    # o_c = 0 and b_c = 0 give an unchanged-trust critique probability exactly 0 (eq 5.3)
    hard = FROZEN.replace(o_c=0.0, b_c=0.0, sigma_t=0.001)
    ev = _test_evidence()
    got = optimo.evaluate(optimo.OPTIMo(hard), _pinned(), ev)
    zeros = [k for k in range(len(ev)) if ev.c[k] == 0]
    assert got.impossible["c"] == zeros
    assert got.logloss_c == math.inf
    # the intervention and feedback predictions dropped those steps' critiques and went on
    assert set(got.impossible["i"]) == set(zeros) and set(got.impossible["f"]) == set(zeros)
    assert np.isfinite(got.logloss_i) and np.isfinite(got.crps_f)
    assert got.as_dict()["impossible"] == 3 * len(zeros)
    assert "impossible" in repr(got)


def test_short_repr_and_positive_zero():
    ev = optimo.Evidence.from_arrays(np.ones(4), i=np.zeros(4))
    model = optimo.OPTIMo(FROZEN.replace(w_ib=-800.0))      # P(i = 1) underflows to 0
    got = optimo.evaluate(model, ev, ev)
    assert got.logloss_i == 0.0 and math.copysign(1.0, got.logloss_i) == 1.0
    text = repr(got)
    assert len(text) < 200 and "acc_i=1.000" in text


def test_cohort_evaluation_table():
    train = {"a": _pinned(), "b": _pinned(8)}
    test = {"a": _test_evidence(), "b": _test_evidence()}
    frozen = optimo.OPTIMo(FROZEN)
    drifting = optimo.OPTIMo(FROZEN.replace(w_tb=0.01))
    table = optimo.evaluate_cohort({"frozen": frozen, "own": {"a": frozen, "b": drifting}},
                                   train, test)
    frame = table.to_frame()
    assert list(frame["model"]) == ["frozen", "frozen", "own", "own"]
    assert list(frame["user"]) == ["a", "b", "a", "b"]
    assert frame.loc[0, "acc_i"] == optimo.evaluate(frozen, train["a"], test["a"]).acc_i
    assert frame.loc[3, "rmse_f"] == optimo.evaluate(drifting, train["b"], test["b"]).rmse_f
    means = table.mean()
    assert means.loc["frozen", "acc_i"] == pytest.approx(frame["acc_i"][:2].mean())
