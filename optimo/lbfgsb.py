"""L-BFGS-B as a generator: the search yields each point it wants evaluated and is sent the value
and gradient, so many searches can run side by side in one thread.

:func:`steps` runs exactly the loop of ``scipy.optimize.minimize(method="L-BFGS-B")`` -- the same
calls of scipy's compiled L-BFGS-B routine with the same arguments -- but hands every evaluation
to its driver instead of calling a function. :func:`optimo.lockstep.lockstep_steps` drives many
such searches and batches their points; with hundreds of searches (a cohort's users) that costs
tens of microseconds per evaluation where a thread per search cost milliseconds (every round
wakes every thread).

The compiled routine is scipy's private ``scipy.optimize._lbfgsb.setulb``. :func:`usable` checks
once that it is there and that :func:`steps` reproduces ``minimize`` on a test problem to the
last bit; where it is not, the callers run one thread per search instead (the same results).
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)

_USABLE: bool | None = None
#: scipy's default cap on function evaluations of L-BFGS-B
_MAXFUN = 15000


def steps(x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, maxiter: int = 15000,
          ftol: float = 2.220446049250313e-09, gtol: float = 1e-05, maxcor: int = 10,
          maxls: int = 20, counter: list | None = None):
    """Minimise over the box [lo, hi] from ``x0``; a generator.

    Yields a point (a fresh array) and expects ``(f, g)`` to be sent back; ends (its
    ``StopIteration.value``) with ``(x, f, iterations, success, message_code)``, as
    ``scipy.optimize.minimize(method="L-BFGS-B", bounds=..., options=...)`` would give ``x``,
    ``fun``, ``nit`` and ``success``. Every bound must be finite. ``counter[0]``, when given,
    holds the number of iterations completed so far.
    """
    from scipy.optimize import _lbfgsb

    x0 = np.asarray(x0, dtype=float).ravel()
    n = x0.size
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("steps needs finite bounds")
    m = maxcor
    factr = ftol / np.finfo(float).eps
    x = np.clip(x0, lo, hi).astype(np.float64)
    nbd = np.full(n, 2, np.int32)
    low, upp = lo.astype(np.float64).copy(), hi.astype(np.float64).copy()
    f = np.array(0.0, dtype=np.float64)
    g = np.zeros((n,), dtype=np.float64)
    wa = np.zeros(2 * m * n + 5 * n + 11 * m * m + 8 * m, np.float64)
    iwa = np.zeros(3 * n, dtype=np.int32)
    task = np.zeros(2, dtype=np.int32)
    ln_task = np.zeros(2, dtype=np.int32)
    lsave = np.zeros(4, dtype=np.int32)
    isave = np.zeros(44, dtype=np.int32)
    dsave = np.zeros(29, dtype=np.float64)
    iterations = nfev = 0
    while True:
        g = g.astype(np.float64)
        _lbfgsb.setulb(m, x, low, upp, nbd, f, g, factr, gtol, wa, iwa, task, lsave, isave,
                       dsave, maxls, ln_task)
        if task[0] == 3:
            value, grad = yield x.copy()
            f = float(value)
            g = np.asarray(grad, dtype=np.float64).copy()
            nfev += 1
        elif task[0] == 1:
            iterations += 1
            if counter is not None:
                counter[0] = iterations
            if iterations >= maxiter:
                task[0], task[1] = 5, 504
            elif nfev > _MAXFUN:
                task[0], task[1] = 5, 502
        else:
            break
    success = task[0] == 4
    return x, float(f), iterations, bool(success), int(task[1])


def usable() -> bool:
    """Whether :func:`steps` can run here: scipy's routine is there and reproduces
    ``scipy.optimize.minimize`` exactly (checked once, on a bounded Rosenbrock problem)."""
    global _USABLE
    if _USABLE is None:
        try:
            from scipy import optimize

            lo, hi = np.full(3, -2.0), np.full(3, 2.0)
            x0 = np.array([-1.2, 1.0, 0.5])
            ref = optimize.minimize(lambda x: (optimize.rosen(x), optimize.rosen_der(x)), x0,
                                    jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                                    options={"maxcor": 7})
            gen = steps(x0, lo, hi, maxcor=7)
            point = next(gen)
            while True:
                try:
                    point = gen.send((optimize.rosen(point), optimize.rosen_der(point)))
                except StopIteration as done:
                    x, fx, nit, ok, _ = done.value
                    break
            _USABLE = bool(np.array_equal(x, ref.x) and fx == ref.fun and nit == ref.nit)
            if not _USABLE:
                log.warning("scipy's L-BFGS-B routine does not reproduce minimize here; "
                            "searches run in threads")
        except Exception as exc:      # private API moved: fall back to threads
            log.warning("scipy's L-BFGS-B routine cannot be driven directly (%s); searches run "
                        "in threads", exc)
            _USABLE = False
    return _USABLE


__all__ = ["steps", "usable"]
