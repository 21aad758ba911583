"""``trustseek validate FILE``: check a frame log; say what it holds, or all that is wrong.

The first command to run on a study log of one's own: it applies the schema of
:mod:`datasets.schema` (through :func:`datasets.io.inspect_frames`, which lists every problem, not
only the first) and, for a valid log, prints per user the sessions, frames, duration, the number
of W-second evidence windows (§5.2.1) and how many critiques and trust reports it holds.
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd

from ..cli import BAD_INPUT, command
from .options import input_file, number


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=input_file,
                   help="frame log (CSV, optionally compressed), or the hybrid trust JSON")
    p.add_argument("--window", type=number(0.0, low_open=True), default=3.0,
                   help="window length W in seconds used to count evidence windows")


def summarise(frames: pd.DataFrame, window_s: float) -> pd.DataFrame:
    """One row per user of a validated frame log, in order of first appearance.

    Columns: ``user``, ``sessions``, ``frames``, ``seconds`` (sum over sessions of last minus
    first frame time), ``windows`` (steps of :func:`optimo.windows` at ``window_s``),
    ``empty_windows`` (windows without frames: gaps in the log), ``critiques`` and ``feedback``
    (frames holding one).
    """
    import optimo

    rows = []
    for user in pd.unique(frames["user"]):
        mine = frames[frames["user"] == user]
        span = mine.groupby("session", sort=False)["time"].agg(lambda t: t.max() - t.min())
        ev = optimo.windows(mine, window_s)
        rows.append({"user": user, "sessions": len(span), "frames": len(mine),
                     "seconds": float(span.sum()), "windows": len(ev),
                     "empty_windows": int(np.isnan(ev.i).sum()),  # i is unobserved only there
                     "critiques": int(mine["critique"].notna().sum()),
                     "feedback": int(mine["feedback"].notna().sum())})
    return pd.DataFrame(rows)


@command("validate", "check a frame log (CSV, or the hybrid trust JSON) against the schema; print "
                     "what it holds per user, or every problem")(_args)
def run(args: argparse.Namespace) -> int:
    from datasets import SchemaError
    from datasets.formats import detect_format
    from datasets.io import ROW_TO_LINE, inspect_frames
    from optimo.evidence import FRAME_COLUMNS

    path = str(args.file)
    hybrid = detect_format(path) == "hybrid-trust"
    what = "hybrid trust file" if hybrid else "frame log"
    if hybrid:
        from datasets.hybrid_vr import read_hybrid_trust

        try:
            frames, problems = read_hybrid_trust(path).frames, []
        except SchemaError as exc:
            frames, problems = pd.DataFrame(), [exc]
    else:
        frames, problems = inspect_frames(path)
    if not problems and len(frames) == 0:
        problems = [SchemaError(f"{path}: the file holds a header but no frames")]
    if problems:
        print(f"{path}: not a valid {what}; {len(problems)} problem(s):")
        for problem in problems:
            print(f"  - {str(problem).removeprefix(f'{path}: ').removesuffix(ROW_TO_LINE)}")
        if not hybrid and any(problem.rows for problem in problems):
            print(f"  ({ROW_TO_LINE.strip(' ()')})")
        return BAD_INPUT
    table = summarise(frames, args.window)
    total = {c: table[c].sum() for c in table.columns if c != "user"}
    print(f"{path}: a valid {what}" + (" (one session per trial, one frame each)"
                                         if hybrid else ""))
    print(f"  {len(table)} user(s), {total['sessions']} session(s), {total['frames']} frames, "
          f"{total['seconds']:.1f} s in sessions, {total['windows']} windows at "
          f"W = {args.window:g} s, {total['critiques']} critiques, {total['feedback']} trust "
          "reports")
    extra = [c for c in frames.columns if c not in FRAME_COLUMNS]
    if extra:
        print(f"  extra columns (carried along, not used): {extra}")
    if total["empty_windows"]:
        print(f"  note: {total['empty_windows']} window(s) hold no frames (gaps in the log); "
              "they keep the previous window's performance and observe no intervention")
    print()
    print(table.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    return 0
