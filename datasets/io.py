"""Reading and writing frame logs as CSV files.

File format: a header line with the column names, then one line per frame, comma separated.
Missing critiques and feedback (NaN) are empty fields. Floats are written with the shortest
representation that reads back to the same float64, and ``agent_ok``, ``intervening`` and
``external`` as the integers 0/1.

Label rule for ``user`` and ``session``: on reading, a label column in which *every* value is a
canonical decimal integer (optional minus sign, no leading zeros, no plus sign, no spaces, e.g.
``3`` or ``-12`` but not ``03``) becomes int64; any other label column stays text exactly as
written. Hence int labels and text labels both survive a write/read round trip unchanged, with
one documented exception: a text column whose every label happens to look like a canonical
integer (``"3"``, ``"12"``) comes back as ints (:func:`write_frames` logs a warning when it
writes one). Float, bool or other label types come back as text.
"""

from __future__ import annotations

import logging
import os
import re

import numpy as np
import pandas as pd

from .schema import (
    BINARY_COLUMNS,
    LABEL_COLUMNS,
    NUMERIC_COLUMNS,
    SchemaError,
    frame_problems,
    validate_frames,
)

log = logging.getLogger(__name__)

_CANONICAL_INT = re.compile(r"-?(0|[1-9][0-9]*)\Z")
_INT64_MAX = np.iinfo(np.int64).max
# pandas < 3 parses floats with a fast method that can miss the last bit unless told otherwise;
# pandas 3 parses exactly by default and deprecates the option.
_ROUND_TRIP = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}


def _looks_int(text: str) -> bool:
    return bool(_CANONICAL_INT.match(text)) and abs(int(text)) <= _INT64_MAX


def _labels_from_text(col: pd.Series) -> pd.Series:
    values = col.to_numpy(dtype=object)
    if len(values) and all(isinstance(v, str) and _looks_int(v) for v in values):
        return pd.Series(np.array([int(v) for v in values], dtype=np.int64), index=col.index,
                         name=col.name)
    return col


def _numbers_from_text(col: pd.Series) -> pd.Series:
    """A numeric column pandas could not parse whole: fields that read as numbers become floats,
    the others stay text, so the schema names exactly those fields (and their rows). Missing is
    an empty field only: the text ``nan`` stays text, as it does when pandas parses a column."""
    parsed = pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)
    text = col.to_numpy(dtype=object)
    unparsed = col.notna().to_numpy() & np.isnan(parsed)
    values = parsed.astype(object)
    values[unparsed] = text[unparsed]
    return pd.Series(values, index=col.index, name=col.name, dtype=object)


#: Added to a problem that names rows: data row r of a CSV file is line r + 2 (after the header).
ROW_TO_LINE = " (row r is line r + 2 of the file)"


def _in_file_terms(path: str, problem: SchemaError) -> SchemaError:
    """The problem with the path in front, and how data rows map to file lines where it names
    rows."""
    where = ROW_TO_LINE if problem.rows else ""
    return SchemaError(f"{path}: {problem}{where}", column=problem.column, rows=problem.rows)


def inspect_frames(path: str | os.PathLike) -> tuple[pd.DataFrame | None, list[SchemaError]]:
    """Read a frame log written as CSV and list every way it breaks the schema.

    Parameters
    ----------
    path : str or path-like
        CSV file (compression is inferred from the suffix, e.g. ``.csv.gz``).

    Returns
    -------
    frames : DataFrame or None
        The validated frame log (as :func:`read_frames` returns it), or None when there are
        problems.
    problems : list of SchemaError
        Empty when the file is valid; otherwise every problem
        :func:`datasets.schema.frame_problems` finds (or the one reason the file is not readable
        as CSV), each message starting with the path.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    IsADirectoryError
        If ``path`` is a folder.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"frame log {path!r} does not exist")
    if os.path.isdir(path):
        raise IsADirectoryError(f"frame log {path!r} is a folder; give the path of one CSV file")
    try:
        header = pd.read_csv(path, nrows=0).columns
        # Labels are read as text (no missing-value guessing) and converted by the label rule;
        # in every other column only an empty field means missing.
        frames = pd.read_csv(
            path,
            dtype={c: str for c in LABEL_COLUMNS if c in header},
            keep_default_na=False,
            na_values={c: [""] for c in header if c not in LABEL_COLUMNS},
            **_ROUND_TRIP,
        )
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
        return None, [SchemaError(f"{path}: not a readable CSV frame log: {exc}")]
    for name in LABEL_COLUMNS:
        if name in frames.columns:
            frames[name] = _labels_from_text(frames[name])
    for name in NUMERIC_COLUMNS:
        if name in frames.columns and not pd.api.types.is_numeric_dtype(frames[name].dtype):
            frames[name] = _numbers_from_text(frames[name])
    problems = frame_problems(frames)
    if problems:
        return None, [_in_file_terms(path, p) for p in problems]
    out = validate_frames(frames)
    log.debug("read %d frames from %s", len(out), path)
    return out, []


def read_frames(path: str | os.PathLike) -> pd.DataFrame:
    """Read and validate a frame log written as CSV (see the module docstring for the format).

    Parameters
    ----------
    path : str or path-like
        CSV file (compression is inferred from the suffix, e.g. ``.csv.gz``).

    Returns
    -------
    DataFrame
        The validated frame log (:func:`datasets.validate_frames`) with a RangeIndex; row label r
        is the r-th data line, i.e. line r + 2 of the file.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist (the message names it).
    IsADirectoryError
        If ``path`` is a folder.
    SchemaError
        If the file is not readable as CSV, or its content breaks the schema: the first problem
        :func:`inspect_frames` lists, starting with the path and naming the column, the rows
        and the values at fault (a field that is not a number is shown as written).
    """
    frames, problems = inspect_frames(path)
    if problems:
        raise problems[0]
    return frames


def write_frames(df: pd.DataFrame, path: str | os.PathLike) -> None:
    """Validate a frame log and write it as CSV (see the module docstring for the format).

    The index is not written. Nothing is written when validation fails.

    Raises
    ------
    SchemaError
        If ``df`` breaks the schema (see :func:`datasets.validate_frames`).
    OSError
        If the file cannot be written (the message names the path).
    """
    frames = validate_frames(df)
    path = os.fspath(path)
    for name in LABEL_COLUMNS:
        values = frames[name].to_numpy(dtype=object)
        if len(values) and all(isinstance(v, str) and _looks_int(v) for v in values):
            log.warning("%s: every %s label is text that looks like an integer; read_frames "
                        "will return them as ints", path, name)
    for name in BINARY_COLUMNS:
        frames[name] = frames[name].astype(np.int8)
    frames.to_csv(path, index=False, na_rep="")
    log.debug("wrote %d frames to %s", len(frames), path)
