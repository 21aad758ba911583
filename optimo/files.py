"""JSON files of models, populations and model averages: one way to write and read them.

Every file holds a ``format`` name and a ``version``; readers refuse other formats and versions,
and a malformed file raises ``ValueError`` naming the path and what is wrong.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def write_json(path: str | Path, data: dict) -> None:
    """Write ``data`` as indented JSON (numpy numbers and arrays become plain lists)."""
    Path(path).write_text(json.dumps(data, indent=2, default=_jsonable) + "\n")


def read_json(path: str | Path, what: str, build: Callable[[dict], Any]) -> Any:
    """``build(data)`` of the JSON in ``path``; ValueError names the path and the problem."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    try:
        return build(data)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"{path}: not a usable {what} file: {exc}") from None


def check_format(data, name: str, version: int | tuple[int, ...]) -> None:
    """ValueError unless ``data`` is a dict of format ``name`` and version ``version`` (one
    of them, for a tuple)."""
    if not isinstance(data, dict) or data.get("format") != name:
        raise ValueError(f"format must be {name!r}")
    versions = version if isinstance(version, tuple) else (version,)
    if data.get("version") not in versions:
        shown = " or ".join(str(v) for v in versions)
        raise ValueError(f"format version {data.get('version')!r} is not supported "
                         f"(this package reads version {shown})")


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"cannot store {type(x).__name__} in a JSON file")
