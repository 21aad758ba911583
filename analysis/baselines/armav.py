"""ARMAV: Lee & Moray's first-order lag regression of trust on performance (thesis §5.4.1).

One step k is one report interval (:mod:`._intervals`: the frames after report k-1 up to
report k; one session in the thesis, one trial in the hybrid VR data). With x_k the agent's
failure rate over the step's frames (1 - mean ``agent_ok``) the model is

    T_k = a T_{k-1} + b0 x_k + b1 x_{k-1} + c                        (online)
    T_k = a T_{k-1} + b0 x_k + b1 x_{k-1} + d0 y_k + d1 y_{k-1} + c  (perf)

where y_k is the mean of the optional ``performance`` column over the step (NaN frames ignored;
a step without a value takes the user's training mean). For the first interval of a log
x_0 := x_1 (and y_0 := y_1), the convention OPTIMo uses for p_0. A step enters the regression
when both of its reports are training reports (the first interval counts when the split has an
``initial_f``).

Variants (Table 5-2):

* ``online`` -- failures only, fitted per user;
* ``perf`` -- failures and performance, fitted per user; :class:`NotApplicable` when some split
  lacks the ``performance`` column;
* ``aggr`` -- one model pooled over all users, with performance when every split has it and
  failures only otherwise (:attr:`ARMAV.terms_` says which).

Fitting is least squares on the change T_k - T_{k-1}, i.e. on (a - 1, b0, b1, ..., c), with a
ridge penalty ``ridge * |theta|^2`` that pulls towards persistence (a = 1, everything else 0).
Its default (1e-3) is small: it settles collinear designs (an agent that never failed in
training makes x collinear with the intercept; least squares alone would take the minimum-norm
solution, also towards persistence) and damps the near-exact fits of a few steps, at the price of
a bias of a few hundredths in the coefficients of a ten-step fit (T_{k-1} varies little, so its
coefficient is the first to give way); ``ridge=0`` is Lee & Moray's plain least squares. A
per-user fit with fewer usable steps than coefficients is not attempted: that user's model is
persistence (listed in :attr:`ARMAV.fallback_`).

Forecasts roll forward from the user's last training report (:meth:`UserSplit.start`; the mean
training report of all fitted users when the split has none), each step feeding the model's own
previous forecast back as T_{k-1}; each forecast is clipped to [0, 1] before it is fed back, so
the rolled state is always a trust value. Point forecasts only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._intervals import (
    Intervals,
    check_splits,
    column_means,
    has_column,
    pooled_start,
    report_intervals,
    require_column,
    start_of,
)
from .base import PERFORMANCE, Forecast, NotApplicable, UserSplit

VARIANTS = ("online", "perf", "aggr")


class ARMAV:
    """ARMAV trust model (see the module docstring).

    Parameters
    ----------
    variant : {"online", "perf", "aggr"}
    ridge : float
        Penalty on the squared coefficients of the change form (>= 0; 0 is ordinary least
        squares, minimum-norm when the design is rank deficient).

    Attributes (after :meth:`fit`)
    ------------------------------
    terms_ : tuple of str
        Coefficient names: ``("a", "b0", "b1", "c")``, with ``"d0", "d1"`` before ``"c"`` when
        performance is used.
    coef_ : dict
        User -> coefficient array in the order of :attr:`terms_` (``a`` itself, not a - 1).
    fallback_ : tuple
        Users whose model is persistence (too few training steps).
    """

    def __init__(self, variant: str = "online", ridge: float = 1e-3) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        if not (np.isfinite(ridge) and ridge >= 0):
            raise ValueError(f"ridge must be a finite number >= 0, got {ridge!r}")
        self.variant = variant
        self.ridge = float(ridge)
        self.name = f"ARMAV_{variant}"

    # design ------------------------------------------------------------------------------

    def _regressors(self, iv: Intervals) -> np.ndarray:
        """(K, m) per-interval regressors except T_{k-1} and the intercept."""
        x = iv.table["fail"].to_numpy(dtype=float)
        cols = [x, np.concatenate([x[:1], x[:-1]])]
        if self.use_perf_:
            y = column_means(iv, PERFORMANCE)
            cols += [y, np.concatenate([y[:1], y[:-1]])]
        return np.column_stack(cols) if len(x) else np.zeros((0, len(cols)))

    def _steps(self, split: UserSplit) -> tuple[np.ndarray, np.ndarray]:
        """Training design [T_{k-1}, regressors, 1] and change T_k - T_{k-1}."""
        iv = report_intervals(split)
        tab = iv.table
        use = ((tab["part"] == "train") & tab["f_prev"].notna()).to_numpy()
        prev = tab["f_prev"].to_numpy(dtype=float)[use]
        X = np.column_stack([prev, self._regressors(iv)[use], np.ones(use.sum())])
        return X, tab["f"].to_numpy(dtype=float)[use] - prev

    def _solve(self, X: np.ndarray, z: np.ndarray) -> np.ndarray:
        p = X.shape[1]
        if self.ridge > 0:
            X = np.vstack([X, np.sqrt(self.ridge) * np.eye(p)])
            z = np.concatenate([z, np.zeros(p)])
        theta = np.linalg.lstsq(X, z, rcond=None)[0]
        theta[0] += 1.0  # change form -> a
        return theta

    # protocol ----------------------------------------------------------------------------

    def fit(self, splits: Sequence[UserSplit]) -> ARMAV:
        """Least-squares fit per user (online, perf) or pooled over users (aggr)."""
        splits = check_splits(splits)
        if self.variant == "perf":
            require_column(splits, PERFORMANCE, self.name)
        self.use_perf_ = (self.variant == "perf" or (
            self.variant == "aggr" and all(has_column(s, PERFORMANCE) for s in splits)))
        self.terms_ = ("a", "b0", "b1", *(("d0", "d1") if self.use_perf_ else ()), "c")
        persistence = np.zeros(len(self.terms_))
        persistence[0] = 1.0
        steps = {s.user: self._steps(s) for s in splits}
        self.coef_, fallback = {}, []
        if self.variant == "aggr":
            X = np.vstack([X for X, _ in steps.values()])
            z = np.concatenate([z for _, z in steps.values()])
            theta = self._solve(X, z) if len(z) else persistence
            if not len(z):
                fallback = [s.user for s in splits]
            self.coef_ = {s.user: theta for s in splits}
        else:
            for user, (X, z) in steps.items():
                if len(z) < len(self.terms_):
                    self.coef_[user] = persistence
                    fallback.append(user)
                else:
                    self.coef_[user] = self._solve(X, z)
        self.fallback_ = tuple(fallback)
        self.fallback_start_ = pooled_start(splits)
        return self

    def coefficients(self, user: object) -> dict[str, float]:
        """The fitted coefficients of ``user`` by name."""
        return dict(zip(self.terms_, map(float, self._coef(user))))

    def _coef(self, user: object) -> np.ndarray:
        if not hasattr(self, "coef_"):
            raise RuntimeError(f"{self.name}.predict called before fit")
        if user not in self.coef_:
            raise ValueError(f"{self.name} was not fitted to user {user!r}")
        return self.coef_[user]

    def predict(self, split: UserSplit) -> Forecast:
        """Roll the lag model through the test intervals from the last training report."""
        theta = self._coef(split.user)
        if self.use_perf_ and not has_column(split, PERFORMANCE):
            raise NotApplicable(f"{self.name} needs the {PERFORMANCE!r} column in the frames of "
                                f"user {split.user!r}")
        iv = report_intervals(split)
        test = (iv.table["part"] == "test").to_numpy()
        R = self._regressors(iv)[test]
        a, rest, c = theta[0], theta[1:-1], theta[-1]
        state = start_of(split, self.fallback_start_)
        point = np.empty(len(R))
        for k, r in enumerate(R):
            state = float(np.clip(a * state + r @ rest + c, 0.0, 1.0))
            point[k] = state
        return Forecast(point=point)


__all__ = ["ARMAV", "VARIANTS"]
