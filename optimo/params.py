"""OPTIMo's parameters: the personalised set Θ and the fixed noise scales.

Θ holds the ten weights of the four CPDs of §5.2.2 (eqs 5.1-5.4):

* trust propagation (eq 5.1): ``w_tb`` bias, ``w_tp`` performance, ``w_td`` change in performance;
* intervention likelihood (eq 5.2): ``w_ib`` bias, ``w_it`` trust, ``w_id`` trust change,
  ``w_ie`` external cause;
* critique likelihood (eq 5.3): ``o_c`` offset, ``k_c`` steepness, ``b_c`` misclick rate.

``sigma_t`` (propagation noise) and ``sigma_f`` (feedback noise) are not personalised (§5.3.3);
their defaults are the thesis's 0.005 and 0.1.

``w_tr`` is not in the thesis: the rate at which trust relaxes toward a performance-dependent
level (mean reversion, :class:`optimo.cpds.RevertingPropagation`). The mean of eq 5.1 becomes
(1 - w_tr) t_{k-1} + w_tb + w_tp p_k + w_td (p_k - p_{k-1}). Its default 0 is the thesis's
transition exactly; like the noise scales it is outside the vector Θ of :data:`PERSONAL` and is
fitted only when asked (``optimo.fit(..., w_tr="fit")``).

``w_ti`` is not in the thesis either: the trust change a window brings when the supervisor
intervenes in it (overrides the robot, or does not take its advice), added to the mean of
eq 5.1: (1 - w_tr) t_{k-1} + w_tb + w_tp p_k + w_td Δp_k + w_ti i_k. The intervention then
shapes trust instead of only revealing it, so i_k must not also depend on t_k (that would be
a cycle i_k -> t_k -> i_k): with ``w_ti`` != 0 the intervention likelihood of eq 5.2 is
conditioned on t_{k-1} alone, S(w_ib + w_it t_{k-1} + w_ie e_k), which is eq 5.2 with
``w_id = -w_it`` (then w_it t_k + w_id (t_k - t_{k-1}) = w_it t_{k-1}), and construction
insists on it. Default 0, the thesis's model; fitted only when asked
(``optimo.fit(..., w_ti="fit")``). See :mod:`optimo.advice`.

The bounds keep every CPD a valid distribution: ``b_c`` in [0, 1/3] and ``o_c, k_c >= 0`` make
P(c = 0) >= 0 in eq 5.3. The weight bounds are wide enough for the extreme values of Table 5-1
(``w_id = -9887``, ``k_c = 1277``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

#: Names of the personalised parameters Θ, in vector order.
PERSONAL = ("w_tb", "w_tp", "w_td", "w_ib", "w_it", "w_id", "w_ie", "o_c", "k_c", "b_c")

#: Inclusive bounds of each personalised parameter.
BOUNDS: dict[str, tuple[float, float]] = {
    "w_tb": (-1.0, 1.0),
    "w_tp": (-1.0, 1.0),
    "w_td": (-1.0, 1.0),
    "w_ib": (-1e4, 1e4),
    "w_it": (-1e4, 1e4),
    "w_id": (-1e5, 1e5),
    "w_ie": (-1e4, 1e4),
    "o_c": (0.0, 1.0),
    "k_c": (0.0, 1e5),
    "b_c": (0.0, 1.0 / 3.0),
    # reversion rate: 0 is the thesis's random walk with drift, 1 forgets t_{k-1} entirely
    "w_tr": (0.0, 1.0),
    # trust change in a window with an intervention (a transition input, not in the thesis)
    "w_ti": (-1.0, 1.0),
}


@dataclass(frozen=True)
class Params:
    """Personalised parameters Θ, the noise scales ``sigma_t`` and ``sigma_f``, the trust
    reversion rate ``w_tr`` and the intervention's trust change ``w_ti`` (both 0, the thesis's
    transition, unless set).

    Construction validates every value against :data:`BOUNDS` and raises ``ValueError`` naming
    the parameter at fault; with ``w_ti`` != 0 it also requires ``w_id == -w_it`` (the
    intervention likelihood on t_{k-1}; see the module docstring).
    """

    w_tb: float = 0.0
    w_tp: float = 0.0
    w_td: float = 0.0
    w_ib: float = 0.0
    w_it: float = 0.0
    w_id: float = 0.0
    w_ie: float = 0.0
    o_c: float = 0.0
    k_c: float = 0.0
    b_c: float = 0.0
    sigma_t: float = 0.005
    sigma_f: float = 0.1
    w_tr: float = 0.0
    w_ti: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"parameter {f.name} must be a real number, "
                                 f"got {value!r}") from None
            if not math.isfinite(value):
                raise ValueError(f"parameter {f.name} must be finite, got {value}")
            object.__setattr__(self, f.name, value)
            if f.name in BOUNDS:
                lo, hi = BOUNDS[f.name]
                if not lo <= value <= hi:
                    raise ValueError(f"parameter {f.name}={value} is outside its bounds "
                                     f"[{lo}, {hi}]")
        for name in ("sigma_t", "sigma_f"):
            if getattr(self, name) <= 0:
                raise ValueError(f"parameter {name} must be > 0, got {getattr(self, name)}")
        if self.w_ti != 0.0 and self.w_id != -self.w_it:
            raise ValueError(f"w_ti={self.w_ti} makes the intervention a cause of trust, so its "
                             f"likelihood must be conditioned on t_(k-1) alone: w_id must be "
                             f"-w_it = {-self.w_it}, got {self.w_id}")

    def vector(self) -> np.ndarray:
        """Θ as a float64 vector in :data:`PERSONAL` order."""
        return np.array([getattr(self, n) for n in PERSONAL], dtype=float)

    def with_vector(self, theta: np.ndarray) -> Params:
        """A copy with Θ replaced by ``theta`` (in :data:`PERSONAL` order)."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (len(PERSONAL),):
            raise ValueError(f"theta must have shape ({len(PERSONAL)},), got {theta.shape}")
        return self.replace(**dict(zip(PERSONAL, theta.tolist())))

    def replace(self, **changes: float) -> Params:
        """A copy with the named fields changed (with ``w_ti`` != 0 and ``w_it`` changed but
        not ``w_id``, ``w_id`` follows as -w_it)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown parameter(s): {sorted(unknown)}")
        new = {**asdict(self), **changes}
        if new["w_ti"] != 0.0 and "w_it" in changes and "w_id" not in changes:
            new["w_id"] = -float(new["w_it"])
        return Params(**new)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def table_5_1() -> Params:
    """The personalised instance of Table 5-1 (one participant, thesis §5.3.2).

    The table lists the critique offset as alpha_c; it is ``o_c`` of eq 5.3 here.
    """
    return Params(w_tb=-0.0089, w_tp=0.0153, w_td=0.0029, w_ib=131.2, w_it=-157.1, w_id=-9887.0,
                  w_ie=83.84, o_c=0.0003, k_c=1277.0, b_c=1.063e-7)
