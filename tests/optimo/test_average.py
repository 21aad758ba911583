"""Model averages over Θ and the Laplace picture behind them and behind cohort fits."""

import numpy as np
import pytest

import optimo
from optimo import population
from optimo.average import MixtureBelief, ModelAverage
from optimo.cohort import _picture
from optimo.fitting import Objective

from optimo_cases import MODERATE, random_evidence


@pytest.fixture(scope="module")
def ev():
    return random_evidence(np.random.default_rng(3), 25, pc=0.5, pf=0.2)


def test_a_mixture_is_the_weighted_mixture_of_its_components(ev):
    a = optimo.OPTIMo(MODERATE, optimo.HistogramBackend(100))
    b = optimo.OPTIMo(MODERATE.replace(w_tb=0.01, w_it=-9.0), optimo.HistogramBackend(100))
    mix = ModelAverage([a, b], weights=[1.0, 3.0])
    for target in ("i", "c", "f"):
        got = mix.predict(ev, target)
        want = 0.25 * a.predict(ev, target).probs + 0.75 * b.predict(ev, target).probs
        np.testing.assert_allclose(got.probs, want, rtol=1e-12, atol=1e-15)
    fa, fb = a.filter(ev), b.filter(ev)
    got = mix.filter(ev)
    np.testing.assert_allclose(got.probs, 0.25 * fa.probs + 0.75 * fb.probs, atol=1e-15)
    np.testing.assert_allclose(got.mean, 0.25 * fa.mean + 0.75 * fb.mean, atol=1e-12)
    var = 0.25 * (fa.std**2 + fa.mean**2) + 0.75 * (fb.std**2 + fb.mean**2) - got.mean**2
    np.testing.assert_allclose(got.std, np.sqrt(var), atol=1e-12)
    assert got.loglik == pytest.approx(np.log(0.25 * np.exp(fa.loglik) + 0.75 * np.exp(fb.loglik)))
    # a continuation from the mixture's last belief continues every component
    more = ev[:5]
    cont = mix.filter(more, prior=got.last)
    np.testing.assert_allclose(cont.mean, 0.25 * a.filter(more, prior=fa.last).mean
                               + 0.75 * b.filter(more, prior=fb.last).mean, atol=1e-12)
    # a plain model takes the mixture's marginal over trust
    marginal = got.last.marginal(100)
    np.testing.assert_allclose(marginal.weights, 0.25 * fa.last.weights + 0.75 * fb.last.weights,
                               atol=1e-15)


def test_mixture_online_equals_its_batch_filter(ev):
    a = optimo.OPTIMo(MODERATE, optimo.HistogramBackend(100))
    b = optimo.OPTIMo(MODERATE.replace(w_tp=0.03), optimo.HistogramBackend(100))
    mix = ModelAverage([a, b])
    batch = mix.filter(ev)
    live = mix.online()
    for k in range(len(ev)):
        mean, _ = live.update(ev.p[k], ev.i[k], ev.e[k], ev.c[k], ev.f[k])
        assert mean == pytest.approx(batch.mean[k], abs=1e-9)
    assert live.loglik == pytest.approx(batch.loglik, abs=1e-8)


def test_picture_is_the_concave_part_of_the_exact_likelihood(ev):
    # the Laplace picture (gradient differenced centrally, in one batched pass) against a full
    # Hessian from second differences of the exact backend's log-likelihood: the picture keeps
    # the directions in which the likelihood bends down, with their curvature and slope, and
    # says nothing (zero slope, zero curvature) where it is flat or bends upwards
    bins = 100
    objective = Objective([ev], bins, 0.005, 0.1, None, None, {})
    u = population.to_natural(MODERATE.vector())
    pic = _picture(objective, u)

    def loglik(x):
        params = MODERATE.with_vector(population.from_natural(x))
        return optimo.OPTIMo(params, optimo.HistogramBackend(bins)).filter(ev).loglik

    n, h = u.size, 1e-3
    eye = np.eye(n) * h
    first = np.array([(loglik(u + eye[j]) - loglik(u - eye[j])) / (2 * h) for j in range(n)])
    hess = np.empty((n, n))
    for j in range(n):
        for k in range(j, n):
            hess[j, k] = hess[k, j] = (loglik(u + eye[j] + eye[k]) - loglik(u + eye[j] - eye[k])
                                       - loglik(u - eye[j] + eye[k])
                                       + loglik(u - eye[j] - eye[k])) / (4 * h * h)
    vals, vecs = np.linalg.eigh(-hess)
    informed = vals > 1e-6 * vals.max()
    assert informed.any() and not informed.all()     # the case has both kinds of direction
    keep = vecs[:, informed]
    scale = np.abs(vals).max()
    np.testing.assert_allclose(pic.curv, (keep * vals[informed]) @ keep.T, atol=1e-3 * scale)
    np.testing.assert_allclose(pic.grad, keep @ (keep.T @ first),
                               atol=1e-3 * np.abs(first).max())
    # and the curvature is positive semi-definite
    assert np.linalg.eigvalsh(pic.curv).min() > -1e-9 * scale


def test_laplace_draws_are_antithetic_around_the_fit(ev):
    model = optimo.fit(ev, restarts=2, seed=0, bins=100, coarse_bins=40)
    avg = ModelAverage.laplace(model, ev, draws=8, seed=1, bins=100)
    assert len(avg.models) == 8 and avg.params == model.params
    u = np.stack([population.to_natural(m.params.vector()) for m in avg.models])
    centre = population.to_natural(model.params.vector())
    np.testing.assert_allclose(u[:4] + u[4:], np.tile(2 * centre, (4, 1)), atol=1e-6)
    assert np.all(np.std(u, axis=0) > 0)
    scores = optimo.evaluate(avg, ev[:15], ev[15:])
    assert np.isfinite(scores.logloss_i)
    with pytest.raises(ValueError, match="even"):
        ModelAverage.laplace(model, ev, draws=3)


def test_save_and_load(tmp_path, ev):
    a = optimo.OPTIMo(MODERATE, optimo.HistogramBackend(60), window_s=3.0)
    b = optimo.OPTIMo(MODERATE.replace(b_c=0.1), optimo.HistogramBackend(60), window_s=3.0)
    mix = ModelAverage([a, b], [0.3, 0.7])
    mix.save(tmp_path / "m.json")
    back = ModelAverage.load(tmp_path / "m.json")
    np.testing.assert_allclose(back.predict(ev, "c").probs, mix.predict(ev, "c").probs)
    (tmp_path / "bad.json").write_text('{"format": "optimo-model"}')
    with pytest.raises(ValueError, match="bad.json"):
        ModelAverage.load(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="weights"):
        ModelAverage([a, b], [1.0, -1.0])
    assert isinstance(mix.filter(ev).last, MixtureBelief)
