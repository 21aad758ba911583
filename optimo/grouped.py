"""OPTIMo's log-likelihood and gradient for many parameter rows, each over its own group of
sequences: many users fitted at once, each with their own Θ (compiled; :mod:`optimo.grouped_loops`).

:class:`optimo.dense.DenseLikelihood` evaluates every row against every sequence, which suits
one Θ for many sequences (a pooled fit) or restarts of one user. Personalising a cohort asks for
the opposite: user j's rows see only user j's sequences. :class:`GroupedLikelihood` holds the
evidence of every user once, and a call takes rows tagged with their group::

    lik = GroupedLikelihood([ev_a, ev_b, ev_c], groups=[0, 0, 1], bins=300)
    loglik, grad, ok = lik(rows, row_group=[0, 1, 1])     # row 0 over ev_a and ev_b, ...

A group with every sequence is a pooled fit. Rows are evaluated in parallel threads
(``numba.set_num_threads``); each row is computed alone, so the results do not depend on the
number of threads.

**Rows.** Θ in :data:`~optimo.PERSONAL` order, then ``sigma_t`` and ``sigma_f``, then one column
per *term* of the transition's mean, in the order ``terms`` gives them: ``"trust"`` subtracts
coef * t_{k-1} (the reversion rate ``w_tr`` of :class:`optimo.cpds.RevertingPropagation`),
``"i"`` adds coef * i_k (``w_ti`` of :mod:`optimo.advice`; every intervention must then be
observed), ``"e"`` adds coef * e_k. With ``terms=("trust", "i")`` a row has the 14 columns of
:data:`optimo.dense.ADVISED`, and the engine gives the same numbers as the dense engine (to
about 1e-12). A row with ``w_id == -w_it`` has the intervention of eq 5.2 on t_{k-1} alone,
which is computed per source bin instead of per pair of bins (the same numbers).

``ok`` is False for a row the engine could not certify (see :mod:`optimo.grouped_loops`) or
whose evidence it found impossible; such a row has log-likelihood -inf and gradient 0, and
``estimate`` holds a lower bound of its log-likelihood (-inf if impossible): the caller asks
the exact backend, or uses the estimate for a point far down the hill.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from .beliefs import Belief
from .evidence import Evidence
from .params import BOUNDS, PERSONAL

#: Kinds of transition terms, by name (see the module docstring).
TERM_KINDS = {"trust": 0, "i": 1, "e": 2}
#: Bytes of tables one row may keep for its group's configurations and keys; beyond that they
#: are rebuilt where a step needs them.
TABLE_BUDGET = 64_000_000


def _per_group(step_group: np.ndarray, values: np.ndarray, G: int):
    """CSR of the distinct ``values`` of each group's steps: (start (G + 1,), values)."""
    pairs = np.unique(np.stack([step_group, values], axis=1), axis=0)
    start = np.concatenate([[0], np.cumsum(np.bincount(pairs[:, 0], minlength=G))])
    return start.astype(np.int64), np.ascontiguousarray(pairs[:, 1]).astype(np.int64)


class GroupedLikelihood:
    """Log-likelihoods and gradients of rows over their groups' sequences.

    Parameters
    ----------
    seqs : sequence of Evidence
        Every group's sequences.
    groups : sequence of int
        The group (0 .. G-1) of each sequence; every group must have at least one.
    bins : int
        Histogram bins B (>= 2).
    prior : Belief, optional
        Prior over t_0 of every sequence (uniform by default); its ``p`` is p_{k-1} of every
        first step (else p_1 is).
    terms : sequence of {"trust", "i", "e"}
        The transition terms the rows carry, one column each after ``sigma_f``.
    threads : int
        Threads a call spreads its rows over (the results do not depend on it).
    """

    def __init__(self, seqs: Sequence[Evidence], groups: Sequence[int], bins: int,
                 prior: Belief | None = None, terms: Sequence[str] = (),
                 threads: int = 1) -> None:
        seqs = list(seqs)
        if not seqs:
            raise ValueError("seqs must hold at least one Evidence")
        for n, s in enumerate(seqs):
            if not isinstance(s, Evidence) or len(s) == 0:
                raise ValueError(f"seqs[{n}] must be a non-empty Evidence")
        groups = np.asarray(groups)
        if groups.shape != (len(seqs),) or not np.issubdtype(groups.dtype, np.integer):
            raise ValueError(f"groups must give an integer group per sequence ({len(seqs)}), "
                             f"got {groups!r}")
        G = int(groups.max()) + 1 if groups.size else 0
        if groups.min() < 0 or np.unique(groups).size != G:
            raise ValueError("groups must be numbered 0 .. G-1, each with a sequence")
        if isinstance(bins, bool) or not isinstance(bins, (int, np.integer)) or bins < 2:
            raise ValueError(f"bins must be an integer >= 2, got {bins!r}")
        unknown = [t for t in terms if t not in TERM_KINDS]
        if unknown:
            raise ValueError(f"unknown terms {unknown}; choose from {list(TERM_KINDS)}")
        if prior is not None and not isinstance(prior, Belief):
            raise ValueError(f"prior must be a Belief or None, got {type(prior).__name__}")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        self.threads = threads
        self.terms = tuple(terms)
        self.kinds = np.array([TERM_KINDS[t] for t in self.terms], dtype=np.int64)
        self.bins = B = int(bins)
        self.groups = groups.astype(np.int64)
        self.n_groups = G
        alpha0 = np.full(B, 1.0 / B) if prior is None else prior.histogram(B)
        self.alpha0 = alpha0 / alpha0.sum()
        p_prev0 = None if prior is None else prior.p
        p = np.concatenate([s.p for s in seqs]).astype(float)
        prev = np.concatenate([np.concatenate([[s.p[0] if p_prev0 is None else p_prev0],
                                               s.p[:-1]]) for s in seqs]).astype(float)
        i, e, c, f = (np.concatenate([getattr(s, n) for s in seqs]).astype(float)
                      for n in "iecf")
        if "i" in self.terms and np.isnan(i).any():
            raise ValueError("a transition term in i needs every intervention observed")
        columns = [p, prev]
        if "i" in self.terms:
            columns.append(i)
        if "e" in self.terms:
            columns.append(e)
        inputs, cfg = np.unique(np.stack(columns, axis=1), axis=0, return_inverse=True)
        cfg = cfg.reshape(-1)
        self.cfg_p = np.ascontiguousarray(inputs[:, 0])
        self.cfg_prev = np.ascontiguousarray(inputs[:, 1])
        self.cfg_i = np.ascontiguousarray(inputs[:, 2] if "i" in self.terms
                                          else np.zeros(len(inputs)))
        self.cfg_e = np.ascontiguousarray(inputs[:, len(columns) - 1] if "e" in self.terms
                                          else np.zeros(len(inputs)))
        code = np.where(np.isnan(i), -1, 2 * np.nan_to_num(i) + e).astype(np.int64)
        crit = np.where(np.isnan(c), -1, np.nan_to_num(c) + 1).astype(np.int64)
        keys, key = np.unique(np.stack([cfg, code, crit], axis=1), axis=0, return_inverse=True)
        self.key_cfg, self.key_code, self.key_crit = (np.ascontiguousarray(keys[:, n])
                                                      for n in range(3))
        self.step_key = key.reshape(-1).astype(np.int64)
        self.step_f = np.ascontiguousarray(f)
        lengths = np.array([len(s) for s in seqs])
        self.seq_start = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        order = np.argsort(self.groups, kind="stable")
        counts = np.bincount(self.groups, minlength=G)
        self.gseq = order.astype(np.int64)
        self.gseq_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        step_seq = np.repeat(np.arange(len(seqs)), lengths)
        step_group = self.groups[step_seq]
        self.gcfg_start, self.gcfg = _per_group(step_group, cfg, G)
        self.gkey_start, self.gkey = _per_group(step_group, self.step_key, G)
        seen = code >= 0
        self.g_uses_e = np.zeros((G, 2), dtype=np.bool_)
        self.g_uses_e[step_group[seen], (code[seen] % 2)] = True
        self.g_uses_crit = np.zeros(G, dtype=np.bool_)
        self.g_uses_crit[step_group[crit >= 0]] = True
        self.width = len(PERSONAL) + 2 + len(self.terms)
        self.estimate = np.zeros(0)

    def __repr__(self) -> str:
        return (f"GroupedLikelihood({len(self.groups)} sequences in {self.n_groups} groups, "
                f"{int(self.seq_start[-1])} steps, {len(self.cfg_p)} configurations, "
                f"bins={self.bins}, terms={self.terms})")

    def check(self, rows: np.ndarray, row_group) -> tuple[np.ndarray, np.ndarray]:
        """``rows`` as float (R, width) and ``row_group`` as int (R,), or ValueError naming the
        row and parameter at fault."""
        rows = np.atleast_2d(np.asarray(rows, dtype=float))
        if rows.ndim != 2 or rows.shape[1] != self.width or rows.shape[0] == 0:
            raise ValueError(f"rows must have shape (R, {self.width}) with R >= 1, got "
                             f"{rows.shape}")
        row_group = np.asarray(row_group)
        if row_group.shape != (rows.shape[0],) or not np.issubdtype(row_group.dtype,
                                                                    np.integer):
            raise ValueError(f"row_group must give an integer group per row ({rows.shape[0]})")
        if row_group.size and (row_group.min() < 0 or row_group.max() >= self.n_groups):
            raise ValueError(f"row_group must lie in 0 .. {self.n_groups - 1}")
        names = PERSONAL + ("sigma_t", "sigma_f") + self.terms
        lo = np.array([BOUNDS[n][0] for n in PERSONAL] + [0.0, 0.0] + [-np.inf] * len(self.terms))
        hi = np.array([BOUNDS[n][1] for n in PERSONAL] + [np.inf] * (2 + len(self.terms)))
        bad = ~np.isfinite(rows) | (rows < lo) | (rows > hi)
        bad[:, 10:12] |= rows[:, 10:12] <= 0
        if bad.any():
            r, n = (int(x[0]) for x in np.nonzero(bad))
            raise ValueError(f"rows[{r}]: parameter {names[n]}={rows[r, n]} is outside its "
                             f"bounds")
        return np.ascontiguousarray(rows), row_group.astype(np.int64)

    def __call__(self, rows: np.ndarray, row_group) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Log-likelihoods (R,), gradients (R, width) and ``ok`` flags (R,) of ``rows``, row r
        over the sequences of group ``row_group[r]``; ``estimate`` (R,) afterwards."""
        import numba

        from .grouped_loops import MAX_SHARE, evaluate

        rows, row_group = self.check(rows, row_group)
        R = rows.shape[0]
        loglik, grad = np.zeros(R), np.zeros((R, self.width))
        share, bad, estimate = np.zeros(R), np.zeros(R, dtype=np.bool_), np.zeros(R)
        numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))
        # the kernel's matrix products run in BLAS: on one thread, so that the sums are taken
        # in one order whatever the machine (the rows are spread over numba's threads)
        with threadpool_limits(limits=1):
            evaluate(rows, row_group, self.kinds, self.bins, self.alpha0, self.cfg_p,
                     self.cfg_prev, self.cfg_i, self.cfg_e, self.key_cfg, self.key_code,
                     self.key_crit, self.step_key, self.step_f, self.seq_start, self.gseq_start,
                     self.gseq, self.gcfg_start, self.gcfg, self.gkey_start, self.gkey,
                     self.g_uses_e, self.g_uses_crit, TABLE_BUDGET, loglik, grad, share, bad,
                     estimate)
        ok = (~bad & (share <= MAX_SHARE) & np.isfinite(loglik)
              & np.isfinite(grad).all(axis=1))
        self.estimate = np.where(np.isfinite(estimate), estimate, -math.inf)
        return np.where(ok, loglik, -math.inf), np.where(ok[:, None], grad, 0.0), ok


__all__ = ["GroupedLikelihood", "TERM_KINDS"]
