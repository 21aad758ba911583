"""The dense many-sequence likelihood against the exact histogram backend, brute-force path
enumeration and central finite differences, in all twelve coordinates (Θ, sigma_t, sigma_f)."""

import itertools
import warnings

import numpy as np
import pytest
from scipy import special, stats

import optimo
from optimo import em
from optimo.cpds import build_network
from optimo.dense import NAMES, DenseLikelihood, _Pass

from optimo_cases import EXTREME, MODERATE, contradictory_evidence, random_evidence


def _dense(seqs, bins, prior=None) -> DenseLikelihood:
    """The engine's numpy path, the reference that the compiled loops are checked against."""
    return DenseLikelihood(seqs, bins, prior, compiled=False)


def _row(params: optimo.Params) -> np.ndarray:
    return np.array([getattr(params, n) for n in NAMES])


def _params(row: np.ndarray) -> optimo.Params:
    return optimo.Params(**dict(zip(NAMES, row.tolist())))


def _exact(seqs, row, bins, prior=None) -> float:
    """Sum over sequences of the histogram backend's log-likelihood (the reference)."""
    params, backend = _params(row), optimo.HistogramBackend(bins, compiled=False)
    p_prev0 = None if prior is None else prior.p
    return sum(backend.filter(build_network(params, s, p_prev0), prior).loglik for s in seqs)


def _brute_force(seqs, row, bins) -> float:
    """log P(evidence) as a sum over every path of bin centres t_0..t_K (uniform prior over
    t_0, p_0 = p_1), with each step's factors written from eqs 5.1-5.4 with scipy.stats."""
    prm = _params(row)
    centres = (np.arange(bins) + 0.5) / bins
    edges = np.arange(bins + 1) / bins
    t, dt = centres[None, :], centres[None, :] - centres[:, None]     # destination, change
    total = 0.0
    for ev in seqs:
        prev = np.concatenate([[ev.p[0]], ev.p[:-1]])
        factors = []
        for k in range(len(ev)):
            mu = (centres + prm.w_tb + prm.w_tp * ev.p[k] + prm.w_td * (ev.p[k] - prev[k]))
            dist = stats.truncnorm(-mu[:, None] / prm.sigma_t, (1 - mu[:, None]) / prm.sigma_t,
                                   loc=mu[:, None], scale=prm.sigma_t)
            value = dist.cdf(edges[None, 1:]) - dist.cdf(edges[None, :-1])        # (j, b)
            if not np.isnan(ev.i[k]):
                s = special.expit(prm.w_ib + prm.w_it * t + prm.w_id * dt + prm.w_ie * ev.e[k])
                value = value * (s if ev.i[k] == 1 else 1 - s)
            if not np.isnan(ev.c[k]):
                up = prm.b_c + (1 - 3 * prm.b_c) * special.expit(prm.k_c * (dt - prm.o_c))
                dn = prm.b_c + (1 - 3 * prm.b_c) * special.expit(prm.k_c * (-dt - prm.o_c))
                value = value * {1.0: up, -1.0: dn, 0.0: 1 - up - dn}[float(ev.c[k])]
            if not np.isnan(ev.f[k]):
                value = value * stats.truncnorm.pdf(ev.f[k], -t / prm.sigma_f,
                                                    (1 - t) / prm.sigma_f, loc=t,
                                                    scale=prm.sigma_f)
            factors.append(value)
        like = sum(np.prod([factors[k][path[k], path[k + 1]] for k in range(len(ev))]) / bins
                   for path in itertools.product(range(bins), repeat=len(ev) + 1))
        total += np.log(like)
    return total


def _mixed(rng, n=10, lengths=(1, 7)):
    """Sequences of lengths 1..7 with missing interventions, critiques and feedback."""
    return [random_evidence(rng, int(rng.integers(lengths[0], lengths[1] + 1)), pc=0.5, pf=0.5,
                            pi_missing=0.2) for _ in range(n)]


#: Parameter rows: moderate weights, Table 5-1 (w_id = -9887, k_c = 1277), a drift that pushes
#: the mean far past 1 (mass piles at the end), and a steep intervention curve; each at the
#: three transition noises of the task, with feedback noises from sharp to broad.
CASES = [MODERATE, optimo.table_5_1(), MODERATE.replace(w_tb=0.25, w_tp=0.15),
         MODERATE.replace(w_ib=-20.0, w_it=30.0, w_id=-3000.0)]
NOISES = [(0.005, 0.03), (0.005, 0.1), (0.05, 0.1), (0.05, 0.4), (0.3, 0.05), (0.3, 0.2)]


@pytest.mark.parametrize("bins", [17, 60])
def test_loglik_equals_the_histogram_backend(bins):
    rng = np.random.default_rng(4)
    seqs = _mixed(rng, 12)
    rows = np.stack([_row(p.replace(sigma_t=st, sigma_f=sf)) for p in CASES
                     for st, sf in NOISES])
    ll, grad, ok = _dense(seqs, bins)(rows)
    # One row may be refused: a drift that pins trust at 1 against feedback of noise 0.03
    # (log-likelihood -2890), where the states the feedback favours are below the 1e-150 the
    # engine keeps of a belief. Every other row is certified.
    pinned = 2 * len(NOISES) + NOISES.index((0.005, 0.03))
    assert np.delete(ok, pinned).all()
    assert np.isfinite(grad).all()
    for n, row in enumerate(rows):
        if ok[n]:
            assert ll[n] == pytest.approx(_exact(seqs, row, bins), rel=1e-10), n


def test_loglik_equals_brute_force_enumeration():
    rng = np.random.default_rng(8)
    seqs = _mixed(rng, 4, lengths=(1, 3))
    rows = np.stack([_row(MODERATE.replace(sigma_t=0.3, sigma_f=0.2)),
                     _row(MODERATE.replace(w_tb=0.2, sigma_t=0.1, sigma_f=0.05, b_c=0.1))])
    ll, _, ok = _dense(seqs, 5)(rows)
    assert ok.all()
    for n, row in enumerate(rows):
        assert ll[n] == pytest.approx(_brute_force(seqs, row, 5), rel=1e-10)


def _steps(row):
    """Central-difference steps per coordinate: relative, with a floor at each weight's scale;
    b_c moves by 0.1% of itself when it is tiny (Table 5-1: 1.06e-7)."""
    floor = np.array([1e-2, 1e-2, 1e-2, 1.0, 1.0, 1.0, 1.0, 1e-3, 1.0, 1e-3, 0.0, 0.0])
    h = 1e-4 * np.maximum(np.abs(row), floor)
    b_c = NAMES.index("b_c")
    if row[b_c] < 1e-3:
        h[b_c] = 1e-3 * row[b_c]
    return h


def _assert_central_differences(grad, row, loglik):
    """Each coordinate of ``grad`` equals the central difference of ``loglik`` there."""
    h = _steps(row)
    for n in range(len(NAMES)):
        up, down = row.copy(), row.copy()
        up[n] += h[n]
        down[n] -= h[n]
        fd = (loglik(up) - loglik(down)) / (2 * h[n])
        assert grad[n] == pytest.approx(fd, rel=1e-5, abs=1e-6), NAMES[n]


@pytest.mark.parametrize("case", range(4))
def test_gradient_matches_central_differences_of_the_exact_loglik(case):
    params, (sigma_t, sigma_f) = [
        (MODERATE, (0.05, 0.1)),
        (MODERATE.replace(b_c=0.02), (0.005, 0.2)),
        (optimo.table_5_1(), (0.05, 0.05)),
        (MODERATE.replace(w_tb=0.25, w_tp=0.15, k_c=50.0), (0.3, 0.3)),
    ][case]
    row = _row(params.replace(sigma_t=sigma_t, sigma_f=sigma_f))
    seqs = _mixed(np.random.default_rng(20 + case), 6)
    bins = 40
    _, grad, ok = _dense(seqs, bins)(row[None])
    assert ok.all()
    _assert_central_differences(grad[0], row, lambda r: _exact(seqs, r, bins))


def test_gradient_matches_differences_of_brute_force_enumeration():
    seqs = _mixed(np.random.default_rng(9), 3, lengths=(2, 3))
    row = _row(MODERATE.replace(b_c=0.05, sigma_t=0.2, sigma_f=0.15))
    _, grad, ok = _dense(seqs, 4)(row[None])
    assert ok.all()
    _assert_central_differences(grad[0], row, lambda r: _brute_force(seqs, r, 4))


def test_rows_evaluated_together_equal_rows_evaluated_alone():
    rng = np.random.default_rng(6)
    seqs = _mixed(rng, 9)
    starts = [em.random_params(rng) for _ in range(5)]
    rows = np.stack([_row(p.replace(sigma_t=st, sigma_f=sf))
                     for p, (st, sf) in zip(starts + CASES[:2], NOISES + NOISES)])
    lik = _dense(seqs, 30)
    ll, grad, ok = lik(rows)
    assert ok.all()
    for n, row in enumerate(rows):
        one = lik(row[None])
        assert one[0][0] == pytest.approx(ll[n], rel=1e-13)
        np.testing.assert_allclose(one[1][0], grad[n], rtol=1e-11, atol=1e-11)


def test_a_prior_with_a_performance_is_the_start_of_every_sequence():
    rng = np.random.default_rng(12)
    seqs = _mixed(rng, 8)
    x = np.linspace(0.005, 0.995, 100)
    # a sharp prior: most of its bins are below 1e-100, which the engine drops and certifies
    prior = optimo.Belief(x, np.exp(-0.5 * ((x - 0.7) / 0.01) ** 2), "particles", p=0.3)
    rows = np.stack([_row(MODERATE.replace(sigma_t=0.05)), _row(CASES[2].replace(sigma_t=0.3))])
    for bins in (50, 100):
        ll, grad, ok = _dense(seqs, bins, prior)(rows)
        assert ok.all()
        for n, row in enumerate(rows):
            assert ll[n] == pytest.approx(_exact(seqs, row, bins, prior), rel=1e-10)
    # the prior's p enters the first step's shift: without it the likelihood differs
    no_p = optimo.Belief(x, prior.weights, "particles")
    assert not _dense(seqs, 50, no_p)(rows)[0][0] == pytest.approx(ll[0], rel=1e-6)
    # and its gradient in w_td (the only weight of p_k - p_{k-1}) matches differences
    row, h = rows[0].copy(), 1e-5
    up, down = row.copy(), row.copy()
    up[2] += h
    down[2] -= h
    fd = (_exact(seqs, up, 100, prior) - _exact(seqs, down, 100, prior)) / (2 * h)
    assert grad[0, 2] == pytest.approx(fd, rel=1e-5)


def test_extreme_weights_and_contradictory_evidence_are_exact_or_refused():
    """Table 5-1 and harsher weights on evidence that contradicts itself: every row the engine
    certifies equals the exact backend; the others are refused, not wrong. (Measured: with
    the sharpest feedback noise, 0.01, the flushed beliefs moved these rows' log-likelihoods
    by 0.02 to 390 nats, and the certificate refused each of them.)"""
    seqs = [contradictory_evidence(k, 2) for k in (1, 3, 6)]
    noises = ((0.005, 0.01), (0.05, 0.1), (0.3, 0.02))
    rows = np.stack([_row(p.replace(sigma_t=st, sigma_f=sf)) for p in EXTREME
                     for st, sf in noises])
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # refused rows raise no numpy warnings
        ll, grad, ok = _dense(seqs, 40)(rows)
        compiled = DenseLikelihood(seqs, 40)(rows)
    np.testing.assert_array_equal(compiled[2], ok)
    assert ok[[1, 4, 5]].all()
    for n, row in enumerate(rows):
        if ok[n]:
            assert ll[n] == pytest.approx(_exact(seqs, row, 40), rel=1e-10), n
        else:
            assert ll[n] == -np.inf and not grad[n].any()
    assert np.isfinite(grad).all()


def test_steps_redone_in_log_space_keep_likelihood_and_gradient_exact():
    """An intervention probability of about e^-300 at every trust value puts each step with
    an intervention below the scaled range; those steps are redone in log space."""
    seqs = _mixed(np.random.default_rng(31), 4, lengths=(2, 5))
    row = _row(MODERATE.replace(w_ib=-300.0, sigma_t=0.05, sigma_f=0.1))
    lik = _dense(seqs, 30)
    ll, grad, ok = lik(row[None])
    assert ok.all()
    run = _Pass(lik, lik.check(row[None]))
    run.run()
    assert sum(int(f.sum()) for f in run.logged) >= 4
    assert ll[0] == pytest.approx(_exact(seqs, row, 30), rel=1e-10)
    _assert_central_differences(grad[0], row, lambda r: _exact(seqs, r, 30))


def test_impossible_evidence_is_refused_not_nan():
    # with o_c = 0 and b_c = 0 an unchanged-trust critique (c = 0) has probability 0
    seqs = [optimo.Evidence.from_arrays([1.0, 0.5], c=[0.0, 1.0]), random_evidence(
        np.random.default_rng(0), 4)]
    rows = np.stack([_row(MODERATE.replace(o_c=0.0, b_c=0.0)), _row(MODERATE)])
    ll, grad, ok = _dense(seqs, 20)(rows)
    assert ok.tolist() == [False, True]
    assert ll[0] == -np.inf and not grad[0].any()
    with pytest.raises(optimo.ImpossibleEvidenceError):
        _exact(seqs, rows[0], 20)
    assert ll[1] == pytest.approx(_exact(seqs, rows[1], 20), rel=1e-10)


def test_bad_input_names_what_is_wrong():
    ev = random_evidence(np.random.default_rng(1), 3)
    lik = _dense([ev], 10)
    with pytest.raises(ValueError, match="shape"):
        lik(np.zeros((2, 10)))
    row = _row(MODERATE)
    with pytest.raises(ValueError, match="row 1: parameter sigma_t"):
        lik(np.stack([row, np.where(np.arange(12) == 10, 0.0, row)]))
    with pytest.raises(ValueError, match="row 0: parameter b_c"):
        lik(np.where(np.arange(12) == 9, 0.5, row)[None])
    with pytest.raises(ValueError, match="row 0: parameter w_tb"):
        lik(np.where(np.arange(12) == 0, np.nan, row)[None])
    with pytest.raises(ValueError, match="seqs\\[1\\] has no steps"):
        DenseLikelihood([ev, ev[0:0]], 10)
    with pytest.raises(ValueError, match="seqs\\[0\\] is a list"):
        DenseLikelihood([[1, 2]], 10)
    with pytest.raises(ValueError, match="bins"):
        _dense([ev], 1)
    with pytest.raises(ValueError, match="at least one"):
        DenseLikelihood([], 10)


def test_compiled_loops_equal_the_numpy_path():
    """Mixed lengths, a prior with p, Table 5-1, log-space steps and refused rows alike."""
    pytest.importorskip("numba")
    rng = np.random.default_rng(40)
    seqs = _mixed(rng, 10)
    x = np.linspace(0.005, 0.995, 100)
    prior = optimo.Belief(x, np.exp(-0.5 * ((x - 0.3) / 0.02) ** 2), "particles", p=0.6)
    rows = np.stack([_row(p.replace(sigma_t=st, sigma_f=sf)) for p in CASES + [
        MODERATE.replace(w_ib=-300.0)] for st, sf in NOISES[::2]])
    for bins, pri in ((23, None), (64, prior)):
        ref = _dense(seqs, bins, pri)(rows)
        got = DenseLikelihood(seqs, bins, pri, compiled=True)(rows)
        np.testing.assert_array_equal(got[2], ref[2])
        np.testing.assert_allclose(got[0], ref[0], rtol=1e-12)
        np.testing.assert_allclose(got[1], ref[1], rtol=1e-10, atol=1e-10)
