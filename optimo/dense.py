"""OPTIMo's exact log-likelihood and its gradient for many sequences and parameter vectors.

Fitting a pooled group (many users, each one short :class:`~optimo.Evidence`) or fitting the noise
scales along with Θ asks for log P(evidence | Θ, sigma_t, sigma_f) and its gradient at several
parameter vectors at once. :class:`DenseLikelihood` computes both on the same B-bin histogram as
:class:`~optimo.HistogramBackend` (the same numbers, to rounding), on the full B x B grid.

**Batching.** Step k of every sequence is taken at once. The pairwise factor of eq 5.5 on a step
depends on the step's inputs only: the pair (p_k, p_{k-1}) that fixes the mean shift of eq 5.1,
the observed intervention and external cause (eq 5.2) and the critique (eq 5.3); the feedback
factor (eq 5.4) only weighs the destination bins. Sequences whose step k shares those inputs
share one B x B table, so the forward step of eq 5.6 for all of them is one matrix product,
batched over the parameter vectors (rows) as well. Many short sequences have few distinct
inputs, so each table is built once and serves every sequence and every step that uses it.

**Tables in probability space.** A table entry is T[j, b] * O_i[j, b] * O_c[b - j]: the mass of
destination bin b under the truncated normal of eq 5.1 from the centre of source bin j, and the
observation factors at the bin centres. Every factor is at most 1 and every filtered belief sums
to 1, so nothing can overflow, and an entry that underflows is off by less than the smallest
normal double. The untruncated mass depends on the source only through the bin difference
d = b - j and is evaluated once per d; the normaliser of eq 5.1 once per source bin. A source
row whose mean lies far outside [0, 1] (normaliser below e^-7) is built entry by entry in log
space instead, so the division cannot lift an underflowed mass. Where a step's total is below
1e-280 (contradictory evidence, extreme weights such as Table 5-1's w_id = -9887) that step of
that sequence and row is redone in log space, as :mod:`optimo.histogram` does.

**Gradient.** By Fisher's identity the gradient is the posterior expectation of the gradient of
the complete-data log-likelihood. The pair posteriors of all steps that share a table are summed
first, by one more matrix product of the filtered beliefs and the backward messages; the sum is
then contracted with the derivatives of each log factor: along the bin differences for the
truncated-normal mass (in the mean shift and in sigma_t) and the critique, along the source bins
for the normaliser, over the whole table for the intervention logit. The feedback factor's
derivative in sigma_f is taken against each step's smoothed belief.

**Certified or refused.** An underflowed belief entry, or an underflowed term of a backward
message, loses at most its size; its effect on the likelihood is that size times how strongly
the later evidence favours the lost state, max(beta) / E_filter[beta]. Summed over the steps,
this share must stay below 1e-12; a row that fails, or whose evidence is impossible, is returned
with ``ok`` False so the caller can ask the exact backend (which then names the step).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from numpy.lib.stride_tricks import as_strided, sliding_window_view
from scipy.special import logsumexp

from .beliefs import Belief
from .cpds import _LOG_SQRT_2PI, Critique, intervention_logit, mean_shift
from .evidence import Evidence
from .numerics import log_normal_mass, log_sigmoid, phi_over_mass
from .params import BOUNDS, PERSONAL, Params

log = logging.getLogger(__name__)

#: Names of the columns of a parameter row: Θ in PERSONAL order, then the two noise scales.
NAMES = PERSONAL + ("sigma_t", "sigma_f")
#: Every table entry, belief, message and factor kept in probability space is 0 or at least
#: this, so that no product of up to three of them leaves the normal range of doubles (a
#: product below ~2e-308 costs BLAS about 75 times as much: measured on this machine).
_FLUSH = 1e-100
#: Bound on how far any such entry is off through flushing: _FLUSH, times at most e^7 where a
#: transition row is divided by its normaliser.
_ENTRY_ERROR = 1e-96
#: A step total or message scale below this is recomputed in log space.
_UNDERFLOW = 1e-60
#: Largest first-order relative error of a row's likelihood that flushing may cause.
_MAX_REL_ERROR = 1e-12
#: log normaliser of eq 5.1 below which a source row is built entry by entry in log space.
_FAR_ROW = -7.0
#: Bytes of cached B x B tables kept between the forward and the backward pass.
_TABLE_BUDGET = 400_000_000


@dataclass(frozen=True)
class _Group:
    """The sequences whose step k uses the same table."""

    key: int              # index into DenseLikelihood.keys
    slot: np.ndarray      # (n,) slot of t_k of each sequence (its step's source)
    dst: np.ndarray       # (n,) slot of t_{k+1}
    fid: np.ndarray       # (n,) index of the observed feedback value; n_feedback if none
    feedback: bool        # whether any of them has feedback


class DenseLikelihood:
    """log P(evidence | Θ, sigma_t, sigma_f) summed over sequences, and its gradient, per row.

    Parameters
    ----------
    seqs : sequence of Evidence
        The evidence; sequences may differ in length. The log-likelihood is their sum.
    bins : int
        Histogram bins B (>= 2), as in :class:`~optimo.HistogramBackend`.
    prior : Belief, optional
        Prior over t_0 of every sequence (uniform by default); its ``p``, if set, is p_{k-1}
        of every sequence's first step (else p_1 is).

    Call the object with an array (R, 12) of rows: Θ in :data:`~optimo.PERSONAL` order, then
    sigma_t and sigma_f (raw values; see :data:`NAMES`). It returns the log-likelihoods (R,),
    their gradients (R, 12) in the same coordinates, and ``ok`` (R,): False for a row that
    could not be computed to the certified precision or whose evidence is impossible; such a
    row has log-likelihood -inf and gradient 0, and :class:`~optimo.HistogramBackend` should
    be asked instead (it names the impossible step).

    Beliefs of every step are kept for the backward pass: memory is about 3 R B (K + S) doubles
    for K steps in S sequences, plus up to 400 MB of cached tables.
    """

    def __init__(self, seqs: Sequence[Evidence], bins: int, prior: Belief | None = None):
        if isinstance(bins, bool) or not isinstance(bins, (int, np.integer)) or bins < 2:
            raise ValueError(f"bins must be an integer >= 2, got {bins!r}")
        seqs = list(seqs)
        if not seqs:
            raise ValueError("seqs must hold at least one Evidence")
        for n, s in enumerate(seqs):
            if not isinstance(s, Evidence):
                raise ValueError(f"seqs[{n}] is a {type(s).__name__}, not an Evidence")
            if len(s) == 0:
                raise ValueError(f"seqs[{n}] has no steps")
        if prior is not None and not isinstance(prior, Belief):
            raise ValueError(f"prior must be a Belief or None, got {type(prior).__name__}")
        self.bins = B = int(bins)
        self.centres = (np.arange(B) + 0.5) / B
        self.d = np.arange(-(B - 1), B)             # bin differences b - j
        alpha0 = np.full(B, 1.0 / B) if prior is None else prior.histogram(B)
        # the prior is flushed like every belief (see _FLUSH); the mass that removes is
        # certified against the first backward messages
        small = alpha0 < _FLUSH
        self.prior_loss = float(alpha0[small].sum())
        alpha0[small] = 0.0
        self.alpha0 = alpha0 / alpha0.sum()
        p_prev0 = None if prior is None else prior.p
        lengths = np.array([len(s) for s in seqs])
        # Slots hold t_0..t_K of each sequence in turn; step k of sequence s goes from slot
        # offsets[s] + k to the next one.
        self.offsets = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
        self.slots = int((lengths + 1).sum())
        self.last = self.offsets + lengths
        seq_of = np.repeat(np.arange(len(seqs)), lengths)
        step_of = np.concatenate([np.arange(n) for n in lengths])
        self.sources = self.offsets[seq_of] + step_of           # source slot of every step
        p = np.concatenate([s.p for s in seqs])
        prev = np.concatenate([np.concatenate([[s.p[0] if p_prev0 is None else p_prev0],
                                               s.p[:-1]]) for s in seqs])
        i, e, c, f = (np.concatenate([getattr(s, n) for s in seqs]) for n in "iecf")
        self.inputs, cfg = np.unique(np.stack([p, prev], axis=1), axis=0, return_inverse=True)
        code = np.where(np.isnan(i), -1, 2 * np.nan_to_num(i) + e).astype(int)
        crit = np.where(np.isnan(c), -1, np.nan_to_num(c) + 1).astype(int)
        #: (cfg, 2 i + e or -1, c + 1 or -1) of each table
        self.keys, key = np.unique(np.stack([cfg.reshape(-1), code, crit], axis=1), axis=0,
                                   return_inverse=True)
        key = key.reshape(-1)
        self.feedback = np.unique(f[~np.isnan(f)])
        self.fid = np.where(np.isnan(f), self.feedback.size,
                            np.searchsorted(self.feedback, np.nan_to_num(f)))
        self.externals = np.unique(self.keys[self.keys[:, 1] >= 0, 1] % 2)
        self.critiques = np.unique(self.keys[self.keys[:, 2] >= 0, 2])
        self.key_of_step = key
        self.steps: list[list[_Group]] = []
        for k in range(int(lengths.max())):
            at = np.flatnonzero(step_of == k)
            groups = [at[key[at] == kk] for kk in np.unique(key[at]).tolist()]
            self.steps.append([_Group(int(key[g[0]]), self.sources[g], self.sources[g] + 1,
                                      self.fid[g], bool((self.fid[g] < self.feedback.size).any()))
                               for g in groups])
        self.ends = np.isin(self.sources + 1, self.last)       # steps that end a sequence
        # per table, the source slots of the steps that use it: from t_0 (where every
        # sequence holds the prior) and from later slots
        self.uses = [(self.sources[(key == kk) & (step_of == 0)],
                      self.sources[(key == kk) & (step_of > 0)]) for kk in range(len(self.keys))]

    def __repr__(self) -> str:
        return (f"DenseLikelihood({self.offsets.size} sequences, {self.sources.size} steps, "
                f"{len(self.keys)} tables, bins={self.bins})")

    def check(self, thetas: np.ndarray) -> np.ndarray:
        """``thetas`` as a float (R, 12) array, or ValueError naming the row and parameter."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        if thetas.ndim != 2 or thetas.shape[1] != len(NAMES) or thetas.shape[0] == 0:
            raise ValueError(f"thetas must have shape (R, {len(NAMES)}) with R >= 1 "
                             f"(columns {NAMES}), got {thetas.shape}")
        lo = np.array([BOUNDS[n][0] for n in PERSONAL] + [0.0, 0.0])
        hi = np.array([BOUNDS[n][1] for n in PERSONAL] + [np.inf, np.inf])
        bad = ~np.isfinite(thetas) | (thetas < lo) | (thetas > hi)
        bad[:, -2:] |= thetas[:, -2:] <= 0
        if bad.any():
            r, n = (int(x[0]) for x in np.nonzero(bad))
            rule = "> 0" if n >= len(PERSONAL) else f"in [{lo[n]}, {hi[n]}]"
            raise ValueError(f"thetas row {r}: parameter {NAMES[n]}={thetas[r, n]} must be "
                             f"finite and {rule}")
        return thetas

    def __call__(self, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Log-likelihoods (R,), gradients (R, 12) and ``ok`` flags (R,) of rows (R, 12)."""
        return _Pass(self, self.check(thetas)).run()


def _columns(thetas: np.ndarray, extra_dims: int) -> SimpleNamespace:
    """Each parameter of every row as an array (R, 1, ..., 1), named as in Params, so that
    the CPD formulas of :mod:`optimo.cpds` broadcast over the rows."""
    shape = (-1,) + (1,) * extra_dims
    return SimpleNamespace(**{n: thetas[:, i].reshape(shape) for i, n in enumerate(NAMES)})


def _toeplitz(v: np.ndarray, bins: int) -> np.ndarray:
    """View (..., B, B) of values over bin differences (..., 2B - 1): [j, b] -> v[b - j]."""
    return sliding_window_view(v, bins, axis=-1)[..., ::-1, :]


class _Pass:
    """One evaluation: the factor tables of every row, the forward and backward recursions, and
    the contraction of each table's summed pair posteriors with the factors' derivatives."""

    def __init__(self, lik: DenseLikelihood, thetas: np.ndarray) -> None:
        self.lik, self.theta = lik, thetas
        self.R = R = thetas.shape[0]
        self._transition()
        self._critique()
        self._intervention()
        self._feedback()
        self.tables: dict[int, np.ndarray] = {}
        self.log_tables: dict[tuple[int, int], np.ndarray] = {}
        self.bad = np.zeros(R, dtype=bool)                      # impossible evidence
        self.fallback = np.zeros((R, lik.slots), dtype=bool)    # steps done in log space
        self.log_steps: dict[tuple[int, int], float] = {}       # their log totals

    # factor tables ------------------------------------------------------------------------

    def _transition(self) -> None:
        """Eq 5.1 per (row, configuration): log mass over bin differences and log normaliser
        over source bins, and their derivatives in the mean shift and in sigma_t (stacked in
        that order on axis 2)."""
        lik, B = self.lik, self.lik.bins
        shift = mean_shift(_columns(self.theta, 1), lik.inputs[:, 0], lik.inputs[:, 1])
        s = shift[:, :, None]                                             # (R, G, 1)
        sigma = self.theta[:, 10][:, None, None]
        lo = ((lik.d - 0.5) / B - s) / sigma
        hi = ((lik.d + 0.5) / B - s) / sigma
        self.log_g = log_normal_mass(lo, hi)                              # (R, G, 2B-1)
        p_lo, p_hi = phi_over_mass(lo, self.log_g), phi_over_mass(hi, self.log_g)
        self.dg = np.stack([p_lo - p_hi, lo * p_lo - hi * p_hi], axis=2) / sigma[..., None]
        mu = lik.centres + s
        a, b = -mu / sigma, (1.0 - mu) / sigma
        self.log_z = log_normal_mass(a, b)                                # (R, G, B)
        p_a, p_b = phi_over_mass(a, self.log_z), phi_over_mass(b, self.log_z)
        self.dz = np.stack([p_a - p_b, a * p_a - b * p_b], axis=2) / sigma[..., None]
        self.g = _flushed(np.exp(self.log_g))
        near = self.log_z >= _FAR_ROW
        self.row_factor = np.exp(-np.where(near, self.log_z, np.inf))
        self.far = [np.nonzero(~near[:, n]) for n in range(near.shape[1])]

    def _critique(self) -> None:
        """Eq 5.3 per row and outcome over bin differences, and its gradient."""
        lik, R, D = self.lik, self.R, 2 * self.lik.bins - 1
        self.log_c = np.zeros((R, 3, D))
        self.crit_grad = np.zeros((R, 3, 3, D))          # (row, outcome, parameter, d)
        if lik.critiques.size:
            dt = lik.d / lik.bins
            outcomes = np.repeat([-1.0, 0.0, 1.0], D)
            for r in range(R):
                cpd = Critique(np.zeros(0), Params().with_vector(self.theta[r, :10]))
                self.log_c[r] = np.stack(cpd.log_probs(dt))
                grad = cpd.log_prob_gradient(np.tile(dt, 3), outcomes)    # (3, 3D)
                self.crit_grad[r] = grad.reshape(3, 3, D).transpose(1, 0, 2)
        self.c = _flushed(np.exp(self.log_c))

    def _intervention(self) -> None:
        """Eq 5.2 over (source bin, destination bin) per row and observed external cause:
        P(i = 0) and P(i = 1), each from its own exponential so neither loses precision."""
        lik = self.lik
        self.interv: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        t = lik.centres[None, :]
        dt = lik.centres[None, :] - lik.centres[:, None]
        for e in lik.externals.tolist():
            x = intervention_logit(_columns(self.theta, 2), t, dt, float(e))    # (R, B, B)
            with np.errstate(over="ignore"):
                p1 = np.exp(-x)
                p0 = np.exp(x, out=x)
            for p in (p0, p1):
                p += 1.0
                np.reciprocal(p, out=p)
                _flushed(p)
            self.interv[e] = (p0, p1)

    def _feedback(self) -> None:
        """Eq 5.4 per row and distinct feedback value over destination bins, scaled to a
        maximum of 1 (log-scale kept), plus a last row of ones for steps without feedback;
        and d log O_f / d sigma_f.

        The truncated-normal density of :class:`optimo.cpds.Feedback`, written out so that its
        normaliser is evaluated once per bin and row rather than once per feedback value."""
        lik, R, B = self.lik, self.R, self.lik.bins
        nf = lik.feedback.size
        self.log_f = np.zeros((R, nf + 1, B))
        self.df_sigma = np.zeros((R, nf + 1, B))
        if nf:
            sigma = self.theta[:, 11][:, None, None]
            t = lik.centres[None, None, :]
            a, b = -t / sigma, (1.0 - t) / sigma                          # (R, 1, B)
            log_z = log_normal_mass(a, b)
            dlog_z = (a * phi_over_mass(a, log_z) - b * phi_over_mass(b, log_z)) / sigma
            z = (lik.feedback[None, :, None] - t) / sigma                 # (R, nf, B)
            self.log_f[:, :nf] = -0.5 * z * z - _LOG_SQRT_2PI - np.log(sigma) - log_z
            self.df_sigma[:, :nf] = (z * z - 1.0) / sigma - dlog_z
        self.f_scale = self.log_f.max(axis=2)
        self.f_scaled = _flushed(np.exp(self.log_f - self.f_scale[:, :, None]))

    def table(self, key: int) -> np.ndarray:
        """The table (R, B, B) of ``key``: eq 5.1's bin mass times the observation factors."""
        if key in self.tables:
            return self.tables[key]
        lik, B = self.lik, self.lik.bins
        cfg, code, crit = lik.keys[key].tolist()
        gc = _flushed(self.g[:, cfg] * self.c[:, crit]) if crit >= 0 else self.g[:, cfg]
        m = _toeplitz(gc, B) * self.row_factor[:, cfg, :, None]
        rows, js = self.far[cfg]
        if rows.size:       # means far outside [0, 1]: mass over normaliser in log space
            log_gc = self.log_g[:, cfg] + (self.log_c[:, crit] if crit >= 0 else 0.0)
            window = (B - 1 - js)[:, None] + np.arange(B)
            m[rows, js] = _flushed(np.exp(log_gc[rows[:, None], window]
                                          - self.log_z[rows, cfg, js][:, None]))
        if code >= 0:
            m *= self.interv[code % 2][code // 2]
        _flushed(m)
        while self.tables and (len(self.tables) + 1) * m.nbytes > _TABLE_BUDGET:
            del self.tables[next(iter(self.tables))]          # oldest first
        self.tables[key] = m
        return m

    def log_table(self, r: int, key: int) -> np.ndarray:
        """log of row r's table of ``key`` (B, B), for steps redone in log space."""
        if (r, key) in self.log_tables:
            return self.log_tables[(r, key)]
        lik, B = self.lik, self.lik.bins
        cfg, code, crit = lik.keys[key].tolist()
        log_gc = self.log_g[r, cfg] + (self.log_c[r, crit] if crit >= 0 else 0.0)
        out = _toeplitz(log_gc, B) - self.log_z[r, cfg][:, None]
        if code >= 0:
            x = intervention_logit(_columns(self.theta[r:r + 1], 2), lik.centres[None, :],
                                   lik.centres[None, :] - lik.centres[:, None],
                                   float(code % 2))[0]
            out = out + log_sigmoid(x if code // 2 else -x)
        self.log_tables[(r, key)] = out
        return out

    # recursions ---------------------------------------------------------------------------

    def run(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.forward()
        self.backward()
        share = self.posteriors()
        grad = self.gradient()
        with np.errstate(invalid="ignore"):
            ok = (~self.bad & (share <= _MAX_REL_ERROR) & np.isfinite(grad).all(axis=1)
                  & np.isfinite(self.loglik))
        if self.fallback.any():
            log.debug("%d (row, step) pairs redone in log space", int(self.fallback.sum()))
        if not ok.all():
            log.debug("refused rows %s of %d", np.flatnonzero(~ok).tolist(), self.R)
        return np.where(ok, self.loglik, -np.inf), np.where(ok[:, None], grad, 0.0), ok

    def forward(self) -> None:
        """Filtered beliefs of every slot (eq 5.6), the step totals and the log-likelihood."""
        lik, R, B = self.lik, self.R, self.lik.bins
        self.alphas = alphas = np.empty((R, lik.slots, B))
        alphas[:, lik.offsets] = lik.alpha0
        self.tot = np.ones((R, lik.slots))         # scaled total of the step from each slot
        with np.errstate(divide="ignore", invalid="ignore"):
            for k, groups in enumerate(lik.steps):
                for grp in groups:
                    m = self.table(grp.key)
                    if k == 0:                      # every sequence starts from alpha0
                        pred = np.matmul(lik.alpha0, m)[:, None, :] * self.f_scaled[:, grp.fid]
                    else:
                        pred = np.matmul(alphas[:, grp.slot], m)
                        if grp.feedback:
                            pred *= self.f_scaled[:, grp.fid]
                    tot = pred.sum(axis=2)
                    pred /= tot[:, :, None]
                    alphas[:, grp.dst] = _flushed(pred)
                    self.tot[:, grp.slot] = tot
                    if not tot.min() > _UNDERFLOW:
                        for r, n in zip(*np.nonzero(~(tot > _UNDERFLOW))):
                            self._log_forward(int(r), grp, int(n))
            src = lik.sources
            steps = np.log(self.tot[:, src]) + self.f_scale[:, lik.fid]
        for (r, slot), value in self.log_steps.items():
            steps[r, np.searchsorted(src, slot)] = value
        self.loglik = steps.sum(axis=1)

    def _log_forward(self, r: int, grp: _Group, n: int) -> None:
        """One forward step of one row and sequence in log space."""
        B = self.lik.bins
        slot, fid = int(grp.slot[n]), int(grp.fid[n])
        self.fallback[r, slot] = True
        self.tot[r, slot] = 1.0
        with np.errstate(divide="ignore"):
            la = np.log(self.alphas[r, slot])
        lp = logsumexp(la[:, None] + self.log_table(r, grp.key), axis=0) + self.log_f[r, fid]
        top = float(lp.max())
        if not np.isfinite(top):                  # impossible evidence for this row
            self.bad[r] = True
            self.alphas[r, slot + 1] = 1.0 / B
            self.log_steps[(r, slot)] = 0.0
            return
        w = np.exp(lp - top)
        total = float(w.sum())
        self.alphas[r, slot + 1] = _flushed(w / total)
        self.log_steps[(r, slot)] = top + math.log(total)

    def backward(self) -> None:
        """Backward messages of every slot after t_0 (eq 5.7), each scaled to a maximum of 1
        (``top`` keeps the scale); the feedback-weighted messages ``bf`` and the posterior
        normalisers ``norm`` = E_alpha[beta] of every slot after t_0; the sigma_f gradient."""
        lik, R, B = self.lik, self.R, self.lik.bins
        self.betas = betas = np.empty((R, lik.slots, B))
        betas[:, lik.last] = 1.0
        self.bf = np.empty((R, lik.slots, B))
        self.norm = np.ones((R, lik.slots))
        self.top = np.ones((R, lik.slots))
        self.log_back = np.zeros((R, lik.slots), dtype=bool)   # messages done in log space
        self.g_sigma_f = np.zeros(R)
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(len(lik.steps) - 1, -1, -1):
                for grp in lik.steps[k]:
                    b1 = betas[:, grp.dst]
                    ab = self.alphas[:, grp.dst] * b1
                    norm = ab.sum(axis=2)
                    self.norm[:, grp.dst] = norm
                    if grp.feedback:
                        # eq 5.4: the smoothed belief of t_{k+1} against d log O_f / d sigma_f
                        ab *= self.df_sigma[:, grp.fid]
                        self.g_sigma_f += (ab.sum(axis=2) / norm).sum(axis=1)
                        b1 *= self.f_scaled[:, grp.fid]
                    self.bf[:, grp.dst] = b1
                    if k == 0 and not lik.prior_loss:    # t_0's message is not needed
                        continue
                    nb = np.matmul(b1, self.table(grp.key).transpose(0, 2, 1))
                    top = nb.max(axis=2)
                    nb /= top[:, :, None]
                    betas[:, grp.slot] = _flushed(nb)
                    self.top[:, grp.slot] = top
                    redo = ~(top > _UNDERFLOW) | self.fallback[:, grp.slot]
                    if redo.any():
                        for r, n in zip(*np.nonzero(redo)):
                            self._log_backward(int(r), grp, int(n))

    def _log_backward(self, r: int, grp: _Group, n: int) -> None:
        """One backward step of one row and sequence in log space."""
        slot, fid = int(grp.slot[n]), int(grp.fid[n])
        self.log_back[r, slot] = True
        self.top[r, slot] = 1.0
        with np.errstate(divide="ignore"):
            lb = logsumexp(self.log_table(r, grp.key) + self.log_f[r, fid]
                           + np.log(self.betas[r, slot + 1]), axis=1)
        top = float(lb.max())
        if not np.isfinite(top):
            self.bad[r] = True
            self.betas[r, slot] = 1.0
            return
        self.betas[r, slot] = _flushed(np.exp(lb - top))

    def posteriors(self) -> np.ndarray:
        """The coefficients that turn beliefs into pair posteriors, and each row's certificate:
        the summed share of its likelihood that underflow may hold.

        The pair posterior of the step from slot k is alpha_k[j] table[j, b] bf_{k+1}[b] times
        coef_{k+1} = 1 / (total_k * E_{alpha_{k+1}}[beta_{k+1}]).

        A belief from the products is off in L1 by at most B^2 _ENTRY_ERROR / total (without
        the division after a log-space step), a message by B^2 _ENTRY_ERROR / top (none at a
        sequence's end); what either lost weighs on the likelihood at most by
        max(beta) / E_alpha[beta] = 1 / E_alpha[beta]."""
        lik, B = self.lik, self.lik.bins
        src, dst = lik.sources, lik.sources + 1
        norm = self.norm[:, dst]
        floor = math.log(B * B * _ENTRY_ERROR)
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            lost_f = floor - np.log(self.tot[:, src])     # tot is 1 after a log-space step
            lost_b = floor - np.log(self.top[:, dst])
            lost_b[:, lik.ends] = -np.inf
            share = np.exp(np.logaddexp(lost_f, lost_b) - np.log(norm))
            if lik.prior_loss:
                start = self.betas[:, lik.offsets] @ lik.alpha0
                share = np.concatenate([share, 2 * lik.prior_loss / start], axis=1)
        good = norm > 0
        self.bad |= ~good.all(axis=1)
        self.coef = np.ones((self.R, lik.slots))
        self.coef[:, dst] = 1.0 / (np.where(good, norm, 1.0) * self.tot[:, src])
        self.extra: dict[int, np.ndarray] = {}             # pair posteriors of log-space steps
        for r, n in zip(*np.nonzero(self.fallback[:, src])):
            self.coef[r, dst[n]] = 0.0
            self._log_pairs(int(r), int(n))
        return np.nan_to_num(share, nan=np.inf).sum(axis=1)

    def _log_pairs(self, r: int, step: int) -> None:
        """The pair posterior of one row's log-space step, kept apart for its table."""
        lik = self.lik
        slot, fid = int(lik.sources[step]), int(lik.fid[step])
        key = int(lik.key_of_step[step])
        with np.errstate(divide="ignore"):
            lx = (np.log(self.alphas[r, slot])[:, None] + self.log_table(r, key)
                  + (self.log_f[r, fid] + np.log(self.betas[r, slot + 1]))[None, :])
        top = float(lx.max())
        if not np.isfinite(top):
            self.bad[r] = True
            return
        x = np.exp(lx - top)
        B = lik.bins
        extra = self.extra.setdefault(key, np.zeros((self.R, B, B)))
        extra[r] += _flushed(x / x.sum())

    def gradient(self) -> np.ndarray:
        """Fisher's identity: each table's pair posteriors, summed over the steps that use it,
        contracted with the derivatives of its log factors."""
        lik, R, B = self.lik, self.R, self.lik.bins
        n_keys = len(lik.keys)
        diag = np.zeros((n_keys, R, 2 * B - 1))      # pair posterior per bin difference
        source = np.zeros((n_keys, R, B))            # ... per source bin
        slope = np.zeros((n_keys, 2, R, B))          # d log O_i / d logit, per dest and source
        pad = np.zeros((R, B - 1 + 2 * B * B))       # see _diagonal_sums
        xi = pad[:, B - 1:].reshape(R, B, 2 * B)[:, :, :B]
        for key, (first, later) in enumerate(lik.uses):
            a = self.alphas[:, later]
            w = self.bf[:, later + 1] * self.coef[:, later + 1, None]
            if first.size:                    # all from the prior: one row of summed weights
                w0 = np.einsum("rnb,rn->rb", self.bf[:, first + 1], self.coef[:, first + 1])
                a = np.concatenate([a, np.broadcast_to(lik.alpha0, (R, 1, B))], axis=1)
                w = np.concatenate([w, w0[:, None]], axis=1)
            np.matmul(a.transpose(0, 2, 1), w, out=xi)
            _flushed(xi)
            xi *= self.table(key)
            if key in self.extra:
                xi += self.extra[key]
            diag[key] = _diagonal_sums(pad, B)
            source[key] = xi.sum(axis=2)
            code = lik.keys[key, 1]
            if code >= 0:
                # d log O_i / d logit is S(-x) for i = 1 and -S(x) for i = 0
                p0, p1 = self.interv[code % 2]
                q = xi * p0 if code // 2 else xi * -p1
                slope[key, 0], slope[key, 1] = q.sum(axis=1), q.sum(axis=2)
        cfg, code, crit = lik.keys.T
        grad = np.zeros((R, len(NAMES)))
        # eq 5.1: the log mass is a function of d, the log normaliser of the source bin j
        d_shift = (np.einsum("krd,rkpd->rkp", diag, self.dg[:, cfg])
                   - np.einsum("krj,rkpj->rkp", source, self.dz[:, cfg]))    # (R, keys, 2)
        p, prev = lik.inputs[cfg, 0], lik.inputs[cfg, 1]
        grad[:, 0:3] = d_shift[:, :, 0] @ np.stack([np.ones_like(p), p, p - prev], axis=1)
        grad[:, 10] = d_shift[:, :, 1].sum(axis=1)
        # eq 5.2: the logit is linear in (1, t_k, t_k - t_{k-1}, e_k)
        c = lik.centres
        total = slope[:, 0].sum(axis=2)                                       # (keys, R)
        grad[:, 3] = total.sum(axis=0)
        grad[:, 4] = np.einsum("krb,b->r", slope[:, 0], c)
        grad[:, 5] = grad[:, 4] - np.einsum("krj,j->r", slope[:, 1], c)
        grad[:, 6] = ((code >= 0) & (code % 2 == 1)) @ total
        # eq 5.3: a function of d
        seen = crit >= 0
        grad[:, 7:10] = np.einsum("krd,rkpd->rp", diag[seen],
                                  self.crit_grad[:, crit[seen]])
        grad[:, 11] = self.g_sigma_f
        return grad


def _flushed(x: np.ndarray) -> np.ndarray:
    """``x`` with its entries below _FLUSH set to 0, in place (see _FLUSH)."""
    np.putmask(x, x < _FLUSH, 0.0)
    return x


def _diagonal_sums(pad: np.ndarray, bins: int) -> np.ndarray:
    """Sums along each bin difference of the tables (R, B, B) laid in ``pad``.

    ``pad`` is (R, B - 1 + 2 B^2): B - 1 zeros, then B rows of length 2B, each a table row
    followed by B zeros. Read with a row stride of 2B + 1, row j is shifted left by j places,
    so column d + B - 1 of the view holds entry [j, j + d] (or a zero): the sum over the rows
    is out[:, d + B - 1] = sum_j x[:, j, j + d]."""
    R, B = pad.shape[0], bins
    step = pad.strides[1]
    view = as_strided(pad, shape=(R, B, 2 * B - 1),
                      strides=(pad.strides[0], (2 * B + 1) * step, step), writeable=False)
    return view.sum(axis=1)
