"""Critical-difference diagrams after Demšar (2006) (thesis Figures 3-5, 3-9, 6-8).

The diagram puts the treatments on an axis of mean ranks 1..k. Each treatment is linked by an
elbow line to its name, the better half on the side of rank 1 and the rest on the other side, so
lines never cross. Under the axis, one thick bar per Nemenyi clique joins treatments whose mean
ranks differ by no more than the critical difference; above the axis come the caption "mean rank
(lower is better)" and a scale bar that shows the CD itself. For a Bonferroni-Dunn comparison a
single thick bar marks the interval of ranks within one CD of the control.

All sizes are worked out in typographic points from the label widths, so long treatment names
widen the figure (or, when drawing into a caller's axes, shrink the rank scale) instead of
overlapping anything. matplotlib is imported only when a diagram is drawn.
"""

from __future__ import annotations

import logging
import os
import textwrap
from collections.abc import Hashable
from typing import TYPE_CHECKING

import numpy as np

from ._blocks import InputTypeError, lab
from .posthoc import ControlComparisonResult, NemenyiResult

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["cd_diagram"]

log = logging.getLogger(__name__)

#: the axis caption; every ranking in :mod:`analysis.stats` gives rank 1 to the best treatment
#: (``better="max"`` turns the scores around before ranking), so lower is always better
AXIS_LABEL = "mean rank (lower is better)"


def _text_width_pt(text: str, fontsize: float, bold: bool = False) -> float:
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import TextToPath

    prop = FontProperties(size=fontsize, weight="bold" if bold else "normal")
    ttp = TextToPath()
    widths = [ttp.get_text_width_height_descent(line or " ", prop, ismath=False)[0]
              for line in text.split("\n")]
    return max(widths) if widths else 0.0  # already in points at the requested size


def _pack_rows(spans: list[tuple[float, float]], gap: float) -> list[int]:
    """Assign each [lo, hi] span to the first row where it does not touch a previous span."""
    rows_end: list[float] = []
    out = []
    for lo, hi in spans:
        for r, end in enumerate(rows_end):
            if lo > end + gap:
                rows_end[r] = hi
                out.append(r)
                break
        else:
            rows_end.append(hi)
            out.append(len(rows_end) - 1)
    return out


def cd_diagram(result: NemenyiResult | ControlComparisonResult,
               path: str | os.PathLike | None = None, ax: Axes | None = None, *,
               best: str = "left", title: str | None = None,
               fontsize: float = 10.0, show_ranks: bool = True, wrap: int | None = 32,
               dpi: float = 150.0) -> Figure:
    """Draw a critical-difference diagram.

    Parameters
    ----------
    result : NemenyiResult or ControlComparisonResult
        From :func:`analysis.stats.nemenyi` (cliques drawn as thick bars) or from
        :func:`analysis.stats.bonferroni_dunn` (the control's +-CD interval drawn, clipped to the
        axis). Holm results have no single critical difference and are refused.
    path : str or os.PathLike, optional
        Save the figure here; the suffix picks the format (``.png``, ``.svg``, ``.pdf``, ...).
    ax : matplotlib.axes.Axes, optional
        Draw into this axes (its axis frame is switched off) instead of a new figure.
    best : {"left", "right"}, default "left"
        Side of the axis on which rank 1 (the best) sits.
    title : str, optional
        Title above the diagram.
    fontsize : float, default 10
        Font size of the names, in points; every other size scales with it.
    show_ranks : bool, default True
        Append the mean rank to each name.
    wrap : int or None, default 32
        Wrap names longer than this many characters onto several lines (None: never).
    dpi : float, default 150
        Resolution of a new figure (and of a saved raster file).

    Returns
    -------
    matplotlib.figure.Figure
        The new figure, or the figure that owns ``ax``.

    Raises
    ------
    ValueError
        For a Holm result, an unknown ``best`` side or an unsupported file suffix.
    """
    if isinstance(result, NemenyiResult):
        cd = float(result.cd)
        control: Hashable | None = None
        label = f"CD = {cd:.2f}"
    elif isinstance(result, ControlComparisonResult):
        if result.cd is None:
            raise ValueError(f"a {lab(result.method)} comparison has no single critical difference "
                             f"to draw; use nemenyi() or bonferroni_dunn()")
        cd = float(result.cd)
        control = result.control
        label = f"CD = {cd:.2f} (Bonferroni-Dunn)"
    else:
        raise InputTypeError(f"result must be a NemenyiResult or a Bonferroni-Dunn "
                         f"ControlComparisonResult, got {type(result).__name__}")
    if best not in ("left", "right"):
        raise ValueError(f"best must be 'left' or 'right', got {lab(best)}")
    if fontsize <= 0:
        raise ValueError(f"fontsize must be positive, got {lab(fontsize)}")
    if wrap is not None and wrap < 4:
        raise ValueError(f"wrap must be at least 4 characters or None, got {lab(wrap)}")
    suffix = None
    if path is not None:
        suffix = os.path.splitext(os.fspath(path))[1].lower().lstrip(".")
        if not suffix:
            raise ValueError(f"path {lab(os.fspath(path))} needs a file suffix such as .png or "
                             f".svg")

    from matplotlib.figure import Figure

    ranks = result.mean_ranks
    k = int(ranks.size)
    names = [str(t) for t in ranks.index]
    r = ranks.to_numpy(dtype=np.float64)

    def X(rank: float) -> float:  # position along the axis, in rank units from its left end
        return rank - 1.0 if best == "left" else k - rank

    xs = np.array([X(v) for v in r])
    texts = []
    for name, v in zip(names, r):
        shown = "\n".join(textwrap.wrap(name, wrap, break_on_hyphens=False)) \
            if wrap is not None and len(name) > wrap else name
        texts.append(f"{shown} ({v:.2f})" if show_ranks else shown)
    order = np.argsort(xs, kind="stable")
    n_left = (k + 1) // 2
    left = list(order[:n_left])                 # nearest the left end first
    right = list(order[n_left:][::-1])          # nearest the right end first
    bold = [control is not None and ranks.index[i] == control for i in range(k)]
    widths = [_text_width_pt(texts[i], fontsize, bold[i]) for i in range(k)]
    n_lines = [texts[i].count("\n") + 1 for i in range(k)]

    # ---- vertical layout, in points, y growing downwards from the axis line
    fs = float(fontsize)
    lh = 1.45 * fs                       # one text line
    tick = 0.45 * fs
    tick_label_y = -(tick + 0.25 * fs)  # bottom of the tick labels
    axis_label_y = tick_label_y - fs - 0.2 * fs
    cd_y = axis_label_y - fs - 0.75 * fs
    cd_label_y = cd_y - 0.35 * fs
    top = cd_label_y - fs - 0.5 * fs
    if title:
        title_y = top - 0.4 * fs
        top = title_y - 1.3 * fs
    # thick bars: one per clique (or the control interval), packed into rows
    if control is None:
        groups = [g for g in result.cliques if len(g) > 1]  # type: ignore[union-attr]
        spans = []
        for g in groups:
            pos = [X(float(ranks[t])) for t in g]
            spans.append((min(pos), max(pos)))
    else:
        rc = float(ranks[control])
        lo, hi = sorted((X(max(1.0, rc - cd)), X(min(float(k), rc + cd))))
        spans = [(lo, hi)]
    spans.sort()
    bar_w = 0.38 * fs
    bar_gap = 0.8 * fs
    first_bar = 0.9 * fs
    bar_rows = _pack_rows(spans, gap=0.0) if spans else []
    n_bar_rows = (max(bar_rows) + 1) if bar_rows else 0
    bars_bottom = first_bar + max(0, n_bar_rows - 1) * bar_gap + (bar_w if n_bar_rows else 0)
    label_y: dict[int, float] = {}
    block_end = 0.0
    for side in (left, right):
        cursor = bars_bottom + 0.4 * lh
        for i in side:
            h = lh + (n_lines[i] - 1) * 1.15 * fs
            label_y[i] = cursor + h / 2.0
            cursor += h
        block_end = max(block_end, cursor)
    bottom = block_end + 0.4 * fs

    # ---- horizontal layout: rank units along the axis, points for the margins
    pad = 0.6 * fs                       # gap between the elbow end and the text
    reach = 1.2 * fs                     # horizontal run of the elbow beyond the axis end
    left_w = max((widths[i] for i in left), default=0.0) + pad + reach + 1.0 * fs
    right_w = max((widths[i] for i in right), default=0.0) + pad + reach + 1.0 * fs
    label_w = _text_width_pt(label, 0.9 * fs)
    span_ranks = max(float(k - 1), cd, 1.0)

    if ax is None:
        pt_per_rank = max(54.0, min(90.0, 430.0 / span_ranks))
        # the CD label must fit over its bar or spill into the right part of the figure
        width_pt = left_w + span_ranks * pt_per_rank + right_w
        width_pt = max(width_pt, left_w + label_w + 2 * fs)
        height_pt = bottom - top
        fig = Figure(figsize=(width_pt / 72.0, height_pt / 72.0), dpi=dpi)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    else:
        fig = ax.figure
        bbox = ax.get_window_extent().transformed(fig.dpi_scale_trans.inverted())
        width_pt = bbox.width * 72.0
        avail = width_pt - left_w - right_w
        if avail < 2 * fs * max(1, k - 1) ** 0.5:
            log.warning("cd_diagram: the axes are %.0f pt wide, too narrow for these labels; "
                        "the rank scale is squeezed to %.0f pt", width_pt, max(avail, 0.0))
        pt_per_rank = max(avail, 1.0) / span_ranks
        if bbox.height * 72.0 < 0.8 * (bottom - top):
            log.warning("cd_diagram: the axes are %.0f pt tall but the diagram needs %.0f pt; "
                        "text may overlap", bbox.height * 72.0, bottom - top)
    u = 1.0 / pt_per_rank                # rank units per point
    x_lo = -left_w * u
    x_hi = (width_pt - left_w) * u
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(bottom, top)             # inverted: y grows downwards
    ax.set_axis_off()

    line_kw = {"color": "black", "linewidth": 0.9, "solid_capstyle": "butt"}
    axis_end = float(k - 1)
    ax.plot([0.0, axis_end], [0.0, 0.0], **line_kw)
    for t in range(1, k + 1):
        xt = X(float(t))
        ax.plot([xt, xt], [0.0, -tick], **line_kw)
        ax.text(xt, tick_label_y, str(t), ha="center", va="bottom", fontsize=0.9 * fs)
    for t in range(1, k):
        xt = X(t + 0.5)
        ax.plot([xt, xt], [0.0, -tick * 0.55], **line_kw)
    # the ranks are always oriented so that 1 is the best treatment
    ax.text(axis_end / 2.0, axis_label_y, AXIS_LABEL, ha="center", va="bottom",
            fontsize=0.9 * fs, style="italic")
    # CD scale bar at the left end of the axis
    ax.plot([0.0, cd], [cd_y, cd_y], color="black", linewidth=1.2, solid_capstyle="butt")
    for xe in (0.0, cd):
        ax.plot([xe, xe], [cd_y - 0.25 * fs, cd_y + 0.25 * fs], color="black", linewidth=1.0)
    ax.text(max(cd / 2.0, x_lo + (label_w / 2.0 + 0.3 * fs) * u), cd_label_y, label,
            ha="center", va="bottom", fontsize=0.9 * fs)
    if title:
        ax.text((x_lo + x_hi) / 2.0, title_y, title, ha="center", va="bottom", fontsize=1.1 * fs,
                fontweight="bold")
    # thick bars
    ext = 0.35 * fs * u
    for (lo, hi), row in zip(spans, bar_rows):
        y = first_bar + row * bar_gap + bar_w / 2.0
        ax.plot([lo - ext, hi + ext], [y, y], color="black", linewidth=bar_w,
                solid_capstyle="butt")
    # elbows and names
    for side, sign in ((left, -1.0), (right, 1.0)):
        x_end = (0.0 - reach * u) if sign < 0 else (axis_end + reach * u)
        for i in side:
            y = label_y[i]
            ax.plot([xs[i], xs[i], x_end], [0.0, y, y], color="black", linewidth=0.8,
                    solid_joinstyle="miter")
            ax.text(x_end + sign * pad * u, y, texts[i], ha="right" if sign < 0 else "left",
                    va="center", fontsize=fs, fontweight="bold" if bold[i] else "normal",
                    linespacing=1.15)
    if path is not None:
        supported = fig.canvas.get_supported_filetypes()
        if suffix not in supported:
            raise ValueError(f"cannot save a diagram as .{suffix}; supported: "
                             f"{sorted(supported)}")
        fig.savefig(path, dpi=dpi, facecolor="white")
    return fig
