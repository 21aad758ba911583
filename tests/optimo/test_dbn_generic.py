"""The backends run any 2-TBN: a new observation CPD needs no backend change."""

import numpy as np
import pytest

import optimo
from optimo.cpds import build_network
from optimo.dbn import Network
from optimo.particle import ParticleBackend


class Tilt:
    """A made-up observation: log factor a * t_k (an exponential tilt towards high trust),
    standing in for a new factor such as a speed-change critique (§6.3.2)."""

    name = "tilt"
    pairwise = False
    outcomes = np.array([0.0, 1.0])

    def __init__(self, values, a):
        self.values = np.asarray(values, dtype=float)
        self.a = a

    def inputs(self):
        return np.zeros((self.values.size, 0))

    def log_factor(self, value, t, t_prev, k):
        return self.a * np.asarray(t) * np.ones_like(np.asarray(value, dtype=float))


def _network(ev, a, seen):
    base = build_network(optimo.Params(), ev)
    return Network(base.transition, base.observations + (Tilt(np.where(seen, 1.0, np.nan), a),))


def test_added_observation_tilts_the_histogram_belief_exactly():
    ev = optimo.Evidence.from_arrays([1.0, 1.0, 1.0])
    backend = optimo.HistogramBackend(bins=200)
    plain = backend.filter(build_network(optimo.Params(), ev))
    tilted = backend.filter(_network(ev, 3.0, np.array([False, False, True])))
    # the tilt acts on the last step only, so it reweights that belief by exp(3 t)
    expected = plain.probs[-1] * np.exp(3.0 * backend.centres)
    np.testing.assert_allclose(tilted.probs[-1], expected / expected.sum(), atol=1e-12)
    np.testing.assert_allclose(tilted.probs[:2], plain.probs[:2], atol=1e-14)
    gain = np.log(plain.probs[-1] @ np.exp(3.0 * backend.centres))
    assert tilted.loglik == pytest.approx(plain.loglik + gain, rel=1e-12)


def test_particle_backend_runs_the_same_network():
    ev = optimo.Evidence.from_arrays(np.ones(5))
    net = _network(ev, 4.0, np.ones(5, dtype=bool))
    exact = optimo.HistogramBackend(bins=300).filter(net)
    approx = ParticleBackend(particles=4000, seed=0).filter(net)
    np.testing.assert_allclose(approx.mean, exact.mean, atol=0.02)


class PlainTransition:
    """Eq 5.1 through the Transition protocol only: no separable bin kernel, no bin masses,
    so the histogram backend must build its transition tables from ``log_mass``."""

    def __init__(self, inner):
        self.inner = inner

    def inputs(self):
        return self.inner.inputs()

    def log_mass(self, lo, hi, t_prev, k):
        return self.inner.log_mass(lo, hi, t_prev, k)

    def log_density(self, t, t_prev, k):
        return self.inner.log_density(t, t_prev, k)

    def window(self, t_prev, k, tail):
        return self.inner.window(t_prev, k, tail)

    def sample(self, t_prev, k, rng):
        return self.inner.sample(t_prev, k, rng)


@pytest.mark.parametrize("compiled", [False, None])
def test_a_transition_without_bin_kernel_gives_the_same_beliefs(compiled):
    """Transition tables over (source, destination) pairs multiplied with the intervention's
    equal the separable transition, on OPTIMo's network and evidence."""
    from optimo_cases import MODERATE, random_evidence

    ev = random_evidence(np.random.default_rng(40), 40, pi_missing=0.2, pf=0.3)
    net = build_network(MODERATE, ev)
    plain = Network(PlainTransition(net.transition), net.observations)
    backend = optimo.HistogramBackend(bins=100, compiled=compiled)
    for method in (backend.filter, backend.smooth):
        a, b = method(net), method(plain)
        np.testing.assert_allclose(b.probs, a.probs, rtol=0, atol=1e-12)
        assert b.loglik == pytest.approx(a.loglik, rel=1e-12)
    a, b = backend.predict(net, "i"), backend.predict(plain, "i")
    np.testing.assert_allclose(b.probs, a.probs, rtol=0, atol=1e-12)
