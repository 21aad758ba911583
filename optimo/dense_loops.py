"""Compiled loops of :mod:`optimo.dense` (numba; optional).

The dense engine's matrix products run in BLAS. What numpy does in several passes over B x B
arrays, or over a step's (rows, sequences, bins) arrays, is done here in one loop each:

* :func:`build_table` -- a table from eq 5.1's masses over bin differences, the normaliser per
  source bin and the intervention factor, flushed;
* :func:`contract` -- one table's summed pair posteriors XI = W * M contracted along the bin
  differences, the source bins and, weighted by the intervention slope, both axes;
* :func:`forward_finish` -- a forward step after its products: feedback, totals, normalised and
  flushed beliefs;
* :func:`backward_start` and :func:`backward_finish` -- a backward step before its products (the
  posterior normalisers, the sigma_f gradient, the feedback-weighted and flushed messages) and
  after them (scaled, flushed messages).

The numpy code in :mod:`optimo.dense` stays the reference; the tests compare the two paths. The
functions are compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import logging
import time
from types import SimpleNamespace

import numpy as np

from . import compiled

log = logging.getLogger(__name__)

_LOOPS = None


def usable() -> bool:
    """Whether numba can be imported (see :func:`optimo.compiled.usable`)."""
    return compiled.usable()


def loops() -> SimpleNamespace:
    """The compiled loops, compiled (or loaded from the disk cache) on the first call."""
    global _LOOPS
    if _LOOPS is None:
        import numba

        start = time.perf_counter()
        jit = numba.njit(cache=True)
        _LOOPS = SimpleNamespace(build_table=jit(build_table), contract=jit(contract),
                                 forward_finish=jit(forward_finish),
                                 backward_start=jit(backward_start),
                                 backward_finish=jit(backward_finish))
        log.debug("dense loops ready in %.2f s", time.perf_counter() - start)
    return _LOOPS


def build_table(gc, row_factor, p, flush, out):
    """out[r, j, b] = gc[r, b - j + B - 1] * row_factor[r, j] * p[r, j, b] (R, B, B), entries
    below ``flush`` set to 0; a p of shape (0, 0, 0) stands for a factor of 1."""
    R, B = out.shape[0], out.shape[1]
    interv = p.shape[0] > 0
    for r in range(R):
        for j in range(B):
            off = B - 1 - j
            scale = row_factor[r, j]
            for b in range(B):
                v = gc[r, off + b] * scale
                if interv:
                    v *= p[r, j, b]
                out[r, j, b] = v if v >= flush else 0.0


def contract(w, m, p, sign, diag, source, dest, src):
    """Add the contractions of XI = w * m (R, B, B) to the accumulators.

    diag[r, b - j + B - 1] and source[r, j] receive XI's sums along bin differences and over
    destinations; with an intervention slope table ``p`` (R, B, B; ``sign`` +-1), dest[r, b] and
    src[r, j] receive the column and row sums of sign * XI * p. Pass a p of shape (0, 0, 0) for
    a table without an observed intervention."""
    R, B = w.shape[0], w.shape[1]
    slope = p.shape[0] > 0
    for r in range(R):
        for j in range(B):
            off = B - 1 - j
            row = 0.0
            q_row = 0.0
            for b in range(B):
                x = w[r, j, b] * m[r, j, b]
                diag[r, off + b] += x
                row += x
                if slope:
                    q = x * p[r, j, b]
                    dest[r, b] += sign * q
                    q_row += q
            source[r, j] += row
            if slope:
                src[r, j] += sign * q_row


def forward_finish(out, f_scaled, fid, flush, tot):
    """Multiply each belief out[r, i] (R, n, B) by its feedback factor f_scaled[r, fid[i]],
    store its total in tot[r, i], normalise it and set entries below ``flush`` to 0. A total
    of 0 leaves the row unnormalised (the caller redoes such steps in log space)."""
    R, n, B = out.shape
    for r in range(R):
        for i in range(n):
            f = fid[i]
            total = 0.0
            for b in range(B):
                v = out[r, i, b] * f_scaled[r, f, b]
                out[r, i, b] = v
                total += v
            tot[r, i] = total
            if total > 0.0:
                scale = 1.0 / total
                for b in range(B):
                    v = out[r, i, b] * scale
                    out[r, i, b] = v if v >= flush else 0.0


def backward_start(alpha, beta, f_scaled, df_sigma, fid, flush, norm, g_sigma_f, bf):
    """For each position: norm[r, i] = sum_b alpha * beta (the posterior normaliser), the
    sigma_f gradient sum_b alpha beta df_sigma[fid] / norm added to g_sigma_f[r], and the
    flushed feedback-weighted message bf = beta * f_scaled[fid]."""
    R, n, B = alpha.shape
    for r in range(R):
        for i in range(n):
            f = fid[i]
            total = 0.0
            slope = 0.0
            for b in range(B):
                ab = alpha[r, i, b] * beta[r, i, b]
                total += ab
                slope += ab * df_sigma[r, f, b]
                v = beta[r, i, b] * f_scaled[r, f, b]
                bf[r, i, b] = v if v >= flush else 0.0
            norm[r, i] = total
            if total > 0.0:
                g_sigma_f[r] += slope / total


def backward_finish(beta, n, flush, top):
    """Scale each message beta[r, i] (positions i < n) to a maximum of 1, keep the maximum in
    top[r, i], and set entries below ``flush`` to 0."""
    R, _, B = beta.shape
    for r in range(R):
        for i in range(n):
            best = 0.0
            for b in range(B):
                if beta[r, i, b] > best:
                    best = beta[r, i, b]
            top[r, i] = best
            if best > 0.0:
                scale = 1.0 / best
                for b in range(B):
                    v = beta[r, i, b] * scale
                    beta[r, i, b] = v if v >= flush else 0.0


def empty_slope() -> np.ndarray:
    """The ``p`` argument of :func:`contract` for a table without an observed intervention."""
    return np.zeros((0, 0, 0))
