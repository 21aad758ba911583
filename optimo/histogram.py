"""Histogram belief backend (thesis §5.2.4): exact recursions on B equal bins of [0, 1].

The latent trust is represented by the probabilities of the bins [b/B, (b+1)/B), b = 0..B-1.
For each step the backend builds the pairwise factor of eq 5.5 between a source bin j (t_{k-1})
and a destination bin b (t_k):

    M_k[j, b] = P(t_k in bin b | t_{k-1} = c_j)  *  prod_obs O(obs_k | t_k = c_b, t_{k-1} = c_j)

where c_j = (j + 0.5) / B is a bin centre and the transition mass is the exact truncated-normal
mass of the destination bin (eq 5.1). Filtering is eq 5.6 (sum over j, normalise), smoothing
eq 5.7 (the scaled backward recursion), prediction eq 5.8.

Speed comes from three facts. The transition is a narrow shifted kernel (sigma_t = 0.005 is 1.5
bins at B = 300), so each source bin reaches only a window of destination bins; the window holds
all but ``tail`` (1e-30) of the transition mass. The factor separates: the transition's bin mass
is a kernel of the bin difference b - j over a normaliser of the source j, the critique sees
only b - j, the feedback only b, and only the intervention needs a table over (j, b) pairs. And
each of those pieces depends on the step only through a handful of numbers (the shift of the
trust mean, the observed value and inputs), so it is built once per distinct configuration and
reused, keyed by those numbers. A step multiplies the pieces on its windows; where numba is
installed a compiled loop (:mod:`optimo.compiled`) does this without materialising the product,
and the numpy path that does materialise it stays the reference the tests compare with.

The window is exact only while the observations do not pull trust beyond it. Each step therefore
bounds the mass its windows may have cut (from the factor's values and decay at the open window
edges, weighted by the current belief); a step whose bound exceeds 1e-18 of its mass, or whose
factor grows towards an open edge where the belief has mass, is computed on the full B x B grid.

Extreme parameters and contradictory evidence are handled by keeping each piece scaled to a
maximum of 1 with its log-scale stored apart, and by redoing a step in log space whenever the
scaled recursion would underflow. Under such parameters products of pieces scaled to 1 fall
into the subnormal range, where arithmetic is slow (a compiled step ran 10 times slower on
Table 5-1's weights with the widest windows), so the pieces are lifted by an exact power of 2
when a chunk of steps is assembled; the lift cancels in every normalised quantity.

Which pieces a network gets follows from its CPDs: a transition with ``log_bin_kernel`` is
separable, otherwise (the reverting transition of :class:`optimo.cpds.RevertingPropagation`,
whose mean (1 - w_tr) t_{k-1} + shift moves with the source) it is tabulated over (source,
destination) pairs from its bin masses; an
observation with ``difference_only`` is a vector over bin differences, a non-pairwise one a
vector over destinations, any other a table over pairs.

The window bound is certified against its own step only. Mass a window cut can matter later:
evidence far more likely for the cut states than for the belief (seen with w_id = -61399,
k_c = 5862 and a drift of 0.35 per window, a factor of about exp(300)) would then be scored
against the wrong states. So the forward pass keeps the sum of the certified cuts, and where
that mass could hold more than 1e-12 of a step's likelihood (were the step's evidence to favour
it fully), the sequence is run again with windows that keep all but 1e-300 of the transition
mass (about 37 sigma_t; a few times slower). That is the limit of what doubles can hold anyway:
a state below exp(-745) of the belief is lost whatever the window, and evidence that later
favours it by more than that (steps less likely than about exp(-160); seen only for parameter
vectors at the far corners of BOUNDS) is beyond a filter of doubles.

A live estimator cannot run its past again on its own, so :class:`Stepper` (used by
:class:`optimo.OnlineEstimator`) keeps the same running sum of cuts and reports when a batch
filter over the windows seen so far would have switched to the widest windows; the estimator
then replays its history with them.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import logsumexp

from . import compiled
from .beliefs import Belief, BeliefResult, ImpossibleEvidenceError, Prediction, moments
from .dbn import Network

_UNDERFLOW = 1e-280
#: Each window cut is certified against its own step only; mass cut earlier (at most the sum of
#: those shares) can decide a later step whose evidence is improbable under the belief. A
#: sequence where that mass could exceed _RISK of some step's likelihood is run again with
#: windows of tail _WIDE_TAIL.
_RISK = 1e-12
_WIDE_TAIL = 1e-300
#: Steps whose pieces are assembled together.
_CHUNK = 256
#: Most table entries a Stepper keeps (16 MB).
_STEPPER_BUDGET = 2_000_000
#: Each of a step's four pieces is multiplied by 2**_LIFT_BITS when assembled (exact: a power
#: of 2). Products of pieces scaled to 1 fall into the subnormal range under extreme
#: parameters, where every multiplication costs a hundred times more; lifted, the products
#: (at most 2**1000, summed over at most B terms) stay normal and the arithmetic is unchanged.
_LIFT_BITS = 250
_LIFT = 2.0 ** _LIFT_BITS
#: Arguments of the compiled forward step when no target is predicted.
_NO_TARGET = np.zeros((0, 1, 1))
_NO_OUTCOMES = np.zeros(0)


class HistogramBackend:
    """Exact histogram inference on ``bins`` equal bins.

    Parameters
    ----------
    bins : int
        Number of bins B (>= 2); the thesis uses 300.
    tail : float
        Transition mass allowed outside each source bin's window of destination bins.
    table_budget : int
        Upper bound on the number of cached table entries (8 bytes each).
    compiled : bool, optional
        Run the steps' loops compiled by numba (:mod:`optimo.compiled`) or with numpy. Both give
        the same numbers; by default the compiled loops are used when numba can be imported.
    """

    kind = "histogram"

    def __init__(self, bins: int = 300, tail: float = 1e-30, table_budget: int = 30_000_000,
                 compiled: bool | None = None):
        if isinstance(bins, bool) or not isinstance(bins, (int, np.integer)) or bins < 2:
            raise ValueError(f"bins must be an integer >= 2, got {bins!r}")
        if not 0 < tail <= 1e-16:
            raise ValueError(f"tail must be in (0, 1e-16], got {tail!r}")
        if compiled and not _compiled_usable():
            raise ValueError("compiled=True needs numba, which cannot be imported")
        self.bins = int(bins)
        self.tail = float(tail)
        self.table_budget = int(table_budget)
        self._compiled = None if compiled is None else bool(compiled)
        self.centres = (np.arange(self.bins) + 0.5) / self.bins
        self.edges = np.arange(self.bins + 1) / self.bins

    @property
    def compiled(self) -> bool:
        """Whether the steps run in the compiled loops (decided on first use by default)."""
        if self._compiled is None:
            self._compiled = _compiled_usable()
        return self._compiled

    def settings(self) -> dict:
        return {"backend": "histogram", "bins": self.bins}

    def __repr__(self) -> str:
        return f"HistogramBackend(bins={self.bins})"

    # ----------------------------------------------------------------------------------------
    # public API

    def prior(self, prior: Belief | None) -> Belief:
        if prior is None:
            return Belief.uniform(self.bins)
        return Belief(self.centres, prior.histogram(self.bins), "histogram", prior.p)

    def widest(self) -> HistogramBackend:
        """This backend with the widest windows, those used when cut mass could matter."""
        if self.tail <= _WIDE_TAIL:
            return self
        return HistogramBackend(self.bins, tail=_WIDE_TAIL, table_budget=self.table_budget,
                                compiled=self._compiled)

    def _widened(self, run: _Run) -> HistogramBackend | None:
        """The backend to run again with, if cut mass could matter in ``run`` (see _RISK)."""
        if run.risk <= math.log(_RISK) or self.tail <= _WIDE_TAIL:
            return None
        return self.widest()

    def filter(self, net: Network, prior: Belief | None = None) -> BeliefResult:
        run = _Run(self, net, self.prior(prior))
        alphas, loglik = run.forward()
        if (wide := self._widened(run)) is not None:
            return wide.filter(net, prior)
        mean, std = moments(self.centres, alphas[1:])
        return BeliefResult(mean=mean, std=std, loglik=loglik,
                            last=Belief(self.centres, alphas[-1]), smoothed=False,
                            probs=alphas[1:])

    def smooth(self, net: Network, prior: Belief | None = None) -> BeliefResult:
        return self._smooth(net, prior, None, 0.0)

    def pair_posteriors(self, net: Network, prior: Belief | None = None,
                        threshold: float = 1e-12) -> tuple[BeliefResult, tuple]:
        """Smoothed beliefs plus the posterior of each (t_{k-1}, t_k) bin pair.

        Returns the smoothing result and arrays (step, source bin, destination bin, prob)
        over all pairs with posterior above ``threshold``; these are the expected sufficient
        statistics of EM and, by Fisher's identity, give the gradient of the log-likelihood.
        """
        pairs: list = []
        result = self._smooth(net, prior, pairs, threshold)
        if pairs:
            cols = tuple(np.concatenate(c) for c in zip(*pairs[::-1]))
        else:
            cols = (np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), np.zeros(0))
        return result, cols

    def _smooth(self, net: Network, prior, pairs, threshold) -> BeliefResult:
        run = _Run(self, net, self.prior(prior))
        alphas, loglik = run.forward()
        if (wide := self._widened(run)) is not None:
            return wide._smooth(net, prior, pairs, threshold)
        smoothed = run.backward(alphas, pairs, threshold)
        mean, std = moments(self.centres, smoothed[1:])
        return BeliefResult(mean=mean, std=std, loglik=loglik,
                            last=Belief(self.centres, smoothed[-1]), smoothed=True,
                            probs=smoothed[1:], initial=Belief(self.centres, smoothed[0]))

    def predict(self, net: Network, target: str, prior: Belief | None = None) -> Prediction:
        obs = net.observation(target)
        run = _Run(self, net.without(target), self.prior(prior))
        probs, loglik = run.forward(target=obs)
        if (wide := self._widened(run)) is not None:
            return wide.predict(net, target, prior)
        mle = obs.outcomes[np.argmax(probs, axis=1)]
        return Prediction(target=target, outcomes=obs.outcomes.copy(), probs=probs, mle=mle,
                          loglik=loglik)

    def stepper(self, prior: Belief | None = None) -> Stepper:
        """A forward filter that takes one network at a time (see :class:`Stepper`)."""
        return Stepper(self, self.prior(prior).weights)


def _compiled_usable() -> bool:
    return compiled.usable()


class Stepper:
    """The forward pass of :meth:`HistogramBackend.filter`, one network (usually one step) at a
    time, for a live estimator.

    Each call runs exactly the batch filter's arithmetic on its steps, continuing from the
    belief the previous call ended with; the pieces of the factor are cached across calls,
    keyed by the numbers that determine them (the shift of the trust mean, the observed values
    and inputs), so repeated configurations cost no table building. The running sum of the
    certified window cuts and the risk it carries are kept across calls as a batch filter keeps
    them across steps: :attr:`wants_widest` turns True once a batch filter over the same steps
    would be run again with the widest windows. The cache assumes that every network given to
    one stepper comes from the same CPD parameters.
    """

    def __init__(self, backend: HistogramBackend, alpha: np.ndarray) -> None:
        self.backend = backend
        #: The current filtered bin probabilities (B,).
        self.alpha = alpha
        # a live estimator meets new configurations for as long as it runs: keep fewer tables
        self._tables = _Tables(min(backend.table_budget // 2, _STEPPER_BUDGET))
        self._cut = 0.0
        self._risk = -math.inf

    def step(self, net: Network) -> tuple[np.ndarray, float]:
        """Filter ``net``'s steps from the current belief; return the last filtered bin
        probabilities (B,) and the log-likelihood of the steps (eq 5.6)."""
        run = _Run(self.backend, net, None, tables=self._tables, alpha0=self.alpha)
        alphas, loglik = run.forward(cut_so_far=self._cut, risk=self._risk)
        self._cut, self._risk = run.cut_so_far, run.risk
        self.alpha = alphas[-1]
        return self.alpha, loglik

    @property
    def can_widen(self) -> bool:
        """False if the backend's windows are already the widest."""
        return self.backend.tail > _WIDE_TAIL

    @property
    def wants_widest(self) -> bool:
        """True where a batch filter over the steps taken so far would rerun them with the
        widest windows (the risk of the cut mass exceeds 1e-12; see the module docstring)."""
        return self._risk > math.log(_RISK) and self.can_widen


def _groups(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First index of each distinct row and, per row, the number of its group."""
    if len(rows) <= 1:          # no steps, or the one step of a live update
        return np.zeros(len(rows), dtype=int), np.zeros(len(rows), dtype=int)
    if rows.shape[1] == 1:       # one column: a plain unique is several times faster
        _, first, inverse = np.unique(rows[:, 0], return_index=True, return_inverse=True)
    else:
        # rows compared as raw bytes (much faster than unique over axis 0); equal values with
        # other bit patterns (-0.0 and 0.0) only make an extra group, never merge two
        rows = np.ascontiguousarray(rows)
        keys = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


class _Tables(dict):
    """Scaled pieces of the pairwise factor, keyed by everything that determines them; each
    value is (table, log-scale). ``entries`` counts the floats held, ``budget`` bounds them."""

    entries = 0

    def __init__(self, budget: int) -> None:
        super().__init__()
        self.budget = budget

    def put(self, key, table: np.ndarray, scale: float) -> None:
        self[key] = (table, scale)
        self.entries += table.size

    def make_room(self, needed: int, keep: set) -> None:
        """Drop the tables not in ``keep`` if adding ``needed`` entries would pass the budget."""
        if self.entries + needed <= self.budget:
            return
        kept = {k: v for k, v in self.items() if k in keep}
        self.clear()
        self.entries = 0
        for k, (table, scale) in kept.items():
            self.put(k, table, scale)


class _Factor:
    """One CPD's part of the pairwise factor: which piece it feeds and its table per group.

    ``kind`` is "kernel" (a transition with a separable bin mass: a normaliser over sources and
    a kernel over bin differences), "diff" (a factor of the bin difference only), "dest" (of the
    destination only) or "pair" (a table over source and a band of destinations).
    ``group`` holds each step's group (-1 where the observation is absent) and ``keys`` each
    group's cache key.
    """

    def __init__(self, kind: str, group: np.ndarray, first: np.ndarray, keys: list, compute):
        self.kind, self.group, self.first, self.keys, self.compute = (kind, group, first, keys,
                                                                     compute)


class _Chunk:
    """The pieces of steps lo..hi-1: R (n, B), K (n, D), N (n, B), and per step an index into
    the stack Q (q, B, band) of pairwise tables, plus the log-scale; each piece is lifted by
    2**_LIFT_BITS (so a step's product by 2**(4 * _LIFT_BITS)). ``bound`` and ``outward``
    (n, B) are the steps' window-edge bounds (see _Run._edge_bounds)."""

    def __init__(self, lo, R, K, N, Q, q, scale):
        self.lo, self.R, self.K, self.N, self.Q, self.q, self.scale = lo, R, K, N, Q, q, scale
        self.bound = self.outward = None


def _scaled(logt: np.ndarray, axes: tuple) -> tuple[np.ndarray, np.ndarray]:
    """exp(logt) as (table, scale) with each table's maximum over ``axes`` scaled to 1."""
    scale = logt.max(axis=axes)
    scale = np.where(np.isfinite(scale), scale, 0.0)
    return np.exp(logt - np.expand_dims(scale, axes)), scale


class _Run:
    """One pass of the recursions over one network: factor pieces plus forward/backward.

    A step's pairwise factor over (source bin, window slot) is the product of a few pieces,
    each cached by what determines it (see the module docstring): the transition's normaliser
    and kernel, shared by steps with the same transition inputs, and each observed factor's
    piece, shared by steps with the same observed value and inputs. Each piece is scaled to a
    maximum of 1 with its log-scale kept apart (and lifted by 2**_LIFT_BITS when the pieces of
    a chunk of steps are assembled).
    """

    def __init__(self, backend: HistogramBackend, net: Network, prior: Belief | None,
                 tables: _Tables | None = None, alpha0: np.ndarray | None = None) -> None:
        self.b = backend
        self.net = net
        self.alpha0 = prior.weights if alpha0 is None else alpha0
        self.tables = _Tables(backend.table_budget // 2) if tables is None else tables
        B, K = backend.bins, net.steps
        tr = net.transition
        trans_in = tr.inputs()
        trans_rows = np.where(np.isnan(trans_in), -np.inf, trans_in)
        t_first, t_group = _groups(trans_rows)
        if K:
            centre, half = tr.window(backend.centres[None, :], t_first[:, None], backend.tail)
            radius = int(math.ceil(float(np.max(half)) * B)) + 1
        else:
            centre, radius = np.zeros((0, B)), 0
        self.width = w = min(2 * radius + 1, B)
        # Window start per (transition group, source bin); groups sharing starts share them.
        starts = np.clip(np.floor(centre * B).astype(np.int64) - w // 2, 0, B - w)
        s_first, s_group = _groups(starts)
        self.starts = starts[s_first]                                      # (placements, B)
        self.placement = s_group[t_group] if K else np.zeros(0, dtype=int)
        # Pairwise tables live on a band of destinations per source that covers every
        # placement's window; col[p] is where placement p's windows begin in it.
        if K:
            lo, hi = self.starts.min(axis=0), self.starts.max(axis=0) + w
            self.band = bw = min(B, int((hi - lo).max()))
            self.band_start = np.minimum(lo, B - bw)
            rel = self.starts - np.arange(B)
            self.d_lo = int(rel.min())
            self.d_count = int(rel.max()) + w - self.d_lo
        else:
            self.band, self.band_start, self.d_lo, self.d_count = w, np.zeros(B, int), 0, 1
        self.col = self.starts - self.band_start
        band_key = (self.band_start.tobytes(), self.band)
        d_key = (self.d_lo, self.d_count)
        # window edges that are not the ends of [0, 1] (where the window could cut mass)
        self.open_lo = self.starts > 0
        self.open_hi = self.starts + w - 1 < B - 1
        self.dense_dest = np.broadcast_to(np.arange(B), (B, B))
        self.dense_steps: set[int] = set()
        self.fallback: set[int] = set()
        self.chunks: dict[int, _Chunk] = {}
        self.index: dict[int, tuple] = {}

        keys = trans_rows[t_first].tolist()
        if hasattr(tr, "log_bin_kernel"):
            self.factors = [_Factor("kernel", t_group, t_first,
                                    [("t", d_key, *r) for r in keys], self._kernel_tables)]
        else:
            self.factors = [_Factor("pair", t_group, t_first,
                                    [("t", band_key, *r) for r in keys], self._pair_tables(None))]
        for o in net.observations:
            values = np.asarray(o.values, dtype=float)
            seen = ~np.isnan(values)
            rows = np.concatenate([values[:, None], o.inputs()], axis=1)
            first, group = _groups(np.where(seen[:, None], rows, -np.inf))
            group = np.where(seen, group, -1)
            rep = rows[first].tolist()
            if getattr(o, "difference_only", False):
                kind, compute, prefix = "diff", self._diff_tables(o), (o.name, "diff", d_key)
            elif not o.pairwise:
                kind, compute, prefix = "dest", self._dest_tables(o), (o.name, "dest")
            else:
                kind, compute, prefix = "pair", self._pair_tables(o), (o.name, "pair", band_key)
            self.factors.append(_Factor(kind, group, first, [prefix + tuple(r) for r in rep],
                                        compute))

    # pieces ---------------------------------------------------------------------------------

    def _kernel_tables(self, steps: np.ndarray):
        """Per step, the transition's inverse normaliser over sources (B) followed by its kernel
        over the run's bin differences (D), as one scaled row."""
        B = self.b.bins
        log_g, log_z = self.net.transition.log_bin_kernel(
            B, np.arange(self.d_lo, self.d_lo + self.d_count), steps)
        g, g_scale = _scaled(log_g, (1,))
        r, r_scale = _scaled(-log_z, (1,))
        return list(zip(np.concatenate([r, g], axis=1), g_scale + r_scale))

    def _diff_tables(self, obs):
        def compute(steps: np.ndarray):
            d = np.arange(self.d_lo, self.d_lo + self.d_count) / self.b.bins
            logt = obs.log_factor(obs.values[steps][:, None], d[None, :], 0.0, steps[:, None])
            return list(zip(*_scaled(np.asarray(logt, dtype=float), (1,))))

        return compute

    def _dest_tables(self, obs):
        def compute(steps: np.ndarray):
            c = self.b.centres[None, :]
            logt = obs.log_factor(obs.values[steps][:, None], c, c, steps[:, None])
            logt = np.broadcast_to(logt, (len(steps), self.b.bins))
            return list(zip(*_scaled(np.asarray(logt, dtype=float), (1,))))

        return compute

    def _pair_tables(self, obs):
        """Tables over (source, band slot) of an observation, or of the transition if None."""
        def compute(steps: np.ndarray):
            dest = (self.band_start[:, None] + np.arange(self.band))[None]
            if obs is None:
                logt = self.log_transition(steps, dest)
            else:
                logt = self._log_obs(obs, steps, dest)
            return list(zip(*_scaled(logt, (1, 2))))

        return compute

    def _fill(self, fac: _Factor, groups: np.ndarray, keep: set) -> None:
        """Build (once) the tables of ``fac`` for ``groups`` that are not cached yet."""
        missing = [g for g in groups.tolist() if fac.keys[g] not in self.tables]
        if not missing:
            return
        B = self.b.bins
        per = {"kernel": B + self.d_count, "diff": self.d_count, "dest": B,
               "pair": B * self.band}[fac.kind]
        self.tables.make_room(len(missing) * per, keep)
        chunk = max(1, 1_000_000 // per)
        for lo in range(0, len(missing), chunk):
            gs = missing[lo:lo + chunk]
            for g, (table, scale) in zip(gs, fac.compute(fac.first[gs])):
                self.tables.put(fac.keys[g], table, scale)

    def _chunk(self, lo: int) -> _Chunk:
        """The pieces of the steps lo..lo+_CHUNK-1 (cached; lo is a multiple of _CHUNK)."""
        if lo in self.chunks:
            return self.chunks[lo]
        hi = min(lo + _CHUNK, self.net.steps)
        n, B, D = hi - lo, self.b.bins, self.d_count
        R, Kd, N = np.full((n, B), _LIFT), np.full((n, D), _LIFT), np.full((n, B), _LIFT)
        scale = np.zeros(n)
        used = [np.unique(f.group[lo:hi]) if n > 1 else f.group[lo:hi] for f in self.factors]
        keep = {f.keys[g] for f, u in zip(self.factors, used) for g in u.tolist() if g >= 0}
        pair_sel, pair_tabs = [], []
        for fac, uniq in zip(self.factors, used):
            uniq = uniq[uniq >= 0]
            if uniq.size == 0:
                if fac.kind == "pair":
                    pair_sel.append(np.full(n, -1))
                    pair_tabs.append([])
                continue
            self._fill(fac, uniq, keep)
            got = [self.tables[fac.keys[g]] for g in uniq.tolist()]
            g = fac.group[lo:hi]
            sel = np.where(g >= 0, np.searchsorted(uniq, g), -1)
            seen = sel >= 0
            scale[seen] += np.array([s for _, s in got])[sel[seen]]
            if fac.kind == "kernel":
                rows = np.stack([t for t, _ in got])[sel[seen]]
                R[seen] = rows[:, :B] * _LIFT
                Kd[seen] *= rows[:, B:]
            elif fac.kind == "diff":
                Kd[seen] *= np.stack([t for t, _ in got])[sel[seen]]
            elif fac.kind == "dest":
                N[seen] *= np.stack([t for t, _ in got])[sel[seen]]
            else:
                pair_sel.append(sel)
                pair_tabs.append([t for t, _ in got])
        ones = np.full((1, B, self.band), _LIFT)
        if pair_sel:
            first, q = _groups(np.stack(pair_sel, axis=1))
            Q = []
            for step in first.tolist():
                parts = [tabs[s[step]] for s, tabs in zip(pair_sel, pair_tabs) if s[step] >= 0]
                prod = ones[0] if not parts else parts[0] * _LIFT
                for t in parts[1:]:
                    prod = prod * t
                Q.append(prod)
            Q = np.stack(Q)
        else:
            Q, q = ones, np.zeros(n, dtype=int)
        self.chunks[lo] = ch = _Chunk(lo, R, Kd, N, Q, q, scale)
        ch.bound, ch.outward = self._edge_bounds(self._rims(ch, n), self.placement[lo:hi])
        while len(self.chunks) > 4:
            del self.chunks[next(iter(self.chunks))]
        return ch

    def _rims(self, ch: _Chunk, n: int) -> np.ndarray:
        """The factor's values at window slots 0, 1, w-2 and w-1 of every source row of the
        chunk's n steps, (n, 4, B): the two outermost slots at each edge, which enter the
        window-cut bound."""
        B, w = self.b.bins, self.width
        p = self.placement[ch.lo:ch.lo + n]
        if self.b.compiled:
            out = np.empty((n, 4, B))
            compiled.loops().rims(ch.R, ch.K, ch.N, ch.Q, ch.q, self.starts, self.col, p,
                                  self.d_lo, w, out)
            return out
        slots = np.array([0, min(1, w - 1), max(w - 2, 0), w - 1])[:, None]
        dest = self.starts[p][:, None, :] + slots                        # (n, 4, B)
        s = np.arange(n)[:, None, None]
        j = np.arange(B)
        d = s * self.d_count + (dest - j - self.d_lo)
        q = (ch.q[:, None, None] * B + j) * self.band + self.col[p][:, None, :] + slots
        return ((ch.R[:, None, :] * ch.K.take(d)) * ch.Q.take(q)) * ch.N.take(s * B + dest)

    def _rows(self, ch: _Chunk, s: np.ndarray, j: np.ndarray):
        """Rows of the scaled pairwise factor of steps ch.lo + s at source bins j: the window
        values (r, w) and their destination bins (r, w)."""
        p = self.placement[ch.lo + s][:, None]
        s, j = s[:, None], j[:, None]
        slot = np.arange(self.width)
        dest = self.starts[p, j] + slot
        m = ((ch.R[s, j] * ch.K[s, dest - j - self.d_lo]) * ch.Q[ch.q[s], j, self.col[p, j] + slot]
             * ch.N[s, dest])
        return m, dest

    # full-grid and log-space steps ----------------------------------------------------------

    def log_transition(self, steps: np.ndarray, dest: np.ndarray) -> np.ndarray:
        b, tr = self.b, self.net.transition
        dest = np.broadcast_to(dest, (len(steps),) + dest.shape[1:])
        if hasattr(tr, "log_bin_mass"):
            return tr.log_bin_mass(b.bins, dest, steps)
        return tr.log_mass(b.edges[dest], b.edges[dest + 1], b.centres[None, :, None],
                           steps[:, None, None])

    def _log_obs(self, obs, steps: np.ndarray, dest: np.ndarray) -> np.ndarray:
        """log of an observation's factor over (steps, source bin, destination ``dest``)."""
        b = self.b
        v = obs.values[steps][:, None, None]
        if getattr(obs, "difference_only", False):
            # the factor sees only t_k - t_{k-1} = (dest - j) / B: evaluate each distinct
            # bin difference once and gather
            d = np.broadcast_to(dest - np.arange(b.bins)[None, :, None],
                                (len(steps),) + dest.shape[1:])
            lo = int(d.min())
            dd = np.arange(lo, int(d.max()) + 1) / b.bins
            table = obs.log_factor(v[:, :, 0], dd[None, :], 0.0, steps[:, None])
            flat = np.take_along_axis(table, (d - lo).reshape(len(steps), -1), axis=1)
            return flat.reshape(d.shape)
        out = obs.log_factor(v, b.centres[dest], b.centres[None, :, None], steps[:, None, None])
        return np.broadcast_to(out, (len(steps),) + dest.shape[1:])

    def _log_table(self, k: int) -> np.ndarray:
        """log of step k's pairwise factor, on its window or on the full grid if flagged."""
        steps = np.array([k])
        if k in self.dense_steps:
            dest = self.dense_dest[None]
        else:
            dest = (self.starts[self.placement[k]][:, None] + np.arange(self.width))[None]
        out = self.log_transition(steps, dest).copy()
        for o in self.net.observations:
            if not np.isnan(o.values[k]):
                out += self._log_obs(o, steps, dest)
        return out[0]

    def _table(self, k: int):
        """Step k's scaled pairwise factor (B, w or B), its flat destination bins, log-scale and
        the power of 2 it is lifted by (0 for a full-grid table)."""
        if k in self.dense_steps:
            logm = self._log_table(k)
            scale = float(logm.max())
            return np.exp(logm - scale), self.dense_dest.reshape(-1), scale, 0
        ch = self._chunk(k - k % _CHUNK)
        s = k - ch.lo
        d, q, dest = self._indices(self.placement[k])
        # the same products, in the same order, as _rows and the compiled loops
        m = (ch.R[s][:, None] * ch.K[s].take(d)) * ch.Q[ch.q[s]].take(q) * ch.N[s].take(dest)
        return m, dest.reshape(-1), float(ch.scale[s]), 4 * _LIFT_BITS

    def _indices(self, p: int):
        """Flat indices of placement p's windows into K, into a band table and into N."""
        if p not in self.index:
            B, slot = self.b.bins, np.arange(self.width)
            dest = self.starts[p][:, None] + slot
            d = dest - np.arange(B)[:, None] - self.d_lo
            q = (np.arange(B) * self.band + self.col[p])[:, None] + slot
            self.index[p] = (d, q, dest)
        return self.index[p]

    def _edge_bounds(self, rims: np.ndarray, placement: np.ndarray):
        """Edge bounds (n, B) and outward-growth masks (n, B) of n tables, from their rims
        (n, 4, B): window slots 0, 1, w-2 and w-1 of every source row."""
        if self.width < 3:
            open_any = self.open_lo[placement] | self.open_hi[placement]
            return np.zeros(open_any.shape), open_any
        bound, grows = [], []
        for edge, inner, is_open in ((rims[:, 0], rims[:, 1], self.open_lo[placement]),
                                     (rims[:, 3], rims[:, 2], self.open_hi[placement])):
            # beyond an edge where the factor decays by at least half per slot, the cut is at
            # most a geometric series: edge / (1 - ratio)
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                ratio = np.where(inner > 0, edge / inner, np.where(edge > 0, np.inf, 0.0))
            decays = is_open & (ratio <= 0.5)
            bound.append(np.where(decays, edge / (1.0 - np.where(decays, ratio, 0.0)), 0.0))
            grows.append(is_open & ~(ratio <= 0.5))
        return bound[0] + bound[1], grows[0] | grows[1]

    @staticmethod
    def _window_cut(cut: float, hit: bool, tot: float, mass: float) -> float:
        """Upper bound on the share of a step's mass its windows cut, from the belief-weighted
        edge bound ``cut`` and whether a source with mass sees its factor grow outwards
        (``hit``: then no bound holds, inf); 0 where the step underflows (redone in log space
        on the full grid). ``tot`` and ``cut`` are lifted alike, ``mass`` is not."""
        if not mass > _UNDERFLOW:
            return 0.0
        return math.inf if hit else cut / tot

    def _impossible(self, step: int) -> None:
        seen = {o.name: float(o.values[step]) for o in self.net.observations
                if not np.isnan(o.values[step])}
        raise ImpossibleEvidenceError(
            f"step {step}: the evidence {seen} has zero probability for every trust value "
            "under these parameters", step)

    def _log_step(self, k: int, alpha: np.ndarray):
        """A forward step in log space on the full grid, for when the scaled tables underflow."""
        self.dense_steps.add(k)
        self.fallback.add(k)
        with np.errstate(divide="ignore"):
            logw = self._log_table(k) + np.log(alpha)[:, None]
        top = float(logw.max())
        if not np.isfinite(top):
            self._impossible(k)
        return np.exp(logw - top), self.dense_dest.reshape(-1), top

    # recursions ---------------------------------------------------------------------------

    def _windowed_step(self, k: int, alpha: np.ndarray, target, target_cache: dict):
        """Step k on its windows.

        Returns the predicted mass (B,) and its total (both lifted), the total unlifted, the
        window-cut share, the log-scale, the joint alpha * m with its destinations (numpy path
        only) and, with a pairwise ``target``, its unnormalised predictive (compiled path only).
        """
        B = self.b.bins
        w = dest = q = None
        ch = self._chunk(k - k % _CHUNK)
        s = k - ch.lo
        bound, outward = ch.bound[s], ch.outward[s]
        if self.b.compiled:
            p = self.placement[k]
            pred = np.empty(B)
            args = (alpha, ch.R[s], ch.K[s], ch.N[s], ch.Q[ch.q[s]], self.starts[p],
                    self.col[p], self.d_lo, self.width)
            if target is not None and target.pairwise:
                T = self._target_table(target, k, target_cache)
                q = np.empty(T.shape[0])
                compiled.loops().forward_target_step(*args, T, pred, q)
                cut, hit = float(alpha @ bound), bool((alpha[outward] > 1e-300).any())
            else:
                cut, hit = compiled.loops().forward_step(*args, bound, outward, pred)
            scale, bits = float(ch.scale[s]), 4 * _LIFT_BITS
        else:
            m, dest, scale, bits = self._table(k)
            w = alpha[:, None] * m
            pred = np.bincount(dest, weights=w.reshape(-1), minlength=B)
            cut, hit = float(alpha @ bound), bool((alpha[outward] > 1e-300).any())
        tot = pred.sum()
        mass = math.ldexp(tot, -bits)
        return pred, tot, mass, self._window_cut(cut, hit, tot, mass), scale, w, dest, q

    def forward(self, target=None, cut_so_far: float = 0.0, risk: float = -math.inf):
        """Filtered beliefs (K+1, B) including the prior, and the log-likelihood (eq 5.6).

        With ``target`` (an observation removed from the network), return instead the
        predictive probabilities of its outcomes per step (eq 5.8). ``cut_so_far`` and
        ``risk`` continue the window-cut bookkeeping of earlier steps (see _RISK); their new
        values are left in the attributes of the same names.
        """
        B, K = self.b.bins, self.net.steps
        alphas = np.empty((K + 1, B))
        alphas[0] = alpha = self.alpha0
        loglik = 0.0
        # log of the largest share of a step's likelihood that mass cut at earlier steps could
        # hold (see _RISK)
        self.risk = risk
        tgt_cache: dict = {}
        if target is not None:
            probs = np.empty((K, target.outcomes.size))
        for k in range(K):
            pred, tot, mass, cut, scale, w, dest, q = self._windowed_step(k, alpha, target,
                                                                          tgt_cache)
            if cut > 1e-18:
                cut, q = 0.0, None
                self.dense_steps.add(k)
                m, dest, scale, _ = self._table(k)
                w = alpha[:, None] * m
                pred = np.bincount(dest, weights=w.reshape(-1), minlength=B)
                tot = mass = pred.sum()
            if not mass > _UNDERFLOW:
                w, dest, scale = self._log_step(k, alpha)
                q = None
                pred = np.bincount(dest, weights=w.reshape(-1), minlength=B)
                tot = mass = pred.sum()
            step = scale + math.log(mass)
            loglik += step
            # mass cut so far, were this step's evidence to favour it as much as possible
            # over the belief (its likelihood is then at most 1 against exp(step))
            if cut_so_far > 0:
                self.risk = max(self.risk, math.log(cut_so_far) - step)
            cut_so_far += cut
            alpha = pred / tot
            alphas[k + 1] = alpha
            if target is not None:
                if q is None:
                    q = self._predictive(target, k, w, dest, alpha, tgt_cache)
                probs[k] = q / q.sum()
        self.cut_so_far = cut_so_far
        if target is not None:
            return probs, loglik
        return alphas, loglik

    def _target_table(self, target, k: int, cache: dict) -> np.ndarray:
        """exp of a pairwise target's factor per outcome on step k's windows or full grid,
        (O, B, w or B), cached by the placement and the target's inputs."""
        b = self.b
        dense = k in self.dense_steps
        key = (-1 if dense else int(self.placement[k]), tuple(target.inputs()[k]))
        if key not in cache:
            d = self.dense_dest if dense else (self.starts[self.placement[k]][:, None]
                                               + np.arange(self.width))
            f = target.log_factor(target.outcomes[:, None, None], b.centres[d][None],
                                  b.centres[None, :, None], np.array([[[k]]]))
            cache[key] = np.ascontiguousarray(np.exp(f))
        return cache[key]

    def _predictive(self, target, k, w, dest, alpha, cache) -> np.ndarray:
        """P(target_k = outcome | the other evidence up to k), up to a constant factor."""
        b = self.b
        if target.pairwise:
            T = self._target_table(target, k, cache)
            return T.reshape(T.shape[0], -1) @ w.reshape(-1)
        key = ("single", tuple(target.inputs()[k]))
        if key not in cache:
            cache[key] = target.log_factor(target.outcomes[:, None], b.centres[None, :],
                                           b.centres[None, :], np.array([[k]]))
        logf = cache[key]
        q = np.exp(logf) @ alpha
        if not q.sum() > _UNDERFLOW:   # every outcome improbable: redo in log space
            with np.errstate(divide="ignore"):
                logq = logsumexp(logf + np.log(alpha)[None, :], axis=1)
            q = np.exp(logq - logq.max())
        return q

    def _backward_step(self, k: int, beta: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """beta_{k-1} from beta_k through step k's windows (scaled to a maximum of 1)."""
        B = self.b.bins
        if self.b.compiled and k not in self.dense_steps:
            ch = self._chunk(k - k % _CHUNK)
            s, p = k - ch.lo, self.placement[k]
            out = np.empty(B)
            compiled.loops().backward_step(beta, alpha, ch.R[s], ch.K[s], ch.N[s],
                                           ch.Q[ch.q[s]], self.starts[p], self.col[p],
                                           self.d_lo, self.width, out)
            return out
        m, dest, _, _ = self._table(k)
        beta = (m * beta[dest].reshape(B, -1)).sum(axis=1)
        # states the filter rules out cannot matter earlier; dropping them keeps the rescaling
        # below from being set by an irrelevant state
        beta[alpha == 0] = 0.0
        top = beta.max()
        return beta / top if top > 0 else beta

    def backward(self, alphas: np.ndarray, pairs: list | None = None,
                 threshold: float = 1e-12) -> np.ndarray:
        """Smoothed beliefs (K+1, B) from the filtered ones (eq 5.7, scaled backward form).

        With a list ``pairs``, also append the posterior of the pairs
        (t_{k-1} = bin j, t_k = bin b) as arrays (step, j, b, probability), keeping entries
        above ``threshold``.
        """
        B, K = self.b.bins, self.net.steps
        betas = np.empty_like(alphas)
        betas[K] = beta = np.ones(B)
        for k in range(K - 1, -1, -1):
            scaled = None if k in self.fallback else self._backward_step(k, beta, alphas[k])
            # a scaled step whose every reachable term underflowed is redone in log space
            if scaled is None or not np.any(scaled[alphas[k] > 0] > 0):
                if k in self.dense_steps:
                    dest = self.dense_dest
                else:
                    dest = self.starts[self.placement[k]][:, None] + np.arange(self.width)
                with np.errstate(divide="ignore"):
                    log_beta = logsumexp(self._log_table(k) + np.log(beta)[dest], axis=1)
                log_beta[alphas[k] == 0] = -np.inf
                scaled = np.exp(log_beta - log_beta.max())
            betas[k] = beta = scaled
        post = alphas * betas
        total = post.sum(axis=1)
        if not np.all(total > 0):
            raise FloatingPointError(f"smoothed belief vanished at step "
                                     f"{int(np.flatnonzero(~(total > 0))[0])}")
        if pairs is not None:
            self._pairs(alphas, betas, pairs, threshold)
        return post / total[:, None]

    def _pairs(self, alphas, betas, pairs: list, threshold: float) -> None:
        """Posterior of the bin pairs of every step, P(t_{k-1}, t_k | all evidence)."""
        K = self.net.steps
        special = self.fallback | self.dense_steps
        for k in sorted(special):
            with np.errstate(divide="ignore"):
                lw = (self._log_table(k) + np.log(betas[k + 1])[None, :]
                      + np.log(alphas[k])[:, None])
            self._keep(pairs, k, np.exp(lw - lw.max()), self.dense_dest.reshape(-1), threshold)
        regular = np.array([k for k in range(K) if k not in special], dtype=int)
        for lo in range(0, K, _CHUNK):
            ks = regular[(regular >= lo) & (regular < lo + _CHUNK)]
            if ks.size == 0:
                continue
            # a pair cannot be more probable than its source bin under the smoothed belief at
            # t_{k-1}, so bins at or below the threshold there are skipped without loss
            reach = alphas[ks] * betas[ks]
            reach /= reach.sum(axis=1, keepdims=True)
            s_idx, j_idx = np.nonzero(reach > threshold)
            m, dest = self._rows(self._chunk(lo), ks[s_idx] - lo, j_idx)
            xi = alphas[ks[s_idx], j_idx][:, None] * m * betas[(ks[s_idx] + 1)[:, None], dest]
            xi /= np.bincount(s_idx, weights=xi.sum(axis=1), minlength=len(ks))[s_idx][:, None]
            keep = xi > threshold
            rows = np.nonzero(keep)[0]
            pairs.append((ks[s_idx[rows]], j_idx[rows], dest[keep], xi[keep]))

    def _keep(self, pairs: list, k: int, w: np.ndarray, dest: np.ndarray, threshold: float):
        w = w.reshape(-1)
        w = w / w.sum()
        idx = np.flatnonzero(w > threshold)
        src = idx // (dest.size // self.b.bins)
        pairs.append((np.full(idx.size, k), src, dest[idx], w[idx]))
