"""OPTIMo's four conditional probability distributions (thesis §5.2.2, eqs 5.1-5.4).

Each class implements one protocol of :mod:`optimo.dbn` and is bound to one evidence sequence.
:func:`build_network` assembles them into the OPTIMo network for an :class:`~optimo.Evidence`.

* :class:`TrustPropagation` -- eq 5.1, a Gaussian on t_k with mean
  t_{k-1} + w_tb + w_tp p_k + w_td (p_k - p_{k-1}) and s.d. sigma_t, truncated to [0, 1].
* :class:`RevertingPropagation` -- not in the thesis: eq 5.1 with mean reversion, the mean
  (1 - w_tr) t_{k-1} + w_tb + w_tp p_k + w_td (p_k - p_{k-1}); :func:`trust_propagation` picks
  it when ``w_tr`` is not 0 and eq 5.1 itself otherwise.
* :class:`Intervention` -- eq 5.2, logistic in (t_k, Δt_k, e_k).
* Beyond the thesis, ``w_ti`` adds w_ti i_k to the transition's mean (the intervention moves
  trust); eq 5.2 is then conditioned on t_{k-1} (``w_id = -w_it``, see :mod:`optimo.params`),
  the network is built only for evidence whose interventions are all observed, and
  :mod:`optimo.advice` sums hidden ones out.
* :class:`Critique` -- eq 5.3, two shifted sigmoids of Δt_k with a misclick floor b_c; the
  "unchanged" outcome takes the remaining mass.
* :class:`Feedback` -- eq 5.4, a Gaussian on f_k around t_k truncated to [0, 1].

All likelihoods are computed in log space so that the extreme weights of Table 5-1 never turn a
factor into 0 * inf.
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit, ndtr

from .evidence import Evidence
from .numerics import log1mexp, log_normal_mass, log_sigmoid
from .params import Params

_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)
_CRITIQUES = np.array([-1.0, 0.0, 1.0])
#: Grid on which trust feedback is predicted: centres of 100 equal bins of [0, 1] (§5.2.4).
FEEDBACK_GRID = (np.arange(100) + 0.5) / 100


def propagation_shift(params: Params, p: np.ndarray, p_prev0: float | None = None,
                      i: np.ndarray | None = None) -> np.ndarray:
    """Mean trust change per step, w_tb + w_tp p_k + w_td (p_k - p_{k-1}) (eq 5.1), plus
    w_ti i_k for the interventions ``i`` when ``params.w_ti`` is not 0.

    The step before the first one repeats the first performance (p_0 := p_1) unless
    ``p_prev0`` carries the performance of an earlier, already filtered window.
    """
    p = np.asarray(p, dtype=float)
    if p.size == 0:
        return p.copy()
    prev = np.concatenate([[p[0] if p_prev0 is None else p_prev0], p[:-1]])
    return mean_shift(params, p, prev, i)


def mean_shift(params: Params, p: np.ndarray, p_prev: np.ndarray,
               i: np.ndarray | None = None) -> np.ndarray:
    """w_tb + w_tp p_k + w_td (p_k - p_{k-1}) (+ w_ti i_k) for given inputs (eq 5.1).

    ``params`` may be anything with the weights as attributes, arrays included (the batched
    likelihood passes one column per restart). The intervention term is added only where
    ``params`` has a ``w_ti`` other than 0, and then every ``i`` must be observed.
    """
    shift = params.w_tb + params.w_tp * p + params.w_td * (p - p_prev)
    w_ti = getattr(params, "w_ti", 0.0)
    if np.any(np.asarray(w_ti) != 0.0):
        if i is None or np.isnan(i).any():
            raise ValueError("with w_ti != 0 the transition needs every intervention observed; "
                             "hidden interventions are summed out by optimo.advice")
        shift = shift + w_ti * np.asarray(i, dtype=float)
    return shift


def intervention_logit(params: Params, t, dt, e) -> np.ndarray:
    """w_ib + w_it t_k + w_id Δt_k + w_ie e_k, the logit of eq 5.2 (``params`` as above)."""
    return params.w_ib + params.w_it * t + params.w_id * dt + params.w_ie * e


class TrustPropagation:
    """Eq 5.1: t_k ~ N(t_{k-1} + shift_k, sigma_t) truncated to [0, 1]."""

    def __init__(self, shift: np.ndarray, sigma: float) -> None:
        self.shift = np.asarray(shift, dtype=float)
        self.sigma = float(sigma)

    def inputs(self) -> np.ndarray:
        return self.shift[:, None]

    def _bounds(self, t_prev, k):
        mu = np.asarray(t_prev) + self.shift[k]
        return mu, log_normal_mass(-mu / self.sigma, (1.0 - mu) / self.sigma)

    def log_mass(self, lo, hi, t_prev, k):
        mu, log_z = self._bounds(t_prev, k)
        return log_normal_mass((lo - mu) / self.sigma, (hi - mu) / self.sigma) - log_z

    def log_bin_mass(self, bins: int, dest: np.ndarray, k: np.ndarray) -> np.ndarray:
        """log P(t_k in bin dest | t_{k-1} = centre of bin j) on B equal bins of [0, 1].

        ``dest`` is (n, B, w): for each of n steps and each source bin j (axis 1), a window of
        w consecutive destination bins. The untruncated mass of a destination bin depends on
        the source only through d = dest - j, and the normaliser only on j, so both are
        evaluated once per distinct value.
        """
        rel, lo, log_g, log_z, win, clipped = self._kernel(bins, dest, k)
        out = win[:, None, :] - log_z[:, :, None]
        cfg, row, idx = clipped
        if cfg.size:
            out[cfg, row] = log_g[cfg[:, None], idx] - log_z[cfg, row][:, None]
        return out

    def scaled_bin_mass(self, bins: int, dest: np.ndarray,
                        k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The masses of :meth:`log_bin_mass` as (m, scale), mass = m * exp(scale), m <= 1.

        Built as an outer product of the kernel and the normalisers, without a logarithm or
        an exponential per pair; where the scale hides a tiny value the backend's log-space
        path (which uses :meth:`log_bin_mass`) takes over.
        """
        rel, lo, log_g, log_z, win, clipped = self._kernel(bins, dest, k)
        top_g = win.max(axis=1)
        low_z = log_z.min(axis=1)
        scale = top_g - low_z
        out = (np.exp(win - top_g[:, None])[:, None, :]
               * np.exp(low_z[:, None] - log_z)[:, :, None])
        cfg, row, idx = clipped
        if cfg.size:
            out[cfg, row] = np.exp(log_g[cfg[:, None], idx] - log_z[cfg, row][:, None]
                                   - scale[cfg][:, None])
        return out, scale

    def log_bin_kernel(self, bins: int, d: np.ndarray,
                       k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The two factors of :meth:`log_bin_mass`, which separates on B equal bins.

        log P(t_k in bin j + d | t_{k-1} = centre of bin j) = log_g[:, d] - log_z[:, j]: the
        untruncated mass of a bin depends on the source only through the bin difference d,
        and the truncation normaliser only on the source j.

        Parameters
        ----------
        bins : int
            Number of bins B.
        d : (D,) int array
            Bin differences (destination minus source).
        k : (n,) int array
            Steps.

        Returns
        -------
        log_g : (n, D) float array
        log_z : (n, B) float array
        """
        s = self.shift[np.asarray(k).reshape(-1)][:, None]
        d = np.asarray(d)
        log_g = log_normal_mass(((d - 0.5) / bins - s) / self.sigma,
                                ((d + 0.5) / bins - s) / self.sigma)
        mu = (np.arange(bins) + 0.5)[None, :] / bins + s
        log_z = log_normal_mass(-mu / self.sigma, (1.0 - mu) / self.sigma)
        return log_g, log_z

    def _kernel(self, bins: int, dest: np.ndarray, k: np.ndarray):
        k = np.asarray(k).reshape(-1)
        w = dest.shape[2]
        # windows are contiguous: d = dest - j runs from rel = dest[..., 0] - j upwards
        rel = dest[:, :, 0] - np.arange(bins)[None, :]
        lo, hi = int(rel.min()), int(rel.max()) + w - 1
        log_g, log_z = self.log_bin_kernel(bins, np.arange(lo, hi + 1), k)
        # Rows whose window is not clipped at 0 or 1 all see the same differences, so their
        # numerators are one slice of log_g; only the clipped rows need a gather.
        off = rel[:, bins // 2]
        win = np.take_along_axis(log_g, (off - lo)[:, None] + np.arange(w), axis=1)
        cfg, row = np.nonzero(rel != off[:, None])
        idx = (rel[cfg, row] - lo)[:, None] + np.arange(w)
        return rel, lo, log_g, log_z, win, (cfg, row, idx)

    def log_density(self, t, t_prev, k):
        mu, log_z = self._bounds(t_prev, k)
        z = (np.asarray(t) - mu) / self.sigma
        inside = (np.asarray(t) >= 0.0) & (np.asarray(t) <= 1.0)
        return np.where(inside, -0.5 * z * z - _LOG_SQRT_2PI - np.log(self.sigma) - log_z, -np.inf)

    def window(self, t_prev, k, tail):
        # Truncation only narrows the Gaussian's spread, so a symmetric interval around the
        # clipped mean that holds 1 - tail of the untruncated mass is enough.
        mu = np.asarray(t_prev) + self.shift[k]
        from scipy.special import ndtri

        half = -ndtri(tail / 2.0) * self.sigma
        return np.clip(mu, 0.0, 1.0), np.broadcast_to(half, np.shape(mu))

    def sample(self, t_prev, k, rng):
        from scipy.stats import truncnorm

        mu = np.asarray(t_prev, dtype=float) + self.shift[k]
        a, b = -mu / self.sigma, (1.0 - mu) / self.sigma
        return truncnorm.rvs(a, b, loc=mu, scale=self.sigma, random_state=rng)


class RevertingPropagation:
    """Eq 5.1 with mean reversion: t_k ~ N((1 - r) t_{k-1} + shift_k, sigma_t) on [0, 1].

    ``rate`` is r = ``w_tr`` in [0, 1] and ``shift_k`` the drift w_tb + w_tp p_k +
    w_td (p_k - p_{k-1}) of eq 5.1. Written as t_{k-1} + r (L_k - t_{k-1}) with
    L_k = shift_k / r, trust moves a fraction r of the way toward a level set by the performance
    in each window; under steady performance p it settles geometrically at
    L(p) = (w_tb + w_tp p) / r (truncated to [0, 1]) instead of drifting on by w_tb + w_tp p per
    window until it piles up at 0 or 1, as the thesis's random walk does.

    **Why this parametrisation.** The level-and-rate form t_{k-1} + kappa (L(p_k) - t_{k-1})
    with L(p) = a + b p has the same means, but it is singular at kappa = 0 (L is then not
    identified and the map to the thesis's weights divides by kappa), and its level weights
    mean something different from the thesis's drift weights. Here the mean is linear in
    (w_tb, w_tp, w_td, w_tr) together: r = 0 is eq 5.1 exactly and continuously, the drift
    weights keep their meaning (the mean change of trust from t_{k-1} = 0) and their prior,
    one parameter is added, and the gradient in r is the gradient in the mean times -t_{k-1}.

    The untruncated bin mass depends on the source bin j through (1 - r) c_j, not on the bin
    difference alone, so this class has no ``log_bin_kernel``: the histogram backend tabulates
    it over (source, destination) pairs, and the banded likelihood engine does not take it
    (see :class:`optimo.fitting.Objective`).
    """

    def __init__(self, shift: np.ndarray, sigma: float, rate: float) -> None:
        self.shift = np.asarray(shift, dtype=float)
        self.sigma = float(sigma)
        self.rate = float(rate)
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"reversion rate w_tr must be in [0, 1], got {rate!r}")

    def inputs(self) -> np.ndarray:
        return self.shift[:, None]

    def mean(self, t_prev, k) -> np.ndarray:
        """Untruncated mean (1 - r) t_{k-1} + shift_k."""
        return (1.0 - self.rate) * np.asarray(t_prev, dtype=float) + self.shift[k]

    def _bounds(self, t_prev, k):
        mu = self.mean(t_prev, k)
        return mu, log_normal_mass(-mu / self.sigma, (1.0 - mu) / self.sigma)

    def log_mass(self, lo, hi, t_prev, k):
        mu, log_z = self._bounds(t_prev, k)
        return log_normal_mass((lo - mu) / self.sigma, (hi - mu) / self.sigma) - log_z

    def log_bin_mass(self, bins: int, dest: np.ndarray, k: np.ndarray) -> np.ndarray:
        """log P(t_k in bin dest | t_{k-1} = centre of bin j) on B equal bins of [0, 1].

        ``dest`` is (n, B, w): for each of n steps and each source bin j (axis 1), w
        destination bins. The same numbers as :meth:`log_mass` at the bins' edges, computed
        with fewer logarithms (see :func:`_log_bin_masses`).
        """
        k = np.asarray(k).reshape(-1)
        mu = ((1.0 - self.rate) * (np.arange(bins) + 0.5) / bins)[None, :] + self.shift[k][:, None]
        log_z = log_normal_mass(-mu / self.sigma, (1.0 - mu) / self.sigma)          # (n, B)
        lo = (dest / bins - mu[:, :, None]) / self.sigma
        hi = ((dest + 1) / bins - mu[:, :, None]) / self.sigma
        return _log_bin_masses(lo, hi) - log_z[:, :, None]

    def log_density(self, t, t_prev, k):
        mu, log_z = self._bounds(t_prev, k)
        z = (np.asarray(t) - mu) / self.sigma
        inside = (np.asarray(t) >= 0.0) & (np.asarray(t) <= 1.0)
        return np.where(inside, -0.5 * z * z - _LOG_SQRT_2PI - np.log(self.sigma) - log_z, -np.inf)

    def window(self, t_prev, k, tail):
        # as for eq 5.1: truncation only narrows the spread around the clipped mean
        from scipy.special import ndtri

        mu = self.mean(t_prev, k)
        half = -ndtri(tail / 2.0) * self.sigma
        return np.clip(mu, 0.0, 1.0), np.broadcast_to(half, np.shape(mu))

    def sample(self, t_prev, k, rng):
        from scipy.stats import truncnorm

        mu = self.mean(t_prev, k)
        a, b = -mu / self.sigma, (1.0 - mu) / self.sigma
        return truncnorm.rvs(a, b, loc=mu, scale=self.sigma, random_state=rng)


def _log_bin_masses(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """log(Phi(hi) - Phi(lo)) for lo <= hi, as :func:`optimo.numerics.log_normal_mass`.

    The interval is mirrored to the lower side (a <= 0 there), where Phi(b) - Phi(a) is a
    difference of two lower tails that ``ndtr`` keeps to relative precision: the difference
    loses at most a factor Phi(b) / (Phi(b) - Phi(a)) of it, about 1 / (b - a) for intervals
    narrower than a standard deviation (30 eps for a bin a thirtieth of sigma_t wide).
    Where Phi(b) is below 1e-280 the logarithmic form takes over.
    """
    flip = lo > 0
    a = np.where(flip, -hi, lo)
    b = np.where(flip, -lo, hi)
    top = ndtr(b)
    with np.errstate(divide="ignore"):
        out = np.log(top - ndtr(a))
    far = ~(top > 1e-280)
    if far.any():
        out[far] = log_normal_mass(a[far], b[far])
    return out


def trust_propagation(params: Params, p: np.ndarray, p_prev0: float | None = None,
                      i: np.ndarray | None = None):
    """The transition CPD for performances ``p`` (and interventions ``i``, which it takes when
    ``params.w_ti`` is not 0): eq 5.1 (:class:`TrustPropagation`) when ``params.w_tr`` is 0,
    else :class:`RevertingPropagation`."""
    shift = propagation_shift(params, p, p_prev0, i)
    if params.w_tr == 0.0:
        return TrustPropagation(shift, params.sigma_t)
    return RevertingPropagation(shift, params.sigma_t, params.w_tr)


class Intervention:
    """Eq 5.2: P(i_k = 1 | t_k, t_{k-1}, e_k) = S(w_ib + w_it t_k + w_id Δt_k + w_ie e_k)."""

    name = "i"
    pairwise = True
    outcomes = np.array([0.0, 1.0])

    def __init__(self, values: np.ndarray, external: np.ndarray, params: Params) -> None:
        self.values = np.asarray(values, dtype=float)
        self.external = np.asarray(external, dtype=float)
        self.params = params

    def inputs(self):
        return self.external[:, None]

    def logit(self, t, t_prev, k):
        t = np.asarray(t)
        return intervention_logit(self.params, t, t - t_prev, self.external[k])

    def log_factor(self, value, t, t_prev, k):
        x = self.logit(t, t_prev, k)
        return log_sigmoid(np.where(np.asarray(value) > 0.5, x, -x))


class Critique:
    """Eq 5.3: trust-change critique c_k in {-1, 0, +1} given Δt_k = t_k - t_{k-1}."""

    name = "c"
    pairwise = True
    #: The factor depends on (t_k, t_{k-1}) only through their difference.
    difference_only = True
    outcomes = _CRITIQUES

    def __init__(self, values: np.ndarray, params: Params) -> None:
        self.values = np.asarray(values, dtype=float)
        self.o, self.kappa, self.beta = params.o_c, params.k_c, params.b_c

    def inputs(self):
        return np.zeros((self.values.size, 0))

    def log_probs(self, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """log P(c = -1), log P(c = 0), log P(c = +1) at trust change ``dt``."""
        dt = np.asarray(dt, dtype=float)
        up = self.kappa * (dt - self.o)
        down = self.kappa * (-dt - self.o)
        log_b = np.log(self.beta) if self.beta > 0 else -np.inf
        log_scale = np.log1p(-3.0 * self.beta) if self.beta < 1 / 3 else -np.inf
        lp_up = np.logaddexp(log_b, log_scale + log_sigmoid(up))
        lp_down = np.logaddexp(log_b, log_scale + log_sigmoid(down))
        # P(0) = b + (1 - 3b) (S(-up) - S(down)); S(-up) >= S(down) because o >= 0, and the
        # difference is taken in log space so steep sigmoids (k_c ~ 1e3) keep their precision.
        ls_neg_up, ls_down = log_sigmoid(-up), log_sigmoid(down)
        with np.errstate(invalid="ignore"):
            gap = ls_neg_up + log1mexp(np.minimum(ls_down - ls_neg_up, 0.0))
        gap = np.where(ls_neg_up > ls_down, gap, -np.inf)
        lp_zero = np.logaddexp(log_b, log_scale + gap)
        return lp_down, lp_zero, lp_up

    def log_factor(self, value, t, t_prev, k):
        dt = np.asarray(t) - t_prev
        value = np.asarray(value, dtype=float)
        if value.size and np.all(value == value.flat[0]):
            # one outcome for all: evaluate just its branch (the common case in the backends)
            v = value.flat[0]
            lp = self._log_up(dt) if v > 0.5 else self._log_up(-dt) if v < -0.5 else None
            if lp is not None:
                return np.broadcast_to(lp, np.broadcast_shapes(lp.shape, value.shape))
        lp_down, lp_zero, lp_up = self.log_probs(dt)
        return np.where(value > 0.5, lp_up, np.where(value < -0.5, lp_down, lp_zero))

    def log_prob_gradient(self, dt: np.ndarray, c: np.ndarray) -> np.ndarray:
        """d log P(c | Δt = dt) / d(o_c, k_c, b_c), shape (3, n), for outcomes ``c`` at ``dt``."""
        dt, c = np.asarray(dt, dtype=float), np.asarray(c, dtype=float)
        o, kappa, beta = self.o, self.kappa, self.beta
        s_up, s_dn = expit(kappa * (dt - o)), expit(kappa * (-dt - o))
        d_up, d_dn = s_up * (1 - s_up), s_dn * (1 - s_dn)
        scale = 1 - 3 * beta
        lp_dn, lp_zero, lp_up = self.log_probs(dt)
        # derivatives of P(+1) and P(-1); P(0) takes minus their sum
        up = np.stack([-scale * d_up * kappa, scale * d_up * (dt - o), 1 - 3 * s_up])
        dn = np.stack([-scale * d_dn * kappa, scale * d_dn * (-dt - o), 1 - 3 * s_dn])
        dp = np.where(c > 0.5, up, np.where(c < -0.5, dn, -(up + dn)))
        logp = np.where(c > 0.5, lp_up, np.where(c < -0.5, lp_dn, lp_zero))
        with np.errstate(over="ignore", invalid="ignore"):
            return np.nan_to_num(dp * np.exp(-logp), nan=0.0, posinf=0.0, neginf=0.0)

    def _log_up(self, dt: np.ndarray) -> np.ndarray:
        """log P(c = +1 | Δt = dt); log P(c = -1 | Δt) is the same at -dt."""
        log_b = np.log(self.beta) if self.beta > 0 else -np.inf
        log_scale = np.log1p(-3.0 * self.beta) if self.beta < 1 / 3 else -np.inf
        return np.logaddexp(log_b, log_scale + log_sigmoid(self.kappa * (dt - self.o)))


class Feedback:
    """Eq 5.4: f_k ~ N(t_k, sigma_f) truncated to [0, 1] (a density on f)."""

    name = "f"
    pairwise = False
    outcomes = FEEDBACK_GRID

    def __init__(self, values: np.ndarray, sigma: float) -> None:
        self.values = np.asarray(values, dtype=float)
        self.sigma = float(sigma)

    def inputs(self):
        return np.zeros((self.values.size, 0))

    def log_factor(self, value, t, t_prev, k):
        t = np.asarray(t, dtype=float)
        z = (np.asarray(value) - t) / self.sigma
        log_z = log_normal_mass(-t / self.sigma, (1.0 - t) / self.sigma)
        return -0.5 * z * z - _LOG_SQRT_2PI - np.log(self.sigma) - log_z


def build_network(params: Params, ev: Evidence, p_prev0: float | None = None):
    """The OPTIMo network (Fig. 5-1) for evidence ``ev`` under parameters ``params``."""
    from .dbn import Network

    transition = trust_propagation(params, ev.p, p_prev0, ev.i)
    return Network(transition, (
        Intervention(ev.i, ev.e, params),
        Critique(ev.c, params),
        Feedback(ev.f, params.sigma_f),
    ))
