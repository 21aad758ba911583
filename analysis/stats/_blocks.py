"""Input checking shared by the rank-based tests.

Every rank-based test in this package works on a *block design*: ``N`` blocks (subjects, data
sets, or subject-metric pairs) each of which ranks the same ``k`` treatments. This module turns the
accepted input forms into an ``(N, k)`` float64 array of within-block ranks, 1 = best, with average
ranks for ties, and rejects anything incomplete with a message that points at the culprit.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pandas as pd
from scipy.stats import rankdata

Better = Literal["min", "max"]


def lab(value: Any) -> str:
    """``repr`` of a label for error messages, with numpy scalars shown as plain Python values."""
    if isinstance(value, np.generic):
        value = value.item()
    return repr(value)


class InputTypeError(TypeError, ValueError):
    """An argument of the wrong type; a ValueError too, like every other input error here."""


def numeric_column(df: pd.DataFrame, col: Hashable, role: str = "column",
                   where=None) -> np.ndarray:
    """Column ``col`` of ``df`` as float64, refusing non-numeric dtypes and NaN/infinite values.

    ``role`` names the column in messages ("metric column", ...); ``where(row)`` may add text
    locating the first bad row (e.g. its subject and treatment).
    """
    if not pd.api.types.is_numeric_dtype(df[col]) or pd.api.types.is_bool_dtype(df[col]):
        raise ValueError(f"{role} {lab(col)} must be numeric, has dtype {df[col].dtype}")
    values = df[col].to_numpy(dtype=np.float64)
    bad = ~np.isfinite(values)
    if bad.any():
        row = df.index[np.flatnonzero(bad)[0]]
        extra = f" ({where(row)})" if where is not None else ""
        raise ValueError(f"{role} {lab(col)} has {int(bad.sum())} NaN/infinite value(s), "
                         f"first at row {lab(row)}{extra}")
    return values


def once_per_subject(df: pd.DataFrame, subject: Hashable, factor: Hashable, noun: str,
                     advice: str) -> None:
    """Raise unless every (subject, factor level) pair has at most one row; the message names
    the first repeated pair, calls the level a ``noun`` and ends with ``advice``."""
    dup = df.duplicated([subject, factor], keep=False)
    if dup.any():
        row = df.index[np.flatnonzero(dup.to_numpy())[0]]
        raise ValueError(f"subject {lab(df.at[row, subject])} has {noun} "
                         f"{lab(df.at[row, factor])} more than once (row {lab(row)}); {advice}")


@dataclass(frozen=True)
class Blocks:
    """A validated block design.

    Attributes
    ----------
    ranks : numpy.ndarray, shape (N, k)
        Within-block ranks, 1 = best, ties averaged.
    treatments : tuple
        The ``k`` treatment labels, in column order.
    blocks : tuple
        The ``N`` block labels, in row order.
    """

    ranks: np.ndarray
    treatments: tuple[Hashable, ...]
    blocks: tuple[Hashable, ...]

    @property
    def n_blocks(self) -> int:
        return int(self.ranks.shape[0])

    @property
    def n_treatments(self) -> int:
        return int(self.ranks.shape[1])

    @property
    def mean_ranks(self) -> pd.Series:
        return pd.Series(self.ranks.mean(axis=0), index=pd.Index(self.treatments, name="treatment"),
                         name="mean_rank")


def check_better(better: Any, name: str = "better") -> Better:
    """Return ``better`` if it is ``"min"`` or ``"max"``, else raise ValueError."""
    if better not in ("min", "max"):
        raise ValueError(f"{name} must be 'min' (smaller is better) or 'max' (larger is better), "
                         f"got {lab(better)}")
    return better


def check_alpha(alpha: Any) -> float:
    """Return ``alpha`` as a float in (0, 1), else raise ValueError."""
    try:
        value = float(alpha)
    except (TypeError, ValueError):
        raise ValueError(f"alpha must be a number in (0, 1), got {lab(alpha)}") from None
    if not 0.0 < value < 1.0:
        raise ValueError(f"alpha must lie strictly between 0 and 1, got {lab(alpha)}")
    return value


def rank_rows(values: np.ndarray, better: Better) -> np.ndarray:
    """Rank each row of ``values`` (1 = best), averaging the ranks of tied entries."""
    oriented = values if better == "min" else -values
    return rankdata(oriented, axis=1, method="average").astype(np.float64)


def as_blocks(data: Any, better: Better | None = None,
              treatments: Sequence[Hashable] | None = None) -> Blocks:
    """Validate a block design and rank it.

    Parameters
    ----------
    data : RankTable, pandas.DataFrame or 2-D array-like
        A :class:`~analysis.stats.ranks.RankTable` (its per-block ranks are used as they are), or
        a wide table with one row per block and one column per treatment holding scores or ranks.
    better : {"min", "max"}, optional
        Which direction is better for the values in a table or array; default ``"min"`` (so ranks
        pass through unchanged). Must be omitted or ``"min"`` for a RankTable.
    treatments : sequence, optional
        Treatment labels for a plain array (default ``0 .. k-1``).

    Raises
    ------
    ValueError
        If the design has fewer than two treatments or blocks, contains NaN or infinite values,
        or if the labels are inconsistent.
    """
    from .ranks import RankTable  # local import: ranks imports this module

    if isinstance(data, RankTable):
        if better not in (None, "min"):
            raise ValueError("better must be left unset for a RankTable: its ranks already put the "
                             "best treatment at rank 1")
        frame = data.ranks
        values = frame.to_numpy(dtype=np.float64)
        labels = tuple(frame.columns)
        block_labels = tuple(frame.index)
        ranked = values
        if treatments is not None:
            raise ValueError("treatments must not be given for a RankTable (it has its own labels)")
    else:
        orient = check_better("min" if better is None else better)
        if isinstance(data, pd.DataFrame):
            if treatments is not None:
                raise ValueError("treatments must not be given for a DataFrame (its columns name "
                                 "the treatments)")
            frame = data
            labels = tuple(frame.columns)
            block_labels = tuple(frame.index)
            try:
                values = frame.to_numpy(dtype=np.float64)
            except (TypeError, ValueError):
                bad = [c for c in frame.columns if not pd.api.types.is_numeric_dtype(frame[c])]
                raise ValueError(f"data columns must be numeric; non-numeric: {bad}") from None
        else:
            try:
                values = np.asarray(data, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError("data must be a RankTable, a DataFrame or a 2-D numeric array") \
                    from None
            if values.ndim != 2:
                raise ValueError(f"data must be 2-D (blocks x treatments), got shape "
                                 f"{values.shape}")
            labels = tuple(range(values.shape[1])) if treatments is None else tuple(treatments)
            if len(labels) != values.shape[1]:
                raise ValueError(f"treatments has {len(labels)} labels but data has "
                                 f"{values.shape[1]} columns")
            block_labels = tuple(range(values.shape[0]))
        if values.ndim != 2:
            raise ValueError(f"data must be 2-D (blocks x treatments), got shape {values.shape}")
        bad = ~np.isfinite(values)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            what = "NaN" if np.isnan(values[i, j]) else "an infinite value"
            raise ValueError(f"data has {what} at block {lab(block_labels[i])}, treatment "
                             f"{lab(labels[j])} ({int(bad.sum())} non-finite cells in all); every "
                             f"block must score every treatment")
        ranked = rank_rows(values, orient) if values.size else values
    n, k = ranked.shape
    if k < 2:
        raise ValueError(f"need at least two treatments to compare, got {k}"
                         + (f" ({lab(labels[0])})" if k == 1 else ""))
    if n < 2:
        raise ValueError(f"need at least two blocks (subjects or data sets), got {n}")
    if len(set(labels)) != k:
        dup = sorted({str(t) for t in labels if labels.count(t) > 1})
        raise ValueError(f"treatment labels must be unique; repeated: {dup}")
    return Blocks(ranks=np.ascontiguousarray(ranked, dtype=np.float64), treatments=labels,
                  blocks=block_labels)
