"""The independent sampler of the tests: its structure, its API, and its CPDs' normalisation.

Whether its draws follow eqs 5.1-5.4 is checked against datasets.sample_user in
tests/datasets/test_samplers_agree.py; here only what can be checked exactly.
"""

import ast
import pathlib

import numpy as np
import pytest
from scipy import integrate, stats

import optimo

import independent_sampler as ind


def test_imports_nothing_of_the_code_it_checks():
    """Only numpy, scipy and optimo's containers: never optimo.cpds, optimo.histogram,
    optimo.numerics or datasets.synthetic."""
    tree = ast.parse(pathlib.Path(ind.__file__).read_text())
    modules, used = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            modules.add(node.module)
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
              and node.value.id == "optimo"):
            used.add(node.attr)
    assert modules == {"__future__", "math", "numpy", "scipy", "scipy.stats", "optimo"}
    assert used <= {"Params", "Evidence", "Belief", "BOUNDS"}


def test_evidence_layout():
    params = ind.BASE
    ev, trust = ind.sample_evidence(params, sessions=4, windows_per_session=6, rng=3)
    assert len(ev) == 24 and trust.shape == (25,)
    assert ev.session.tolist() == [s for s in range(4) for _ in range(6)]
    np.testing.assert_array_equal(ev.start, np.tile(np.arange(6) * 3.0, 4))
    assert np.all((trust >= 0) & (trust <= 1))
    assert not np.isnan(ev.i).any()
    np.testing.assert_array_equal(~np.isnan(ev.f), np.isin(np.arange(24), [5, 11, 17, 23]))
    assert set(np.unique(ev.c[~np.isnan(ev.c)])) <= {-1.0, 0.0, 1.0}
    fixed, t = ind.sample_evidence(params, sessions=1, windows_per_session=3, rng=3, t0=0.25)
    assert t[0] == 0.25


def test_same_seed_same_draws_and_generator_accepted():
    a, ta = ind.sample_evidence(ind.BASE, rng=7)
    b, tb = ind.sample_evidence(ind.BASE, rng=np.random.default_rng(7))
    c, tc = ind.sample_evidence(ind.BASE, rng=8)
    np.testing.assert_array_equal(ta, tb)
    for name in "picf":
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(ta, tc)


def test_performance_process_has_its_three_kinds_of_window():
    ev, _ = ind.sample_evidence(ind.BASE, sessions=40, rng=1)
    assert np.mean(ev.p == 0) > 0.1 and np.mean(ev.p == 1) > 0.2
    assert np.mean((ev.p > 0) & (ev.p < 1)) > 0.2
    easy, _ = ind.sample_evidence(ind.BASE, sessions=2, rng=1, fail_frac=(0.0, 0.0))
    assert np.all(easy.p == 1.0)
    # a window's expected failing fraction is its session's difficulty, here 0.5 on average
    assert abs(1 - ev.p.mean() - 0.4) < 0.05


def test_prompt_and_switch_rates():
    ev, _ = ind.sample_evidence(ind.BASE, sessions=50, rng=2, prompt_prob=0.3, switch_prob=0.1)
    n = len(ev)
    for rate, got in ((0.3, np.mean(~np.isnan(ev.c))), (0.1, ev.e.mean())):
        assert abs(got - rate) < 4 * np.sqrt(rate * (1 - rate) / n)


@pytest.mark.parametrize("kwargs, name", [
    ({"sessions": 0}, "sessions"), ({"windows_per_session": 2.5}, "windows_per_session"),
    ({"fail_frac": (0.6, 0.2)}, "fail_frac"), ({"prompt_prob": 1.5}, "prompt_prob"),
    ({"switch_prob": -0.1}, "switch_prob"), ({"t0": 2.0}, "t0"),
])
def test_bad_arguments_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ind.sample_evidence(ind.BASE, **kwargs)


def test_cohort_is_deterministic_prefix_stable_and_sane():
    big = ind.sample_cohort(6, seed=4)
    small = ind.sample_cohort(2, seed=4)
    for (pa, _, ta), (pb, _, tb) in zip(big, small):
        assert pa == pb
        np.testing.assert_array_equal(ta, tb)
    assert len({p for p, _, _ in big}) == 6
    for params, ev, trust in big:
        assert len(ev) == 200 and trust.shape == (201,)
        for name in optimo.PERSONAL:
            lo, hi = optimo.BOUNDS[name]
            assert lo <= getattr(params, name) <= hi
        assert params.w_tb < 0 < params.w_tb + params.w_tp      # trust can fall and rise
        assert 0.2 <= -params.w_ib / params.w_it <= 0.8           # interventions at even odds
        assert 0 < np.mean(ev.i) < 1


def test_perturbation_spreads_as_documented():
    rng = np.random.default_rng(0)
    draws = [ind.perturb(rng, spread=0.4) for _ in range(400)]
    k_c = np.log([d.k_c / ind.BASE.k_c for d in draws])
    assert abs(k_c.std() - 0.4) < 0.05 and abs(k_c.mean()) < 0.06
    even = np.array([-d.w_ib / d.w_it for d in draws])
    assert even.min() >= 0.2 and even.max() <= 0.8
    assert ind.perturb(rng, spread=0.0) == ind.BASE
    with pytest.raises(ValueError, match="spread"):
        ind.perturb(rng, spread=-1.0)


# ---------------------------------------------------------------- the CPDs as distributions

@pytest.mark.parametrize("t_prev, p, p_prev", [(0.5, 1.0, 0.0), (0.001, 0.0, 0.0),
                                               (0.999, 1.0, 1.0)])
def test_transition_masses_sum_to_one(t_prev, p, p_prev):
    params = ind.BASE.replace(w_tb=-0.2, w_tp=0.5, sigma_t=0.05)
    edges = np.linspace(0, 1, 201)
    mass = np.exp(ind.log_transition_mass(params, edges[:-1], edges[1:], t_prev, p, p_prev))
    assert mass.sum() == pytest.approx(1.0, abs=1e-12)
    mu = float(ind.transition_mean(params, t_prev, p, p_prev))
    assert mu == pytest.approx(t_prev - 0.2 + 0.5 * p + params.w_td * (p - p_prev))
    s = params.sigma_t
    cdf = stats.truncnorm.cdf(edges, -mu / s, (1 - mu) / s, loc=mu, scale=s)
    np.testing.assert_allclose(mass, np.diff(cdf), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("mu, sigma", [(0.5, 0.005), (1.003, 0.005), (-0.004, 0.005),
                                       (5.0, 0.005), (-3.0, 0.005), (0.5, 1.0), (0.999, 0.02)])
def test_truncated_draws_follow_scipy_truncnorm(mu, sigma):
    u = np.random.default_rng(0).random(5000)
    x = np.array([ind.truncated_normal_draw(mu, sigma, v) for v in u])
    law = stats.truncnorm(-mu / sigma, (1 - mu) / sigma, loc=mu, scale=sigma)
    np.testing.assert_allclose(x, np.clip(law.ppf(u), 0, 1), rtol=1e-9, atol=1e-12)
    assert stats.kstest(x, law.cdf).pvalue > 1e-3


@pytest.mark.parametrize("params", [ind.BASE, ind.BASE.replace(b_c=0.0, o_c=0.0),
                                    ind.BASE.replace(k_c=1e5, b_c=1 / 3),
                                    ind.BASE.replace(k_c=0.0)])
def test_critique_probabilities_sum_to_one_and_follow_eq_5_3(params):
    dt = np.linspace(-0.3, 0.3, 601)
    probs = ind.critique_probs(params, dt)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-12)
    with np.errstate(over="ignore"):
        s = 1 / (1 + np.exp(-params.k_c * (dt - params.o_c)))
    np.testing.assert_allclose(probs[:, 2], params.b_c + (1 - 3 * params.b_c) * s, atol=1e-12)
    np.testing.assert_allclose(probs[:, 0], probs[::-1, 2], atol=1e-12)   # mirror image


def test_feedback_density_integrates_to_one():
    for t in (0.0, 0.3, 1.0):
        total, _ = integrate.quad(lambda f, t=t: np.exp(ind.log_feedback(ind.BASE, f, t)), 0, 1)
        assert total == pytest.approx(1.0, abs=1e-9)


def test_intervention_probabilities():
    p = ind.intervention_prob(ind.BASE, 0.5, 0.0, 0.0)
    assert p == pytest.approx(0.5)                             # BASE is even odds at t = 0.5
    lp = ind.log_intervention(ind.BASE.replace(w_id=-1e5), np.array([0.0, 1.0]), 0.5, 0.1, 0.0)
    assert lp[0] == pytest.approx(0.0) and lp[1] == pytest.approx(-1e4, rel=1e-9)
