"""The intervention as a cause of trust (``w_ti``, optimo.advice).

Oracles: the thesis's engines on the same network where every intervention is observed (a
different code path from the full grid), brute-force enumeration of the hidden interventions
(2^n runs of the ordinary filter), finite differences of the exact likelihood, and recovery
from data sampled with a known ``w_ti``.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from scipy.special import logsumexp

import optimo
from optimo import Evidence, HistogramBackend, OPTIMo, Params, advice
from optimo.em import loglik_gradient
from optimo.fitting import Objective
from optimo.population import NAMES, Population, default_population

BASE = dict(w_tb=-0.002, w_tp=0.01, w_td=0.003, w_ib=1.0, w_it=-3.0, w_id=3.0, w_ie=0.5,
            o_c=0.002, k_c=200.0, b_c=0.02, sigma_t=0.03, sigma_f=0.1)


def _params(w_ti=-0.08, w_tr=0.0):
    return Params(**BASE, w_ti=w_ti, w_tr=w_tr)


def _evidence(rng, K=6, hidden=()):
    p = rng.integers(0, 2, K).astype(float)
    i = rng.integers(0, 2, K).astype(float)
    e = rng.integers(0, 2, K).astype(float)
    c = rng.choice([-1.0, 0.0, 1.0, np.nan], K)
    f = np.where(rng.random(K) < 0.5, rng.uniform(0.05, 0.95, K), np.nan)
    i[list(hidden)] = np.nan
    return Evidence.from_arrays(p, i, e, c, f)


def _with(ev, i):
    return Evidence.from_arrays(ev.p, i, ev.e, ev.c, ev.f)


def test_parameters_tie_the_intervention_likelihood_to_the_previous_trust():
    with pytest.raises(ValueError, match="w_id must be"):
        Params(w_it=-3.0, w_id=0.0, w_ti=-0.1)
    with pytest.raises(ValueError, match="w_ti"):
        Params(w_ti=1.5)
    p = _params()
    moved = p.replace(w_it=-5.0)
    assert moved.w_id == 5.0
    # eq 5.2 under the tie does not depend on t_k
    from optimo.cpds import intervention_logit

    t_prev = 0.3
    z = [intervention_logit(p, t, t - t_prev, 0.0) for t in (0.0, 0.5, 1.0)]
    assert np.allclose(z, p.w_ib + p.w_it * t_prev)


def test_the_transition_takes_the_intervention_and_refuses_a_hidden_one():
    from optimo.cpds import build_network

    ev = _evidence(np.random.default_rng(0))
    net = build_network(_params(), ev)
    plain = build_network(_params(w_ti=0.0).replace(w_id=BASE["w_id"]), ev)
    assert np.allclose(net.transition.shift - plain.transition.shift, -0.08 * ev.i)
    with pytest.raises(ValueError, match="every intervention observed"):
        build_network(_params(), _with(ev, np.where(np.arange(len(ev)) == 2, np.nan, ev.i)))


@pytest.mark.parametrize("w_tr", [0.0, 0.1])
def test_full_grid_equals_the_backend_where_every_intervention_is_seen(w_tr):
    params = _params(w_tr=w_tr)
    ev = _evidence(np.random.default_rng(1), K=8)
    model = OPTIMo(params, HistogramBackend(bins=90))
    a, b = model.filter(ev), advice.filter(params, ev, 90)
    assert a.loglik == pytest.approx(b.loglik, abs=1e-9)
    assert np.abs(a.probs - b.probs).max() < 1e-12
    a, b = model.smooth(ev), advice.smooth(params, ev, 90)
    assert np.abs(a.probs - b.probs).max() < 1e-12
    assert np.abs(a.initial.weights - b.initial.weights).max() < 1e-12
    for target in ("c", "f"):
        pa, pb = model.predict(ev, target), advice.predict(params, ev, target, 90)
        assert np.abs(pa.probs - pb.probs).max() < 1e-12
    # and the plain dense transcription of the equations (optimo.reference)
    from optimo.reference import dense_filter

    probs, loglik, _ = dense_filter(params, ev.p, ev.i, ev.e, ev.c, ev.f, bins=90)
    assert loglik == pytest.approx(b.loglik, abs=1e-8)


@pytest.mark.parametrize("seed", [2, 3])
def test_hidden_interventions_are_summed_out_exactly(seed):
    rng = np.random.default_rng(seed)
    params = _params(w_tr=0.05)
    full = _evidence(rng, K=6)
    hidden = [1, 3, 4]
    ev = _with(full, np.where(np.isin(np.arange(6), hidden), np.nan, full.i))
    model = OPTIMo(params, HistogramBackend(bins=80))
    runs = []
    for combo in itertools.product([0.0, 1.0], repeat=len(hidden)):
        i = full.i.copy()
        i[hidden] = combo
        runs.append(model.smooth(_with(full, i)))
    lls = np.array([r.loglik for r in runs])
    got = model.smooth(ev)
    assert got.loglik == pytest.approx(logsumexp(lls), abs=1e-9)
    assert model.filter(ev).loglik == pytest.approx(logsumexp(lls), abs=1e-9)
    w = np.exp(lls - logsumexp(lls))
    mix = sum(wn * r.probs for wn, r in zip(w, runs))
    assert np.abs(got.probs - mix).max() < 1e-10
    mix0 = sum(wn * r.initial.weights for wn, r in zip(w, runs))
    assert np.abs(got.initial.weights - mix0).max() < 1e-10


def test_predicted_interventions_equal_enumeration_over_every_hidden_one():
    rng = np.random.default_rng(4)
    params = _params(w_tr=0.1)
    ev = _evidence(rng, K=5)
    model = OPTIMo(params, HistogramBackend(bins=70))
    pred = model.predict(ev, "i")
    for k in range(len(ev)):
        head = Evidence.from_arrays(ev.p[:k + 1], np.zeros(k + 1), ev.e[:k + 1], ev.c[:k + 1],
                                    ev.f[:k + 1])
        lls = {combo: model.filter(_with(head, np.array(combo))).loglik
               for combo in itertools.product([0.0, 1.0], repeat=k + 1)}
        num = logsumexp([v for c, v in lls.items() if c[-1] == 1.0])
        assert pred.probs[k] == pytest.approx(np.exp(num - logsumexp(list(lls.values()))),
                                              abs=1e-10)
    # the evaluation protocol runs end to end on such a model
    scores = optimo.evaluate(model, _evidence(rng, K=6), ev)
    assert scores.acc_i is not None and np.isfinite(scores.logloss_i)


def test_the_online_estimator_takes_a_hidden_intervention():
    rng = np.random.default_rng(5)
    params = _params()
    ev = _evidence(rng, K=6, hidden=(2,))
    model = OPTIMo(params, HistogramBackend(bins=60))
    est = model.online()
    for k in range(len(ev)):
        mean, _ = est.update(ev.p[k], ev.i[k], ev.e[k], ev.c[k], ev.f[k])
    batch = model.filter(ev)
    assert mean == pytest.approx(batch.mean[-1], abs=1e-12)
    assert est.loglik == pytest.approx(batch.loglik, abs=1e-9)


def test_gradient_in_w_ti_and_the_tied_w_it_matches_finite_differences():
    rng = np.random.default_rng(6)
    seqs = [_evidence(rng, K=7) for _ in range(3)]
    params = _params(w_tr=0.1)
    backend = HistogramBackend(bins=80)
    _, grad = loglik_gradient(seqs, params, backend, advice=True)
    assert grad.shape == (len(NAMES),)

    def ll(p):
        return loglik_gradient(seqs, p, backend)[0]

    h = 1e-6
    for name in ("w_tb", "w_tr", "w_ti"):
        j = NAMES.index(name)
        fd = (ll(params.replace(**{name: getattr(params, name) + h}))
              - ll(params.replace(**{name: getattr(params, name) - h}))) / (2 * h)
        assert grad[j] == pytest.approx(fd, rel=1e-5)
    # the objective climbs w_it with w_id = -w_it: its coordinate's slope has both terms (on
    # the engine the fit takes, and on the exact one)
    for engine, want in (("auto", "grouped"), ("exact", "exact")):
        obj = Objective(seqs, 80, params.sigma_t, params.sigma_f, None, default_population(),
                        {}, (False, False), engine, 0.1, False, -0.08, True)
        assert obj.engine == want and obj.size == len(NAMES)
        assert not obj.free[NAMES.index("w_id")]
        u = obj.point(params)
        _, g_u, _ = obj(u[None])
        for name in ("w_it", "w_ti"):
            j = NAMES.index(name)
            up, down = u.copy(), u.copy()
            up[j] += 1e-5
            down[j] -= 1e-5
            fd = (obj(up[None])[0][0] - obj(down[None])[0][0]) / 2e-5
            assert g_u[0, j] == pytest.approx(fd, rel=1e-5, abs=1e-6)
        assert obj.params(u).w_id == -obj.params(u).w_it


@pytest.mark.parametrize("compiled", [False, True])
def test_the_dense_engine_equals_the_exact_gradient(compiled):
    from optimo import dense_loops
    from optimo.dense import ADVISED, DenseLikelihood

    if compiled and not dense_loops.usable():
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(8)
    seqs = [_evidence(rng, K=int(rng.integers(2, 6))) for _ in range(12)]
    rows = [_params(w_ti=w, w_tr=r) for w, r in ((-0.08, 0.1), (0.05, 0.0), (0.0, 0.3))]
    lik = DenseLikelihood(seqs, 50, compiled=compiled, advice=True)
    ll, grad, ok = lik(np.array([[getattr(p, n) for n in ADVISED] for p in rows]))
    assert ok.all()
    for n, p in enumerate(rows):
        want_ll, want = loglik_gradient(seqs, p, HistogramBackend(bins=50), advice=True)
        assert ll[n] == pytest.approx(want_ll, abs=1e-9)
        assert np.allclose(grad[n], want, rtol=1e-7, atol=1e-7)
    with pytest.raises(ValueError, match="every intervention observed"):
        DenseLikelihood([_evidence(rng, K=4, hidden=(1,))], 50, advice=True)


def _sampled(w_ti, seed, users=1):
    from datasets.synthetic import sample_user

    params = Params(w_tb=-0.004, w_tp=0.012, w_td=0.0, w_ib=0.5, w_it=-3.0, w_id=3.0,
                    w_ie=1.0, o_c=0.001, k_c=300.0, b_c=0.02, w_ti=w_ti)
    return sample_user(params, seed=seed, sessions=6).evidence


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_w_ti_is_recovered_from_data_sampled_with_it(seed):
    ev = _sampled(-0.03, seed)
    model = optimo.fit(ev, restarts=2, seed=seed, w_ti="fit", bins=60, coarse_bins=None)
    assert model.summary["w_ti_fitted"] and model.summary["engine"] == "grouped"
    assert -0.06 < model.params.w_ti < -0.01
    assert model.params.w_id == -model.params.w_it


def test_fit_refuses_what_it_cannot_do():
    ev = _evidence(np.random.default_rng(7), K=8, hidden=(3,))
    with pytest.raises(ValueError, match="every intervention observed"):
        optimo.fit(ev, restarts=1, w_ti="fit", bins=40, coarse_bins=None)
    ok = _evidence(np.random.default_rng(7), K=8)
    with pytest.raises(ValueError, match="method='ml'"):
        optimo.fit(ok, restarts=1, w_ti="fit", method="hard", bins=40)
    with pytest.raises(ValueError, match="banded engine"):
        optimo.fit(ok, restarts=1, w_ti=-0.1, engine="banded", bins=40)
    with pytest.raises(ValueError, match="w_ti must be"):
        optimo.fit(ok, restarts=1, w_ti="yes", bins=40)
    with pytest.raises(ValueError, match="w_ti"):
        optimo.ModelAverage.laplace(OPTIMo(_params()), ok)


def test_files_keep_w_ti_and_older_ones_still_load(tmp_path):
    model = OPTIMo(_params(w_tr=0.2), HistogramBackend(bins=50), window_s=3.0)
    model.save(tmp_path / "m.json")
    data = json.loads((tmp_path / "m.json").read_text())
    assert data["version"] == 3 and data["theta"]["w_ti"] == -0.08
    back = OPTIMo.load(tmp_path / "m.json")
    assert back.params == model.params
    data["version"] = 2
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="w_ti"):
        OPTIMo.load(tmp_path / "bad.json")
    pop = default_population(3.0, w_ti=-0.05)
    assert pop.centre().w_ti == -0.05 and pop.centre().w_id == -pop.centre().w_it
    d = pop.to_dict()
    assert d["version"] == 3 and d["names"][-1] == "w_ti"
    assert Population.from_dict(d).mean.tolist() == pop.mean.tolist()
    # a version-2 file (13 coordinates) gets the default prior of w_ti
    old = dict(d, version=2, names=list(NAMES[:-1]), mean=d["mean"][:-1], sd=d["sd"][:-1])
    old.pop("w_ti")
    back = Population.from_dict(old)
    assert back.w_ti == 0.0 and back.sd[-1] == pytest.approx(5.0)


def test_the_comparisons_adv_family_holds_w_it_at_zero_and_fits_w_ti():
    from analysis.baselines.optimo_models import FAMILIES

    ev = _sampled(-0.04, seed=4)
    model = optimo.fit(ev, restarts=1, seed=0, bins=60, coarse_bins=None, **FAMILIES["adv"])
    assert abs(model.params.w_it) < 0.01 and model.params.w_id == -model.params.w_it
    assert model.summary["w_ti_fitted"] and model.params.w_ti < -0.01


def test_the_particle_backend_follows_the_histogram_when_interventions_move_trust():
    from optimo import ParticleBackend

    params = _params(w_ti=-0.1, w_tr=0.05)
    ev = _evidence(np.random.default_rng(9), K=10)
    exact = OPTIMo(params, HistogramBackend(bins=200)).filter(ev)
    particles = OPTIMo(params, ParticleBackend(particles=20000, seed=1)).filter(ev)
    assert np.abs(particles.mean - exact.mean).max() < 0.02
    assert particles.loglik == pytest.approx(exact.loglik, abs=0.1)
    # with an intervention hidden, the particle model answers on the full grid
    hidden = _with(ev, np.where(np.arange(10) == 4, np.nan, ev.i))
    got = OPTIMo(params, ParticleBackend(particles=500, seed=1)).filter(hidden)
    assert got.loglik == pytest.approx(advice.filter(params, hidden, 300).loglik, abs=1e-9)


@pytest.fixture(scope="module")
def advised_cohort():
    import datasets

    base = Params(w_tb=-0.004, w_tp=0.012, w_td=0.0, w_ib=0.5, w_it=-3.0, w_id=3.0, w_ie=1.0,
                  o_c=0.001, k_c=300.0, b_c=0.02, w_ti=-0.03)
    users = datasets.sample_cohort(3, seed=3, base=base, sessions=4)
    assert all(u.params.w_id == -u.params.w_it for u in users)  # the sampler keeps the tie
    return {u.user: u.evidence for u in users}


def test_a_cohort_learns_w_ti_holds_what_prior_sd_holds_and_starts_from_the_users_alone(
        advised_cohort):
    # the comparison's "adv" family holds w_it at 0 (prior_sd): each user's objective has that
    # prior, and so must the empirical Bayes step, or the population would learn w_it from the
    # likelihood and start every user's later rounds away from 0
    kw = dict(restarts=1, seed=0, bins=40, coarse_bins=None, w_ti="fit",
              prior_sd={"w_it": 1e-3})
    fit = optimo.fit_cohort(advised_cohort, max_rounds=1, **kw)
    pop = fit.population
    assert fit.summary["w_ti_fitted"] and pop.summary["w_ti_fitted"]
    assert fit.summary["prior_sd"] == {"w_it": 1e-3}
    assert -0.08 < pop.w_ti < -0.01 and pop.centre().w_ti == pop.w_ti  # sampled at -0.03
    assert abs(pop.centre().w_it) < 0.01
    for model in fit.models.values():
        p = model.params
        assert p.w_id == -p.w_it and abs(p.w_it) < 0.01
    assert "w_ti" in fit.table().columns and fit.pooled.params.w_ti < 0
    # the users alone are the batched fits of each user by themselves, with the seeds a
    # cohort gives its users
    from optimo.many import fit_many

    seeds = np.random.SeedSequence(0).spawn(len(advised_cohort))
    for (user, ev), child in zip(advised_cohort.items(), seeds):
        starts = optimo.default_population(3.0).sample(np.random.default_rng(child), 1, 14)
        alone = fit_many([ev], starts=[list(starts)], bins=40, coarse_bins=None,
                         w_ti="fit", prior_sd={"w_it": 1e-3})
        assert fit.alone[user].params == alone.models[0].params


def test_a_cohort_shares_a_fixed_w_ti(advised_cohort):
    # the second round starts users from predicted optima, rebuilt with the shared w_ti and
    # the tie w_id = -w_it
    fit = optimo.fit_cohort(advised_cohort, restarts=1, seed=0, bins=40, coarse_bins=None,
                            w_ti=-0.05, max_rounds=2, spread="eb")
    assert fit.summary["rounds"] == 2 and not fit.summary["w_ti_fitted"]
    assert fit.population.w_ti == -0.05 and fit.pooled.params.w_ti == -0.05
    for model in fit.models.values():
        assert model.params.w_ti == -0.05 and model.params.w_id == -model.params.w_it
