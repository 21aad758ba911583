"""The frame-level interaction log and its validation.

A frame log has one row per processed camera frame (the unit in which the trust-dynamics study of
thesis §4.3 recorded its interactions) and these columns:

========== ============================================================================
user       label of the supervisor (any non-missing, non-empty value; int or str is usual)
session    label of the interaction session (same rule)
time       seconds; finite, non-negative, never decreasing inside one (user, session)
agent_ok   1 if the agent produced a command on the frame, else 0
intervening 1 if the supervisor was steering on the frame, else 0
external   1 if an external cause of intervention (e.g. a task switch) fell on the frame, else 0
critique   NaN, or the trust-change button pressed on the frame: -1, 0 or +1
feedback   NaN, or a trust report in [0, 1]
========== ============================================================================

:func:`optimo.evidence.windows` turns such a log into the per-window evidence of §5.2.1.
:func:`validate_frames` checks the rules above and returns a copy whose numeric columns are
float64; any column beyond these is carried along untouched. :func:`frame_problems` lists every
violation instead of raising the first.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from numbers import Real

import numpy as np
import pandas as pd

from optimo.evidence import FRAME_COLUMNS

#: Label columns: identify a (user, session); kept with their own values and dtype.
LABEL_COLUMNS = ("user", "session")
#: Columns converted to float64.
NUMERIC_COLUMNS = tuple(c for c in FRAME_COLUMNS if c not in LABEL_COLUMNS)
#: Columns restricted to the values 0 and 1.
BINARY_COLUMNS = ("agent_ok", "intervening", "external")

#: How many offending row labels an error message lists.
MAX_ROWS_SHOWN = 5


class SchemaError(ValueError):
    """A frame log breaks the schema.

    Attributes
    ----------
    column : str or None
        The column at fault (None when the problem is not tied to one column).
    rows : list
        Index labels of the first offending rows (at most :data:`MAX_ROWS_SHOWN`), possibly empty.
    """

    def __init__(self, message: str, column: str | None = None, rows: Sequence = ()) -> None:
        super().__init__(message)
        self.column = column
        self.rows = list(rows)


def _problem(df: pd.DataFrame, column: str, bad: np.ndarray, rule: str) -> SchemaError:
    """A SchemaError listing the first rows where ``bad`` holds and the values they hold."""
    pos = np.flatnonzero(bad)[:MAX_ROWS_SHOWN]
    rows = df.index[pos].tolist()
    values = [_plain(v) for v in df[column].iloc[pos].tolist()]
    more = int(np.count_nonzero(bad)) - len(pos)
    tail = f" (and {more} more)" if more > 0 else ""
    return SchemaError(f"column {column!r} {rule}; rows {rows} hold {values}{tail}",
                       column=column, rows=rows)


def _is_real(x: object) -> bool:
    return isinstance(x, (Real, np.bool_)) and not isinstance(x, (str, bytes))


def _as_float(df: pd.DataFrame, column: str) -> tuple[np.ndarray | None, SchemaError | None]:
    """The column as float64, or a problem naming what is not a real number or missing."""
    col = df[column]
    if pd.api.types.is_bool_dtype(col.dtype) or (
            pd.api.types.is_numeric_dtype(col.dtype)
            and not pd.api.types.is_complex_dtype(col.dtype)):
        try:
            return col.to_numpy(dtype=float, na_value=np.nan), None
        except (TypeError, ValueError):  # pragma: no cover - exotic extension dtypes
            pass
    # Generic path (object, string, categorical, ... columns): judge element by element so a
    # string such as "1" is reported as a wrong type rather than silently parsed.
    values = col.to_numpy(dtype=object)
    bad = np.array([not (v is None or v is pd.NA or _is_real(v)) for v in values], dtype=bool)
    if bad.any():
        return None, _problem(df, column, bad, "must be numeric")
    return np.array([np.nan if (v is None or v is pd.NA) else float(v) for v in values],
                    dtype=float), None


def _plain(value: object) -> object:
    """A numpy scalar as the Python scalar it holds (for readable messages)."""
    return value.item() if isinstance(value, np.generic) else value


def _label_problem(df: pd.DataFrame, column: str) -> SchemaError | None:
    col = df[column]
    values = col.to_numpy(dtype=object)
    missing = col.isna().to_numpy()
    empty = np.array([isinstance(v, str) and v.strip() == "" for v in values], dtype=bool)
    bad = missing | empty
    if not bad.any():
        return None
    return _problem(df, column, bad, "must hold a non-missing, non-empty label")


def frame_problems(df: pd.DataFrame) -> list[SchemaError]:
    """Every way a frame log breaks the schema, in column order (empty when it is valid).

    The rules are those of :func:`validate_frames`, which raises the first of these problems.
    A column that is missing stops the check (nothing else can be judged); a numeric column
    holding something that is not a number is reported once, without judging its values; the
    time order is judged only when the labels and times are themselves valid.

    Parameters
    ----------
    df : DataFrame
        Frame log (see :func:`validate_frames`).

    Returns
    -------
    list of SchemaError
        Each names its column and the first offending rows, like the error
        :func:`validate_frames` raises.
    """
    return _inspect(df)[0]


def _inspect(df: pd.DataFrame) -> tuple[list[SchemaError], dict[str, np.ndarray]]:
    """The problems of ``df`` and its numeric columns as float64 (those that converted)."""
    if not isinstance(df, pd.DataFrame):
        return [SchemaError(f"frame log must be a pandas DataFrame, got {type(df).__name__}")], {}
    problems: list[SchemaError] = []
    dup = df.columns[df.columns.duplicated()].unique().tolist()
    if dup:
        problems.append(SchemaError(f"frame log has duplicate column(s) {dup}",
                                    column=str(dup[0])))
    missing = [c for c in FRAME_COLUMNS if c not in df.columns]
    if missing:
        problems.append(SchemaError(f"frame log is missing column(s) {missing}; present: "
                                    f"{list(df.columns)}", column=missing[0]))
    if problems:
        return problems, {}
    labels = [p for p in (_label_problem(df, name) for name in LABEL_COLUMNS) if p is not None]
    problems += labels
    numeric: dict[str, np.ndarray] = {}
    for name in NUMERIC_COLUMNS:
        values, problem = _as_float(df, name)
        if problem is None:
            numeric[name] = values
        else:
            problems.append(problem)

    def check(name: str, bad_of: Callable[[np.ndarray], np.ndarray], rule: str) -> bool:
        """Append a problem where ``bad_of(values)`` holds; False when there was one."""
        if name not in numeric:
            return False
        with np.errstate(invalid="ignore"):
            bad = bad_of(numeric[name])
        if bad.any():
            problems.append(_problem(df, name, bad, rule))
            return False
        return True

    for name in BINARY_COLUMNS:
        check(name, lambda v: ~np.isin(v, (0.0, 1.0)), "must be 0 or 1")
    check("critique", lambda v: ~(np.isnan(v) | np.isin(v, (-1.0, 0.0, 1.0))),
          "must be empty (NaN) or one of -1, 0, +1")
    check("feedback", lambda v: ~(np.isnan(v) | ((v >= 0.0) & (v <= 1.0))),
          "must be empty (NaN) or in [0, 1]")
    time_ok = check("time", lambda v: ~np.isfinite(v), "must be finite seconds")
    # a session's clock starts at 0 or later: a negative time is a unit or offset mistake
    time_ok = time_ok and check("time", lambda v: v < 0.0, "must be non-negative seconds")
    if time_ok and not labels:
        problem = _time_order_problem(df, numeric["time"])
        if problem is not None:
            problems.append(problem)
    return problems, numeric


def validate_frames(df: pd.DataFrame) -> pd.DataFrame:
    """Check a frame log against the schema and return it with normalised dtypes.

    Parameters
    ----------
    df : DataFrame
        Frame log with (at least) the columns of :data:`optimo.evidence.FRAME_COLUMNS`; rows of
        one (user, session) must be in time order but sessions may be interleaved.

    Returns
    -------
    DataFrame
        A copy of ``df`` with the same index and column order in which ``time``, ``agent_ok``,
        ``intervening``, ``external``, ``critique`` and ``feedback`` are float64. ``user``,
        ``session`` and extra columns are unchanged. ``df`` itself is not modified.

    Raises
    ------
    SchemaError
        The first problem :func:`frame_problems` finds, naming the column, the index labels of
        the first offending rows and the values they hold: a column is missing or duplicated, a
        label is missing, a numeric column holds something that is not a real number,
        ``agent_ok``/``intervening``/``external`` hold anything but 0/1, ``critique`` anything
        but NaN/-1/0/+1, ``feedback`` anything but NaN or a value in [0, 1], ``time`` a
        non-finite or negative value, or ``time`` decreases inside a (user, session).
    """
    problems, numeric = _inspect(df)
    if problems:
        raise problems[0]
    out = df.copy()
    for name, values in numeric.items():
        out[name] = values
    return out


def _time_order_problem(df: pd.DataFrame, time: np.ndarray) -> SchemaError | None:
    if len(df) < 2:
        return None
    # Position of each row inside its (user, session), in row order; a row is bad when its time
    # is below the previous row of the same group.
    keys = pd.MultiIndex.from_arrays([df["user"].to_numpy(dtype=object),
                                      df["session"].to_numpy(dtype=object)])
    group = pd.factorize(keys)[0]
    order = np.argsort(group, kind="stable")
    g, t = group[order], time[order]
    back_sorted = np.zeros(len(df), dtype=bool)
    back_sorted[1:] = (g[1:] == g[:-1]) & (t[1:] < t[:-1])
    if not back_sorted.any():
        return None
    bad = np.zeros(len(df), dtype=bool)
    bad[order[back_sorted]] = True
    first = int(np.flatnonzero(bad)[0])
    user, session = (_plain(df[c].iloc[first]) for c in LABEL_COLUMNS)
    return _problem(df, "time", bad, f"goes backwards inside a (user, session), first in "
                                     f"(user={user!r}, session={session!r})")
