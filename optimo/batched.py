"""OPTIMo's log-likelihood and its gradient for many parameter vectors at once.

Personalisation (:mod:`optimo.em`) climbs log P(evidence | Θ) from several starting points. On a
few hundred steps each evaluation is cheap arithmetic wrapped in a Python loop over the steps, so
evaluating the restarts one by one costs mostly interpreter time. This module runs R parameter
vectors through one forward-backward pass on the same B-bin histogram as
:class:`~optimo.HistogramBackend` (the same numbers, to about 1e-13), every array carrying a
leading restart axis.

The engine is eq 5.1 as the thesis has it: its layout needs a transition whose bin mass depends
on the source only through the bin difference, which the reverting transition of
:class:`optimo.cpds.RevertingPropagation` (``w_tr`` != 0) does not have. It takes no reversion
rate, and :class:`optimo.fitting.Objective` sends reverting fits to the dense engine or to the
exact backend.

**Layout.** A pass keeps the pairwise factor of a step on a band of bin differences: source bin
j and slot m stand for the destination j + lo + m, and the band [lo, lo + D) holds every
destination within reach of the truncated-normal transition of eq 5.1 (including the bins next to
0 and 1, where the mass piles up when the mean leaves [0, 1]). The forward sum over sources is
then a matrix product along a strided diagonal and the backward gather a sliding window; no index
arrays. The factors stay factored: the transition is a kernel over d (per step) divided by a
normaliser per source bin; the intervention factor (eq 5.2) is one table over (source bin, d) per
observed (i, e), shared by all steps; the critique factor (eq 5.3) multiplies the kernel; the
feedback factor (eq 5.4) multiplies the destination beliefs.

**Scaling.** Every table row is scaled to a maximum of 1 with its logarithm kept apart, and the
row scales and normalisers are folded into the source weights in log space each step, so the
largest weighted row of every forward sum is exactly 1. Where the factored pieces could still
underflow against each other (a mean far beyond 0 or 1, extreme weights such as Table 5-1's
w_id = -9887, a step-like critique), the step gets its full table in log space instead.

**Certified or refused.** The band drops at most ``tail`` of each source bin's transition mass;
:meth:`_Pass._cut_bound` bounds what that mass could have carried under the observations beyond
each band edge, and a step passes only if the bound is below 1e-12 of the step's likelihood. A
parameter vector that fails is run again with a wider band (``tails``, ending with the full
grid); one that still fails, or whose evidence has no mass left, is reported as not ``ok`` so
the caller can ask the exact backend. The gradient follows from Fisher's identity, as in
:func:`optimo.em.loglik_gradient`, from the pair posteriors of each step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from numpy.lib.stride_tricks import as_strided, sliding_window_view
from scipy.special import expit

from .beliefs import Belief
from .cpds import Critique, Feedback, intervention_logit, mean_shift
from .evidence import Evidence
from .numerics import log_normal_mass, log_sigmoid, phi_over_mass
from .params import PERSONAL, Params

#: Largest relative error a step may carry from the band before it is recomputed exactly.
_MAX_REL_ERROR = 1e-12
#: Largest number of (restart, step, bin) entries of one pass.
_TABLE_BUDGET = 4_000_000
#: How far (nats) a source row's best product of factored tables may lie below 1 before the
#: step gets a full table: doubles below exp(-708) are subnormal and imprecise, and they must
#: stay below exp(-40) of every row's best product.
_SAFE_RANGE = 650.0
#: Fixed cost of one pass in units of one restart's cost per band slot and bin (measured:
#: about 30 slots at 100 bins).
_PASS_COST = 3000


@dataclass(frozen=True)
class _Sequence:
    """The parameter-free structure of one evidence sequence."""

    inputs: np.ndarray      # (G, 2) distinct (p_k, p_{k-1})
    config: np.ndarray      # (K,) row of inputs of each step
    interv: np.ndarray      # (K,) -1 (no intervention observed) or 2 * i_k + e_k
    critique: np.ndarray    # (K,) -1 (none) or c_k + 1
    feedback: dict          # step -> (scaled feedback factor over bins (B,), its log-scale)
    alpha0: np.ndarray      # (B,) prior over t_0


class BatchedLikelihood:
    """log P(evidence | Θ) and its gradient in Θ for a batch of parameter vectors.

    Parameters
    ----------
    seqs : sequence of Evidence
        The evidence; the log-likelihood is summed over the sequences.
    bins : int
        Histogram bins B, as in :class:`~optimo.HistogramBackend`.
    sigma_t, sigma_f : float
        The fixed noise scales shared by every parameter vector.
    prior : Belief, optional
        Prior over t_0 for every sequence (uniform by default).
    tails : sequence of float
        Transition mass a source bin may lose outside its band, tried in turn: a parameter
        vector whose pass cannot be certified with one tail is run again with the next
        (a wider band). A tail of 0 is the full grid, which loses nothing.
    """

    def __init__(self, seqs: Sequence[Evidence], bins: int, sigma_t: float = 0.005,
                 sigma_f: float = 0.1, prior: Belief | None = None,
                 tails: Sequence[float] = (1e-30, 1e-100, 1e-250, 0.0)):
        if not tails or any(not 0 <= t < 1e-6 for t in tails):
            raise ValueError(f"tails must be numbers in [0, 1e-6), got {tails!r}")
        self.bins = B = int(bins)
        self.sigma_t, self.sigma_f = float(sigma_t), float(sigma_f)
        self.tails = tuple(float(t) for t in tails)
        self.centres = (np.arange(B) + 0.5) / B
        alpha0 = np.full(B, 1.0 / B) if prior is None else prior.histogram(B)
        p_prev0 = None if prior is None else prior.p
        self.seqs = [self._structure(s, alpha0, p_prev0) for s in seqs]

    def reach(self, tail: float) -> float:
        """Bins on either side of the mean that hold all but ``tail`` of a truncated normal,
        whether or not its mean lies inside [0, 1] (exp(-z^2 / 2) bounds both cases); the
        whole grid for a tail of 0."""
        if tail == 0:
            return float(self.bins)
        return math.sqrt(2.0 * math.log(1.0 / tail)) * self.sigma_t * self.bins

    def _structure(self, ev: Evidence, alpha0: np.ndarray, p_prev0) -> _Sequence:
        p = np.asarray(ev.p, dtype=float)
        prev = np.concatenate([[p[0] if p_prev0 is None else p_prev0], p[:-1]])
        inputs, config = np.unique(np.stack([p, prev], axis=1), axis=0, return_inverse=True)
        i, e, c = (np.asarray(x, dtype=float) for x in (ev.i, ev.e, ev.c))
        interv = np.where(np.isnan(i), -1, 2 * np.nan_to_num(i) + e).astype(int)
        crit = np.where(np.isnan(c), -1, np.nan_to_num(c) + 1).astype(int)
        feedback = {}
        obs = Feedback(ev.f, self.sigma_f)
        for k in np.flatnonzero(~np.isnan(ev.f)).tolist():
            logf = obs.log_factor(ev.f[k], self.centres, None, None)
            top = float(logf.max())
            feedback[k] = (np.exp(logf - top), top)
        return _Sequence(inputs, config.reshape(-1), interv, crit, feedback, alpha0)

    def __call__(self, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Log-likelihoods (R,), gradients (R, 10) in PERSONAL order, and ``ok`` flags (R,).

        ``thetas`` is (R, 10) in :data:`~optimo.PERSONAL` order. Where ``ok`` is False the other
        two outputs of that row are meaningless and the exact backend must be asked instead.
        """
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        R = thetas.shape[0]
        ll, grad, ok = np.zeros(R), np.zeros((R, len(PERSONAL))), np.ones(R, dtype=bool)
        for s in self.seqs:
            todo = np.flatnonzero(ok)            # rows refused on an earlier sequence stay so
            for tail in self.tails:
                passed = np.zeros(todo.size, dtype=bool)
                for rows in self._groups(s, thetas[todo], tail):
                    a, g, o = _Pass(self, s, thetas[todo[rows]], tail).run()
                    ll[todo[rows[o]]] += a[o]
                    grad[todo[rows[o]]] += g[o]
                    passed[rows] = o
                todo = todo[~passed]
                if todo.size == 0:
                    break
            ok[todo] = False
        return np.where(ok, ll, -np.inf), grad, ok

    def _groups(self, seq: _Sequence, thetas: np.ndarray, tail: float) -> list[np.ndarray]:
        """Split the restarts into groups whose bands are alike (one pass per group).

        A pass uses one band for all its restarts; one restart with an unusual trust drift
        would otherwise widen everybody's band. Groups also respect a memory budget.
        """
        lo, hi, _ = _band(seq, thetas, self.bins, self.reach(tail))
        width = hi - lo + 1
        cap = max(1, _TABLE_BUDGET // (max(seq.config.size, 1) * self.bins * 8))
        # restarts whose intervention logit spans a wide range over the band will need full
        # tables at many steps (see _Pass._step_kernels); keep them apart from the others
        steep = np.abs(thetas[:, 4] + thetas[:, 5]) * width / self.bins > 0.5 * _SAFE_RANGE
        # greedy: a restart joins a group if one pass over the widened band costs less than
        # a pass of its own (a pass costs about _PASS_COST / B band slots of overhead)
        groups: list[list[int]] = []
        for r in np.lexsort((width, steep)).tolist():
            for grp in groups:
                if steep[grp[0]] != steep[r] or len(grp) == cap:
                    continue
                now = max(hi[grp]) - min(lo[grp]) + 1
                union = max(hi[grp].max(), hi[r]) - min(lo[grp].min(), lo[r]) + 1
                if (len(grp) + 1) * union <= len(grp) * now + width[r] + _PASS_COST / self.bins:
                    grp.append(r)
                    break
            else:
                groups.append([r])
        return [np.array(sorted(g)) for g in groups]


def _band(seq: _Sequence, thetas: np.ndarray, bins: int, reach: float):
    """Lowest and highest bin difference (R,) that each restart's band must hold, and shifts.

    The band holds every destination within ``reach`` bins of a source's mean (the source plus
    its shift), and the bins between the source and the nearest end of [0, 1], where the mass
    piles up when the mean leaves [0, 1].
    """
    shift = mean_shift(_weights(thetas, 1), seq.inputs[:, 0], seq.inputs[:, 1])   # (R, G)
    sb = shift * bins
    lo = np.floor(np.minimum(sb.min(axis=1), 0.0) - 0.5 - reach).astype(int)
    hi = np.ceil(np.maximum(sb.max(axis=1), 0.0) + 0.5 + reach).astype(int)
    return np.maximum(lo, 1 - bins), np.minimum(hi, bins - 1), shift


class _Pass:
    """One forward-backward pass of one sequence for a batch of R parameter vectors.

    The factors stay factored: the transition is a kernel over the bin difference d (per
    configuration) over a normaliser per source bin, the intervention factor a table over
    (source bin, d) per observed (i, e), the critique factor a vector over d. One band
    [lo, lo + D) of differences serves every step and restart, so the intervention tables are
    the same arrays at every step.
    """

    def __init__(self, lik: BatchedLikelihood, seq: _Sequence, thetas: np.ndarray,
                 tail: float):
        self.lik, self.seq, self.theta, self.tail = lik, seq, thetas, tail
        self.reach = lik.reach(tail)
        B, sigma = lik.bins, lik.sigma_t
        R, G = thetas.shape[0], len(seq.inputs)
        lo, hi, shift = _band(seq, thetas, B, self.reach)
        sb = shift * B
        self.lo = int(lo.min())
        self.D = int(hi.max()) - self.lo + 1
        d = self.lo + np.arange(self.D)
        self.dt = d / B
        # eq 5.1: the mass of bin j + d from the centre of j depends on (shift, d) only
        a = ((d - 0.5) / B - shift[:, :, None]) / sigma
        b = ((d + 0.5) / B - shift[:, :, None]) / sigma
        log_kernel = log_normal_mass(a, b)                                        # (R, G, D)
        self.dkernel = (phi_over_mass(a, log_kernel) - phi_over_mass(b, log_kernel)) / sigma
        # normalisers: 1 to within `tail` away from the ends of [0, 1], exact near them
        edge = min(B // 2, int(math.ceil(self.reach + np.abs(sb).max())) + 2)
        rows = np.unique(np.concatenate([np.arange(edge), np.arange(B - edge, B)]))
        mu = lik.centres[rows][None, None, :] + shift[:, :, None]
        a0, a1 = -mu / sigma, (1.0 - mu) / sigma
        log_z = log_normal_mass(a0, a1)
        self.log_z = np.zeros((R, G, B))
        self.log_z[:, :, rows] = log_z
        self._rows = rows
        self._dlog_z = (phi_over_mass(a0, log_z) - phi_over_mass(a1, log_z)) / sigma  # (R,G,E)
        # destinations j + d outside [0, 1] carry no mass
        dest = np.arange(B)[:, None] + d[None, :]
        self.outside = (dest < 0) | (dest >= B)                                   # (B, D)
        self._intervention_tables()
        self._step_kernels(log_kernel)

    def _intervention_tables(self) -> None:
        """Eq 5.2 over (source bin, band slot) for each observed (i, e), rows scaled to max 1."""
        th, centres = self.theta, self.lik.centres
        R, B = th.shape[0], self.lik.bins
        codes = self.seq.interv
        # index 4 = unobserved intervention (factor 1 inside [0, 1]); only codes that occur
        # are filled
        present = np.unique(np.where(codes >= 0, codes, 4))
        self.log_table = np.empty((R, 5, B, self.D))
        self.log_table[:, present] = np.where(self.outside, -np.inf, 0.0)
        self.slope_ratio = np.zeros((R, 5, B, self.D))
        t = centres[:, None] + self.dt[None, :]      # t_k at the destination bin
        for code in present[present < 4].tolist():
            i, e = divmod(code, 2)
            sign = 1.0 if i == 1 else -1.0
            x = sign * intervention_logit(_weights(th, 2), t, self.dt, e)
            self.log_table[:, code] = np.where(self.outside, -np.inf, log_sigmoid(x))
            # d log S(x) / d(logit) = sign S(-x)
            self.slope_ratio[:, code] = sign * expit(-x)
        self.row_scale = np.zeros((R, 5, B))
        self.table = np.zeros((R, 5, B, self.D))
        self.slope_table = np.zeros((R, 5, B, self.D))
        self.table_range = np.zeros((R, 5))    # dynamic range (nats) over the in-range band
        inside = ~self.outside
        for code in present.tolist():
            logi = self.log_table[:, code]
            self.row_scale[:, code], self.table[:, code] = _row_scaled(logi)
            self.slope_table[:, code] = self.table[:, code] * self.slope_ratio[:, code]
            low = np.min(logi, axis=2, where=inside, initial=np.inf)
            self.table_range[:, code] = np.max(self.row_scale[:, code] - low, axis=1)

    def _step_kernels(self, log_kernel: np.ndarray) -> None:
        """Per step: transition kernel times critique factor over the band, scaled to max 1.

        A shared kernel cannot represent a step where some source row's largest product of
        kernel and intervention factor lies more than _SAFE_RANGE nats below the scales (a
        mean far beyond 0 or 1, or extreme weights): that row's products could underflow.
        Such a "wide" step gets its full pairwise table instead, built in log space with
        every row scaled to a maximum of 1 (:meth:`_step_table`).
        """
        seq, th = self.seq, self.theta
        R = th.shape[0]
        log_crit = np.zeros((R, 4, self.D))          # index 3 = no critique
        for r in range(R):
            log_crit[r, :3] = _critique(th[r]).log_probs(self.dt)
        crit = np.where(seq.critique >= 0, seq.critique, 3)
        logkc = log_kernel[:, seq.config] + log_crit[:, crit]           # (R, K, D)
        top = logkc.max(axis=2)
        top = np.where(np.isfinite(top), top, 0.0)
        # A source row's entries matter down to its own largest one; the rows that see the
        # smallest part of the kernel are those next to 0 and 1, whose destinations lie on
        # one side of d = 0 only. How far their best kernel value is below the kernel's peak:
        zero = -self.lo
        with np.errstate(invalid="ignore"):
            kc_range = np.maximum(top - logkc[:, :, :zero + 1].max(axis=2),
                                  top - logkc[:, :, zero:].max(axis=2))            # (R, K)
        kc_range = np.where(np.isfinite(kc_range), kc_range, np.inf)
        self.kc = np.ascontiguousarray(np.exp(logkc - top[:, :, None]).transpose(1, 0, 2))
        self.kc_scale = top.T                                                      # (K, R)
        g, code = seq.config, np.where(seq.interv >= 0, seq.interv, 4)
        self.src = (self.row_scale[:, code] - self.log_z[:, g]).transpose(1, 0, 2)  # (K, R, B)
        self.code = code
        self.logkc = logkc
        self.wide = (kc_range + self.table_range[:, code] > _SAFE_RANGE).any(axis=0)
        # that test is conservative; for the steps it flags, look at each source row's best
        # product itself (the kernel at its band slots times the row's intervention factor)
        for k in np.flatnonzero(self.wide).tolist():
            logi = self.log_table[:, code[k]] - self.row_scale[:, code[k], :, None]
            best = np.max(logi + (logkc[:, k] - top[:, k, None])[:, None, :], axis=2)
            # rows no observation allows (scale -inf) carry no mass and do not count
            best = np.where(np.isfinite(self.row_scale[:, code[k]] - self.log_z[:, g[k]]),
                            best, 0.0)
            self.wide[k] = bool(np.min(best) < -_SAFE_RANGE)
        self.kc[self.wide], self.kc_scale[self.wide] = 1.0, 0.0
        self._wide_tables: dict = {}

    def _step_table(self, k: int):
        """Step k's table over (restart, source, slot), its slope table (None without an
        observed intervention), and for a wide step the log row scales that replace src[k].

        Wide steps are built here, one at a time: small arrays that stay in cache are far
        faster than one table for all steps."""
        code = self.code[k]
        if not self.wide[k]:
            slope = None if code == 4 else self.slope_table[:, code]
            return self.table[:, code], slope, None
        if k in self._wide_tables:        # built by the forward pass, reused by the backward
            return self._wide_tables.pop(k)
        g = self.seq.config[k]
        logm = self.logkc[:, k, None, :] + self.log_table[:, code]
        logm -= self.log_z[:, g, :, None]
        scale, table = _row_scaled(logm)
        slope = None if code == 4 else table * self.slope_ratio[:, code]
        self._wide_tables[k] = (table, slope, scale)
        return table, slope, scale

    def log_z_slope(self, config: np.ndarray) -> np.ndarray:
        """d log normaliser / d shift per (restart, step, source bin); 0 away from the edges."""
        out = np.zeros((self.theta.shape[0], config.size, self.lik.bins))
        out[:, :, self._rows] = self._dlog_z[:, config]
        return out

    def run(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        seq, lik = self.seq, self.lik
        R, B, D, K = self.theta.shape[0], lik.bins, self.D, seq.config.size
        self.pad = pad = D + abs(self.lo) + 1
        gp = np.zeros((R, B + 2 * pad, D))
        sr, sj, sm = gp.strides
        # destination b gathers source j = b - lo - m from slot m
        diag = as_strided(gp[:, pad - self.lo:], shape=(R, B, D), strides=(sr, sj, sm - sj))
        mid = gp[:, pad:pad + B]
        alphas = np.empty((K + 1, R, B))
        alphas[0] = seq.alpha0
        weights = np.empty((K, R, B))
        tots = np.empty((K, R))
        f_scale = np.zeros(K)                 # log-scale of the feedback factor per step
        kc = self.kc[:, :, :, None]
        top = np.empty((K, R))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for k in range(K):
                table, _, scale = self._step_table(k)
                if scale is not None:
                    self.src[k] = scale
                # source weights alpha x exp(src), relative to the largest
                la = np.log(alphas[k])
                la += self.src[k]
                top[k] = la.max(axis=1)
                for attempt in range(2):
                    np.exp(la - top[k][:, None], out=weights[k])
                    np.multiply(weights[k][:, :, None], table, out=mid)
                    pred = np.matmul(diag, kc[k])[:, :, 0]
                    if k in seq.feedback:
                        factor, f_scale[k] = seq.feedback[k]
                        pred *= factor
                    tot = pred.sum(axis=1)
                    if attempt or np.all(tot > 1e-100):
                        break
                    # the heaviest source adds little: scale by each row's contribution
                    # (weight times its factors summed over the band) instead, so that the
                    # largest contributes 1 and the total stays clear of the underflow range
                    top[k] = (la + np.log(np.matmul(table, kc[k])[:, :, 0])).max(axis=1)
                tots[k] = tot
                np.divide(pred, tot[:, None], out=alphas[k + 1])
            log_steps = top + self.kc_scale + f_scale[:, None] + np.log(tots)
        # at most tail of each source's mass, times factors of at most 1 (feedback: its scale)
        bounds = np.full((K, R), -np.inf if self.tail == 0 else math.log(self.tail))
        bounds += f_scale[:, None]
        # a step whose evidence had no mass left (impossible, or underflow inside the scaled
        # product) cannot be used at all
        ok = np.isfinite(log_steps).all(axis=0)
        if not ok.all():                      # keep the failed rows finite; they are dropped
            alphas[:, ~ok] = 1.0 / B
            weights[:, ~ok] = 1.0
        loglik = np.where(ok, log_steps.sum(axis=0), -np.inf)
        grad, norms = self._backward(alphas, weights)
        # What the band cut at step k, forward or backward, is at most exp(bounds - log_step)
        # of the step's likelihood, and what underflowed (terms below the smallest normal
        # double, which lose their precision, relative to a largest term of 1) at most
        # B * D * 2**-1022 / tot of it. Their share
        # of the whole likelihood is that times max beta / E_filter[beta] = tots / norms,
        # which is large exactly when later evidence favours the states that were lost. The
        # first-order relative error of the likelihood is the sum of the shares over steps.
        lost_underflow = math.log(B * D) - 708.4 - np.log(tots)

        def certified(bounds):
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                share = (np.exp(bounds - log_steps) + np.exp(lost_underflow)) * tots / norms
                return np.nan_to_num(share, nan=np.inf).sum(axis=0) <= _MAX_REL_ERROR

        good = certified(bounds)              # the plain bound usually suffices
        if not good[ok].all():                # else the factors beyond the band's edges
            good = certified(f_scale[:, None] + self._cut_bound(alphas[:-1]))
        with np.errstate(invalid="ignore"):
            ok &= good & np.all((norms > 0) & np.isfinite(norms), axis=0)
        ok &= np.isfinite(grad).all(axis=1)
        return loglik, np.where(ok[:, None], grad, 0.0), ok

    def _cut_bound(self, alphas: np.ndarray) -> np.ndarray:
        """Log of an upper bound (K, R) on the mass each step loses outside the band.

        Beyond the band a source bin has at most ``tail`` of its transition mass, and there
        the intervention and critique factors are monotone in d (the feedback factor is
        unimodal), so the largest factor beyond each edge is at a known place. Where the log
        factors grow by g < z per sigma_t of trust change (z = the band's reach in sigma_t),
        the Gaussian tail tilted by that growth still holds at most ``tail`` of the mass, so
        the factor at the first bin beyond the edge bounds the loss more tightly. All of it
        in log space: the factors beyond the band can be far below the smallest double.
        """
        seq, lik, th = self.seq, self.lik, self.theta
        B, R, K = lik.bins, th.shape[0], seq.config.size
        if self.tail == 0:                    # the full grid: nothing is cut
            return np.full((K, R), -np.inf)
        j = np.arange(B)
        # first and last in-range bin difference beyond each edge, and whether there is one
        sides = [(np.full(B, self.lo - 1), -j), (np.full(B, self.lo + self.D), B - 1 - j)]
        none = np.where(np.stack([sides[0][1] <= sides[0][0], sides[1][0] <= sides[1][1]]),
                        0.0, -np.inf)[:, None, :]                        # (2, 1, B)
        z = self.reach / (lik.sigma_t * B)
        slope = np.abs(th[:, 4] + th[:, 5]) + th[:, 8]               # per unit of trust
        f_slope = 1.0 / lik.sigma_f ** 2 + 1.0 / lik.sigma_f

        def interv(code):
            if code < 0:
                return np.zeros((2, R, B)) + none, np.zeros((2, R, B)) + none
            sign = 1.0 if code // 2 else -1.0
            w = _weights(th, 1)
            at = [log_sigmoid(sign * intervention_logit(w, lik.centres + dd / B, dd / B, code % 2))
                  for side in sides for dd in side]
            edge = np.stack([at[0], at[2]]) + none
            return edge, np.maximum(edge, np.stack([at[1], at[3]]) + none)

        crit_edge, crit_sup = np.zeros((4, 2, R)), np.zeros((4, 2, R))   # index 3 = none
        ends = np.array([self.lo - 1, 1 - B, self.lo + self.D, B - 1]) / B
        for r in range(R):
            lp = np.stack(_critique(th[r]).log_probs(ends))
            crit_edge[:3, :, r] = lp[:, [0, 2]]
            crit_sup[:3, :, r] = np.maximum(lp[:, [0, 2]], lp[:, [1, 3]])

        with np.errstate(divide="ignore"):
            log_alpha = np.log(alphas)
        crit_k = np.where(seq.critique >= 0, seq.critique, 3)
        near = np.full((K, R), -np.inf)
        for code in np.unique(seq.interv).tolist():
            i_edge, i_sup = interv(code)
            for c in np.unique(crit_k[seq.interv == code]).tolist():
                edge = i_edge + crit_edge[c][:, :, None]
                sup = i_sup + crit_sup[c][:, :, None]
                steps = np.flatnonzero((seq.interv == code) & (crit_k == c))
                plain = [k for k in steps.tolist() if k not in seq.feedback]
                if plain:
                    row = self._tighter(edge, sup, slope * lik.sigma_t, z)
                    near[plain] = _log_sum(log_alpha[plain][:, None] + row[None], axis=(1, 3))
                for k in (k for k in steps.tolist() if k in seq.feedback):
                    f_edge, f_sup = self._feedback_beyond(seq.feedback[k][0], sides)
                    row = self._tighter(edge + f_edge[:, None], sup + f_sup[:, None],
                                        (slope + f_slope) * lik.sigma_t, z)
                    near[k] = _log_sum(log_alpha[k][None] + row, axis=(0, 2))
        return math.log(self.tail) + near

    def _tighter(self, edge, sup, growth, z):
        """Per-row log bound: the factor at the first bin beyond the edge where the tilted-tail
        bound applies (log factors growing by less than z per sigma_t), else the largest one.

        For a bin q places beyond the edge the factor is at most edge * exp(g x) for any x in
        the bin (x in units of sigma_t from the start of the first bin), and the Gaussian tail
        tilted by exp(g x) from a distance a >= z >= g holds exp(-a^2 / 2) <= tail."""
        return np.where((growth <= z)[None, :, None], np.minimum(edge, sup), sup)

    def _feedback_beyond(self, factor, sides):
        """Log scaled feedback factor at the first bin beyond each edge and its largest value
        beyond it (2, B): it is unimodal in t_k, so the largest is the one nearest its peak."""
        B, j, peak = self.lik.bins, np.arange(self.lik.bins), int(np.argmax(factor))
        with np.errstate(divide="ignore"):
            log_f = np.log(factor)
        edge, sup = np.empty((2, B)), np.empty((2, B))
        for side, (first, last) in enumerate(sides):
            a = np.clip(j + np.minimum(first, last), 0, B - 1)
            b = np.clip(j + np.maximum(first, last), 0, B - 1)
            edge[side] = log_f[np.clip(j + first, 0, B - 1)]
            sup[side] = log_f[np.clip(peak, a, b)]
        return edge, sup

    def _backward(self, alphas, weights) -> tuple[np.ndarray, np.ndarray]:
        """Gradient (R, 10) and, per step, the posterior normaliser sum(pred * beta) (K, R)
        in the forward's scaled units (beta scaled to a maximum of 1)."""
        seq, lik = self.seq, self.lik
        R, B, D, K = self.theta.shape[0], lik.bins, self.D, seq.config.size
        pad = self.pad
        bp = np.zeros((R, B + 2 * pad))
        windows = sliding_window_view(bp, D, axis=1)[:, pad + self.lo:pad + self.lo + B]
        both = np.empty((2, R, B, D))        # factor x beta, and slope x factor x beta
        pair = np.zeros((K, 2, R, 1, D))     # posterior per bin difference, and its slope part
        slope_src = np.zeros((K, R, B))      # intervention slope part per source bin
        joint = np.empty((K, R, B))          # unnormalised posterior of t_{k-1}
        norms = np.empty((K, R))
        # Every state keeps its beta, even one the filter has lost (alpha = 0 through the band
        # or underflow): if later evidence favours it enough to matter, the relevant states'
        # betas fall out of range, E_filter[beta] collapses, and the pass is refused (run()).
        beta = bp[:, pad:pad + B]            # the recursion lives inside the padded row
        beta[:] = 1.0
        kc = self.kc[:, None, :, :, None]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for k in range(K - 1, -1, -1):
                if k in seq.feedback:
                    beta *= seq.feedback[k][0]
                table, slope, _ = self._step_table(k)
                parts = both if slope is not None else both[:1]
                np.multiply(table, windows, out=both[0])
                if slope is not None:
                    np.multiply(slope, windows, out=both[1])
                summed = np.matmul(parts, kc[k])[..., 0]               # (parts, R, B)
                s = summed[0]
                np.multiply(weights[k], s, out=joint[k])
                norm = joint[k].sum(axis=1)
                norms[k] = norm
                post = weights[k] / norm[:, None]
                np.matmul(post[None, :, None, :], parts, out=pair[k, :len(parts)])
                if slope is not None:
                    np.multiply(post, summed[1], out=slope_src[k])
                lb = np.log(s)
                lb += self.src[k]
                lb -= lb.max(axis=1)[:, None]
                np.exp(lb, out=beta)
        ok = np.all((norms > 0) & np.isfinite(norms), axis=0)   # only keeps the rest finite
        with np.errstate(invalid="ignore"):   # rows refused above may hold NaN
            pair = pair[:, :, :, 0] * self.kc[:, None]                 # (K, 2, R, D)
        source = joint / np.where(ok, norms, 1.0)[:, :, None]
        return self._gradient(pair[:, 0], source, slope_src, pair[:, 1]), norms

    def _gradient(self, slot, source, slope_src, slope_slot) -> np.ndarray:
        """Contract the pair posteriors with the derivatives of the log factors (Fisher).

        ``slot`` (K, R, D) and ``source`` (K, R, B) are the posteriors of the bin difference
        and of t_{k-1} per step; ``slope_src`` and ``slope_slot`` are the same posteriors
        weighted by d log P(i_k) / d logit.
        """
        seq = self.seq
        R = self.theta.shape[0]
        grad = np.zeros((R, len(PERSONAL)))
        with np.errstate(invalid="ignore"):
            # eq 5.1: d/d shift of the log bin mass (per slot) minus the log normaliser
            config = seq.config
            per_step = (np.einsum("krd,rkd->kr", slot, self.dkernel[:, config])
                        - np.einsum("krb,rkb->kr", source, self.log_z_slope(config)))
            p, prev = seq.inputs[config, 0], seq.inputs[config, 1]
            grad[:, 0:3] = per_step.T @ np.stack([np.ones_like(p), p, p - prev], axis=1)
            # eq 5.2: the logit is linear in (1, t_k, Δt_k, e_k), with t_k = c_j + Δt_k
            q_src, q_slot = slope_src.sum(axis=0), slope_slot.sum(axis=0)
            grad[:, 3] = q_src.sum(axis=1)
            grad[:, 4] = q_src @ self.lik.centres + q_slot @ self.dt
            grad[:, 5] = q_slot @ self.dt
            external = seq.interv % 2 == 1
            grad[:, 6] = slope_src[external].sum(axis=(0, 2))
        # eq 5.3: posterior weight of each (critique, Δt)
        crit = seq.critique
        if (crit >= 0).any():
            w = np.zeros((3, R, self.D))
            np.add.at(w, crit[crit >= 0], slot[crit >= 0])
            dt = np.tile(self.dt, 3)
            c = np.repeat([-1.0, 0.0, 1.0], self.D)
            for r in range(R):
                with np.errstate(invalid="ignore", over="ignore"):   # NaN rows are refused
                    grad[r, 7:10] = (_critique(self.theta[r]).log_prob_gradient(dt, c)
                                     @ w[:, r].reshape(-1))
        return grad


def _weights(thetas: np.ndarray, extra_dims: int) -> SimpleNamespace:
    """Θ of every restart as attributes named as in Params, each an array (R, 1, ..., 1) with
    ``extra_dims`` trailing axes, so that the CPD formulas broadcast over the restarts."""
    shape = (-1,) + (1,) * extra_dims
    return SimpleNamespace(**{n: thetas[:, i].reshape(shape) for i, n in enumerate(PERSONAL)})


def _critique(theta: np.ndarray) -> Critique:
    """Eq 5.3 for one restart's Θ (a vector in PERSONAL order)."""
    return Critique(np.zeros(0), Params().with_vector(theta))


def _row_scaled(log_table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a log table into row maxima (last axis) and the table scaled to a row max of 1.

    Rows with no finite entry get a scale of -inf and a table of zeros."""
    top = log_table.max(axis=-1)
    if np.isfinite(top).all():
        return top, np.exp(log_table - top[..., None])
    finite = np.isfinite(top)
    scaled = np.exp(log_table - np.where(finite, top, 0.0)[..., None])
    return np.where(finite, top, -np.inf), np.where(finite[..., None], scaled, 0.0)


def _log_sum(log_x: np.ndarray, axis) -> np.ndarray:
    """log(sum(exp(log_x))) over ``axis``; -inf where every term is -inf. (scipy's logsumexp
    does the same with several times the overhead, which matters on these small arrays.)"""
    top = log_x.max(axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        return np.log(np.exp(log_x - top).sum(axis=axis)) + np.squeeze(top, axis=axis)

