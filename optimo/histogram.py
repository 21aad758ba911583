"""Histogram belief backend (thesis §5.2.4): exact recursions on B equal bins of [0, 1].

The latent trust is represented by the probabilities of the bins [b/B, (b+1)/B), b = 0..B-1.
For each step the backend builds the pairwise factor of eq 5.5 between a source bin j (t_{k-1})
and a destination bin b (t_k):

    M_k[j, b] = P(t_k in bin b | t_{k-1} = c_j)  *  prod_obs O(obs_k | t_k = c_b, t_{k-1} = c_j)

where c_j = (j + 0.5) / B is a bin centre and the transition mass is the exact truncated-normal
mass of the destination bin (eq 5.1). Filtering is eq 5.6 (sum over j, normalise), smoothing
eq 5.7 (the scaled backward recursion), prediction eq 5.8.

Speed comes from two facts. The transition is a narrow shifted kernel (sigma_t = 0.005 is 1.5
bins at B = 300), so each source bin reaches only a window of destination bins; the window holds
all but ``tail`` (1e-30) of the transition mass. And the factor depends on the step only through a
handful of numbers (the shift of the trust mean, the observed values and inputs), so each distinct
configuration is built once per factor and reused by every step that shares it.

The window is exact only while the observations do not pull trust beyond it. Each step therefore
bounds the mass its windows may have cut (from the factor's values and decay at the open window
edges, weighted by the current belief); a step whose bound exceeds 1e-18 of its mass, or whose
factor grows towards an open edge where the belief has mass, is computed on the full B x B grid.

Extreme parameters and contradictory evidence are handled by keeping each factor table scaled to
a maximum of 1 with its log-scale stored apart, and by redoing a step in log space whenever the
scaled recursion would underflow.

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
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import logsumexp

from .beliefs import Belief, BeliefResult, ImpossibleEvidenceError, Prediction, moments
from .dbn import Network

_UNDERFLOW = 1e-280
#: Each window cut is certified against its own step only; mass cut earlier (at most the sum of
#: those shares) can decide a later step whose evidence is improbable under the belief. A
#: sequence where that mass could exceed _RISK of some step's likelihood is run again with
#: windows of tail _WIDE_TAIL.
_RISK = 1e-12
_WIDE_TAIL = 1e-300


class HistogramBackend:
    """Exact histogram inference on ``bins`` equal bins.

    Parameters
    ----------
    bins : int
        Number of bins B (>= 2); the thesis uses 300.
    tail : float
        Transition mass allowed outside each source bin's window of destination bins.
    table_budget : int
        Upper bound on the number of cached factor entries (memory = 12 bytes each).
    """

    kind = "histogram"

    def __init__(self, bins: int = 300, tail: float = 1e-30, table_budget: int = 30_000_000):
        if isinstance(bins, bool) or not isinstance(bins, (int, np.integer)) or bins < 2:
            raise ValueError(f"bins must be an integer >= 2, got {bins!r}")
        if not 0 < tail <= 1e-16:
            raise ValueError(f"tail must be in (0, 1e-16], got {tail!r}")
        self.bins = int(bins)
        self.tail = float(tail)
        self.table_budget = int(table_budget)
        self.centres = (np.arange(self.bins) + 0.5) / self.bins
        self.edges = np.arange(self.bins + 1) / self.bins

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
        return HistogramBackend(self.bins, tail=_WIDE_TAIL, table_budget=self.table_budget)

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


def _groups(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First index of each distinct row and, per row, the number of its group."""
    if len(rows) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


class _Run:
    """One pass of the recursions over one network: factor tables plus forward/backward.

    A step's pairwise factor over (source bin, window slot) is the product of one cached table
    per factor: the transition's, shared by steps with the same transition inputs, and each
    observed factor's, shared by steps with the same window placement, observed value and
    inputs. Each table is scaled to a maximum of 1 with its log-scale kept apart; products are
    cached per combination of tables.
    """

    def __init__(self, backend: HistogramBackend, net: Network, prior: Belief) -> None:
        self.b = backend
        self.net = net
        self.alpha0 = prior.weights
        B, K = backend.bins, net.steps
        trans_in = net.transition.inputs()
        self.t_first, self.t_group = _groups(np.where(np.isnan(trans_in), -np.inf, trans_in))
        if K:
            centre, half = net.transition.window(backend.centres[None, :],
                                                 self.t_first[:, None], backend.tail)
            radius = int(math.ceil(float(np.max(half)) * B)) + 1
        else:
            centre, radius = np.zeros((0, B)), 0
        self.width = w = min(2 * radius + 1, B)
        # Window start per (transition group, source bin); groups sharing starts share dest.
        starts = np.clip(np.floor(centre * B).astype(np.int64) - w // 2, 0, B - w)
        s_first, s_group = _groups(starts)
        self.dest = starts[s_first][:, :, None] + np.arange(w)           # (placements, B, w)
        # window edges that are not the ends of [0, 1] (where the window could cut mass)
        self.open_lo = self.dest[:, :, 0] > 0
        self.open_hi = self.dest[:, :, -1] < B - 1
        self.dense_dest = np.broadcast_to(np.arange(B), (B, B))
        self.dense_steps: set[int] = set()
        self.placement = s_group[self.t_group] if K else np.zeros(0, dtype=int)
        # One cache per factor: the transition's keyed by its inputs, each observation's by
        # (placement, observed value, inputs); -1 marks steps where an observation is absent.
        self.factors = [(self.t_first, self.t_group, self._transition_tables, {})]
        for o in net.observations:
            seen = ~np.isnan(np.asarray(o.values, dtype=float))
            rows = np.concatenate([self.placement[:, None].astype(float),
                                   np.asarray(o.values, dtype=float)[:, None], o.inputs()], axis=1)
            first, group = _groups(np.where(seen[:, None], rows, -np.inf))
            group = np.where(seen, group, -1)
            self.factors.append((first, group, self._observed_by(o), {}))
        # steps using the same table of every factor share one product table
        stacked = np.stack([g for _, g, _, _ in self.factors], axis=1)
        self.c_first, self.c_id = _groups(stacked) if K else (np.zeros(0, int), np.zeros(0, int))
        self.combos: dict[int, tuple] = {}
        self.dest_flat = self.dest.reshape(len(self.dest), -1)

    # factor tables ------------------------------------------------------------------------

    def log_transition(self, steps: np.ndarray, dest: np.ndarray) -> np.ndarray:
        b, tr = self.b, self.net.transition
        if hasattr(tr, "log_bin_mass"):
            return tr.log_bin_mass(b.bins, dest, steps)
        return tr.log_mass(b.edges[dest], b.edges[dest + 1], b.centres[None, :, None],
                           steps[:, None, None])

    def _transition_tables(self, steps: np.ndarray, dest: np.ndarray):
        tr = self.net.transition
        if hasattr(tr, "scaled_bin_mass"):
            return tr.scaled_bin_mass(self.b.bins, dest, steps)
        return self.log_transition(steps, dest)

    def _observed_by(self, obs):
        b = self.b

        def log_factor(steps: np.ndarray, dest: np.ndarray) -> np.ndarray:
            v = obs.values[steps][:, None, None]
            if getattr(obs, "difference_only", False):
                # the factor sees only t_k - t_{k-1} = (dest - j) / B: evaluate each distinct
                # bin difference once and gather
                d = dest - np.arange(b.bins)[None, :, None]
                lo = int(d.min())
                dd = np.arange(lo, int(d.max()) + 1) / b.bins
                table = obs.log_factor(v[:, :, 0], dd[None, :], 0.0, steps[:, None])
                flat = np.take_along_axis(table, (d - lo).reshape(len(steps), -1), axis=1)
                return flat.reshape(d.shape)
            return obs.log_factor(v, b.centres[dest], b.centres[None, :, None],
                                  steps[:, None, None])

        return log_factor

    def log_observed(self, steps: np.ndarray, dest: np.ndarray) -> np.ndarray:
        """Sum of the observed factors' logs over (steps, source bin, window slot)."""
        out = np.zeros(dest.shape)
        for (_, group, log_factor, _) in self.factors[1:]:
            seen = group[steps] >= 0
            if seen.any():
                out[seen] += log_factor(steps[seen], dest[seen])
        return out

    def _fill(self, cache: dict, groups: np.ndarray, first: np.ndarray, compute) -> None:
        missing = np.array([g for g in np.unique(groups) if g >= 0 and g not in cache], dtype=int)
        if missing.size == 0:
            return
        per = self.b.bins * self.width
        if (len(cache) + missing.size) * per > self.b.table_budget // 2:
            keep = set(groups.tolist())
            for g in [g for g in cache if g not in keep]:
                del cache[g]
        chunk = max(1, 1_000_000 // per)
        for lo in range(0, missing.size, chunk):
            gs = missing[lo:lo + chunk]
            steps = first[gs]
            got = compute(steps, self.dest[self.placement[steps]])
            if isinstance(got, tuple):        # already scaled by the CPD
                m, scale = got
            else:
                scale = got.max(axis=(1, 2))
                scale = np.where(np.isfinite(scale), scale, 0.0)
                m = np.exp(got - scale[:, None, None])
            for n, g in enumerate(gs.tolist()):
                cache[g] = (m[n], float(scale[n]))

    def _ensure(self, lo: int, hi: int) -> None:
        """Build the factor tables and their products for steps lo..hi-1."""
        for first, group, compute, cache in self.factors:
            self._fill(cache, group[lo:hi], first, compute)
        need = [c for c in np.unique(self.c_id[lo:hi]).tolist() if c not in self.combos]
        if not need:
            return
        per = self.b.bins * self.width
        if (len(self.combos) + len(need)) * per > self.b.table_budget // 2:
            keep = set(self.c_id[lo:hi].tolist())
            self.combos = {c: v for c, v in self.combos.items() if c in keep}
        products, scales = [], []
        for c in need:
            k = self.c_first[c]
            m, scale = None, 0.0
            for _, group, _, cache in self.factors:
                g = group[k]
                if g >= 0:
                    table, s = cache[g]
                    m = table if m is None else m * table
                    scale += s
            products.append(m)
            scales.append(scale)
        # only the two outermost window slots of each table enter the bound
        rims = np.stack([np.stack([m[:, 0], m[:, 1], m[:, -2], m[:, -1]]) for m in products])
        bounds, outward = self._edge_bounds(rims, self.placement[self.c_first[need]])
        for n, c in enumerate(need):
            self.combos[c] = (products[n], scales[n], (bounds[n], np.flatnonzero(outward[n])))

    def _table(self, k: int):
        """Step k's scaled pairwise factor, flat destination bins, log-scale and edge bound.

        The edge bound is None for a full-grid table; otherwise a pair (bound, outward): the
        mass a source bin may lose beyond its window's open edges (the row's edge value over
        one minus the decay ratio there), and the source bins whose factor does not decay
        towards an open edge, for which no bound holds.
        """
        if k in self.dense_steps:
            logm = self._log_table(k)
            scale = float(logm.max())
            return np.exp(logm - scale), self.dense_dest.reshape(-1), scale, None
        m, scale, edge = self.combos[self.c_id[k]]
        return m, self.dest_flat[self.placement[k]], scale, edge

    def _edge_bounds(self, rims: np.ndarray, placement: np.ndarray):
        """Edge bounds (n, B) and outward-growth masks (n, B) of n product tables, from their
        rims (n, 4, B): window slots 0, 1, w-2 and w-1 of every source row."""
        if self.width < 3:
            open_any = self.open_lo[placement] | self.open_hi[placement]
            return np.zeros(open_any.shape), open_any
        open_ = np.stack([self.open_lo[placement], self.open_hi[placement]])     # (2, n, B)
        edge = np.stack([rims[:, 0], rims[:, 3]])
        inner = np.stack([rims[:, 1], rims[:, 2]])
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            ratio = np.where(inner > 0, edge / inner, np.where(edge > 0, np.inf, 0.0))
        decays = open_ & (ratio <= 0.5)
        bound = np.where(decays, edge / (1.0 - np.minimum(ratio, 0.5)), 0.0).sum(axis=0)
        return bound, (open_ & (ratio > 0.5)).any(axis=0)

    def _window_cut(self, edge, alpha: np.ndarray, tot: float) -> float:
        """Upper bound on the share of this step's mass its windows cut (inf: none holds)."""
        if edge is None:
            return 0.0
        bound, outward = edge
        if outward.size and alpha[outward].max() > 1e-300:
            return math.inf
        return float(alpha @ bound) / tot

    def _impossible(self, step: int) -> None:
        seen = {o.name: float(o.values[step]) for o in self.net.observations
                if not np.isnan(o.values[step])}
        raise ImpossibleEvidenceError(
            f"step {step}: the evidence {seen} has zero probability for every trust value "
            "under these parameters", step)

    def _log_table(self, k: int) -> np.ndarray:
        """log of step k's pairwise factor, on its window or on the full grid if flagged."""
        steps = np.array([k])
        dest = self.dense_dest[None] if k in self.dense_steps else self.dest[self.placement[steps]]
        return (self.log_transition(steps, dest) + self.log_observed(steps, dest))[0]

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

    def forward(self, target=None):
        """Filtered beliefs (K+1, B) including the prior, and the log-likelihood (eq 5.6).

        With ``target`` (an observation removed from the network), return instead the
        predictive probabilities of its outcomes per step (eq 5.8).
        """
        B, K = self.b.bins, self.net.steps
        alphas = np.empty((K + 1, B))
        alphas[0] = alpha = self.alpha0
        loglik = 0.0
        # log of the largest share of a step's likelihood that mass cut at earlier steps could
        # hold (see _RISK)
        self.risk = -math.inf
        cut_so_far = 0.0
        self.fallback: set[int] = set()
        if target is not None:
            probs = np.empty((K, target.outcomes.size))
            tgt_cache: dict = {}
            tgt_inputs = target.inputs()
        for lo in range(0, K, 256):
            self._ensure(lo, min(lo + 256, K))
            for k in range(lo, min(lo + 256, K)):
                m, dest, scale, edge = self._table(k)
                w = alpha[:, None] * m
                pred = np.bincount(dest, weights=w.reshape(-1), minlength=B)
                tot = pred.sum()
                cut = self._window_cut(edge, alpha, tot) if tot > _UNDERFLOW else 0.0
                if cut > 1e-18:
                    cut = 0.0
                    self.dense_steps.add(k)
                    m, dest, scale, _ = self._table(k)
                    w = alpha[:, None] * m
                    pred = np.bincount(dest, weights=w.reshape(-1), minlength=B)
                    tot = pred.sum()
                if not tot > _UNDERFLOW:
                    w, dest, scale = self._log_step(k, alpha)
                    pred = np.bincount(dest, weights=w.reshape(-1), minlength=B)
                    tot = pred.sum()
                step = scale + math.log(tot)
                loglik += step
                # mass cut so far, were this step's evidence to favour it as much as possible
                # over the belief (its likelihood is then at most 1 against exp(step))
                if cut_so_far > 0:
                    self.risk = max(self.risk, math.log(cut_so_far) - step)
                cut_so_far += cut
                alpha = pred / tot
                alphas[k + 1] = alpha
                if target is not None:
                    probs[k] = self._predictive(target, k, w, dest, alpha, tgt_inputs,
                                                tgt_cache)
        if target is not None:
            return probs, loglik
        return alphas, loglik

    def _predictive(self, target, k, w, dest, alpha, inputs, cache) -> np.ndarray:
        """P(target_k = outcome | the other evidence up to k), normalised over outcomes."""
        b = self.b
        if not target.pairwise:
            key = tuple(inputs[k])
            if key not in cache:
                cache[key] = target.log_factor(target.outcomes[:, None], b.centres[None, :],
                                               b.centres[None, :], np.array([[k]]))
            logf = cache[key]
            q = np.exp(logf) @ alpha
            if not q.sum() > _UNDERFLOW:   # every outcome improbable: redo in log space
                with np.errstate(divide="ignore"):
                    logq = logsumexp(logf + np.log(alpha)[None, :], axis=1)
                q = np.exp(logq - logq.max())
        else:
            key = (int(self.placement[k]), dest.size, tuple(inputs[k]))
            if key not in cache:
                d = dest.reshape(b.bins, -1)
                f = target.log_factor(target.outcomes[:, None, None], b.centres[d][None],
                                      b.centres[None, :, None], np.array([[[k]]]))
                cache[key] = np.exp(f).reshape(target.outcomes.size, -1)
            q = cache[key] @ w.reshape(-1)
        return q / q.sum()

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
        for hi in range(K, 0, -256):
            lo = max(0, hi - 256)
            self._ensure(lo, hi)
            for k in range(hi - 1, lo - 1, -1):
                if k in self.fallback:
                    with np.errstate(divide="ignore"):
                        log_beta = logsumexp(self._log_table(k) + np.log(beta)[None, :], axis=1)
                    log_beta[alphas[k] == 0] = -np.inf
                    beta = np.exp(log_beta - log_beta.max())
                else:
                    m, dest, _, _ = self._table(k)
                    beta = (m * beta[dest].reshape(B, -1)).sum(axis=1)
                    # states the filter rules out cannot matter earlier; dropping them keeps
                    # the rescaling below from being set by an irrelevant state
                    beta[alphas[k] == 0] = 0.0
                    top = beta.max()
                    if top > 0:
                        beta = beta / top
                betas[k] = beta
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
        for lo in range(0, regular.size, 256):
            ks = regular[lo:lo + 256]
            self._ensure(int(ks[0]), int(ks[-1]) + 1)
            # a pair cannot be more probable than its source bin under the smoothed belief at
            # t_{k-1}, so bins at or below the threshold there are skipped without loss
            reach = alphas[ks] * betas[ks]
            reach /= reach.sum(axis=1, keepdims=True)
            s_idx, j_idx = np.nonzero(reach > threshold)
            combos, c_of = np.unique(self.c_id[ks[s_idx]], return_inverse=True)
            tables = np.stack([self.combos[c][0] for c in combos.tolist()])
            dest = self.dest[self.placement[ks[s_idx]], j_idx]                 # (rows, w)
            xi = (alphas[ks[s_idx], j_idx][:, None] * tables[c_of.reshape(-1), j_idx]
                  * betas[(ks[s_idx] + 1)[:, None], dest])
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
