"""Figures of OPTIMo results: trust beliefs over time and parameter recovery.

:func:`plot_beliefs` draws one user's beliefs as a heat map (time along x, trust along y, darker =
more probable), the expected trust as a line, and the observed factors underneath: performance
p_k, interventions i_k, critiques c_k and feedback f_k. Training steps show smoothed beliefs and
test steps filtered ones, split by a vertical line, as in Fig. 5-4 a/b.

:func:`plot_parameter_recovery` compares fitted parameters Θ with the ones the data were sampled
from, one small scatter panel per parameter.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

#: parameters whose values spread over several decades, drawn on symmetric-log axes, with the
#: half-width of the linear band around zero (these can be exactly 0, so a plain log axis fails)
_SYMLOG = {"w_id": 1.0, "k_c": 1.0, "o_c": 1e-4, "b_c": 1e-4}


def plot_beliefs(evidence, result, path: str | Path | None = None, *, split: int | None = None,
                 true_trust: np.ndarray | None = None, predicted_f: np.ndarray | None = None,
                 title: str = "",
                 ax=None):
    """Plot trust beliefs over the steps of ``evidence``.

    Parameters
    ----------
    evidence : optimo.Evidence
        The K steps shown.
    result : BeliefResult or (K, B) array
        Beliefs per step (histogram probabilities), or a result with ``probs`` and ``mean``.
    path : str or Path, optional
        Where to save the figure (PNG, SVG or PDF by suffix).
    split : int, optional
        Index of the first test step; a vertical line marks it.
    true_trust : (K,) array, optional
        The true latent trust (synthetic data), drawn dashed.
    predicted_f : (K,) array, optional
        Predicted feedback (e.g. the MLE of ``model.predict(..., "f")``), NaN where none; drawn
        at the steps where feedback was reported.
    ax : matplotlib Axes pair, optional
        Two stacked axes to draw into (belief, factors); a new figure otherwise.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    if path is not None and ax is None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    probs = np.asarray(getattr(result, "probs", result), dtype=float)
    if probs.ndim != 2 or probs.shape[0] != len(evidence):
        raise ValueError(f"beliefs must be a (K, B) histogram with K = {len(evidence)}, "
                         f"got shape {probs.shape}")
    K, B = probs.shape
    centres = (np.arange(B) + 0.5) / B
    mean = probs @ centres
    if ax is None:
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 5.2), sharex=True,
                                          gridspec_kw={"height_ratios": [3, 1.3]})
    else:
        top, bottom = ax
        fig = top.figure
    steps = np.arange(K)
    # normalise each column by its maximum so sharp and diffuse beliefs are both visible
    shade = probs / np.maximum(probs.max(axis=1, keepdims=True), 1e-300)
    top.imshow(shade.T, origin="lower", aspect="auto", cmap="Greys", vmin=0, vmax=1,
               extent=(-0.5, K - 0.5, 0, 1), interpolation="nearest")
    top.plot(steps, mean, color="tab:blue", lw=1.6, label="expected trust")
    if true_trust is not None:
        top.plot(steps, np.asarray(true_trust)[-K:], color="tab:orange", lw=1.2, ls="--",
                 label="true trust")
    seen_f = ~np.isnan(evidence.f)
    top.scatter(steps[seen_f], evidence.f[seen_f], s=46, marker="D", color="tab:red",
                edgecolor="white", zorder=5, label="feedback f")
    if predicted_f is not None:
        shown = seen_f & ~np.isnan(np.asarray(predicted_f, dtype=float))
        top.scatter(steps[shown], np.asarray(predicted_f)[shown], s=40, marker="x",
                    color="black", zorder=6, label="predicted f (MLE)")
    top.set_ylim(0, 1)
    top.set_ylabel("trust")
    top.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=8, ncol=4, frameon=False)
    if title:
        top.set_title(title, pad=22)

    bottom.plot(steps, evidence.p, color="tab:green", lw=1.0, label="performance p")
    seen_i = evidence.i == 1
    bottom.scatter(steps[seen_i], np.full(seen_i.sum(), 0.15), marker="|", s=60,
                   color="tab:purple", label="intervention i")
    for value, colour, y in ((1, "tab:blue", 0.9), (0, "tab:gray", 0.6), (-1, "tab:red", 0.3)):
        sel = evidence.c == value
        bottom.scatter(steps[sel], np.full(sel.sum(), y), marker="^" if value > 0 else
                       "v" if value < 0 else "o", s=18, color=colour,
                       label=f"critique {value:+d}" if value else "critique 0")
    ext = evidence.e == 1
    bottom.scatter(steps[ext], np.full(ext.sum(), 0.05), marker="s", s=12, color="black",
                   label="external e")
    bottom.set_ylim(-0.05, 1.05)
    bottom.set_yticks([0, 0.5, 1])
    bottom.set_xlabel("step k")
    bottom.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)
    if split is not None:
        for a in (top, bottom):
            a.axvline(split - 0.5, color="tab:red", lw=1.0, ls=":")
        box = {"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.5}
        top.text(split - 0.5, 0.97, "  test: filtered →", transform=top.get_xaxis_transform(),
                 fontsize=8, color="tab:red", va="top", bbox=box)
        top.text(split - 0.5, 0.97, "← train: smoothed  ", transform=top.get_xaxis_transform(),
                 fontsize=8, color="tab:red", va="top", ha="right", bbox=box)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=130)
    return fig


def _pyplot(headless: bool):
    import matplotlib

    if headless:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_parameter_recovery(true: pd.DataFrame, fitted: pd.DataFrame, path: str | Path,
                            title: str | None = None):
    """Scatter fitted against true parameters, one panel per parameter of Θ.

    Each panel puts the true value on x and the fitted value on y, one point per user, with the
    identity line y = x: points on the line are recovered exactly. ``w_id``, ``k_c``, ``o_c`` and
    ``b_c`` can spread over decades and can be exactly 0; their panels switch to symmetric-log
    axes (linear within +-1 of zero for ``w_id`` and ``k_c``, +-1e-4 for ``o_c`` and ``b_c``)
    when the values shown span more than 1.5 decades, and stay linear otherwise.

    Parameters
    ----------
    true, fitted : DataFrame
        Indexed by user, with the ten columns of :data:`optimo.PERSONAL` (extra columns are
        ignored). Both must hold the same users. NaN marks a value that is unknown (e.g. a fit
        that failed); that user is left out of that panel, and the panel title says how many
        users it shows.
    path : str or Path
        Where to save the figure (PNG, SVG or PDF by suffix).
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        The saved figure (already closed; its artists can still be inspected).

    Raises
    ------
    ValueError
        When a column is missing, the users differ, the frames hold no user, or a value is not
        a finite number (other than NaN); the message names the frame, parameter and user.
    """
    from optimo import PERSONAL

    frames = {"true": true, "fitted": fitted}
    for name, df in frames.items():
        if not isinstance(df, pd.DataFrame):
            raise ValueError(f"{name} must be a pandas DataFrame indexed by user, "
                             f"got {type(df).__name__}")
        missing = [c for c in PERSONAL if c not in df.columns]
        if missing:
            raise ValueError(f"{name} is missing parameter column(s) {missing}")
        if df.index.has_duplicates:
            dup = df.index[df.index.duplicated()].unique().tolist()
            raise ValueError(f"{name} lists user(s) {dup} more than once")
    only_true = [u for u in true.index if u not in fitted.index]
    only_fit = [u for u in fitted.index if u not in true.index]
    if only_true or only_fit:
        raise ValueError(f"true and fitted must hold the same users: only in true {only_true}, "
                         f"only in fitted {only_fit}")
    if len(true) == 0:
        raise ValueError("true and fitted hold no user")
    users = list(true.index)
    values = {}
    for name, df in frames.items():
        block = df.loc[users, list(PERSONAL)]
        try:
            arr = block.to_numpy(dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is None or np.isinf(arr).any():
            for col in PERSONAL:
                for user, v in block[col].items():
                    try:
                        ok = not math.isinf(float(v))
                    except (TypeError, ValueError):
                        ok = False
                    if not ok:
                        raise ValueError(f"{name}[{col!r}] of user {user!r} must be a finite "
                                         f"number or NaN, got {v!r}")
        values[name] = arr

    from matplotlib.ticker import MaxNLocator

    plt = _pyplot(headless=True)
    fig, axes = plt.subplots(2, 5, figsize=(15, 6.2))
    for j, (param, ax) in enumerate(zip(PERSONAL, axes.ravel())):
        x, y = values["true"][:, j], values["fitted"][:, j]
        seen = ~(np.isnan(x) | np.isnan(y))
        ax.scatter(x[seen], y[seen], s=22, color="tab:blue", zorder=3)
        # one square box around every shown value so the identity line is the diagonal
        if seen.any():
            lo = float(min(x[seen].min(), y[seen].min()))
            hi = float(max(x[seen].max(), y[seen].max()))
        else:
            lo, hi = 0.0, 1.0
        linthresh = _SYMLOG.get(param)
        decades = 0.0 if linthresh is None else _to_symlog(hi, linthresh) - _to_symlog(lo,
                                                                                      linthresh)
        if decades > 1.5:
            lo, hi = _padded(lo, hi, linthresh)
            _symlog(ax, linthresh, lo, hi)
        else:
            for axis in (ax.xaxis, ax.yaxis):
                axis.set_major_locator(MaxNLocator(4))
            lo, hi = _padded(lo, hi, None)
        ax.plot([lo, hi], [lo, hi], color="0.5", lw=0.9, ls="--", zorder=2)
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        shown = f"{int(seen.sum())} of {len(users)} users" if not seen.all() else ""
        ax.set_title(param + (f"  ({shown})" if shown else ""), fontsize=10)
        if not seen.any():
            ax.text(0.5, 0.5, "no finite pair", transform=ax.transAxes, ha="center",
                    va="center", color="0.4")
        ax.tick_params(labelsize=7)
        if j >= 5:
            ax.set_xlabel("true", fontsize=8)
        if j % 5 == 0:
            ax.set_ylabel("fitted", fontsize=8)
    fig.suptitle(title or f"parameter recovery: fitted against true Θ, {len(users)} user"
                          f"{'s' if len(users) != 1 else ''} (dashed: fitted = true)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return fig


def _to_symlog(v: float, linthresh: float) -> float:
    """A value in decades on a symmetric-log scale (smooth through the linear band)."""
    return math.copysign(math.log10(1 + abs(v) / linthresh), v)


def _symlog(ax, linthresh: float, lo: float, hi: float) -> None:
    """Symmetric-log x and y axes over [lo, hi] with at most five ticks, at powers of ten
    (and 2x, 5x when the range is short)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    ax.set_xscale("symlog", linthresh=linthresh)
    ax.set_yscale("symlog", linthresh=linthresh)
    decades = _to_symlog(hi, linthresh) - _to_symlog(lo, linthresh)
    mults = (1.0, 2.0, 5.0) if decades < 3 else (1.0,)
    k0 = math.floor(math.log10(linthresh))
    k1 = math.ceil(math.log10(max(abs(lo), abs(hi), linthresh)))
    mags = sorted({m * 10.0 ** k for k in range(k0, k1 + 1) for m in mults})
    ticks = sorted({0.0, *mags, *(-v for v in mags)})
    ticks = [v for v in ticks if lo <= v <= hi]
    step = max(1, math.ceil(len(ticks) / 5))
    # keep zero (when shown) and thin the rest evenly
    anchor = ticks.index(0.0) if 0.0 in ticks else 0
    ticks = [v for i, v in enumerate(ticks) if (i - anchor) % step == 0]
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(FixedLocator(ticks))
        axis.set_major_formatter(FuncFormatter(lambda v, _pos: _short(v)))
        axis.set_minor_locator(NullLocator())


def _short(v: float) -> str:
    """Tick label: plain for ordinary numbers, 1e4 / 2e-5 style for very large or small ones."""
    if v == 0 or 1e-3 <= abs(v) < 1e4:
        return f"{v:g}"
    mant, exp = f"{v:.0e}".split("e")
    return f"{mant}e{int(exp)}"


def _padded(lo: float, hi: float, linthresh: float | None) -> tuple[float, float]:
    """Limits a little wider than [lo, hi], never of zero width (a single user)."""
    if linthresh is None:
        span = hi - lo
        pad = 0.08 * span if span > 0 else max(0.05 * abs(hi), 1e-3)
        return lo - pad, hi + pad
    a, b = _to_symlog(lo, linthresh), _to_symlog(hi, linthresh)
    pad = 0.08 * (b - a)

    def back(u: float) -> float:
        return math.copysign(linthresh * (10 ** abs(u) - 1), u)

    return back(a - pad), back(b + pad)
