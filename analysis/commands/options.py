"""Value types for the options of ``trustseek`` subcommands.

Each is an argparse ``type=``: it turns the text of one option into a value or raises
``argparse.ArgumentTypeError``, which argparse reports as ``argument --name: <message>`` with exit
code 2, so every message names the option at fault without the command having to.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable
from pathlib import Path


def integer(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """A whole number in ``[low, high]`` (either end may be open)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if (low is not None and value < low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {_range(low, high)}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def number(low: float | None = None, high: float | None = None, *, low_open: bool = False,
           why: str = "") -> Callable[[str], float]:
    """A finite number in ``[low, high]`` (``(low, high]`` with ``low_open``); ``why`` is added
    to the message when the value is out of range."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        below = low is not None and (value <= low if low_open else value < low)
        above = high is not None and value > high
        if not math.isfinite(value) or below or above:
            reason = f" ({why})" if why else ""
            raise argparse.ArgumentTypeError(
                f"must be a finite number {_range(low, high, low_open)}{reason}, got {text!r}")
        return value

    parse.__name__ = "number"
    return parse


def _range(low: float | None, high: float | None, low_open: bool = False) -> str:
    if low is not None and high is not None:
        return f"{'>' if low_open else '>='} {low:g} and <= {high:g}"
    if low is not None:
        return f"{'>' if low_open else '>='} {low:g}"
    return f"<= {high:g}" if high is not None else "any"


def output_folder(text: str) -> Path:
    """A folder to write to: missing (it is created) or an existing folder, never a file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is an existing file; give a folder (it is "
                                         "created if missing)")
    # the nearest folder that exists (the path itself, or the one it would be created in)
    existing = next(p for p in (path.absolute(), *path.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"{str(existing)!r} is a file, so {text!r} cannot be "
                                         "made a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write in {str(existing)!r}")
    return path


def output_file(text: str) -> Path:
    """A file to write to: missing (its folder is created if missing) or an existing file, which
    is replaced; never a folder."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; give the path of a file")
    existing = next(p for p in (path.absolute().parent, *path.absolute().parent.parents)
                    if p.exists())
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"{str(existing)!r} is a file, so {text!r} cannot be "
                                         "written below it")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write in {str(existing)!r}")
    return path


def input_path(text: str) -> Path:
    """An existing, readable file or folder."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text!r} does not exist")
    if not os.access(path, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text!r} is not readable")
    return path


def session_range(text: str) -> slice:
    """``A:B``: sessions by position in log order, with Python slice semantics (``0:5`` the
    first five, ``5:`` all after them, ``-2:`` the last two; either end may be left out)."""
    m = re.fullmatch(r"\s*([+-]?\d+)?\s*:\s*([+-]?\d+)?\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected A:B, positions of sessions in log order "
                                         f"such as 0:5, :5 or 5:, got {text!r}")
    start, stop = (None if g is None else int(g) for g in m.groups())
    if start is not None and stop is not None and (start < 0) == (stop < 0) and stop <= start:
        raise argparse.ArgumentTypeError(f"{text!r} selects no session (B must be after A)")
    return slice(start, stop)


def input_file(text: str) -> Path:
    """An existing, readable file."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text!r} does not exist")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; give a file")
    if not os.access(path, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text!r} is not readable")
    return path


#: The tracker's smallest frame, pixels a side.
MIN_SIDE = 8


def resolution(text: str) -> tuple[int, int]:
    """``WxH`` camera pixels, each side at least :data:`MIN_SIDE`."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected WxH such as 160x120, got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if min(w, h) < MIN_SIDE:
        raise argparse.ArgumentTypeError(f"each side must be at least {MIN_SIDE} pixels (the "
                                         f"tracker's smallest frame), got {text!r}")
    return w, h
