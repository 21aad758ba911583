"""Populations: a Gaussian over OPTIMo's parameters Θ on a natural scale (§5.2.3, §7.2).

One user's training sessions hold about a hundred windows and a handful of trust reports, which
cannot pin down ten weights: a maximum-likelihood Θ steepens the trust drift until the latent path
is nearly determined by the performance, and that drift carries held-out predictions to the wrong
end of [0, 1]. A population says what Θ looks like across supervisors, so that a user's own data
only has to say how they differ.

**The natural scale.** Each parameter is mapped to an unbounded coordinate u on which a Gaussian
is a sensible description of a group of people, and on which the fits climb:

* drift weights ``w_tb, w_tp, w_td`` (eq 5.1): linear, u = w / 0.001; a drift of 0.001 per window
  is the unit;
* intervention weights ``w_ib, w_it, w_ie`` (eq 5.2): u = asinh(w), and ``w_id`` u = asinh(w / 10):
  linear near zero and logarithmic in the magnitude beyond, with either sign allowed (a signed
  log-magnitude that does not force the sign the CPD's semantics suggest); a logistic weight of 5
  and one of 50 differ as much as 50 and 500;
* critique offset and steepness ``o_c, k_c`` (eq 5.3): u = log(value);
* misclick rate ``b_c`` in (0, 1/3): u = logit(3 b_c), so a fitted rate never reaches 0, where a
  critique that occurs would have probability 0;
* noise scales ``sigma_t, sigma_f`` (eqs 5.1, 5.4), when they are fitted: u = log(sigma);
* the trust reversion rate ``w_tr`` in [0, 1] (:class:`optimo.cpds.RevertingPropagation`), when
  it is fitted: linear, u = w_tr / 0.01, so that 0 (the thesis's transition) is a point of the
  scale, not its end at infinity as on a log or logit scale; its bounds [0, 100] keep it a rate;
* the intervention's trust change ``w_ti`` in [-1, 1] (:mod:`optimo.advice`), when it is
  fitted: linear, u = w_ti / 0.01, for the same reason.

A :class:`Population` is a mean and a standard deviation per natural coordinate (independent
coordinates), the window length W it describes, and the noise scales and reversion rate its users
share.

**The default population** (:func:`default_population`) is what a single user is fitted against
when no cohort is at hand. It is built from scale arguments and from what the thesis reports, never
from evaluation data:

* trust rises under good performance and falls under failures by about 0.1 per minute of steady
  performance (Table 5-1 has +0.13 and -0.18): per 3-s window w_tb = -0.005, w_tp = +0.01,
  w_td = 0, each with a standard deviation of 0.01, so drifts beyond about 0.025 per window (trust
  crossing half its range within a minute) are improbable;
* interventions become likelier as trust falls: a logit of +2 at t = 0 falling to -2 at t = 1
  (w_ib = 2, w_it = -4), made likelier by a drop in trust (w_id = -50) and by an external cause
  (w_ie = 1); two natural units of spread each, which admits Table 5-1's w_ib = 131 and
  w_id = -9887 at about two standard deviations;
* a critique registers a trust change beyond o_c = 0.001 with steepness k_c = 300 (a change of
  0.01 is then nearly certain to be critiqued), spread by factors of e^2 and e^1.5;
  misclicks have b_c = 0.02 (between 0.001 and 0.26 at two standard deviations);
* when the noise scales are fitted, sigma_t is centred on 0.005 sqrt(W / 3) (the thesis's 0.005
  for 3-s windows, growing like a random walk's spread) and sigma_f on 0.1 (§5.3.3), their
  logarithms with standard deviations 1.5 and 1;
* when the reversion rate is fitted, it is centred on 0, the thesis's random walk (so reversion
  has to be earned by the data), with the standard deviation 1 - exp(-W / 30 s), 0.095 for 3-s
  windows: trust that relaxes toward its performance level with a time constant of a minute
  (0.049 per 3-s window) lies within one standard deviation, one of 14 s (0.19) at two, and a
  trust that forgets its past within a few seconds (w_tr near 1 for 3-s windows, the trust
  report then following the last window's performance alone) is improbable. The time constant,
  not the rate, is what carries over between window lengths; for windows of a minute or more
  the rate is left almost free (0.86 at W = 60 s);
* when the intervention's trust change is fitted, it is centred on 0 (the thesis's model, where
  an intervention only reveals trust) with the standard deviation 0.05 whatever the window: a
  chosen scale, under which a change of 0.1 per intervening window lies at two standard
  deviations.

Trust moves per unit time, so for a window of W seconds the drift weights and o_c are multiplied
by W / 3 and w_id and k_c divided by it (a change over a longer window is larger).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.special import expit, logit

from .files import check_format, read_json, write_json
from .params import BOUNDS, PERSONAL, Params

FORMAT = "optimo-population"
#: Version 2 added the reversion coordinate ``w_tr``, version 3 the intervention's trust change
#: ``w_ti``; files of versions 1 and 2 (12 and 13 coordinates) are read with the default
#: population's prior for the coordinates they lack.
FORMAT_VERSION = 3
#: The noise scales, which a fit may estimate alongside Θ (in this order after PERSONAL).
NOISE = ("sigma_t", "sigma_f")
#: The trust reversion rate, which a fit may estimate too (after the noise scales).
REVERSION = ("w_tr",)
#: The intervention's trust change (:mod:`optimo.advice`), which a fit may estimate too (last).
ADVICE = ("w_ti",)
NAMES = PERSONAL + NOISE + REVERSION + ADVICE
#: Relaxation time (s) whose per-window rate is the default prior's spread of w_tr.
REVERSION_TIME_S = 30.0
#: The default prior's spread of w_ti: the trust change of a window with an intervention.
ADVICE_SD = 0.05

# (kind, reference scale) of each coordinate's natural transform
_KIND = {
    "w_tb": ("linear", 1e-3), "w_tp": ("linear", 1e-3), "w_td": ("linear", 1e-3),
    "w_ib": ("asinh", 1.0), "w_it": ("asinh", 1.0), "w_id": ("asinh", 10.0),
    "w_ie": ("asinh", 1.0), "o_c": ("log", 1.0), "k_c": ("log", 1.0), "b_c": ("logit3", 1.0),
    "sigma_t": ("log", 1.0), "sigma_f": ("log", 1.0), "w_tr": ("linear", 1e-2),
    "w_ti": ("linear", 1e-2),
}
#: Smallest positive values of the log-scaled parameters a fit may reach (0 is approached, not
#: met). A fitted sigma_t stays above a third of a bin at B = 300, a fitted sigma_f above the
#: 0.01 resolution of the feedback grid (§5.2.4); narrower noise could not be told apart.
_FLOOR = {"o_c": 1e-9, "k_c": 1e-3, "sigma_t": 1e-3, "sigma_f": 1e-2}
_CEIL = {"sigma_t": 0.5, "sigma_f": 0.5}
_LOGIT_RANGE = 30.0        # b_c in [sigmoid(-30) / 3, sigmoid(30) / 3] = [3e-14, 1/3 - 3e-14]

_KINDS = np.array([_KIND[n][0] for n in NAMES])
_REF = np.array([_KIND[n][1] for n in NAMES])
# what from_natural keeps its values inside: BOUNDS, with the floors of the log scales
_THETA_LO = np.array([max(BOUNDS.get(n, (0.0,))[0], _FLOOR.get(n, -math.inf)) for n in NAMES])
_THETA_HI = np.array([BOUNDS.get(n, (None, _CEIL.get(n)))[1] for n in NAMES])


def to_natural(theta: np.ndarray) -> np.ndarray:
    """Parameters (..., n) in :data:`NAMES` order (n = 10, 12, 13 or 14) on their natural scale."""
    theta = np.asarray(theta, dtype=float)
    n = theta.shape[-1]
    kind, ref = _KINDS[:n], _REF[:n]
    floor = np.array([_FLOOR.get(name, 0.0) for name in NAMES[:n]])
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(kind == "linear", theta / ref, 0.0)
        out = np.where(kind == "asinh", np.arcsinh(theta / ref), out)
        out = np.where(kind == "log", np.log(np.maximum(theta, floor) / ref), out)
        b = np.clip(3.0 * theta, expit(-_LOGIT_RANGE), expit(_LOGIT_RANGE))
        out = np.where(kind == "logit3", logit(b), out)
    return out


def from_natural(u: np.ndarray) -> np.ndarray:
    """The inverse of :func:`to_natural`, kept inside :data:`~optimo.BOUNDS`."""
    u = np.asarray(u, dtype=float)
    n = u.shape[-1]
    kind, ref = _KINDS[:n], _REF[:n]
    with np.errstate(over="ignore"):
        out = np.where(kind == "linear", u * ref, 0.0)
        out = np.where(kind == "asinh", np.sinh(np.where(kind == "asinh", u, 0.0)) * ref, out)
        out = np.where(kind == "log", np.exp(np.where(kind == "log", u, 0.0)) * ref, out)
        out = np.where(kind == "logit3", expit(u) / 3.0, out)
    return np.clip(out, _THETA_LO[:n], _THETA_HI[:n])


def jacobian(u: np.ndarray) -> np.ndarray:
    """d theta / d u, elementwise (..., n): the chain rule from Θ-gradients to natural ones."""
    u = np.asarray(u, dtype=float)
    n = u.shape[-1]
    kind, ref = _KINDS[:n], _REF[:n]
    out = np.where(kind == "linear", ref, 0.0)
    out = np.where(kind == "asinh", np.cosh(np.where(kind == "asinh", u, 0.0)) * ref, out)
    out = np.where(kind == "log", np.exp(np.where(kind == "log", u, 0.0)) * ref, out)
    s = expit(u)
    return np.where(kind == "logit3", s * (1.0 - s) / 3.0, out)


def natural_bounds(n: int = len(PERSONAL)) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest natural coordinate of each of the first ``n`` parameters."""
    lo, hi = np.empty(n), np.empty(n)
    for j, name in enumerate(NAMES[:n]):
        kind, ref = _KIND[name]
        a, b = BOUNDS.get(name, (_FLOOR.get(name, 0.0), _CEIL.get(name, 1.0)))
        if kind == "linear":
            lo[j], hi[j] = a / ref, b / ref
        elif kind == "asinh":
            lo[j], hi[j] = math.asinh(a / ref), math.asinh(b / ref)
        elif kind == "log":
            lo[j], hi[j] = math.log(max(a, _FLOOR[name]) / ref), math.log(b / ref)
        else:
            lo[j], hi[j] = -_LOGIT_RANGE, _LOGIT_RANGE
    return lo, hi


@dataclass(frozen=True, eq=False)
class Population:
    """A Gaussian over the natural coordinates of Θ (and of the noise scales).

    Attributes
    ----------
    mean, sd : (14,) float arrays
        Mean and standard deviation of each natural coordinate, in :data:`NAMES` order
        (the ten of :data:`~optimo.PERSONAL`, then ``sigma_t``, ``sigma_f``, ``w_tr`` and
        ``w_ti``). Arrays of 12 or 13 (as before ``w_tr`` and ``w_ti`` existed) get the default
        population's priors of the missing coordinates for the window appended.
    window_s : float
        Window length W (seconds) the population describes.
    sigma_t, sigma_f : float
        The noise scales its users share (used whenever a fit keeps them fixed).
    users : int
        Number of users it was learned from (0 for a population built by hand).
    source : str
        ``"default"``, ``"cohort"`` or ``"custom"``.
    summary : dict
        How it was learned (filled by :func:`optimo.fit_cohort`).
    w_tr : float
        The reversion rate its users share (used whenever a fit keeps it fixed); 0, the
        thesis's transition, by default.
    w_ti : float
        The intervention's trust change its users share (used whenever a fit keeps it fixed);
        0, the thesis's model, by default.
    """

    mean: np.ndarray
    sd: np.ndarray
    window_s: float = 3.0
    sigma_t: float = 0.005
    sigma_f: float = 0.1
    users: int = 0
    source: str = "custom"
    summary: dict = field(default_factory=dict)
    w_tr: float = 0.0
    w_ti: float = 0.0

    def __post_init__(self) -> None:
        w = self.window_s
        if isinstance(w, (int, float, np.floating)) and math.isfinite(w) and w > 0:
            extra = reversion_prior(float(w))
        else:
            extra = (0.0, 1.0)     # the window check below names the problem
        extras = {len(NAMES) - 2: [extra, advice_prior()], len(NAMES) - 1: [advice_prior()]}
        for n, name in enumerate(("mean", "sd")):
            arr = np.array(getattr(self, name), dtype=float)
            if arr.ndim == 1 and arr.shape[0] in extras:
                arr = np.append(arr, [x[n] for x in extras[arr.shape[0]]])
            if arr.shape != (len(NAMES),) or not np.all(np.isfinite(arr)):
                raise ValueError(f"population {name} must be {len(NAMES)} finite numbers (one "
                                 f"per parameter of {NAMES}), got {arr!r}")
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        if np.any(self.sd <= 0):
            bad = [n for n, s in zip(NAMES, self.sd) if s <= 0]
            raise ValueError(f"population sd must be > 0; not so for {bad}")
        for name in ("window_s", "sigma_t", "sigma_f"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value)
                    and value > 0):
                raise ValueError(f"population {name} must be a positive number, got {value!r}")
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, "users", int(self.users))
        lo, hi = BOUNDS["w_tr"]
        if not (isinstance(self.w_tr, (int, float, np.floating)) and lo <= self.w_tr <= hi):
            raise ValueError(f"population w_tr must be a number in [{lo}, {hi}], "
                             f"got {self.w_tr!r}")
        object.__setattr__(self, "w_tr", float(self.w_tr))
        lo, hi = BOUNDS["w_ti"]
        if not (isinstance(self.w_ti, (int, float, np.floating)) and lo <= self.w_ti <= hi):
            raise ValueError(f"population w_ti must be a number in [{lo}, {hi}], "
                             f"got {self.w_ti!r}")
        object.__setattr__(self, "w_ti", float(self.w_ti))

    # the distribution ------------------------------------------------------------------------

    def centre(self) -> Params:
        """The parameters at the population mean, with the population's noise scales, reversion
        rate and intervention change (``w_id = -w_it`` when that is not 0, see
        :mod:`optimo.params`)."""
        theta = dict(zip(PERSONAL, from_natural(self.mean)[:len(PERSONAL)].tolist()))
        if self.w_ti != 0.0:
            theta["w_id"] = -theta["w_it"]
        return Params(**theta, sigma_t=self.sigma_t, sigma_f=self.sigma_f, w_tr=self.w_tr,
                      w_ti=self.w_ti)

    def log_density(self, u: np.ndarray, free: np.ndarray | None = None):
        """Gaussian log density (constants included) and its gradient at natural points ``u``.

        ``u`` is (..., n) for the first n coordinates; ``free`` (n,) marks the coordinates the
        density covers (the others, e.g. fixed noise scales, contribute nothing).
        """
        u = np.asarray(u, dtype=float)
        n = u.shape[-1]
        mask = np.ones(n, dtype=bool) if free is None else np.asarray(free, dtype=bool)
        mean, sd = self.mean[:n], self.sd[:n]
        z = (u - mean) / sd
        terms = np.where(mask, -0.5 * z * z - np.log(sd) - 0.5 * math.log(2 * math.pi), 0.0)
        return terms.sum(axis=-1), np.where(mask, -z / sd, 0.0)

    def sample(self, rng: np.random.Generator, n: int, size: int = len(PERSONAL)) -> np.ndarray:
        """``n`` draws of the first ``size`` natural coordinates, kept inside the bounds."""
        lo, hi = natural_bounds(size)
        u = self.mean[:size] + self.sd[:size] * rng.standard_normal((n, size))
        return np.clip(u, lo, hi)

    def widened(self, factor: float) -> Population:
        """The same population with every standard deviation multiplied by ``factor``."""
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"factor must be a positive number, got {factor!r}")
        return Population(self.mean, self.sd * factor, self.window_s, self.sigma_t,
                          self.sigma_f, self.users, self.source, dict(self.summary), self.w_tr,
                          self.w_ti)

    def describe(self) -> pd.DataFrame:
        """One row per parameter: the centre and the central 95 % range on the parameter's own
        scale, and the natural mean and sd (for a methods section). The reversion rate has a
        row when the population's users revert (``w_tr`` not 0, or learned by a cohort fit
        that fitted it)."""
        lo = from_natural(self.mean - 1.96 * self.sd)
        hi = from_natural(self.mean + 1.96 * self.sd)
        mid = from_natural(self.mean)
        names = PERSONAL + tuple(
            n for n in REVERSION + ADVICE
            if getattr(self, n) != 0.0 or self.summary.get(f"{n}_fitted"))
        rows = [{"parameter": n, "scale": _KIND[n][0], "centre": mid[NAMES.index(n)],
                 "low95": lo[NAMES.index(n)], "high95": hi[NAMES.index(n)],
                 "natural_mean": self.mean[NAMES.index(n)],
                 "natural_sd": self.sd[NAMES.index(n)]} for n in names]
        return pd.DataFrame(rows).set_index("parameter")

    def __repr__(self) -> str:
        c = self.centre()
        core = ", ".join(f"{n}={getattr(c, n):.3g}" for n in PERSONAL)
        return (f"Population({self.source}, {self.users} users, W={self.window_s:g} s; "
                f"centre {core})")

    # persistence -------------------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "format": FORMAT, "version": FORMAT_VERSION,
            "names": list(NAMES),
            "scales": {n: _KIND[n][0] for n in NAMES},
            "mean": self.mean.tolist(), "sd": self.sd.tolist(),
            "window_s": self.window_s, "sigma_t": self.sigma_t, "sigma_f": self.sigma_f,
            "w_tr": self.w_tr, "w_ti": self.w_ti,
            "users": self.users, "source": self.source, "summary": self.summary,
        }

    def save(self, path: str | Path) -> None:
        """Write the population as JSON (format name and version, natural-scale mean and sd)."""
        write_json(path, self.to_dict())

    @classmethod
    def from_dict(cls, data: dict) -> Population:
        """A population from :meth:`to_dict`'s layout; versions 1 (before ``w_tr``) and 2
        (before ``w_ti``) too."""
        check_format(data, FORMAT, tuple(range(1, FORMAT_VERSION + 1)))
        version = data["version"]
        names = NAMES[:len(NAMES) - (FORMAT_VERSION - version)]
        if list(data.get("names", [])) != list(names):
            raise ValueError(f"names must be {list(names)}")
        scales = data.get("scales", {})
        if any(scales.get(n) != _KIND[n][0] for n in names):
            raise ValueError("the file's natural scales differ from this package's")
        return cls(np.array(data["mean"], dtype=float), np.array(data["sd"], dtype=float),
                   data["window_s"], data["sigma_t"], data["sigma_f"], data.get("users", 0),
                   data.get("source", "custom"), data.get("summary") or {},
                   data["w_tr"] if version >= 2 else 0.0, data["w_ti"] if version >= 3 else 0.0)

    @classmethod
    def load(cls, path: str | Path) -> Population:
        """Read a population written by :meth:`save`; a malformed file raises ``ValueError``."""
        return read_json(path, "OPTIMo population", cls.from_dict)


def reversion_prior(window_s: float) -> tuple[float, float]:
    """Natural mean and sd of ``w_tr`` in the default population for windows of ``window_s``:
    centred on 0, spread by the per-window rate 1 - exp(-W / 30 s) (module docstring)."""
    return 0.0, -math.expm1(-window_s / REVERSION_TIME_S) / _KIND["w_tr"][1]


def advice_prior() -> tuple[float, float]:
    """Natural mean and sd of ``w_ti`` in the default population: centred on 0, spread 0.05."""
    return 0.0, ADVICE_SD / _KIND["w_ti"][1]


def default_population(window_s: float = 3.0, sigma_t: float = 0.005,
                       sigma_f: float = 0.1, w_tr: float = 0.0,
                       w_ti: float = 0.0) -> Population:
    """The weakly-informative population of the module docstring, for windows of ``window_s``
    (``w_tr`` and ``w_ti`` are the reversion rate and intervention change its users share when
    a fit keeps them fixed; the prior of a fitted one is centred on 0 whatever they are)."""
    if not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and window_s > 0):
        raise ValueError(f"window_s must be a positive number of seconds, got {window_s!r}")
    per = window_s / 3.0
    drift_hi = BOUNDS["w_tb"][1]
    centre = {
        "w_tb": max(-0.005 * per, -drift_hi / 2), "w_tp": min(0.01 * per, drift_hi / 2),
        "w_td": 0.0, "w_ib": 2.0, "w_it": -4.0, "w_id": -50.0 / per, "w_ie": 1.0,
        "o_c": 0.001 * per, "k_c": 300.0 / per, "b_c": 0.02,
        "sigma_t": sigma_t, "sigma_f": sigma_f,
    }
    mean = to_natural(np.array([centre[n] for n in PERSONAL + NOISE]))
    drift_sd = min(0.01 * per, drift_hi / 2) / _REF[0]
    sd = np.array([drift_sd, drift_sd, drift_sd, 2.0, 2.0, 2.0, 2.0, 2.0, 1.5, 2.0, 1.5, 1.0])
    # the 13th and 14th coordinates, w_tr and w_ti, are appended by Population
    return Population(mean, sd, window_s, sigma_t, sigma_f, 0, "default", {}, w_tr, w_ti)


__all__ = ["ADVICE", "NAMES", "NOISE", "REVERSION", "Population", "advice_prior",
           "default_population", "from_natural", "jacobian", "natural_bounds", "reversion_prior",
           "to_natural"]
