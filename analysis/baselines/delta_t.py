"""ΔT: stepwise regression of event-induced trust changes (thesis §4.2.5, eq 4.1; §5.4.1).

The thesis regressed each session's quantised trust change on experience metrics taken over the
whole session and over the W seconds after each event. Here one unit is a report interval
(:mod:`._intervals`: the frames after one report up to the next -- a session in the thesis's
protocol, a trial in the hybrid VR data), and its response is eq 4.1's

    ΔT(W, Q) = (round(Q f_k) - round(Q f_{k-1})) / Q

for two consecutive training reports (the first interval counts when the split has an
``initial_f``).

**Events.** The thesis's events were the scripted lapses of the agent into its low-reliability
mode and the task switch at a road intersection. In a frame log they are the *onset of an agent
failure* (a frame with ``agent_ok = 0`` whose predecessor in the same session has
``agent_ok = 1``, or the first frame of a session when it fails) and the *onset of an external
cause* (``external = 1`` after a frame with 0, or on a session's first frame). The post-event
window of an event at time t_e holds the frames of the same session with
t_e <= time < t_e + W. Interventions are the supervisor's reactions, not events.

**Predictors** (rates are fractions of frames):

=============== ===============================================================================
``fail_post``   agent failure rate over the interval's frames inside post-event windows
``int_post``    intervention rate (mean ``intervening``) over those frames
``fail_all``    failure rate over the whole interval
``int_all``     intervention rate over the whole interval
``acc_post``    (``gt`` only) mean ``accuracy`` over the post-event frames
``acc_all``     (``gt`` only) mean ``accuracy`` over the interval
=============== ===============================================================================

An interval without a frame in any post-event window (the thesis placed such windows at random
in its event-free Baseline sessions) takes its whole-interval value as the post-event one -- the
expected value of a randomly placed window, without the randomness. The thesis's post-session
questionnaire answers have no counterpart in a frame log and are left out. Missing ``accuracy``
values are ignored; an interval without any takes the user's training mean.

**Fit.** :func:`analysis.stats.classical.stepwise_ols` (backward from the full model, remove
p > 0.10, re-admit p < 0.05). It needs a full-rank design with a residual degree of freedom,
which a handful of intervals rarely gives, so the candidates are screened first: constant
columns are dropped, the rest are taken in decreasing order of their absolute correlation with
the response and kept while each adds to the design's rank and the full model keeps at least one
residual degree of freedom (at most n - 2 predictors for n intervals). With no predictor left the
model is the mean change (intercept only); with no training interval it is no change
(persistence). Variants: ``online`` (per user), ``gt`` (per user, with accuracy;
:class:`NotApplicable` without the ``accuracy`` column), ``aggr`` (pooled over users, online
predictors).

**Hyper-parameters.** W and Q are chosen by cross-validation over the training intervals. The
thesis tried 11 values of W in [0.5, 20] s and 13 of Q in [3, 501]; the default grid here is
smaller, W in (1, 2, 5, 10) s and Q in (11, 31, 101) (it holds the thesis's choice W = 2 s,
Q = 31), 12 pairs. Each pair is scored by the mean squared error of held-out *unquantised*
changes f_k - f_{k-1} (against its own quantised response a coarse Q would score itself
favourably). For ``aggr`` the folds are groups of users (user j in fold j mod K,
K = min(folds, users with a training interval)), as the thesis held out users; for the per-user
variants every user's intervals are split into K = min(folds, n) folds (interval i in fold
i mod K) and one (W, Q) pair is chosen for all users from the summed errors. When nothing can be
held out (no user with two intervals) the pair nearest to W = 2 s, Q = 31 is used. Pairs whose
predictors come out identical for every interval (all of them for one-frame VR trials) share one
score, so the W dimension costs nothing there.

**Forecasts.** Predicted changes of the test intervals are summed onto the last training report
(:meth:`UserSplit.start`; the mean training report of all users when the split has none), the
running state clipped to [0, 1] after each step. The thesis found per-user fits on five
sessions poor (RMSE 0.76 (1.68)); they are still finite here. Point forecasts only.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from analysis.stats.classical import stepwise_ols

from ._intervals import (
    Intervals,
    check_splits,
    column_means,
    pooled_start,
    report_intervals,
    require_column,
    start_of,
)
from .base import ACCURACY, Forecast, NotApplicable, UserSplit

log = logging.getLogger(__name__)

VARIANTS = ("online", "gt", "aggr")
ONLINE_PREDICTORS = ("fail_post", "int_post", "fail_all", "int_all")
GT_PREDICTORS = ONLINE_PREDICTORS + ("acc_post", "acc_all")
#: The thesis's choice (§4.2.5), the fallback when cross-validation has nothing to score.
THESIS_W, THESIS_Q = 2.0, 31


def post_event_mask(frames: pd.DataFrame, window_s: float) -> np.ndarray:
    """Frames within ``window_s`` seconds after an event of their session (module docstring).

    Sessions are the runs of equal ``session`` labels in row order.
    """
    n = len(frames)
    if n == 0:
        return np.zeros(0, dtype=bool)
    session = frames["session"].to_numpy(dtype=object)
    new = np.ones(n, dtype=bool)
    new[1:] = session[1:] != session[:-1]
    block = np.cumsum(new)
    fail = frames["agent_ok"].to_numpy(dtype=float) == 0
    ext = (frames["external"].to_numpy(dtype=float) == 1) if "external" in frames.columns \
        else np.zeros(n, dtype=bool)
    event = np.zeros(n, dtype=bool)
    for flag in (fail, ext):
        onset = flag.copy()
        onset[1:] &= ~flag[:-1] | new[1:]
        event |= onset
    time = frames["time"].to_numpy(dtype=float)
    last = pd.Series(np.where(event, time, np.nan)).groupby(block).ffill().to_numpy()
    with np.errstate(invalid="ignore"):
        return np.isfinite(last) & (time - last < window_s)


def interval_metrics(iv: Intervals, window_s: float, accuracy: bool) -> pd.DataFrame:
    """The predictors of every interval of ``iv`` for one window length."""
    frames = iv.frames
    inside = post_event_mask(frames, window_s)
    fail = 1.0 - frames["agent_ok"].to_numpy(dtype=float)
    interv = frames["intervening"].to_numpy(dtype=float)
    out = {"fail_all": iv.table["fail"].to_numpy(dtype=float),
           "int_all": iv.table["interv"].to_numpy(dtype=float)}
    out["fail_post"] = iv.mean(fail, inside)
    out["int_post"] = iv.mean(interv, inside)
    if accuracy:
        out["acc_all"] = column_means(iv, ACCURACY)
        acc = pd.to_numeric(frames[ACCURACY], errors="coerce").to_numpy(dtype=float)
        out["acc_post"] = iv.mean(acc, inside)
    for name in ("fail", "int", "acc"):
        if f"{name}_post" in out:
            post = out[f"{name}_post"]
            out[f"{name}_post"] = np.where(np.isfinite(post), post, out[f"{name}_all"])
    names = GT_PREDICTORS if accuracy else ONLINE_PREDICTORS
    return pd.DataFrame({k: out[k] for k in names})


def quantised_change(f: np.ndarray, f_prev: np.ndarray, levels: int) -> np.ndarray:
    """Eq 4.1's left-hand side: (round(Q f) - round(Q f_prev)) / Q."""
    return (np.round(levels * f) - np.round(levels * f_prev)) / levels


@dataclass(frozen=True)
class ChangeModel:
    """A fitted linear model of the trust change per interval.

    Attributes
    ----------
    intercept : float
    coef : dict
        Kept predictor -> weight (empty for the intercept-only and the no-change models).
    kind : str
        ``"stepwise"``, ``"mean"`` (no predictor survived screening) or ``"none"`` (no training
        interval: no change).
    """

    intercept: float
    coef: dict
    kind: str

    def predict(self, X: pd.DataFrame) -> np.ndarray:
        out = np.full(len(X), self.intercept)
        for name, w in self.coef.items():
            out = out + w * X[name].to_numpy(dtype=float)
        return out


def screen(X: pd.DataFrame, y: np.ndarray) -> list[str]:
    """Predictors a full stepwise model can hold (see the module docstring's Fit)."""
    n = len(y)
    A = X.to_numpy(dtype=float)
    cand = [j for j in range(A.shape[1]) if np.ptp(A[:, j]) > 1e-12] if n else []
    if n < 3 or not cand:
        return []
    if np.ptp(y) > 0:
        strength = {j: abs(np.corrcoef(A[:, j], y)[0, 1]) for j in cand}
        cand.sort(key=lambda j: -strength[j])
    kept: list[int] = []
    design = np.ones((n, 1))
    for j in cand:
        if len(kept) + 2 > n - 1:  # the full model would leave no residual degree of freedom
            break
        trial = np.column_stack([design, A[:, j]])
        if np.linalg.matrix_rank(trial) == trial.shape[1]:
            kept.append(j)
            design = trial
    return [c for j, c in enumerate(X.columns) if j in kept]


def fit_changes(X: pd.DataFrame, y: np.ndarray) -> ChangeModel:
    """Stepwise regression of the changes ``y`` on ``X``, with the screening and fallbacks of
    the module docstring."""
    y = np.asarray(y, dtype=float)
    if y.size == 0:
        return ChangeModel(0.0, {}, "none")
    terms = screen(X, y)
    if not terms:
        return ChangeModel(float(y.mean()), {}, "mean")
    df = X[terms].reset_index(drop=True).assign(__dT=y)
    res = stepwise_ols(df, "__dT", terms)
    params = res.model.params
    return ChangeModel(float(params["const"]), {t: float(params[t]) for t in res.terms},
                       "stepwise")


def _check_grid(windows: Sequence[float], levels: Sequence[int]) -> tuple[tuple, tuple]:
    windows = tuple(float(w) for w in windows)
    levels = tuple(levels)
    if not windows or any(not (math.isfinite(w) and w > 0) for w in windows):
        raise ValueError(f"windows must be a non-empty sequence of positive seconds, "
                         f"got {windows!r}")
    if not levels or any(int(q) != q or q < 1 for q in levels):
        raise ValueError(f"levels must be a non-empty sequence of positive integers, "
                         f"got {levels!r}")
    return windows, tuple(int(q) for q in levels)


@dataclass
class _User:
    """One user's intervals, predictors per window, and training changes."""

    iv: Intervals
    X: dict            # window -> predictors of every interval
    train: np.ndarray  # boolean mask of training intervals with a previous report
    f: np.ndarray
    f_prev: np.ndarray


class DeltaT:
    """ΔT trust-change model (see the module docstring).

    Parameters
    ----------
    variant : {"online", "gt", "aggr"}
    windows : sequence of float
        Candidate post-event window lengths W in seconds.
    levels : sequence of int
        Candidate quantisation levels Q.
    folds : int
        Number of cross-validation folds (at most; fewer when there are fewer units).

    Attributes (after :meth:`fit`)
    ------------------------------
    window_, level_ : float, int
        The chosen W and Q.
    cv_ : DataFrame
        ``window``, ``level``, ``rmse`` (held-out RMSE of unquantised changes; NaN when nothing
        was held out) and ``n`` (held-out intervals) of every pair of the grid.
    models_ : dict
        User -> :class:`ChangeModel` (the same object for every user with ``aggr``).
    """

    def __init__(self, variant: str = "online", windows: Sequence[float] = (1.0, 2.0, 5.0, 10.0),
                 levels: Sequence[int] = (11, 31, 101), folds: int = 5) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        self.windows, self.levels = _check_grid(windows, levels)
        if int(folds) != folds or folds < 2:
            raise ValueError(f"folds must be an integer >= 2, got {folds!r}")
        self.variant = variant
        self.folds = int(folds)
        self.name = f"DeltaT_{variant}"

    # data --------------------------------------------------------------------------------

    def _user(self, split: UserSplit) -> _User:
        iv = report_intervals(split)
        X = {w: interval_metrics(iv, w, self.variant == "gt") for w in self.windows}
        tab = iv.table
        train = ((tab["part"] == "train") & tab["f_prev"].notna()).to_numpy()
        return _User(iv=iv, X=X, train=train, f=tab["f"].to_numpy(dtype=float),
                     f_prev=tab["f_prev"].to_numpy(dtype=float))

    # cross-validation --------------------------------------------------------------------

    def _units(self, users: list[_User]) -> list[list[tuple[int, np.ndarray]]]:
        """Fitting groups: each a list of (user index, mask of that user's intervals)."""
        if self.variant == "aggr":
            return [[(j, u.train) for j, u in enumerate(users)]]
        return [[(j, u.train)] for j, u in enumerate(users)]

    def _folds(self, group: list[tuple[int, np.ndarray]]) -> list[list[list[tuple]]]:
        """Per fold, the held-out part of ``group`` (same shape as the group)."""
        with_data = [(j, m) for j, m in group if m.any()]
        if len(with_data) >= 2:  # folds over users
            k = min(self.folds, len(with_data))
            return [[p for i, p in enumerate(with_data) if i % k == fold] for fold in range(k)]
        if not with_data:
            return []
        j, m = with_data[0]
        idx = np.flatnonzero(m)
        if idx.size < 2:
            return []
        k = min(self.folds, idx.size)
        out = []
        for fold in range(k):
            held = np.zeros_like(m)
            held[idx[np.arange(idx.size) % k == fold]] = True
            out.append([(j, held)])
        return out

    def _design(self, users: list[_User], parts: list[tuple], w: float, q: int | None
                ) -> tuple[pd.DataFrame, np.ndarray]:
        """Stacked predictors and responses (quantised with ``q``; raw changes when None)."""
        columns = users[0].X[w].columns
        X = [users[j].X[w].to_numpy()[m] for j, m in parts]
        y = [users[j].f[m] - users[j].f_prev[m] if q is None else
             quantised_change(users[j].f[m], users[j].f_prev[m], q) for j, m in parts]
        if not X:
            return pd.DataFrame(columns=columns, dtype=float), np.zeros(0)
        return pd.DataFrame(np.vstack(X), columns=columns), np.concatenate(y)

    def _cv_error(self, users: list[_User], w: float, q: int) -> tuple[float, int]:
        sse, n = 0.0, 0
        for group in self._units(users):
            for held in self._folds(group):
                held_map = {j: m for j, m in held}
                rest = [(j, m & ~held_map[j]) if j in held_map else (j, m) for j, m in group]
                model = fit_changes(*self._design(users, rest, w, q))
                X, truth = self._design(users, held, w, None)
                sse += float(np.sum((model.predict(X) - truth) ** 2))
                n += len(truth)
        return sse, n

    def _select(self, users: list[_User]) -> tuple[float, int]:
        rows, scores = [], {}
        for w in self.windows:
            twin = next((v for v in self.windows if v < w and all(
                u.X[v].equals(u.X[w]) for u in users)), None)
            for q in self.levels:
                sse, n = scores[(twin, q)] if twin is not None else self._cv_error(users, w, q)
                scores[(w, q)] = (sse, n)
                rows.append({"window": w, "level": q,
                             "rmse": math.sqrt(sse / n) if n else math.nan, "n": n})
        self.cv_ = pd.DataFrame(rows)
        scored = self.cv_[self.cv_["n"] > 0]
        if scored.empty:
            w = min(self.windows, key=lambda v: abs(v - THESIS_W))
            q = min(self.levels, key=lambda v: abs(v - THESIS_Q))
            log.info("%s: nothing to cross-validate; using W=%s, Q=%s", self.name, w, q)
            return w, q
        best = scored.loc[scored["rmse"].idxmin()]
        return float(best["window"]), int(best["level"])

    # protocol ----------------------------------------------------------------------------

    def fit(self, splits: Sequence[UserSplit]) -> DeltaT:
        """Choose (W, Q) by cross-validation, then fit per user (online, gt) or pooled (aggr)."""
        splits = check_splits(splits)
        if self.variant == "gt":
            require_column(splits, ACCURACY, self.name)
        users = [self._user(s) for s in splits]
        self.window_, self.level_ = self._select(users)
        self.models_ = {}
        for group in self._units(users):
            model = fit_changes(*self._design(users, group, self.window_, self.level_))
            for j, _ in group:
                self.models_[splits[j].user] = model
        self.fallback_start_ = pooled_start(splits)
        return self

    def predict(self, split: UserSplit) -> Forecast:
        """Sum the predicted changes of the test intervals onto the last training report."""
        if not hasattr(self, "models_"):
            raise RuntimeError(f"{self.name}.predict called before fit")
        if split.user not in self.models_:
            raise ValueError(f"{self.name} was not fitted to user {split.user!r}")
        if self.variant == "gt" and ACCURACY not in split.test.columns:
            raise NotApplicable(f"{self.name} needs the {ACCURACY!r} column in the frames of "
                                f"user {split.user!r}")
        iv = report_intervals(split)
        X = interval_metrics(iv, self.window_, self.variant == "gt")
        test = (iv.table["part"] == "test").to_numpy()
        change = self.models_[split.user].predict(X[test])
        state = start_of(split, self.fallback_start_)
        point = np.empty(len(change))
        for k, d in enumerate(change):
            state = float(np.clip(state + d, 0.0, 1.0))
            point[k] = state
        return Forecast(point=point)


__all__ = ["ChangeModel", "DeltaT", "GT_PREDICTORS", "ONLINE_PREDICTORS", "VARIANTS",
           "fit_changes", "interval_metrics", "post_event_mask", "quantised_change", "screen"]
