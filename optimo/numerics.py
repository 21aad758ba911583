"""Numerically stable building blocks shared by the CPDs and the backends."""

from __future__ import annotations

import numpy as np
from scipy import special


def log1mexp(x: np.ndarray) -> np.ndarray:
    """log(1 - exp(x)) for x <= 0, accurate near both 0 and -inf (Mächler 2012)."""
    x = np.asarray(x, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(x > -0.6931471805599453, np.log(-np.expm1(x)), np.log1p(-np.exp(x)))


def log_normal_mass(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """log(Phi(b) - Phi(a)) for standard-normal bounds a <= b, stable deep in either tail.

    Intervals on the positive side are mirrored so both ends are lower-tail probabilities, whose
    logarithms ``scipy.special.log_ndtr`` keeps accurate far beyond where Phi itself underflows.
    """
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    flip = a > 0
    lo = np.where(flip, -b, a)
    hi = np.where(flip, -a, b)
    log_hi = special.log_ndtr(hi)
    log_lo = special.log_ndtr(lo)
    with np.errstate(invalid="ignore"):
        diff = log_lo - log_hi
    out = log_hi + log1mexp(np.minimum(diff, 0.0))
    return np.where(hi > lo, out, -np.inf)


def log_sigmoid(x: np.ndarray) -> np.ndarray:
    """log(1 / (1 + exp(-x))) without overflow."""
    return special.log_expit(np.asarray(x, dtype=float))


def phi_over_mass(z: np.ndarray, log_mass: np.ndarray) -> np.ndarray:
    """phi(z) / mass for a standard-normal density phi and a mass given by its logarithm.

    Computed in log space; 0 where z is infinite. This is the derivative of a log normal mass
    with respect to one of its bounds.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.exp(-0.5 * z * z - 0.5 * np.log(2 * np.pi) - log_mass)
    return np.where(np.isfinite(z), out, 0.0)
