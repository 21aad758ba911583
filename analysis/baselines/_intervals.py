"""Report intervals: the experience unit shared by the regression and Beta baselines.

ARMAV, ΔT and the Beta model learn from the experience *between* two consecutive trust reports
(thesis §5.4.1: one report per session; the hybrid VR data: one per trial). For one
:class:`~analysis.baselines.base.UserSplit` the training and test frames are joined in log order
(training first) and cut at every report row: interval k holds the frames after report k-1 up
to and including the row of report k. So

* the frames of a training session after its last report belong to the first test interval;
* the first interval starts at the beginning of the log; its previous report is the split's
  ``initial_f`` when there is one (the VR data's report before trial 1), and missing otherwise;
* frames after the last report of the log belong to no interval.

Test reports are never read: the ``f`` column of a test interval is NaN, so a model cannot use
what it is asked to forecast.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .base import NotApplicable, UserSplit

#: Columns every baseline reads from the frames.
NEEDED = ("session", "time", "agent_ok", "intervening", "feedback")


@dataclass(frozen=True, eq=False)
class Intervals:
    """One user's log cut at its reports.

    Attributes
    ----------
    frames : DataFrame
        The training rows then the test rows, index 0 .. N-1.
    n_train : int
        How many rows of ``frames`` are training rows.
    table : DataFrame
        One row per report interval, in log order (training reports, then test targets in the
        order of :attr:`UserSplit.targets`): ``part`` ("train" or "test"), ``row`` (position of
        the report's frame), ``first`` (position of the interval's first frame), ``n_frames``,
        ``f`` (the report; NaN for test intervals), ``f_prev`` (the previous report for a
        training interval -- ``initial_f`` or NaN for the first; NaN for test intervals),
        ``fail`` (1 - mean ``agent_ok`` over the interval's frames), ``interv`` (mean
        ``intervening``).
    member : (N,) int array
        The interval of each frame (index into ``table``), -1 after the last report.
    """

    frames: pd.DataFrame
    n_train: int
    table: pd.DataFrame
    member: np.ndarray

    @property
    def train(self) -> pd.DataFrame:
        return self.table[self.table["part"] == "train"]

    @property
    def test(self) -> pd.DataFrame:
        return self.table[self.table["part"] == "test"]

    def mean(self, values: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
        """Per-interval mean of a per-frame array over the frames where ``where`` holds and the
        value is finite; NaN for an interval with no such frame."""
        values = np.asarray(values, dtype=float)
        keep = (self.member >= 0) & np.isfinite(values)
        if where is not None:
            keep &= where
        k = len(self.table)
        total = np.bincount(self.member[keep], weights=values[keep], minlength=k)
        count = np.bincount(self.member[keep], minlength=k).astype(float)
        out = np.full(k, np.nan)
        np.divide(total, count, out=out, where=count > 0)
        return out


def check_splits(splits: Sequence[UserSplit]) -> list[UserSplit]:
    """The splits as a list; ValueError when empty, not UserSplits, or a user appears twice."""
    splits = list(splits)
    if not splits:
        raise ValueError("fit needs at least one UserSplit")
    seen = set()
    for s in splits:
        if not isinstance(s, UserSplit):
            raise ValueError(f"splits must be UserSplit objects, got {type(s).__name__}")
        if s.user in seen:
            raise ValueError(f"user {s.user!r} appears in more than one split")
        seen.add(s.user)
    return splits


def _require(frame: pd.DataFrame, user: object, part: str) -> None:
    missing = [c for c in NEEDED if c not in frame.columns]
    if missing:
        raise ValueError(f"user {user!r}: the {part} frames lack column(s) {missing}")


def report_intervals(split: UserSplit) -> Intervals:
    """Cut ``split``'s log at its reports (see the module docstring)."""
    _require(split.train, split.user, "train")
    _require(split.test, split.user, "test")
    frames = pd.concat([split.train, split.test], ignore_index=True)
    n_train = len(split.train)
    fb = frames["feedback"].to_numpy(dtype=float)
    rows = np.flatnonzero(np.isfinite(fb))
    first = np.concatenate([[0], rows[:-1] + 1]).astype(int) if rows.size else rows
    part = np.where(rows < n_train, "train", "test")
    f = np.where(rows < n_train, fb[rows], np.nan)
    f_prev = np.full(rows.size, np.nan)
    if rows.size:
        f_prev[0] = np.nan if split.initial_f is None else float(split.initial_f)
        f_prev[1:] = f[:-1]
        f_prev[part == "test"] = np.nan
    member = np.full(len(frames), -1, dtype=int)
    for k, (a, b) in enumerate(zip(first, rows)):
        member[a:b + 1] = k
    table = pd.DataFrame({"part": part, "row": rows, "first": first,
                          "n_frames": rows - first + 1, "f": f, "f_prev": f_prev})
    out = Intervals(frames=frames, n_train=n_train, table=table, member=member)
    ok = frames["agent_ok"].to_numpy(dtype=float)
    table["fail"] = 1.0 - out.mean(ok)
    table["interv"] = out.mean(frames["intervening"].to_numpy(dtype=float))
    return out


def has_column(split: UserSplit, column: str) -> bool:
    """Whether ``column`` is in both parts of ``split`` with a finite value in training."""
    if column not in split.train.columns or column not in split.test.columns:
        return False
    return bool(np.isfinite(pd.to_numeric(split.train[column], errors="coerce")
                            .to_numpy(dtype=float)).any())


def require_column(splits: Sequence[UserSplit], column: str, model: str) -> None:
    """NotApplicable unless every split has ``column`` (see :func:`has_column`)."""
    lacking = [s.user for s in splits if not has_column(s, column)]
    if lacking:
        shown = ", ".join(str(u) for u in lacking[:5])
        more = f" and {len(lacking) - 5} more" if len(lacking) > 5 else ""
        raise NotApplicable(f"{model} needs the {column!r} column, which the frames of "
                            f"{len(lacking)} user(s) lack (or hold no value in training): "
                            f"{shown}{more}")


def column_means(iv: Intervals, column: str) -> np.ndarray:
    """Per-interval means of an optional column; an interval without a finite value gets the
    mean over the training intervals that have one (0.5 when none has)."""
    values = pd.to_numeric(iv.frames[column], errors="coerce").to_numpy(dtype=float)
    means = iv.mean(values)
    seen = means[(iv.table["part"] == "train").to_numpy() & np.isfinite(means)]
    return np.where(np.isfinite(means), means, seen.mean() if seen.size else 0.5)


def training_reports(split: UserSplit) -> np.ndarray:
    """The training reports in log order, preceded by ``initial_f`` when the split has one."""
    seen = split.train["feedback"].to_numpy(dtype=float) if "feedback" in split.train else []
    seen = np.asarray(seen, dtype=float)
    seen = seen[np.isfinite(seen)]
    if split.initial_f is not None:
        seen = np.concatenate([[float(split.initial_f)], seen])
    return seen


def pooled_start(splits: Sequence[UserSplit]) -> float:
    """Mean of every training report of ``splits`` (0.5 when there is none): the start of a
    user whose split has no report before the test sessions."""
    reports = np.concatenate([training_reports(s) for s in splits])
    return float(reports.mean()) if reports.size else 0.5


def start_of(split: UserSplit, fallback: float) -> float:
    """``split.start()``, or ``fallback`` when the split has no report before its tests."""
    start = split.start()
    return float(fallback) if start is None else float(start)
