"""Particle belief backend: sequential Monte Carlo on any 2-TBN of :mod:`optimo.dbn`.

The trust belief is carried by N weighted particles instead of histogram bins. The backend speaks
to the network only through the :class:`~optimo.dbn.Transition` and
:class:`~optimo.dbn.Observation` protocols, so it runs OPTIMo (eqs 5.1-5.4) and any other network
over one latent in [0, 1] alike.

Filter (eqs 5.5-5.6 by Monte Carlo)
    Step k starts from the weighted cloud {x_{k-1}^j, w_{k-1}^j} of the previous filtered belief.
    If its effective sample size 1 / sum_j (w_{k-1}^j)^2 falls below ``resample_threshold * N``
    the cloud is first resampled to equal weights (``filterpy.monte_carlo``). Every particle is
    then moved by an exact draw from the transition, x_k^j ~ P(t_k | t_{k-1} = x~^j), and
    reweighted by the product of the observation factors seen on step k, evaluated at the pair
    (x_k^j, x~^j) -- OPTIMo's intervention and critique factors depend on both ends of the
    step, which is what eq 5.5 pairs up. This is the bootstrap filter; all weights live in log
    space and are normalised by subtracting their maximum, so the extreme weights of Table 5-1
    never overflow.

Likelihood
    The weighted mean of the incremental weights, sum_j w~^j O_k(x_k^j, x~^j), estimates
    P(evidence_k | evidence_{1:k-1}); the product of these over k is an unbiased estimator of
    the observed-data likelihood (Del Moral 2004). ``loglik`` is the log of that product, so
    it is biased low by Jensen's inequality, by about half the variance of the estimator.

Smoother (eq 5.7 by backward simulation)
    Forward-filter backward-simulation (Godsill, Doucet & West 2004): M trajectories are drawn
    from the last filtered cloud and extended backwards, the predecessor of a trajectory at
    x_k being drawn among the filter particles of step k-1 with probability proportional to
    w_{k-1}^j P(x_k | x_{k-1}^j) O_k(x_k, x_{k-1}^j); only pairwise observation factors enter,
    the others being constant in j. The smoothed marginal of step k-1 is reported as the
    average of these backward kernels over the M trajectories (a Rao-Blackwellised version of
    counting trajectories: same expectation, smaller variance), which gives weights on the N
    filter particles of that step.

Prediction (eq 5.8)
    Filter with the target factor removed; on each step the predictive probability of each
    outcome o is the weighted sum over particles of O_target(o | x_k^j, x~^j), normalised over
    the outcomes (the same convention as :class:`~optimo.histogram.HistogramBackend`).

Randomness
    Reproducible with ``seed`` and free of global state. The draws of each filter step come from
    a fresh :class:`numpy.random.Generator` seeded by (seed, a digest of the particle positions
    the step starts from). A filter restarted from the ``last`` belief of an earlier run
    therefore makes exactly the draws the longer run made, so filtering evidence in pieces (the
    online estimator) equals filtering it at once. ``filterpy`` draws from the global
    ``numpy.random`` state; each call is wrapped so that this state is seeded from the step's
    Generator and restored afterwards.

Limits
    Like every bootstrap filter this one cannot hold probability mass far below 1 / N. When a
    belief has become sharp and an observation then points far into its tail (say a feedback
    report of 0.4 after many steps of near-certain trust of 1), the exact posterior is carried
    by a tail the particles never represented: the effective sample size collapses and the
    particle means can stay off the exact ones for many steps, more so with sigma_t = 0.005,
    which moves particles slowly. On evidence the model itself could have produced, the means
    agree with the exact histogram recursion within a fraction of a posterior standard
    deviation (see tests/optimo/test_particle_accuracy.py). Memory is O(K N): the result keeps
    every step's particles and weights.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass

import numpy as np
from filterpy.monte_carlo import (
    multinomial_resample,
    stratified_resample,
    systematic_resample,
)
from scipy.special import logsumexp

from .beliefs import Belief, BeliefResult, ImpossibleEvidenceError, Prediction, moments
from .dbn import Network

log = logging.getLogger(__name__)

#: Names accepted by ``resampling``.
SCHEMES = ("systematic", "stratified", "residual", "multinomial")

_TAG_PRIOR, _TAG_STEP, _TAG_SMOOTH = 1, 2, 3
_CELLS = 2_000_000  # trajectory x particle cells evaluated at once by the smoother


# ----------------------------------------------------------------------------------------------
# resampling


def _with_global_seed(rng: np.random.Generator, func, *args):
    """Run ``func`` with the global numpy RNG seeded from ``rng``; restore the old state after."""
    saved = np.random.get_state()
    try:
        np.random.seed(int(rng.integers(2**32)))
        return func(*args)
    finally:
        np.random.set_state(saved)


def resample(weights: np.ndarray, scheme: str, rng: np.random.Generator) -> np.ndarray:
    """Indices of N particles drawn in proportion to ``weights`` with a filterpy scheme.

    Parameters
    ----------
    weights : (N,) float array
        Non-negative, finite, not all zero; need not sum to 1 (they are renormalised here).
    scheme : str
        ``"systematic"``, ``"stratified"``, ``"residual"`` or ``"multinomial"``.
    rng : numpy.random.Generator
        Source of randomness. filterpy draws from the global ``numpy.random`` state, so that
        state is seeded from ``rng`` for the call and restored afterwards.

    Returns
    -------
    (N,) int array of indices into ``weights``.

    Notes
    -----
    filterpy's systematic and stratified schemes walk the cumulative sum until it exceeds each
    sampling position and raise ``IndexError`` when the sum ends below the last position, which
    rounding makes possible for weights normalised in floating point. The rounding deficit is
    therefore added to the last particle of non-zero weight so that the cumulative sum ends
    strictly above 1. filterpy's ``residual_resample`` computes the residuals as
    ``weights - copies`` instead of ``N * weights - copies`` (rlabbe/filterpy#290) and is
    biased; the residual scheme here takes the deterministic copies itself and draws the
    remainder with filterpy's multinomial scheme on the correct residual weights.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"resampling must be one of {SCHEMES}, got {scheme!r}")
    w = np.array(weights, dtype=float)
    if w.ndim != 1 or w.size == 0:
        raise ValueError(f"weights must be a non-empty 1-D array, got shape {w.shape}")
    if not (np.all(np.isfinite(w)) and np.all(w >= 0)):
        raise ValueError("weights must be finite and non-negative")
    total = w.sum()
    if not total > 0:
        raise ValueError("weights are all zero")
    w /= total
    n = w.size
    if scheme == "residual":
        copies = np.floor(n * w).astype(np.int64)
        fixed = np.repeat(np.arange(n), copies)
        rest = n - fixed.size
        if rest == 0:
            return fixed
        residual = np.maximum(n * w - copies, 0.0)
        if not residual.sum() > 0:  # rounding left slots but no residual mass: use w itself
            residual = w
        extra = _with_global_seed(rng, multinomial_resample, residual / residual.sum())
        return np.concatenate([fixed, np.asarray(extra[:rest], dtype=np.int64)])
    nonzero = np.flatnonzero(w)
    cum_end = float(np.cumsum(w)[-1])
    if cum_end <= 1.0:
        w[nonzero[-1]] += (1.0 - cum_end) + 8.0 * np.finfo(float).eps
    func = {"systematic": systematic_resample, "stratified": stratified_resample,
            "multinomial": multinomial_resample}[scheme]
    idx = np.asarray(_with_global_seed(rng, func, w), dtype=np.int64)
    if idx.shape != (n,) or idx.min() < 0 or idx.max() >= n:  # defensive: never index garbage
        raise FloatingPointError(f"{scheme} resampling returned invalid indices")
    return idx


# ----------------------------------------------------------------------------------------------
# helpers


def _digest(*arrays: np.ndarray) -> int:
    """A 128-bit integer fingerprint of the bytes of ``arrays``."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return int.from_bytes(h.digest(), "little")


def _stream(base: int, tag: int, *arrays: np.ndarray) -> np.random.Generator:
    key = [base, tag] + ([_digest(*arrays)] if arrays else [])
    return np.random.default_rng(np.random.SeedSequence(key))


def _draw(weights: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """Multinomial draw of ``size`` indices in proportion to ``weights`` (never a zero weight)."""
    cs = np.cumsum(weights)
    u = (1.0 - rng.random(size)) * cs[-1]          # in (0, total]
    return np.minimum(np.searchsorted(cs, u, side="left"), weights.size - 1)


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


@dataclass
class _Forward:
    """Everything the forward pass leaves behind.

    points, logw : (K+1, N) particle positions and normalised log-weights; row 0 is the prior.
    ancestors : (K, N) index into row k of the particle that row k+1's particle was drawn from.
    """

    points: np.ndarray
    logw: np.ndarray
    ancestors: np.ndarray
    loglik: float
    probs: np.ndarray | None


# ----------------------------------------------------------------------------------------------
# backend


class ParticleBackend:
    """Sequential Monte Carlo inference with ``particles`` particles.

    Parameters
    ----------
    particles : int
        Number of particles N (>= 2).
    seed : int or None
        Seed of all randomness; None draws fresh entropy on every call.
    resample_threshold : float
        Resample before a step when the effective sample size is below this fraction of N
        (0 never resamples, 1 resamples whenever the weights are unequal).
    resampling : str
        filterpy scheme: ``"systematic"`` (default), ``"stratified"``, ``"residual"`` or
        ``"multinomial"``.
    smoother_trajectories : int
        Number M of backward trajectories drawn by the smoother; its cost per step is O(M N).
    """

    kind = "particles"

    def __init__(self, particles: int = 2000, seed: int | None = None,
                 resample_threshold: float = 0.5, resampling: str = "systematic",
                 smoother_trajectories: int = 200) -> None:
        self.particles = _check_int("particles", particles, 2)
        if seed is not None:
            seed = _check_int("seed", seed, 0)
        self.seed = seed
        try:
            thr = float(resample_threshold)
        except (TypeError, ValueError):
            thr = float("nan")
        if not 0.0 <= thr <= 1.0:
            raise ValueError(f"resample_threshold must be in [0, 1], got {resample_threshold!r}")
        self.resample_threshold = thr
        if resampling not in SCHEMES:
            raise ValueError(f"resampling must be one of {SCHEMES}, got {resampling!r}")
        self.resampling = resampling
        self.smoother_trajectories = _check_int("smoother_trajectories",
                                                smoother_trajectories, 1)

    def settings(self) -> dict:
        """JSON-able settings; ``ParticleBackend(**settings-without-"backend")`` rebuilds it."""
        return {"backend": "particles", "particles": self.particles, "seed": self.seed,
                "resample_threshold": self.resample_threshold, "resampling": self.resampling,
                "smoother_trajectories": self.smoother_trajectories}

    def __repr__(self) -> str:
        return f"ParticleBackend(particles={self.particles}, seed={self.seed})"

    def _base(self) -> int:
        return self.seed if self.seed is not None else int(np.random.SeedSequence().entropy)

    # public API -------------------------------------------------------------------------------

    def prior(self, prior: Belief | None) -> Belief:
        """The prior as N particles.

        None gives N uniform draws on [0, 1]; a histogram belief gives draws of bins by their
        probability, uniform within the bin; a particle belief of N particles is used as it is,
        one of another size is resampled (multinomially) to N equally weighted particles.
        """
        return self._prior(prior, self._base())

    def _prior(self, prior: Belief | None, base: int) -> Belief:
        n = self.particles
        if prior is None:
            rng = _stream(base, _TAG_PRIOR)
            return Belief(rng.random(n), np.full(n, 1.0 / n), "particles")
        if not isinstance(prior, Belief):
            # the project reports every bad input as a ValueError
            raise ValueError(  # noqa: TRY004
                f"prior must be an optimo.Belief or None, got {type(prior).__name__}")
        rng = _stream(base, _TAG_PRIOR, prior.points, prior.weights)
        if prior.kind == "histogram":
            bins = prior.points.size
            idx = _draw(prior.weights, n, rng)
            pts = np.minimum((idx + rng.random(n)) / bins, 1.0)
            return Belief(pts, np.full(n, 1.0 / n), "particles", prior.p)
        if prior.points.size == n:
            return Belief(prior.points, prior.weights, "particles", prior.p)
        idx = _draw(prior.weights, n, rng)
        return Belief(prior.points[idx], np.full(n, 1.0 / n), "particles", prior.p)

    def filter(self, net: Network, prior: Belief | None = None) -> BeliefResult:
        """Filtered beliefs (eq 5.6) of every step; see the module notes."""
        fw = self._forward(net, prior, self._base())
        w = np.exp(fw.logw)
        mean, std = moments(fw.points[1:], w[1:])
        return BeliefResult(mean=mean, std=std, loglik=fw.loglik,
                            last=Belief(fw.points[-1], w[-1], "particles"), smoothed=False,
                            particles=fw.points[1:], weights=w[1:])

    def smooth(self, net: Network, prior: Belief | None = None) -> BeliefResult:
        """Smoothed beliefs (eq 5.7) by forward filtering and backward simulation.

        ``particles`` are the filter particles of each step and ``weights`` their smoothed
        marginal weights; ``initial`` is the smoothed belief over t_0 on the prior particles.
        The forward pass is the one :meth:`filter` makes, so ``loglik`` equals its value.
        """
        base = self._base()
        fw = self._forward(net, prior, base)
        sw = self._backward(net, fw, base)
        mean, std = moments(fw.points[1:], sw[1:])
        last_w = np.exp(fw.logw[-1])
        return BeliefResult(mean=mean, std=std, loglik=fw.loglik,
                            last=Belief(fw.points[-1], last_w, "particles"), smoothed=True,
                            initial=Belief(fw.points[0], sw[0], "particles"),
                            particles=fw.points[1:], weights=sw[1:])

    def predict(self, net: Network, target: str, prior: Belief | None = None) -> Prediction:
        """Predictive distribution of observation ``target`` on every step (eq 5.8)."""
        obs = net.observation(target)
        fw = self._forward(net.without(target), prior, self._base(), target=obs)
        probs = fw.probs
        mle = obs.outcomes[np.argmax(probs, axis=1)]
        return Prediction(target=target, outcomes=np.array(obs.outcomes, dtype=float),
                          probs=probs, mle=mle, loglik=fw.loglik)

    # forward pass -----------------------------------------------------------------------------

    @staticmethod
    def _seen(net: Network) -> list[tuple[object, np.ndarray]]:
        return [(o, ~np.isnan(np.asarray(o.values, dtype=float))) for o in net.observations]

    @staticmethod
    def _log_obs(seen, k: int, t, t_prev, pairwise_only: bool = False):
        """Sum of the log-factors of the observations present on step k at (t, t_prev)."""
        total = 0.0
        for o, present in seen:
            if not present[k] or (pairwise_only and not o.pairwise):
                continue
            lf = np.asarray(o.log_factor(o.values[k], t, t_prev, k), dtype=float)
            if np.isnan(lf).any():
                raise FloatingPointError(f"step {k}: observation {o.name!r} gave a NaN "
                                         "log-likelihood")
            total = total + lf
        return total

    @staticmethod
    def _impossible(net: Network, k: int) -> None:
        seen = {o.name: float(o.values[k]) for o in net.observations
                if not np.isnan(o.values[k])}
        raise ImpossibleEvidenceError(
            f"step {k}: the evidence {seen} has zero probability for every trust particle "
            "under these parameters", k)

    def _forward(self, net: Network, prior: Belief | None, base: int,
                 target=None) -> _Forward:
        n, K = self.particles, net.steps
        start = self._prior(prior, base)
        points = np.empty((K + 1, n))
        logw = np.empty((K + 1, n))
        ancestors = np.empty((K, n), dtype=np.int32)
        points[0] = start.points
        with np.errstate(divide="ignore"):
            logw[0] = np.log(start.weights)
        seen = self._seen(net)
        probs = None if target is None else np.empty((K, np.size(target.outcomes)))
        outcomes = None if target is None else np.asarray(target.outcomes, dtype=float)
        loglik, resampled, min_ess = 0.0, 0, float(n)
        identity = np.arange(n)
        for k in range(K):
            x_prev = points[k]
            w_prev = np.exp(logw[k])
            rng = _stream(base, _TAG_STEP, x_prev)
            ess = 1.0 / float(np.sum((w_prev / w_prev.sum()) ** 2))
            min_ess = min(min_ess, ess)
            if ess < self.resample_threshold * n:
                idx = resample(w_prev, self.resampling, rng)
                lw_src = np.full(n, -np.log(n))
                resampled += 1
            else:
                idx, lw_src = identity, logw[k]
            src = x_prev[idx]
            x_new = np.asarray(net.transition.sample(src, k, rng), dtype=float)
            if x_new.shape != (n,) or not np.all((x_new >= 0.0) & (x_new <= 1.0)):
                raise FloatingPointError(f"step {k}: the transition returned samples outside "
                                         "[0, 1] or of the wrong shape")
            lw = lw_src + self._log_obs(seen, k, x_new, src)
            top = float(lw.max())
            if not np.isfinite(top):
                self._impossible(net, k)
            inc = top + float(np.log(np.sum(np.exp(lw - top))))
            loglik += inc
            lw = lw - inc
            points[k + 1], logw[k + 1], ancestors[k] = x_new, lw, idx
            if target is not None:
                lf = np.asarray(target.log_factor(outcomes[:, None], x_new[None, :],
                                                  src[None, :], k), dtype=float)
                with np.errstate(invalid="ignore", divide="ignore"):
                    q = logsumexp(lw[None, :] + lf, axis=1)
                q = np.where(np.isnan(q), -np.inf, q)
                qmax = q.max()
                if np.isfinite(qmax):
                    e = np.exp(q - qmax)
                    probs[k] = e / e.sum()
                else:
                    probs[k] = 1.0 / outcomes.size
        log.debug("particle filter: %d steps, %d particles, %d resamplings, min ESS %.1f",
                  K, n, resampled, min_ess)
        return _Forward(points, logw, ancestors, loglik, probs)

    # backward pass ----------------------------------------------------------------------------

    def _backward(self, net: Network, fw: _Forward, base: int) -> np.ndarray:
        """Smoothed marginal weights (K+1, N) on the filter particles, by FFBSi."""
        K, n = fw.ancestors.shape[0], self.particles
        m = self.smoother_trajectories
        out = np.empty((K + 1, n))
        out[K] = np.exp(fw.logw[K])
        if K == 0:
            return out
        rng = _stream(base, _TAG_SMOOTH, fw.points[K])
        seen = self._seen(net)
        pair = [(o, s) for o, s in seen if o.pairwise]
        cur = _draw(out[K], m, rng)                       # index into points[k] per trajectory
        chunk = max(1, _CELLS // n)
        for k in range(K, 0, -1):
            x_prev, lw_prev = fw.points[k - 1], fw.logw[k - 1]
            xs = fw.points[k][cur]
            acc = np.zeros(n)
            nxt = np.empty(m, dtype=np.int64)
            for lo in range(0, m, chunk):
                rows = slice(lo, min(lo + chunk, m))
                t = xs[rows, None]
                a = (lw_prev[None, :]
                     + net.transition.log_density(t, x_prev[None, :], k - 1)
                     + self._log_obs(pair, k - 1, t, x_prev[None, :]))
                a = np.broadcast_to(a, (t.shape[0], n))
                top = a.max(axis=1)
                ok = np.isfinite(top)
                if ok.all():
                    p = np.exp(a - top[:, None])
                else:
                    p = np.zeros(a.shape)
                    p[ok] = np.exp(a[ok] - top[ok, None])
                    # a trajectory whose predecessors all vanished numerically keeps its
                    # ancestor (the particle it was propagated from in the forward pass)
                    bad = np.flatnonzero(~ok)
                    p[bad, fw.ancestors[k - 1][cur[rows][bad]]] = 1.0
                cs = np.cumsum(p, axis=1)
                total = cs[:, -1]
                acc += (1.0 / total) @ p
                u = (1.0 - rng.random(t.shape[0])) * total
                nxt[rows] = np.minimum((cs < u[:, None]).sum(axis=1), n - 1)
            out[k - 1] = acc / m
            cur = nxt
        return out


__all__ = ["SCHEMES", "ParticleBackend", "resample"]
