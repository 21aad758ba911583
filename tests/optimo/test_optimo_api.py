"""Properties of the inference API that hold for any correct implementation."""

import json
import math

import numpy as np
import pandas as pd
import pytest

import optimo
from optimo import histogram

from optimo_cases import EXTREME, MODERATE, contradictory_evidence, random_evidence


def test_filter_ignores_future_steps():
    rng = np.random.default_rng(0)
    ev = random_evidence(rng, 60)
    model = optimo.OPTIMo(MODERATE)
    short = model.filter(ev[:35])
    full = model.filter(ev)
    np.testing.assert_allclose(full.probs[:35], short.probs, atol=1e-13)
    np.testing.assert_allclose(full.mean[:35], short.mean, atol=1e-13)


def test_filtering_in_pieces_equals_filtering_at_once():
    rng = np.random.default_rng(1)
    ev = random_evidence(rng, 50)
    model = optimo.OPTIMo(optimo.table_5_1())
    first = model.filter(ev[:20])
    second = model.filter(ev[20:], prior=first.last)
    whole = model.filter(ev)
    np.testing.assert_allclose(whole.probs[20:], second.probs, atol=1e-12)
    assert first.loglik + second.loglik == pytest.approx(whole.loglik, rel=1e-12)


def _feed(est, ev):
    return np.array([est.update(ev.p[k], ev.i[k], ev.e[k], ev.c[k], ev.f[k])
                     for k in range(len(ev))])


@pytest.mark.parametrize("seed, params, compiled", [
    (2, MODERATE, None), (3, MODERATE, False), (4, optimo.table_5_1(), None),
    (5, optimo.table_5_1(), False), (6, MODERATE.replace(sigma_t=0.02, sigma_f=0.05), None)])
def test_online_equals_batch(seed, params, compiled):
    """Every update equals the batch filter over the windows consumed so far, also when the
    estimator starts from a prior that carries the previous window's performance."""
    rng = np.random.default_rng(seed)
    ev = random_evidence(rng, 60, pi_missing=0.1, pf=0.3)
    model = optimo.OPTIMo(params, optimo.HistogramBackend(compiled=compiled), window_s=3.0)
    prior = model.filter(ev[:10]).last                  # its p is that of window 10
    batch = model.filter(ev[10:], prior=prior)
    est = model.online(prior=prior)
    got = _feed(est, ev[10:])
    np.testing.assert_allclose(got[:, 0], batch.mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, 1], batch.std, rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.belief.weights, batch.last.weights, rtol=0, atol=1e-14)
    assert est.loglik == pytest.approx(batch.loglik, rel=1e-12)
    assert est.steps == 50 and est.belief.p == ev.p[-1]
    # and in the middle of the run too: a fresh estimator stopped after 17 windows
    est = model.online(prior=prior)
    _feed(est, ev[10:27])
    part = model.filter(ev[10:27], prior=prior)
    np.testing.assert_allclose(est.belief.weights, part.last.weights, rtol=0, atol=1e-14)
    assert est.loglik == pytest.approx(part.loglik, rel=1e-12)


def test_online_replays_with_the_widest_windows_where_the_batch_filter_would():
    """Parameters and evidence for which mass cut by the windows at one step is favoured by
    about exp(300) later (found by tests/optimo/test_batched.py): the batch filter reruns with
    its widest windows, and after every update the estimator equals the batch filter over the
    windows consumed so far."""
    rng = np.random.default_rng(0)
    ev = random_evidence(rng, 20, pc=0.4)
    params = MODERATE.with_vector(np.array([
        0.0647, 0.0003, -0.2878, -0.1112, -0.2743, -61398.9434, -160.5201, 0.0, 5862.4863,
        0.0063]))
    model = optimo.OPTIMo(params, optimo.HistogramBackend(40))
    est = model.online()
    widened = []
    for k in range(len(ev)):
        mean, std = est.update(ev.p[k], ev.i[k], ev.e[k], ev.c[k], ev.f[k])
        batch = model.filter(ev[:k + 1])
        assert mean == pytest.approx(batch.mean[-1], abs=1e-12)
        assert std == pytest.approx(batch.std[-1], abs=1e-12)
        np.testing.assert_allclose(est.belief.weights, batch.last.weights, rtol=0, atol=1e-14)
        assert est.loglik == pytest.approx(batch.loglik, rel=1e-12)
        widened.append(est.widened)
    k = widened.index(True)
    assert not any(widened[:k]) and all(widened[k:])
    # without the replay it would be far off: one forward pass over all windows with the
    # default windows alone ends about 200 nats away
    backend = model.backend
    narrow = histogram._Run(backend, model.network(ev), backend.prior(None))
    assert abs(narrow.forward()[1] - est.loglik) > 100


def test_online_with_particles_equals_its_batch_filter():
    ev = random_evidence(np.random.default_rng(7), 8, pf=0.3)
    model = optimo.OPTIMo(MODERATE, optimo.ParticleBackend(300, seed=1), window_s=3.0)
    batch = model.filter(ev)
    got = _feed(model.online(), ev)
    np.testing.assert_allclose(got[:, 0], batch.mean, rtol=0, atol=1e-12)


def test_online_update_rejects_bad_input():
    est = optimo.OPTIMo(MODERATE).online()
    with pytest.raises(ValueError, match="field p"):
        est.update(p=1.5, i=0)
    with pytest.raises(ValueError, match="field c"):
        est.update(p=0.5, i=0, c=2)
    assert est.steps == 0


def test_smoother_last_step_equals_filter_and_beliefs_normalised():
    rng = np.random.default_rng(3)
    ev = random_evidence(rng, 30)
    model = optimo.OPTIMo(MODERATE)
    f, s = model.filter(ev), model.smooth(ev)
    np.testing.assert_allclose(s.probs[-1], f.probs[-1], atol=1e-14)
    np.testing.assert_allclose(s.probs.sum(axis=1), 1.0, atol=1e-12)
    assert s.smoothed and not f.smoothed
    assert f.loglik == s.loglik


def test_prediction_never_sees_its_target():
    rng = np.random.default_rng(4)
    ev = random_evidence(rng, 30)
    model = optimo.OPTIMo(MODERATE)
    flipped = optimo.Evidence.from_arrays(ev.p, 1 - ev.i, ev.e, ev.c, ev.f)
    a, b = model.predict(ev, "i"), model.predict(flipped, "i")
    np.testing.assert_allclose(a.probs, b.probs, atol=1e-14)
    assert a.probs.shape == (30,)
    c = model.predict(ev, "c")
    assert c.probs.shape == (30, 3)
    np.testing.assert_allclose(c.probs.sum(axis=1), 1.0)
    f = model.predict(ev, "f")
    assert f.probs.shape == (30, 100)
    assert set(np.unique(c.mle)) <= {-1.0, 0.0, 1.0}


def test_save_load_round_trip(tmp_path):
    model = optimo.OPTIMo(optimo.table_5_1(), optimo.HistogramBackend(bins=120), window_s=3.0,
                          summary={"restarts": 3, "loglik": -12.5})
    path = tmp_path / "m.json"
    model.save(path)
    back = optimo.OPTIMo.load(path)
    assert back.params == model.params
    assert back.backend.bins == 120 and back.window_s == 3.0
    assert back.summary == {"restarts": 3, "loglik": -12.5}
    ev = random_evidence(np.random.default_rng(5), 10)
    np.testing.assert_array_equal(back.filter(ev).probs, model.filter(ev).probs)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(version=99), "version"),
    (lambda d: d.update(format="other"), "format"),
    (lambda d: d["theta"].pop("k_c"), "k_c"),
    (lambda d: d["theta"].update(b_c=0.5), "b_c"),
    (lambda d: d.update(backend={"backend": "quantum"}), "quantum"),
])
def test_load_rejects_bad_files(tmp_path, mutate, message):
    data = optimo.OPTIMo(MODERATE).to_dict()
    mutate(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message):
        optimo.OPTIMo.load(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        optimo.OPTIMo.load(path)


def test_extreme_parameters_and_contradictory_evidence_stay_finite():
    """Table 5-1's extreme weights, a flawless agent, constant interventions and critiques and
    feedback that contradict each other, over a long sequence."""
    ev = contradictory_evidence(3000, feedback_every=50)
    for params in EXTREME:
        model = optimo.OPTIMo(params)
        for result in (model.filter(ev), model.smooth(ev)):
            assert np.isfinite(result.probs).all() and np.isfinite(result.loglik)
            np.testing.assert_allclose(result.probs.sum(axis=1), 1.0, atol=1e-9)
        for target in "icf":
            assert np.isfinite(model.predict(ev, target).probs).all()


def test_underflowing_tables_fall_back_to_log_space():
    """A sharp prior at low trust meets an intervention that is < e^-1000 likely wherever the
    prior has mass: the scaled recursion underflows and the step is redone in log space."""
    from scipy import special, stats

    params = optimo.Params(w_ib=-5000.0, w_it=10000.0, sigma_f=0.005)
    model = optimo.OPTIMo(params)
    prior = model.prior_from_feedback(0.2)
    assert prior.weights[-1] == 0.0                       # far bins hold exactly zero mass
    ev = optimo.Evidence.from_arrays([1.0], i=[1.0])
    result = model.filter(ev, prior=prior)
    # independent log-space computation of the same step
    c = (np.arange(300) + 0.5) / 300
    edges = np.arange(301) / 300
    # bin masses from the upper tail in log space: the winning paths jump ~50 sigma upwards
    lsf = stats.norm.logsf(edges[None, :], loc=c[:, None], scale=params.sigma_t)
    with np.errstate(divide="ignore"):
        log_mass = lsf[:, :-1] + np.log1p(-np.exp(lsf[:, 1:] - lsf[:, :-1]))
        log_z = lsf[:, :1] + np.log1p(-np.exp(lsf[:, -1:] - lsf[:, :1]))
    log_t = log_mass - log_z
    log_i = special.log_expit(-5000.0 + 10000.0 * c)[None, :]
    with np.errstate(divide="ignore"):
        log_joint = np.log(prior.weights)[:, None] + log_t + log_i
    log_post = special.logsumexp(log_joint, axis=0)
    expected = np.exp(log_post - special.logsumexp(log_post))
    assert result.loglik == pytest.approx(special.logsumexp(log_joint), rel=1e-12)
    assert result.loglik < -500
    np.testing.assert_allclose(result.probs[0], expected, atol=1e-10)
    smooth = model.smooth(optimo.Evidence.from_arrays([1.0, 1.0], i=[1.0, np.nan]), prior=prior)
    assert np.isfinite(smooth.probs).all() and np.isfinite(smooth.initial.weights).all()


def test_impossible_evidence_raises_clear_error():
    params = optimo.Params(o_c=0.0, b_c=0.0, k_c=50.0)   # P(c = 0) is exactly 0 everywhere
    ev = optimo.Evidence.from_arrays([1.0, 1.0, 1.0], c=[np.nan, 0.0, np.nan])
    with pytest.raises(optimo.ImpossibleEvidenceError, match="step 1"):
        optimo.OPTIMo(params).filter(ev)


@pytest.mark.parametrize("kwargs, field", [
    (dict(p=[0.5, 1.2]), "p"), (dict(p=[0.5, np.nan]), "p"),
    (dict(p=[1, 1], i=[0, 2]), "i"), (dict(p=[1, 1], c=[0.5, np.nan]), "c"),
    (dict(p=[1, 1], f=[1.5, np.nan]), "f"), (dict(p=[1, 1], e=[np.nan, 0]), "e"),
])
def test_bad_evidence_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"field {field}"):
        optimo.Evidence.from_arrays(**kwargs)


@pytest.mark.parametrize("kwargs, name", [(dict(b_c=0.4), "b_c"), (dict(k_c=-1.0), "k_c"),
                                          (dict(o_c=-0.1), "o_c"), (dict(sigma_t=0.0), "sigma_t"),
                                          (dict(w_tb=math.inf), "w_tb")])
def test_bad_params_name_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        optimo.Params(**kwargs)


def _frames(rows):
    return pd.DataFrame(rows, columns=["user", "session", "time", "agent_ok", "intervening",
                                       "external", "critique", "feedback"])


def test_windows_aggregates_by_hand_example():
    nan = np.nan
    frames = _frames([
        ("u", "s1", 0.0, 1, 0, 0, nan, nan),
        ("u", "s1", 1.0, 0, 1, 0, 1, nan),
        ("u", "s1", 2.9, 1, 0, 0, -1, nan),   # critiques cancel: sign(0) = 0
        ("u", "s1", 3.0, 1, 0, 1, nan, 0.4),
        ("u", "s1", 5.0, 1, 0, 0, 1, 0.6),    # the last feedback of the window wins
        ("u", "s2", 10.0, 0, 0, 0, nan, nan),
        ("u", "s2", 11.0, 0, 1, 0, -1, nan),
    ])
    ev = optimo.windows(frames, 3.0)
    np.testing.assert_allclose(ev.p, [2 / 3, 1.0, 0.0])
    np.testing.assert_array_equal(ev.i, [1, 0, 1])
    np.testing.assert_array_equal(ev.e, [0, 1, 0])
    np.testing.assert_array_equal(ev.c, [0, 1, -1])
    np.testing.assert_array_equal(ev.f, [np.nan, 0.6, np.nan])
    assert list(ev.session) == ["s1", "s1", "s2"]
    np.testing.assert_array_equal(ev.start, [0, 3, 0])
    assert len(ev.sessions(1)) == 1 and len(ev.sessions(0, 1)) == 2


def test_windows_rejects_backwards_time_and_missing_columns():
    nan = np.nan
    frames = _frames([("u", 1, 0.0, 1, 0, 0, nan, nan), ("u", 1, -1.0, 1, 0, 0, nan, nan)])
    with pytest.raises(ValueError, match="time goes backwards"):
        optimo.windows(frames, 3.0)
    with pytest.raises(ValueError, match="agent_ok"):
        optimo.windows(frames.drop(columns="agent_ok"), 3.0)
    with pytest.raises(ValueError, match="window_s"):
        optimo.windows(frames, 0)


def test_prior_may_be_an_array_of_bin_probabilities():
    ev = random_evidence(np.random.default_rng(8), 10)
    model = optimo.OPTIMo(MODERATE)
    weights = np.linspace(1.0, 2.0, 300)
    a = model.filter(ev, prior=weights / weights.sum())
    b = model.filter(ev, prior=optimo.Belief((np.arange(300) + 0.5) / 300, weights))
    np.testing.assert_array_equal(a.probs, b.probs)
    with pytest.raises(ValueError, match="prior"):
        model.filter(ev, prior=np.ones((2, 2)))
