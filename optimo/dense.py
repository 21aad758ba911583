"""OPTIMo's exact log-likelihood and its gradient for many sequences and parameter vectors.

Fitting a pooled group (many users, each one short :class:`~optimo.Evidence`) or fitting the noise
scales along with Θ asks for log P(evidence | Θ, sigma_t, sigma_f) and its gradient at several
parameter vectors at once. :class:`DenseLikelihood` computes both on the same B-bin histogram as
:class:`~optimo.HistogramBackend` (the same numbers, to rounding), on the full B x B grid.

**Batching.** Step k of every sequence is taken at once. The pairwise factor of eq 5.5 on a step
depends on the step's inputs only: the pair (p_k, p_{k-1}) that fixes the mean shift of eq 5.1,
the observed intervention and external cause (eq 5.2) and the critique (eq 5.3); the feedback
factor (eq 5.4) only weighs the destination bins. Sequences whose step k shares those inputs
share one B x B table. Each step's sequences are kept sorted by table, so the forward step of
eq 5.6 is one matrix product per table (batched over the parameter vectors, the "rows", too) and
everything elementwise is one pass over the whole step. Many short sequences have few distinct
inputs, so each table is built once per evaluation and serves every step that uses it.

**Tables in probability space.** A table entry is T[j, b] * O_i[j, b] * O_c[b - j]: the mass of
destination bin b under the truncated normal of eq 5.1 from the centre of source bin j, times the
observation factors at the bin centres. Every factor is at most 1 and every filtered belief sums
to 1, so nothing overflows. The untruncated mass depends on the source only through the bin
difference d = b - j and is evaluated once per d, the normaliser of eq 5.1 once per source bin; a
source row whose mean lies far outside [0, 1] (normaliser below e^-7) is built entry by entry in
log space, so the division cannot lift an underflowed mass. Tables, beliefs and messages are
flushed: entries below 1e-150 are set to 0, so that no product inside BLAS falls below the normal
range of doubles (where it costs about 75 times as much). Where a step's total is below 1e-100
(contradictory evidence, extreme weights such as Table 5-1's w_id = -9887) that step of that
sequence and row is redone in log space, as :mod:`optimo.histogram` does.

**Gradient.** By Fisher's identity the gradient is the posterior expectation of the gradient of
the complete-data log-likelihood. The pair posteriors of all steps that share a table are summed
first, by one more matrix product of the filtered beliefs and the backward messages; the sum is
then contracted with the derivatives of each log factor: along the bin differences for the
truncated-normal mass (in the mean shift and in sigma_t) and the critique, along the source bins
for the normaliser, over the whole table for the intervention logit. The feedback factor's
derivative in sigma_f is taken against each step's smoothed belief.

**Certified or refused.** Flushing moves each entry by at most 1e-146 (:data:`_ENTRY_ERROR`). What
that can do to a row's likelihood is bounded step by step by the moved mass times how strongly
the later evidence favours the states that hold it, max(beta) / E_filter[beta]; a row whose
bounds add up to more than 1e-12 is refused (``ok`` False), and so is one whose evidence is
impossible: the caller then asks the exact backend (which names the impossible step). Ordinary
and random evidence is certified; on evidence that contradicts itself under extreme weights
(Table 5-1 with feedback noise 0.01) the flushed beliefs moved the likelihood by 0.02 to 390
nats, and each of those rows was refused.

**Mean reversion.** Rows may carry a thirteenth column, the reversion rate ``w_tr`` of
:class:`optimo.cpds.RevertingPropagation` (mean (1 - w_tr) t_{k-1} + shift). The bin mass then
depends on the source bin through (1 - w_tr) c_j and not on the bin difference alone, so with 13
columns each configuration's transition is built over the whole (source, destination) grid in log
space (the untruncated mass over its normaliser, no far rows to treat apart), and its gradient is
contracted with each table's full pair posterior instead of its sums along the bin differences:
d/d shift and d/d sigma_t entry by entry, and d/d w_tr as d/d shift times -c_j. Rows with 12
columns take the Toeplitz path above, unchanged.

**The intervention in the transition.** An engine built with ``advice=True`` takes rows of 14
columns, ``w_ti`` last (:mod:`optimo.advice`): the observed intervention joins the pair of
performances in the transition's input configuration, the mean moves by w_ti i_k, the
transition is built as for reversion, and d/d w_ti is d/d shift times i_k. Every intervention
must then be observed. (Eq 5.2 is left as it is; tying ``w_id = -w_it`` is the caller's.)

The loops that are not matrix products run compiled by numba where it is available
(:mod:`optimo.dense_loops`); the numpy code here is the reference they are tested against.

The engine pays per distinct table, so it suits many short sequences. On one sequence of 100
windows (a table per step) :class:`optimo.batched.BatchedLikelihood` is faster at fixed noise
scales: for ten parameter vectors it took 40 ms against this engine's 60 ms at 60 bins, and
174 ms against 1,265 ms at 300 bins (``benchmarks/optimo_dense_bench.py``, one core).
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

from . import dense_loops
from .beliefs import Belief
from .cpds import Critique, _log_bin_masses, intervention_logit, mean_shift
from .evidence import Evidence
from .numerics import log_normal_mass, log_sigmoid, phi_over_mass
from .params import BOUNDS, PERSONAL, Params

log = logging.getLogger(__name__)

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)

#: Names of the columns of a parameter row: Θ in PERSONAL order, then the two noise scales, and
#: optionally (a thirteenth column) the reversion rate.
NAMES = PERSONAL + ("sigma_t", "sigma_f")
REVERTING = NAMES + ("w_tr",)
#: ... and a fourteenth, the intervention's trust change ``w_ti`` (:mod:`optimo.advice`), for an
#: engine built with ``advice=True``.
ADVISED = REVERTING + ("w_ti",)
#: Tables, beliefs and messages are kept at 0 or at least this (smaller entries are set to 0,
#: "flushed"), so that no product inside a matrix product leaves the normal range of doubles:
#: a product below ~2e-308 costs BLAS about 75 times as much (measured on this machine).
_FLUSH = 1e-150
#: The intervention logit is clipped to +-_LOGIT, so P(i) >= e^-345 (about 1.4e-150).
_LOGIT = 345.0
#: Bound on how far any entry of a table, belief or message is off through flushing (below
#: 1e-150) or through the clipped logit (P(i) moves by at most e^-345, about 1.4e-150).
_ENTRY_ERROR = 1e-146
#: A step total or message scale below this is recomputed in log space.
_UNDERFLOW = 1e-100
#: Largest first-order relative error of a row's likelihood that flushing may cause.
_MAX_REL_ERROR = 1e-12
#: log normaliser of eq 5.1 below which a source row is built entry by entry in log space.
_FAR_ROW = -7.0
#: Bytes of cached B x B tables kept between the forward and the backward pass.
_TABLE_BUDGET = 400_000_000


@dataclass(frozen=True)
class _Step:
    """Step k of every sequence that has one, its sequences sorted by the table they use."""

    groups: list          # (table, lo, hi): positions lo..hi-1 use that table
    table: np.ndarray     # (n,) table of each position
    fid: np.ndarray       # (n,) index of the observed feedback value; n_feedback if none
    feedback: bool        # whether any position has feedback
    prev: np.ndarray | None    # (n,) position of each sequence at step k - 1 (None at k = 0)
    next: np.ndarray | None    # (n,) its position at step k + 1, or n_{k+1} where it ends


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
    compiled : bool, optional
        Run the elementwise loops compiled by numba (:mod:`optimo.dense_loops`) or with
        numpy; both give the same numbers. By default compiled when numba can be imported.

    Call the object with an array (R, 12) of rows: Θ in :data:`~optimo.PERSONAL` order, then
    sigma_t and sigma_f (raw values; see :data:`NAMES`), or (R, 13) with the reversion rate
    ``w_tr`` last (:data:`REVERTING`). It returns the log-likelihoods (R,), their gradients
    (R, 12) or (R, 13) in the same coordinates, and ``ok`` (R,): False for a row that
    could not be computed to the certified precision or whose evidence is impossible; such a
    row has log-likelihood -inf and gradient 0, and :class:`~optimo.HistogramBackend` should
    be asked instead (it names the impossible step).

    Memory: two arrays of R B doubles per step of every sequence (beliefs and weighted
    messages), plus up to 400 MB of cached tables of R B^2 doubles each.
    """

    def __init__(self, seqs: Sequence[Evidence], bins: int, prior: Belief | None = None,
                 compiled: bool | None = None, advice: bool = False):
        if compiled and not dense_loops.usable():
            raise ValueError("compiled=True needs numba, which cannot be imported")
        self.compiled = dense_loops.usable() if compiled is None else bool(compiled)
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
        self.lengths = lengths = np.array([len(s) for s in seqs])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])     # first step of each
        p = np.concatenate([s.p for s in seqs])
        prev = np.concatenate([np.concatenate([[s.p[0] if p_prev0 is None else p_prev0],
                                               s.p[:-1]]) for s in seqs])
        i, e, c, f = (np.concatenate([getattr(s, n) for s in seqs]) for n in "iecf")
        #: whether rows carry w_ti and the configurations the intervention (see the docstring)
        self.advice = bool(advice)
        if self.advice and np.isnan(i).any():
            raise ValueError("an engine with the intervention in the transition needs every "
                             "intervention observed")
        columns = [p, prev] + ([i] if self.advice else [])
        self.inputs, cfg = np.unique(np.stack(columns, axis=1), axis=0, return_inverse=True)
        code = np.where(np.isnan(i), -1, 2 * np.nan_to_num(i) + e).astype(int)
        crit = np.where(np.isnan(c), -1, np.nan_to_num(c) + 1).astype(int)
        #: (configuration, 2 i + e or -1, c + 1 or -1) of each table
        self.keys, key = np.unique(np.stack([cfg.reshape(-1), code, crit], axis=1), axis=0,
                                   return_inverse=True)
        key = key.reshape(-1)
        self.feedback = np.unique(f[~np.isnan(f)])
        fid = np.where(np.isnan(f), self.feedback.size,
                       np.searchsorted(self.feedback, np.nan_to_num(f)))
        self.externals = np.unique(self.keys[self.keys[:, 1] >= 0, 1] % 2)
        self.critiques = np.unique(self.keys[self.keys[:, 2] >= 0, 2])
        # steps: the sequences with a step k, sorted by table, and where each one is at the
        # steps before and after
        orders, flats = [], []
        for k in range(int(lengths.max())):
            active = np.flatnonzero(lengths > k)
            sort = np.argsort(key[starts[active] + k], kind="stable")
            orders.append(active[sort])
            flats.append(starts[active[sort]] + k)

        def positions(k: int) -> np.ndarray:
            """Position of every sequence at step k; the step's size where it has none."""
            out = np.full(len(seqs), orders[k].size)
            out[orders[k]] = np.arange(orders[k].size)
            return out

        self.steps: list[_Step] = []
        for k, (order, flat) in enumerate(zip(orders, flats)):
            bounds = np.flatnonzero(np.diff(key[flat])) + 1
            lo, hi = np.concatenate([[0], bounds]), np.concatenate([bounds, [flat.size]])
            self.steps.append(_Step(
                groups=[(int(key[flat[a]]), int(a), int(b)) for a, b in zip(lo, hi)],
                table=key[flat], fid=fid[flat],
                feedback=bool((fid[flat] < self.feedback.size).any()),
                prev=positions(k - 1)[order] if k else None,
                next=positions(k + 1)[order] if k + 1 < len(orders) else None))
        # per table, where it is used: (step, lo, hi)
        self.uses: list[list[tuple[int, int, int]]] = [[] for _ in range(len(self.keys))]
        for k, step in enumerate(self.steps):
            for kk, lo, hi in step.groups:
                self.uses[kk].append((k, lo, hi))

    def __repr__(self) -> str:
        return (f"DenseLikelihood({self.lengths.size} sequences, {int(self.lengths.sum())} "
                f"steps, {len(self.keys)} tables, bins={self.bins})")

    def check(self, thetas: np.ndarray) -> np.ndarray:
        """``thetas`` as a float (R, 12) or (R, 13) array, or ValueError naming the row and
        parameter."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        widths = (len(ADVISED),) if self.advice else (len(NAMES), len(REVERTING))
        if thetas.ndim != 2 or thetas.shape[1] not in widths or thetas.shape[0] == 0:
            shown = (f"(R, {len(ADVISED)}) (columns {ADVISED})" if self.advice else
                     f"(R, {len(NAMES)}) (columns {NAMES}) or (R, {len(REVERTING)}) "
                     f"(with w_tr last)")
            raise ValueError(f"thetas must have shape {shown} with R >= 1, got "
                             f"{thetas.shape}")
        names = ADVISED[:thetas.shape[1]]
        lo = np.array([BOUNDS[n][0] for n in PERSONAL] + [0.0, 0.0]
                      + [BOUNDS["w_tr"][0], BOUNDS["w_ti"][0]])
        hi = np.array([BOUNDS[n][1] for n in PERSONAL] + [np.inf, np.inf]
                      + [BOUNDS["w_tr"][1], BOUNDS["w_ti"][1]])
        lo, hi = lo[:len(names)], hi[:len(names)]
        bad = ~np.isfinite(thetas) | (thetas < lo) | (thetas > hi)
        bad[:, 10:12] |= thetas[:, 10:12] <= 0
        if bad.any():
            r, n = (int(x[0]) for x in np.nonzero(bad))
            rule = "> 0" if n in (10, 11) else f"in [{lo[n]}, {hi[n]}]"
            raise ValueError(f"thetas row {r}: parameter {names[n]}={thetas[r, n]} must be "
                             f"finite and {rule}")
        return thetas

    def __call__(self, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Log-likelihoods (R,), gradients (R, 12) and ``ok`` flags (R,) of rows (R, 12).

        Afterwards ``estimate`` (R,) holds every row's log-likelihood as computed, certified or
        not (-inf where the evidence was impossible): a refused row's value may be off by more
        than the certificate allows, but is still a fair picture of a point far down the hill.
        """
        run = _Pass(self, self.check(thetas))
        out = run.run()
        with np.errstate(invalid="ignore"):
            self.estimate = np.where(run.bad | ~np.isfinite(run.loglik), -np.inf, run.loglik)
        return out


def _columns(thetas: np.ndarray, extra_dims: int) -> SimpleNamespace:
    """Each parameter of every row as an array (R, 1, ..., 1), named as in Params, so that
    the CPD formulas of :mod:`optimo.cpds` broadcast over the rows."""
    shape = (-1,) + (1,) * extra_dims
    return SimpleNamespace(**{n: thetas[:, i].reshape(shape)
                              for i, n in enumerate(ADVISED[:thetas.shape[1]])})


def _toeplitz(v: np.ndarray, bins: int) -> np.ndarray:
    """View (..., B, B) of values over bin differences (..., 2B - 1): [j, b] -> v[b - j]."""
    return sliding_window_view(v, bins, axis=-1)[..., ::-1, :]


class _Pass:
    """One evaluation: the factor tables of every row, the forward and backward recursions, and
    the contraction of each table's summed pair posteriors with the factors' derivatives."""

    def __init__(self, lik: DenseLikelihood, thetas: np.ndarray) -> None:
        self.lik, self.theta = lik, thetas
        self.R = thetas.shape[0]
        #: rows with a reversion rate (13 columns): transitions over the whole grid per config
        self.reverting = thetas.shape[1] >= len(REVERTING)
        #: rows with w_ti (14 columns): the configurations hold the intervention
        self.advised = thetas.shape[1] == len(ADVISED)
        self._transition()
        self._critique()
        self._intervention()
        self._feedback()
        self.tables: dict[int, np.ndarray] = {}
        self.log_tables: dict[tuple[int, int], np.ndarray] = {}
        self.bad = np.zeros(self.R, dtype=bool)          # impossible evidence
        self.loops = dense_loops.loops() if lik.compiled else None

    # factor tables ------------------------------------------------------------------------

    def _transition(self) -> None:
        """Eq 5.1 per (row, configuration): log mass over bin differences and log normaliser
        over source bins, and their derivatives in the mean shift and in sigma_t (stacked in
        that order on axis 2)."""
        lik, B = self.lik, self.lik.bins
        shift = mean_shift(_columns(self.theta, 1), lik.inputs[:, 0], lik.inputs[:, 1],
                           lik.inputs[:, 2] if self.advised else None)
        self.shift = shift
        if self.reverting:          # built per configuration (see _reverting)
            self._reverting_cfg = -1
            return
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
        self.g = np.exp(self.log_g)
        near = self.log_z >= _FAR_ROW
        self.row_factor = np.exp(-np.where(near, self.log_z, np.inf))
        self.far = [np.nonzero(~near[:, n]) for n in range(near.shape[1])]

    def _reverting(self, cfg: int, slopes: bool = False):
        """Eq 5.1 with reversion for configuration ``cfg``: the log transition (R, B, B) over
        (source j, destination b), the untruncated bin mass over its normaliser, with the mean
        mu_j = (1 - w_tr) c_j + shift. With ``slopes``, also d log mass / d mu and
        d log mass / d sigma_t (R, B, B) and d log Z / d mu and d log Z / d sigma_t (R, B).
        The last configuration asked for is kept."""
        if self._reverting_cfg == cfg and (not slopes or self._reverting_out[1] is not None):
            return self._reverting_out
        lik, B = self.lik, self.lik.bins
        sigma = self.theta[:, 10][:, None, None]
        rate = self.theta[:, 12][:, None, None]
        mu = (1.0 - rate) * lik.centres[None, :, None] + self.shift[:, cfg][:, None, None]
        edges = np.arange(B + 1) / B
        lo, hi = (edges[None, None, :-1] - mu) / sigma, (edges[None, None, 1:] - mu) / sigma
        log_mass = _log_bin_masses(lo, hi)                                 # (R, B, B)
        a, b = -mu / sigma, (1.0 - mu) / sigma                             # (R, B, 1)
        log_z = log_normal_mass(a, b)
        out = [log_mass - log_z, None]
        if slopes:
            p_lo, p_hi = phi_over_mass(lo, log_mass), phi_over_mass(hi, log_mass)
            p_a, p_b = phi_over_mass(a, log_z)[..., 0], phi_over_mass(b, log_z)[..., 0]
            a, b = a[..., 0], b[..., 0]
            with np.errstate(invalid="ignore"):
                out[1] = ((p_lo - p_hi) / sigma,
                          (np.nan_to_num(lo) * p_lo - np.nan_to_num(hi) * p_hi) / sigma,
                          (p_a - p_b) / sigma[..., 0], (a * p_a - b * p_b) / sigma[..., 0])
        self._reverting_cfg, self._reverting_out = cfg, out
        return out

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
        self.c = np.exp(self.log_c)

    def _intervention(self) -> None:
        """Eq 5.2 over (source bin, destination bin) per row and observed external cause:
        P(i = 0) and P(i = 1), the logit clipped to +-_LOGIT (a change below e^-345)."""
        lik = self.lik
        self.interv: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        t = lik.centres[None, :]
        dt = lik.centres[None, :] - lik.centres[:, None]
        for e in lik.externals.tolist():
            x = intervention_logit(_columns(self.theta, 2), t, dt, float(e))    # (R, B, B)
            np.clip(x, -_LOGIT, _LOGIT, out=x)
            odds = np.exp(x, out=x)                   # P(i = 1) / P(i = 0)
            p0 = odds + 1.0
            np.reciprocal(p0, out=p0)
            self.interv[e] = (p0, np.multiply(odds, p0, out=odds))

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
        p = None if code < 0 else self.interv[code % 2][code // 2]
        if self.reverting:
            log_m = self._reverting(cfg)[0]
            if crit >= 0:
                log_m = log_m + _toeplitz(self.log_c[:, crit], B)
            m = np.exp(log_m)
            if p is not None:
                m *= p
            return self._cached(key, _flushed(m))
        gc = self.g[:, cfg] * self.c[:, crit] if crit >= 0 else self.g[:, cfg]
        if self.loops is not None:
            m = np.empty((self.R, B, B))
            self.loops.build_table(np.ascontiguousarray(gc), self.row_factor[:, cfg],
                                   dense_loops.empty_slope() if p is None else p, _FLUSH, m)
        else:
            m = _toeplitz(gc, B) * self.row_factor[:, cfg, :, None]
            if p is not None:
                m *= p
            _flushed(m)
        rows, js = self.far[cfg]
        if rows.size:       # means far outside [0, 1]: mass over normaliser in log space
            log_gc = self.log_g[:, cfg] + (self.log_c[:, crit] if crit >= 0 else 0.0)
            window = (B - 1 - js)[:, None] + np.arange(B)
            far = np.exp(log_gc[rows[:, None], window] - self.log_z[rows, cfg, js][:, None])
            m[rows, js] = _flushed(far if p is None else far * p[rows, js])
        return self._cached(key, m)

    def _cached(self, key: int, m: np.ndarray) -> np.ndarray:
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
        if self.reverting:
            out = self._reverting(cfg)[0][r]
            if crit >= 0:
                out = out + _toeplitz(self.log_c[r, crit], B)
        else:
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
        share = self.backward()
        grad = self.gradient()
        with np.errstate(invalid="ignore"):
            ok = (~self.bad & (share <= _MAX_REL_ERROR) & np.isfinite(grad).all(axis=1)
                  & np.isfinite(self.loglik))
        redone = sum(int(f.sum()) for f in self.logged)
        if redone:
            log.debug("%d (row, step) pairs redone in log space", redone)
        if not ok.all():
            log.debug("refused rows %s of %d", np.flatnonzero(~ok).tolist(), self.R)
        return np.where(ok, self.loglik, -np.inf), np.where(ok[:, None], grad, 0.0), ok

    def source(self, k: int, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """Beliefs (R, n, B) over t_k of positions lo..hi-1 of step k."""
        step = self.lik.steps[k]
        if k == 0:
            n = step.table.size if hi is None else hi - lo
            return np.broadcast_to(self.lik.alpha0, (self.R, n, self.lik.bins))
        return self.alphas[k - 1][:, step.prev[lo:hi]]

    def forward(self) -> None:
        """Filtered beliefs after every step (eq 5.6), the step totals, the log-likelihood."""
        lik, R, B = self.lik, self.R, self.lik.bins
        self.alphas, self.tot, self.logged = [], [], []
        loglik = np.zeros(R)
        with np.errstate(divide="ignore", invalid="ignore"):
            for k, step in enumerate(lik.steps):
                n = step.table.size
                src = self.source(k) if k else None
                out = np.empty((R, n, B))
                for key, lo, hi in step.groups:
                    m = self.table(key)
                    if k == 0:                  # every sequence starts from the prior
                        out[:, lo:hi] = np.matmul(lik.alpha0, m)[:, None, :]
                    else:
                        np.matmul(src[:, lo:hi], m, out=out[:, lo:hi])
                if self.loops is not None:
                    tot = np.empty((R, n))
                    self.loops.forward_finish(out, self.f_scaled, step.fid, _FLUSH, tot)
                else:
                    if step.feedback:
                        out *= self.f_scaled[:, step.fid]
                    tot = out.sum(axis=2)
                    out /= tot[:, :, None]
                    _flushed(out)
                logged = ~(tot > _UNDERFLOW)
                steps = np.log(tot) + self.f_scale[:, step.fid]
                for r, i in zip(*np.nonzero(logged)):
                    steps[r, i] = self._log_forward(int(r), k, int(i), out)
                    tot[r, i] = 1.0
                loglik += steps.sum(axis=1)
                self.alphas.append(out)
                self.tot.append(tot)
                self.logged.append(logged)
        self.loglik = loglik

    def _log_forward(self, r: int, k: int, i: int, out: np.ndarray) -> float:
        """Step k of position i for row r in log space, into out[r, i]; its log total."""
        step = self.lik.steps[k]
        with np.errstate(divide="ignore"):
            la = np.log(self.source(k, i, i + 1)[r, 0])
        lp = (logsumexp(la[:, None] + self.log_table(r, int(step.table[i])), axis=0)
              + self.log_f[r, step.fid[i]])
        top = float(lp.max())
        if not np.isfinite(top):                  # impossible evidence for this row
            self.bad[r] = True
            out[r, i] = 1.0 / self.lik.bins
            return 0.0
        w = np.exp(lp - top)
        total = float(w.sum())
        out[r, i] = _flushed(w / total)
        return top + math.log(total)

    def backward(self) -> np.ndarray:
        """Backward messages (eq 5.7, each scaled to a maximum of 1), the pair-posterior
        weights of every step, the sigma_f gradient, and each row's certificate: the summed
        share of its likelihood that flushing may hold.

        The pair posterior of step k at position i is alpha_k[j] table[j, b] weight[b] with
        weight = O_f * beta_{k+1} / (total_k E_{alpha_{k+1}}[beta_{k+1}]), O_f scaled.

        Each entry of a belief is off by at most 2 _ENTRY_ERROR / total (tables are off by
        _ENTRY_ERROR per entry and the belief that weighs them sums to 1; the total is 1 after
        a log-space step), each entry of a message by 2 B _ENTRY_ERROR / top (none at a
        sequence's end). Weighed by the messages (at most 1 each, so by at most B in all),
        that is a share of the likelihood of at most 2 B _ENTRY_ERROR / (total E_alpha[beta])
        and 2 B _ENTRY_ERROR / (top E_alpha[beta])."""
        lik, R, B = self.lik, self.R, self.lik.bins
        floor = math.log(2 * B * _ENTRY_ERROR)
        self.weights = [None] * len(lik.steps)
        self.extra: dict[int, np.ndarray] = {}           # pair posteriors of log-space steps
        self.g_sigma_f = np.zeros(R)
        share = np.zeros(R)
        beta = lost_b = None                             # of the step after
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for k in range(len(lik.steps) - 1, -1, -1):
                step, alpha = lik.steps[k], self.alphas[k]
                n = step.table.size
                if beta is None:                         # the last step: beta = 1
                    b_in = np.ones((R, n, B))
                    lost_in = np.full((R, n), -np.inf)
                else:
                    b_in, lost_in = beta[:, step.next], lost_b[:, step.next]
                if self.loops is not None:
                    norm, bf = np.empty((R, n)), np.empty((R, n, B))
                    self.loops.backward_start(alpha, b_in, self.f_scaled, self.df_sigma,
                                              step.fid, _FLUSH, norm, self.g_sigma_f, bf)
                else:
                    norm = np.einsum("rib,rib->ri", alpha, b_in)
                lost_f = floor - np.log(self.tot[k])
                share += np.nan_to_num(np.exp(np.logaddexp(lost_f, lost_in) - np.log(norm)),
                                       nan=np.inf).sum(axis=1)
                good = norm > 0
                self.bad |= ~good.all(axis=1)
                norm = np.where(good, norm, 1.0)
                if self.loops is None:
                    bf = b_in
                    if step.feedback:
                        # eq 5.4: the smoothed belief of t_{k+1} against d log O_f / d sigma_f
                        ab = alpha * b_in
                        ab *= self.df_sigma[:, step.fid]
                        self.g_sigma_f += (ab.sum(axis=2) / norm).sum(axis=1)
                        bf = _flushed(b_in * self.f_scaled[:, step.fid])
                coef = 1.0 / (norm * self.tot[k])
                for r, i in zip(*np.nonzero(self.logged[k])):
                    coef[r, i] = 0.0
                    self._log_pairs(int(r), k, int(i), b_in[r, i])
                self.weights[k] = bf * coef[:, :, None]
                if k == 0 and not lik.prior_loss:        # t_0's message is not needed
                    break
                beta = np.empty((R, n + 1, B))
                beta[:, n] = 1.0                         # position n: sequences that ended
                for key, lo, hi in step.groups:
                    np.matmul(bf[:, lo:hi], self.table(key).transpose(0, 2, 1),
                              out=beta[:, lo:hi])
                if self.loops is not None:
                    top = np.empty((R, n))
                    self.loops.backward_finish(beta, n, _FLUSH, top)
                else:
                    top = beta[:, :n].max(axis=2)
                    beta[:, :n] /= top[:, :, None]
                    _flushed(beta)
                lost_b = np.full((R, n + 1), -np.inf)
                lost_b[:, :n] = floor - np.log(top)
                redo = ~(top > _UNDERFLOW) | self.logged[k]
                for r, i in zip(*np.nonzero(redo)):
                    self._log_backward(int(r), k, int(i), b_in[r, i], beta)
                    lost_b[r, i] = floor
            if k == 0 and lik.prior_loss:
                start = np.einsum("rib,b->ri", beta[:, :-1], lik.alpha0)
                share += (2 * lik.prior_loss / start).sum(axis=1)
        return share

    def _log_backward(self, r: int, k: int, i: int, b_in: np.ndarray, beta: np.ndarray) -> None:
        """Step k's message at position i for row r in log space, into beta[r, i]."""
        step = self.lik.steps[k]
        with np.errstate(divide="ignore"):
            lb = logsumexp(self.log_table(r, int(step.table[i])) + self.log_f[r, step.fid[i]]
                           + np.log(b_in), axis=1)
        top = float(lb.max())
        if not np.isfinite(top):
            self.bad[r] = True
            beta[r, i] = 1.0                  # the row is refused; keep it finite
            return
        beta[r, i] = _flushed(np.exp(lb - top))

    def _log_pairs(self, r: int, k: int, i: int, b_in: np.ndarray) -> None:
        """The pair posterior of row r's log-space step k at position i, kept apart for its
        table."""
        step, B = self.lik.steps[k], self.lik.bins
        key = int(step.table[i])
        with np.errstate(divide="ignore"):
            lx = (np.log(self.source(k, i, i + 1)[r, 0])[:, None] + self.log_table(r, key)
                  + (self.log_f[r, step.fid[i]] + np.log(b_in))[None, :])
        top = float(lx.max())
        if not np.isfinite(top):
            self.bad[r] = True
            return
        x = np.exp(lx - top)
        extra = self.extra.setdefault(key, np.zeros((self.R, B, B)))
        extra[r] += _flushed(x / x.sum())

    def gradient(self) -> np.ndarray:
        """Fisher's identity: each table's pair posteriors, summed over the steps that use it,
        contracted with the derivatives of its log factors. (A refused row may carry
        non-finite values; every operation here keeps the rows apart.)"""
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            return self._gradient()

    def _gradient(self) -> np.ndarray:
        lik, R, B = self.lik, self.R, self.lik.bins
        n_keys = len(lik.keys)
        diag = np.zeros((n_keys, R, 2 * B - 1))      # pair posterior per bin difference
        source = np.zeros((n_keys, R, B))            # ... per source bin
        slope = np.zeros((n_keys, 2, R, B))          # d log O_i / d logit, per dest and source
        moves = np.zeros((n_keys, 3, R))             # reverting eq 5.1: d/d shift, sigma_t, w_tr
        if self.loops is not None:
            plain = np.empty((R, B, B))
        else:
            pad = np.zeros((R, B - 1 + 2 * B * B))   # see _diagonal_sums
            xi = pad[:, B - 1:].reshape(R, B, 2 * B)[:, :, :B]
        for key, uses in enumerate(lik.uses):
            a, w = [], []
            for k, lo, hi in uses:
                if k == 0:                # all from the prior: one row of summed weights
                    a.append(np.broadcast_to(lik.alpha0, (R, 1, B)))
                    w.append(self.weights[0][:, lo:hi].sum(axis=1, keepdims=True))
                else:
                    a.append(self.source(k, lo, hi))
                    w.append(self.weights[k][:, lo:hi])
            a, w = (np.concatenate(x, axis=1) if len(x) > 1 else x[0] for x in (a, w))
            code = lik.keys[key, 1]
            # d log O_i / d logit is S(-x) for i = 1 and -S(x) for i = 0
            p = None if code < 0 else self.interv[code % 2][0 if code // 2 else 1]
            sign = 1.0 if code // 2 else -1.0
            if self.loops is not None:
                np.matmul(a.transpose(0, 2, 1), w, out=plain)
                out = (diag[key], source[key], slope[key, 0], slope[key, 1])
                no_slope = dense_loops.empty_slope() if p is None else p
                self.loops.contract(plain, self.table(key), no_slope, sign, *out)
                if key in self.extra:
                    self.loops.contract(self.extra[key], np.ones((R, B, B)), no_slope, sign,
                                        *out)
                if self.reverting:
                    full = plain * self.table(key)
                    if key in self.extra:
                        full += self.extra[key]
                    moves[key] = self._reverting_moves(int(lik.keys[key, 0]), full)
                continue
            np.matmul(a.transpose(0, 2, 1), w, out=xi)
            xi *= self.table(key)
            if key in self.extra:
                xi += self.extra[key]
            diag[key] = _diagonal_sums(pad, B)
            source[key] = xi.sum(axis=2)
            if self.reverting:
                moves[key] = self._reverting_moves(int(lik.keys[key, 0]), xi)
            if p is not None:
                q = xi * p
                slope[key, 0], slope[key, 1] = sign * q.sum(axis=1), sign * q.sum(axis=2)
        cfg, code, crit = lik.keys.T
        grad = np.zeros((R, self.theta.shape[1]))
        p, prev = lik.inputs[cfg, 0], lik.inputs[cfg, 1]
        if self.reverting:
            grad[:, 0:3] = moves[:, 0].T @ np.stack([np.ones_like(p), p, p - prev], axis=1)
            grad[:, 10] = moves[:, 1].sum(axis=0)
            grad[:, 12] = moves[:, 2].sum(axis=0)
            if self.advised:
                grad[:, 13] = moves[:, 0].T @ lik.inputs[cfg, 2]
        else:
            # eq 5.1: the log mass is a function of d, the log normaliser of the source bin j
            d_shift = (np.einsum("krd,rkpd->rkp", diag, self.dg[:, cfg])
                       - np.einsum("krj,rkpj->rkp", source, self.dz[:, cfg]))  # (R, keys, 2)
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


    def _reverting_moves(self, cfg: int, xi: np.ndarray) -> np.ndarray:
        """Eq 5.1 with reversion: the pair posterior ``xi`` (R, B, B) of one table contracted
        with the derivatives of its log transition in the shift, sigma_t and w_tr, (3, R)."""
        _, (d_mass, s_mass, d_z, s_z) = self._reverting(cfg, slopes=True)
        c = self.lik.centres
        src = xi.sum(axis=2)
        by_mu = np.einsum("rjb,rjb->rj", xi, d_mass) - src * d_z        # (R, B)
        by_sigma = np.einsum("rjb,rjb->r", xi, s_mass) - np.einsum("rj,rj->r", src, s_z)
        return np.stack([by_mu.sum(axis=1), by_sigma, -(by_mu @ c)])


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
