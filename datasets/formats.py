"""Reading a study log whatever its format: a frame-log CSV or the hybrid trust-dynamics JSON.

:func:`read_log` is what the ``trustseek`` commands that take DATA call. ``format="auto"`` tells
the two apart by shape: a folder, a ``.json`` file, or a file whose text starts with ``[`` or
``{`` (JSON) is the hybrid format of :mod:`datasets.hybrid_vr`; anything else is read as a
frame-log CSV by :func:`datasets.io.read_frames`. Either reader's errors (a
:class:`~datasets.schema.SchemaError` naming the column, rows and values) pass through.
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from .hybrid_vr import HybridTrustData, read_hybrid_trust
from .io import read_frames

#: Formats :func:`read_log` accepts.
FORMATS = ("auto", "frames", "hybrid-trust")


def detect_format(path: str | os.PathLike) -> str:
    """``"hybrid-trust"`` or ``"frames"``, from the shape of ``path`` (module docstring)."""
    path = Path(path)
    if path.is_dir():
        return "hybrid-trust"
    if path.suffix.lower() == ".json":
        return "hybrid-trust"
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096).lstrip(b"\xef\xbb\xbf \t\r\n")
    except OSError:
        return "frames"               # read_frames says what is wrong with the path
    # JSON text (a list, or an object the hybrid reader will say is the wrong shape)
    return "hybrid-trust" if head[:1] in (b"[", b"{") else "frames"


def read_log(path: str | os.PathLike, format: str = "auto") -> pd.DataFrame | HybridTrustData:
    """The frames of a frame-log CSV, or the :class:`~datasets.hybrid_vr.HybridTrustData` of a
    hybrid trust-dynamics file or folder."""
    if format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {format!r}")
    if format == "auto":
        format = detect_format(path)
    return read_hybrid_trust(path) if format == "hybrid-trust" else read_frames(path)


__all__ = ["FORMATS", "detect_format", "read_log"]
