"""Exact Kemeny-Young rank aggregation (thesis §3.3.3, §3.4.4, §6.2.4).

Given voters' orderings of the same ``n`` candidates, let ``P[a, b]`` be the total weight of the
voters who put ``a`` strictly above ``b`` (a voter who ties them counts for neither). The
Kemeny-Young consensus is any strict ordering ``pi`` that maximises the *agreement score*

    score(pi) = sum over pairs with a above b in pi of P[a, b],

equivalently that minimises the total Kendall-tau disagreement with the voters. Several orderings
can tie; this module returns all of them.

Method
------
Finding the optimum is NP-hard in general, but a dynamic programme over subsets solves it exactly
in ``O(2^n n)`` states-times-choices (after the style of Held and Karp): if ``S`` is the set of
candidates occupying the top ``|S|`` places, the score of the pairs that involve ``S`` depends
only on the internal order of ``S``, so

    f(empty) = 0,   f(S) = max over c in S of  f(S - {c}) + sum over b not in S of P[c, b],

where ``c`` is the lowest-placed member of ``S``. ``f(all)`` is the optimum; tracing back every
``c`` that attains the maximum yields every optimal ordering, and the same recursion with sums
instead of maxima counts them, so a huge set of tied optima is counted exactly without being
listed. The states are processed one subset size at a time with vectorised numpy. Measured on
five random profiles of 7 voters over 20 candidates (about a million subsets), on one core of a
shared two-core machine: 2.9-3.5 s each with the split below switched off; with it on, two of
the five split into smaller components and took 0.5-0.7 s, the other three 2.8-3.6 s.

Before the programme runs, candidates are split by the extended Condorcet rule: compute the
strongly connected components of the graph with an edge ``a -> b`` unless ``b`` strictly beats
``a`` (``P[b, a] > P[a, b]``). Those components are totally ordered, every member of an earlier
one strictly beating every member of a later one, and every Kemeny optimum lists the components in
that order (otherwise some adjacent pair could be swapped for a strictly higher score). So the
programme only has to solve each component on its own, which often shrinks the problem a lot.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Hashable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ._blocks import InputTypeError, lab

__all__ = ["MAX_EXACT", "KemenyResult", "kemeny_score", "kemeny_young", "pairwise_matrix"]

log = logging.getLogger(__name__)

#: Largest block of mutually entangled candidates the dynamic programme accepts.
MAX_EXACT = 20

_CHUNK = 16384  # subsets processed per vectorised step


@dataclass(frozen=True)
class KemenyResult:
    """Outcome of :func:`kemeny_young`.

    Attributes
    ----------
    orderings : tuple of tuple
        Every optimal ordering, best first (the first ``max_orderings`` of them if ``truncated``),
        sorted by candidate input order.
    score : float
        Agreement score of each optimal ordering (with unit weights: the number of voter-pair
        agreements; with percentages as weights, agreements per 100 voters).
    n_optimal : int
        Exact number of optimal orderings.
    truncated : bool
        True if ``n_optimal > len(orderings)``.
    candidates : tuple
        Candidate labels, in input order (the row/column order of ``pairwise``).
    pairwise : pandas.DataFrame, shape (n, n)
        ``P[a, b]``: weight of voters who rank row ``a`` strictly above column ``b``.
    components : tuple of tuple
        The extended-Condorcet blocks, best block first; every optimal ordering lists them in this
        order. A single block when decomposition is off or finds nothing to split.
    """

    orderings: tuple[tuple[Hashable, ...], ...]
    score: float
    n_optimal: int
    truncated: bool
    candidates: tuple[Hashable, ...]
    pairwise: pd.DataFrame
    components: tuple[tuple[Hashable, ...], ...]

    @property
    def ordering(self) -> tuple[Hashable, ...]:
        """The first optimal ordering (the unique one when ``n_optimal == 1``)."""
        return self.orderings[0]


# --------------------------------------------------------------------------------------------
# input handling


def _as_group(item: Any) -> tuple[Hashable, ...]:
    if isinstance(item, (tuple, list, set, frozenset)):
        group = tuple(item)
        if isinstance(item, (set, frozenset)):
            try:
                group = tuple(sorted(group))  # deterministic order; irrelevant for the maths
            except TypeError:
                pass
        if not group:
            raise ValueError("an ordering contains an empty tie group")
        return group
    return (item,)


def _orderings_to_pairwise(rankings: Sequence[Any], weights: Sequence[float] | None
                           ) -> tuple[np.ndarray, tuple[Hashable, ...]]:
    if isinstance(rankings, (str, bytes)) or not isinstance(rankings, Iterable):
        raise InputTypeError("rankings must be a list of orderings, a RankTable or a square "
                             "pairwise matrix (numpy array or DataFrame)")
    orderings = [list(r) for r in rankings]
    if not orderings:
        raise ValueError("rankings is empty: need at least one ordering")
    if weights is None:
        w = np.ones(len(orderings))
    else:
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.size != len(orderings):
            raise ValueError(f"weights has {w.size} entries but there are {len(orderings)} "
                             f"orderings")
        bad = ~np.isfinite(w) | (w < 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"weights must be finite and non-negative; weights[{i}] = {lab(w[i])}")
    first = [c for item in orderings[0] for c in _as_group(item)]
    candidates = tuple(dict.fromkeys(first))
    index = {c: i for i, c in enumerate(candidates)}
    n = len(candidates)
    P = np.zeros((n, n))
    for v, ordering in enumerate(orderings):
        level = np.full(n, -1)
        for pos, item in enumerate(ordering):
            for c in _as_group(item):
                if c not in index:
                    raise ValueError(f"ordering {v} ranks {lab(c)}, which ordering 0 does not "
                                     f"contain; all orderings must rank the same candidates")
                if level[index[c]] >= 0:
                    raise ValueError(f"ordering {v} ranks candidate {lab(c)} more than once")
                level[index[c]] = pos
        if (level < 0).any():
            lacking = [candidates[i] for i in np.flatnonzero(level < 0)]
            raise ValueError(f"ordering {v} does not rank candidate(s) {lacking}; every ordering "
                             f"must rank every candidate (ties allowed)")
        P += w[v] * (level[:, None] < level[None, :])
    return P, candidates


def _check_pairwise(matrix: Any, candidates: Sequence[Hashable] | None
                    ) -> tuple[np.ndarray, tuple[Hashable, ...]]:
    if isinstance(matrix, pd.DataFrame):
        if candidates is not None:
            raise ValueError("candidates must not be given with a DataFrame (its index names them)")
        if set(matrix.index) != set(matrix.columns) or len(matrix.index) != len(matrix.columns):
            raise ValueError("a pairwise DataFrame must have the same labels as index and columns")
        labels = tuple(matrix.index)
        try:
            P = matrix.loc[:, list(labels)].to_numpy(dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("pairwise matrix must be numeric") from None
    else:
        try:
            P = np.asarray(matrix, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("pairwise matrix must be numeric") from None
        if P.ndim != 2 or P.shape[0] != P.shape[1]:
            raise ValueError(f"pairwise matrix must be square, got shape {P.shape}")
        labels = tuple(range(P.shape[0])) if candidates is None else tuple(candidates)
        if len(labels) != P.shape[0]:
            raise ValueError(f"candidates has {len(labels)} labels for a {P.shape[0]}x"
                             f"{P.shape[0]} matrix")
    if len(set(labels)) != len(labels):
        raise ValueError("candidate labels must be unique")
    bad = ~np.isfinite(P)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise ValueError(f"pairwise matrix has a non-finite entry at ({lab(labels[i])}, "
                         f"{lab(labels[j])})")
    if (P < 0).any():
        i, j = np.argwhere(P < 0)[0]
        raise ValueError(f"pairwise preferences must be non-negative; entry ({lab(labels[i])}, "
                         f"{lab(labels[j])}) is {lab(P[i, j])}")
    if np.any(np.diag(P) != 0):
        i = int(np.flatnonzero(np.diag(P) != 0)[0])
        raise ValueError(f"pairwise matrix diagonal must be zero (a candidate is not preferred to "
                         f"itself); entry ({lab(labels[i])}, {lab(labels[i])}) is {lab(P[i, i])}")
    return np.array(P, dtype=np.float64), labels


def pairwise_matrix(rankings: Any, weights: Sequence[float] | None = None) -> pd.DataFrame:
    """Weighted pairwise preference counts ``P[a, b]`` from orderings (see :func:`kemeny_young`)."""
    P, labels = _parse(rankings, weights, None)
    idx = pd.Index(labels, name="candidate")
    return pd.DataFrame(P, index=idx, columns=idx)


def _parse(rankings: Any, weights: Sequence[float] | None,
           candidates: Sequence[Hashable] | None) -> tuple[np.ndarray, tuple[Hashable, ...]]:
    from .ranks import RankTable

    if isinstance(rankings, (np.ndarray, pd.DataFrame)):
        if weights is not None:
            raise ValueError("weights apply to orderings; a pairwise matrix is already weighted")
        return _check_pairwise(rankings, candidates)
    if candidates is not None:
        raise ValueError("candidates labels only apply to a pairwise numpy matrix")
    if isinstance(rankings, RankTable):
        rankings = rankings.orderings()
    return _orderings_to_pairwise(rankings, weights)


def kemeny_score(ordering: Sequence[Hashable], pairwise: pd.DataFrame) -> float:
    """Agreement score of a strict ``ordering`` (best first) under a pairwise DataFrame."""
    order = list(ordering)
    if len(set(order)) != len(order) or set(order) != set(pairwise.index) \
            or len(order) != len(pairwise.index):
        raise ValueError("ordering must list every candidate of the pairwise matrix exactly once")
    P = pairwise.loc[order, order].to_numpy(dtype=np.float64)
    return float(np.triu(P, 1).sum())


# --------------------------------------------------------------------------------------------
# decomposition


def _components(P: np.ndarray, tol: float) -> list[list[int]]:
    """Extended-Condorcet blocks, best first (strongly connected components, Tarjan)."""
    n = P.shape[0]
    beaten = P.T > P + tol  # beaten[a, b]: b strictly beats a
    adj = [[b for b in range(n) if b != a and not beaten[a, b]] for a in range(n)]
    index = [-1] * n
    low = [0] * n
    on_stack = [False] * n
    stack: list[int] = []
    comps: list[list[int]] = []
    counter = 0

    def visit(root: int) -> None:  # iterative Tarjan
        nonlocal counter
        work = [(root, 0)]
        while work:
            v, i = work.pop()
            if i == 0:
                index[v] = low[v] = counter
                counter += 1
                stack.append(v)
                on_stack[v] = True
            recurse = False
            while i < len(adj[v]):
                w = adj[v][i]
                i += 1
                if index[w] < 0:
                    work.append((v, i))
                    work.append((w, 0))
                    recurse = True
                    break
                if on_stack[w]:
                    low[v] = min(low[v], index[w])
            if recurse:
                continue
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack[w] = False
                    comp.append(w)
                    if w == v:
                        break
                comps.append(sorted(comp))
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])

    for v in range(n):
        if index[v] < 0:
            visit(v)
    # any member of a block strictly beats every candidate of every later block, and no one in
    # an earlier block; so a member's count of strict wins outside its block orders the blocks
    strict = P > P.T + tol

    def outside_wins(comp: list[int]) -> int:
        others = np.setdiff1d(np.arange(n), comp)
        return int(strict[comp[0], others].sum())

    comps.sort(key=lambda c: -outside_wins(c))
    return comps


# --------------------------------------------------------------------------------------------
# dynamic programme


class _SubsetDP:
    """Best top-set scores ``f`` and optimum counts over all subsets of one block."""

    def __init__(self, Q: np.ndarray, tol: float) -> None:
        m = Q.shape[0]
        self.Q = Q
        self.m = m
        self.tol = tol
        self.rowsum = Q.sum(axis=1)
        size = 1 << m
        popcount = np.zeros(1, dtype=np.int8)
        for _ in range(m):
            popcount = np.concatenate([popcount, popcount + 1])
        order = np.argsort(popcount, kind="stable").astype(np.int64)
        bounds = np.concatenate([[0], np.cumsum(np.bincount(popcount, minlength=m + 1))])
        f = np.full(size, -np.inf)
        f[0] = 0.0
        count = np.zeros(size, dtype=np.int64)
        count[0] = 1
        bitvals = np.left_shift(np.int64(1), np.arange(m, dtype=np.int64))
        QT = np.ascontiguousarray(Q.T)
        for layer in range(1, m + 1):
            layer_masks = order[bounds[layer]:bounds[layer + 1]]
            # chunks keep the (chunk x m) temporaries small and cache-friendly
            for start in range(0, layer_masks.size, _CHUNK):
                masks = layer_masks[start:start + _CHUNK]
                members = (masks[:, None] & bitvals[None, :]) != 0
                inside = members.astype(np.float64) @ QT  # inside[s, c] = sum_{b in S} Q[c, b]
                prev = masks[:, None] ^ bitvals[None, :]
                value = f[prev]
                value += self.rowsum[None, :]
                value -= inside
                value[~members] = -np.inf
                best = value.max(axis=1)
                f[masks] = best
                ways = count[prev]
                ways[value < (best - tol)[:, None]] = 0
                count[masks] = ways.sum(axis=1)
        self.f = f
        self.count = count
        self.full = size - 1
        self._memo: dict[int, list[int]] = {}

    def last_choices(self, mask: int) -> list[int]:
        """Members that can sit lowest in the optimal arrangement of the top-set ``mask``."""
        got = self._memo.get(mask)
        if got is None:
            members = [c for c in range(self.m) if mask >> c & 1]
            inside = self.Q[:, members].sum(axis=1)
            target = self.f[mask] - self.tol
            got = [c for c in members
                   if self.f[mask ^ (1 << c)] + self.rowsum[c] - inside[c] >= target]
            self._memo[mask] = got
        return got

    def orderings(self) -> Iterator[tuple[int, ...]]:
        """All optimal orderings of the block (local indices, best first), lazily."""
        suffix: list[int] = []

        def walk(mask: int) -> Iterator[tuple[int, ...]]:
            if mask == 0:
                yield tuple(reversed(suffix))
                return
            for c in self.last_choices(mask):
                suffix.append(c)
                yield from walk(mask ^ (1 << c))
                suffix.pop()

        yield from walk(self.full)


def kemeny_young(rankings: Any, weights: Sequence[float] | None = None, *,
                 candidates: Sequence[Hashable] | None = None, max_orderings: int | None = 10_000,
                 decompose: bool = True) -> KemenyResult:
    """Exact Kemeny-Young consensus ordering(s).

    Parameters
    ----------
    rankings : sequence of orderings, RankTable, numpy.ndarray or pandas.DataFrame
        Either orderings, each best first and listing every candidate once, where an item is a
        candidate label or a tuple/list/set of candidates tied at that position, e.g.
        ``["Nashville", ("Knoxville", "Chattanooga"), "Memphis"]``; or a RankTable (each
        (subject, metric) block is one voter); or a square pairwise matrix ``P`` (numpy array or
        DataFrame with identical index and columns) of non-negative weights with zero diagonal.
    weights : sequence of float, optional
        Non-negative weight per ordering (e.g. voter counts or percentages); default 1 each.
    candidates : sequence, optional
        Labels for the rows/columns of a numpy pairwise matrix (default ``0 .. n-1``).
    max_orderings : int or None, default 10000
        List at most this many optimal orderings (``None``: all). ``n_optimal`` is always exact;
        ``truncated`` tells whether the list is complete, and a warning is logged if not.
    decompose : bool, default True
        Split candidates into extended-Condorcet blocks first (exact; see the module notes).

    Returns
    -------
    KemenyResult

    Raises
    ------
    ValueError
        On malformed orderings or matrices (a missing or repeated candidate, a negative or
        non-finite weight), or when a block of mutually entangled candidates exceeds
        :data:`MAX_EXACT`.
    """
    if max_orderings is not None and (isinstance(max_orderings, bool) or
                                      not isinstance(max_orderings, (int, np.integer)) or
                                      max_orderings < 1):
        raise ValueError(f"max_orderings must be a positive integer or None, got "
                         f"{lab(max_orderings)}")
    P, labels = _parse(rankings, weights, candidates)
    n = len(labels)
    if n == 0:
        raise ValueError("there are no candidates to rank")
    tol = 1e-9 * max(1.0, float(P.sum()))
    comps = _components(P, tol) if decompose else [list(range(n))]
    too_big = [c for c in comps if len(c) > MAX_EXACT]
    if too_big:
        block = too_big[0]
        raise ValueError(f"{len(block)} candidates are mutually entangled (no extended-Condorcet "
                         f"split exists); the exact subset programme handles at most {MAX_EXACT}"
                         f" (block starts {[labels[i] for i in block[:5]]})")
    solvers = []
    n_optimal = 1
    for comp in comps:
        dp = _SubsetDP(P[np.ix_(comp, comp)], tol)
        solvers.append(dp)
        n_optimal *= int(dp.count[dp.full])
    limit = n_optimal if max_orderings is None else min(n_optimal, int(max_orderings))
    per_block = [[tuple(comp[i] for i in o) for o in itertools.islice(dp.orderings(), limit)]
                 for comp, dp in zip(comps, solvers)]
    found = [tuple(itertools.chain.from_iterable(parts))
             for parts in itertools.islice(itertools.product(*per_block), limit)]
    found.sort()
    orderings = tuple(tuple(labels[i] for i in o) for o in found)
    first = np.asarray(found[0])
    score = float(np.triu(P[np.ix_(first, first)], 1).sum())
    truncated = n_optimal > len(orderings)
    if truncated:
        log.warning("Kemeny-Young: %d optimal orderings tie; listing the first %d", n_optimal,
                    len(orderings))
    idx = pd.Index(labels, name="candidate")
    return KemenyResult(orderings=orderings, score=score, n_optimal=n_optimal,
                        truncated=truncated, candidates=labels,
                        pairwise=pd.DataFrame(P, index=idx, columns=idx),
                        components=tuple(tuple(labels[i] for i in c) for c in comps))
