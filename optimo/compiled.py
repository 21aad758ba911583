"""Compiled loops for the histogram backend's windowed steps (numba; numpy is the fallback).

A step of :mod:`optimo.histogram` multiplies the belief over source bins j by the scaled pairwise
factor of eq 5.5 on each source's window of w destination bins b = start[j] + s, s = 0..w-1:

    m[j, s] = ((R[j] * K[b - j - d_lo]) * Q[j, col[j] + s]) * N[b]

R is the transition's normaliser per source bin, K everything that depends on the bin difference
only (the transition kernel, the critique), Q a factor over (source, destination) pairs laid out
on a band of columns (the intervention; all ones on steps without one) and N everything that
depends on the destination only (the feedback). The numpy path in :mod:`optimo.histogram`
materialises m and sums it with ``numpy.bincount``; the forward loops here compute the same
products in the same order without materialising them (so the filtered beliefs agree to the last
bit), the backward loop in another order (they agree to rounding). That numpy path stays the
reference: the tests compare the two. ``rims`` gives the values at the outermost window slots,
from which numpy then computes the window-cut bound of each step the same way for both paths;
the forward step only weighs that bound by the belief.

The functions are compiled on first use and cached on disk (``cache=True``), so a new process
loads them instead of compiling again (``benchmarks/optimo_bench.py`` measures both). Where numba
cannot be imported the backend uses the numpy path.
"""

from __future__ import annotations

import importlib.util
import logging
from types import SimpleNamespace

import numpy as np

log = logging.getLogger(__name__)

_LOOPS = None
_USABLE = None


def usable() -> bool:
    """Whether numba can be imported (tried once; a failure is logged and the numpy path used)."""
    global _USABLE
    if _USABLE is None:
        try:
            import numba  # noqa: F401
            _USABLE = True
        except Exception as exc:    # absent, or built against another numpy
            if importlib.util.find_spec("numba") is not None:
                log.warning("numba cannot be imported (%s); using the numpy path", exc)
            _USABLE = False
    return _USABLE


def loops() -> SimpleNamespace:
    """The compiled loops: ``forward_step``, ``forward_target_step``, ``rims``,
    ``backward_step``."""
    global _LOOPS
    if _LOOPS is None:
        import numba

        funcs = (_forward_step, _forward_target_step, _rims, _backward_step)
        try:
            jitted = [numba.njit(cache=True)(f) for f in funcs]
        except RuntimeError as exc:     # no writable place for numba's disk cache
            log.warning("numba cannot cache the histogram loops (%s); every process compiles "
                        "them again", exc)
            jitted = [numba.njit(f) for f in funcs]
        _LOOPS = SimpleNamespace(forward_step=jitted[0], forward_target_step=jitted[1],
                                 rims=jitted[2], backward_step=jitted[3])
    return _LOOPS


def _forward_step(alpha, R, K, N, Q, start, col, d_lo, w, bound, outward, pred):
    """One forward step: pred[b] = sum over sources j of alpha[j] * m[j, b - start[j]].

    Also returns the window-cut numerator sum_j alpha[j] * bound[j] and whether a source with
    more than negligible mass has ``outward`` set (see optimo.histogram._Run._window_cut)."""
    bins = alpha.size
    for b in range(bins):
        pred[b] = 0.0
    cut = 0.0
    hit = False
    for j in range(bins):
        a = alpha[j]
        if a == 0.0:
            continue
        st = start[j]
        d0 = st - j - d_lo
        r = R[j]
        pv = pred[st:st + w]
        kv = K[d0:d0 + w]
        qv = Q[j, col[j]:col[j] + w]
        nv = N[st:st + w]
        for s in range(w):
            pv[s] += a * (((r * kv[s]) * qv[s]) * nv[s])
        cut += a * bound[j]
        if outward[j] and a > 1e-300:
            hit = True
    return cut, hit


def _forward_target_step(alpha, R, K, N, Q, start, col, d_lo, w, T, pred, q):
    """:func:`_forward_step` plus the predictive of a target removed from the step (eq 5.8):
    T (O, B, w) holds the target's factor per outcome on the same windows, and q[o] receives
    the sum over the windows of alpha * m * T[o]."""
    bins = alpha.size
    n_out = T.shape[0]
    for b in range(bins):
        pred[b] = 0.0
    for o in range(n_out):
        q[o] = 0.0
    for j in range(bins):
        a = alpha[j]
        if a == 0.0:
            continue
        st = start[j]
        d0 = st - j - d_lo
        r = R[j]
        c0 = col[j]
        for s in range(w):
            v = a * (((r * K[d0 + s]) * Q[j, c0 + s]) * N[st + s])
            pred[st + s] += v
            for o in range(n_out):
                q[o] += v * T[o, j, s]


def _rims(R, K, N, Q, q, starts, col, placement, d_lo, w, out):
    """The factor's values at window slots 0, 1, w-2 and w-1 of every source row of n steps
    into ``out`` (n, 4, B); R, K, N are (n, .) and step s uses Q[q[s]] and placement[s]."""
    n, bins = R.shape
    for s in range(n):
        p = placement[s]
        qs = q[s]
        for i in range(4):
            slot = min(i, w - 1) if i < 2 else max(w - 4 + i, 0)
            for j in range(bins):
                b = starts[p, j] + slot
                out[s, i, j] = (((R[s, j] * K[s, b - j - d_lo]) * Q[qs, j, col[p, j] + slot])
                                * N[s, b])


def _backward_step(beta, alpha, R, K, N, Q, start, col, d_lo, w, out):
    """One scaled backward step (eq 5.7) into ``out``: sum over the window of m * beta, zero
    where the filter excludes the source, rescaled to a maximum of 1. (The products are taken
    in another order than the numpy path's, so the two agree to rounding, not to the bit.)"""
    bins = beta.size
    nb = np.empty(bins)
    for b in range(bins):
        nb[b] = N[b] * beta[b]
    top = 0.0
    for j in range(bins):
        if alpha[j] == 0.0:
            out[j] = 0.0
            continue
        st = start[j]
        d0 = st - j - d_lo
        kv = K[d0:d0 + w]
        qv = Q[j, col[j]:col[j] + w]
        bv = nb[st:st + w]
        acc = 0.0
        for s in range(w):
            acc += (kv[s] * qv[s]) * bv[s]
        acc *= R[j]
        out[j] = acc
        if acc > top:
            top = acc
    if top > 0.0:
        for j in range(bins):
            out[j] /= top


