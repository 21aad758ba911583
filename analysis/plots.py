"""Figures of OPTIMo results: trust beliefs over time and parameter recovery.

:func:`plot_beliefs` draws one user's beliefs as a heat map (time in seconds along x, trust along
y, darker = more probable) with the expected trust, the reports about trust (feedback f_k at its
value, critiques c_k on the expected-trust line) and, underneath, performance p_k and the
intervention and external-cause events. Training steps show smoothed beliefs and test steps
filtered ones, split by a vertical line, as in Fig. 5-4 a/b.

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


def window_times(evidence, window_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (seconds) of every window on one time line, sessions back to back.

    Each session begins where the previous one ended (its last window's start plus W), so the
    time line has no gaps and sessions keep their own durations.

    Parameters
    ----------
    evidence : optimo.Evidence
        Uses ``session`` and ``start`` (window start times within each session).
    window_s : float, optional
        The window length W; by default the smallest positive step between window starts
        within a session (1 s when no session has two windows).

    Returns
    -------
    (start, end) : two (K,) float arrays
    """
    start = np.asarray(evidence.start, dtype=float)
    session = np.asarray(evidence.session)
    if window_s is None:
        same = session[1:] == session[:-1]
        steps = np.diff(start)[same]
        steps = steps[steps > 0]
        window_s = float(steps.min()) if steps.size else 1.0
    if not (math.isfinite(window_s) and window_s > 0):
        raise ValueError(f"window_s must be a positive number of seconds, got {window_s!r}")
    out = np.empty_like(start)
    offset, i = 0.0, 0
    while i < len(start):
        j = i
        while j + 1 < len(start) and session[j + 1] == session[i]:
            j += 1
        rel = start[i:j + 1] - start[i]
        out[i:j + 1] = offset + rel
        offset += rel[-1] + window_s
        i = j + 1
    return out, out + window_s


def plot_beliefs(evidence, result, path: str | Path | None = None, *, split: int | None = None,
                 true_trust: np.ndarray | None = None, predicted_f: np.ndarray | None = None,
                 title: str = "", window_s: float | None = None, ax=None):
    """Plot trust beliefs over the steps of ``evidence``, after the thesis's Fig. 5-4.

    Three panels share one time axis in seconds (sessions back to back, see
    :func:`window_times`; a thin grey line and a label on the top edge mark each session):

    * **trust**: the belief of each window as a shaded column (each column scaled by its own
      maximum, see the colour bar), the expected trust, the true trust when known, and the
      reports that are about trust: feedback f_k as red diamonds at the reported value,
      predicted feedback as crosses, and trust-change critiques c_k as arrowheads on the
      expected-trust line (green ▲ gained, black ▼ lost, grey ● unchanged);
    * **performance** p_k of every window, as a step line;
    * **events**: interventions i_k and external causes e_k as bars over the windows where they
      happened.

    Parameters
    ----------
    evidence : optimo.Evidence
        The K steps shown.
    result : BeliefResult or (K, B) array
        Beliefs per step (histogram probabilities), or a result with ``probs``.
    path : str or Path, optional
        Where to save the figure (PNG, SVG or PDF by suffix).
    split : int, optional
        Index of the first test step; a dotted red line marks it.
    true_trust : (K,) array, optional
        The true latent trust (synthetic data), drawn dashed.
    predicted_f : (K,) array, optional
        Predicted feedback (e.g. the MLE of ``model.predict(..., "f")``), NaN where none; drawn
        at the steps where feedback was reported.
    title : str
        Figure title.
    window_s : float, optional
        Window length W in seconds; inferred from ``evidence.start`` by default.
    ax : three matplotlib Axes, optional
        Stacked axes to draw into (trust, performance, events); a new figure otherwise.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot(headless=path is not None and ax is None)
    from matplotlib.colors import Normalize

    probs = np.asarray(getattr(result, "probs", result), dtype=float)
    if probs.ndim != 2 or probs.shape[0] != len(evidence):
        raise ValueError(f"beliefs must be a (K, B) histogram with K = {len(evidence)}, "
                         f"got shape {probs.shape}")
    if not np.all(np.isfinite(probs)) or (probs < 0).any():
        raise ValueError("beliefs must be finite and non-negative")
    K, B = probs.shape
    if split is not None and not 0 <= split <= K:
        raise ValueError(f"split must be a step index in [0, {K}], got {split}")
    t0, t1 = window_times(evidence, window_s)
    mid = (t0 + t1) / 2
    centres = (np.arange(B) + 0.5) / B
    mean = probs @ centres / np.maximum(probs.sum(axis=1), 1e-300)
    if ax is None:
        fig = plt.figure(figsize=(12, 6.4))
        # columns: panels, colour bar, room for the colour bar's label, legends
        grid = fig.add_gridspec(3, 4, height_ratios=[3, 1.1, 0.7],
                                width_ratios=[1, 0.015, 0.05, 0.2], hspace=0.12, wspace=0.02)
        top = fig.add_subplot(grid[0, 0])
        mid_ax = fig.add_subplot(grid[1, 0], sharex=top)
        bottom = fig.add_subplot(grid[2, 0], sharex=top)
        cax = fig.add_subplot(grid[0, 1])
        legend_axes = [fig.add_subplot(grid[r, 3]) for r in range(3)]
        for a in legend_axes:
            a.axis("off")
    else:
        top, mid_ax, bottom = ax
        fig = top.figure
        cax, legend_axes = None, None

    # trust panel -----------------------------------------------------------------------
    # each column is scaled by its maximum so sharp and diffuse beliefs are both visible
    shade = probs / np.maximum(probs.max(axis=1, keepdims=True), 1e-300)
    edges_t = np.append(t0, t1[-1])                     # window_times leaves no gaps
    mesh = top.pcolormesh(edges_t, np.linspace(0, 1, B + 1), shade.T, cmap="Greys",
                          norm=Normalize(0, 1), shading="flat", rasterized=True)
    handles = [top.plot(mid, mean, color="tab:blue", lw=1.6, label="expected trust")[0]]
    if true_trust is not None:
        tt = np.asarray(true_trust, dtype=float)[-K:]
        handles += top.plot(mid, tt, color="tab:orange", lw=1.2, ls="--", label="true trust")
    seen_f = ~np.isnan(evidence.f)
    handles.append(top.scatter(mid[seen_f], evidence.f[seen_f], s=48, marker="D",
                               color="tab:red", edgecolor="white", zorder=6,
                               label="feedback f"))
    if predicted_f is not None:
        pf = np.asarray(predicted_f, dtype=float)
        shown = seen_f & ~np.isnan(pf)
        handles.append(top.scatter(mid[shown], pf[shown], s=42, marker="x", color="black",
                                   zorder=7, label="predicted f (MLE)"))
    for value, marker, colour, name in ((1, "^", "tab:green", "critique +1 (trust gained)"),
                                        (-1, "v", "black", "critique −1 (trust lost)"),
                                        (0, "o", "0.55", "critique 0 (unchanged)")):
        sel = evidence.c == value
        if sel.any():
            handles.append(top.scatter(mid[sel], mean[sel], s=40 if value else 18,
                                       marker=marker, color=colour, edgecolor="white",
                                       linewidth=0.6, zorder=5, label=name))
    top.set_ylim(0, 1)
    top.set_ylabel("trust")
    top.tick_params(labelbottom=False)
    if title:
        top.set_title(title, pad=26)

    # performance panel -----------------------------------------------------------------
    mid_ax.stairs(evidence.p, edges_t, color="tab:green", lw=1.1)
    mid_ax.set_ylim(-0.05, 1.05)
    mid_ax.set_yticks([0, 0.5, 1])
    mid_ax.set_ylabel("performance\np$_k$", fontsize=9)
    mid_ax.tick_params(labelbottom=False)

    # events panel: one lane per event type, a bar over each window where it happened -----
    from matplotlib.patches import Patch

    lanes = (("intervention i", evidence.i == 1, "tab:purple"),
             ("external e", evidence.e == 1, "tab:brown"))
    for row, (_name, hit, colour) in enumerate(lanes):
        idx = np.flatnonzero(hit)
        bottom.broken_barh(list(zip(t0[idx], t1[idx] - t0[idx])), (row + 0.15, 0.7),
                           color=colour)
    bottom.set_ylim(-0.1, len(lanes) + 0.1)
    bottom.set_yticks([r + 0.5 for r in range(len(lanes))], [n for n, _, _ in lanes],
                      fontsize=8)
    bottom.set_xlabel("time (s), sessions back to back")
    bottom.set_xlim(edges_t[0], edges_t[-1])

    # sessions and the train/test split, across all panels ---------------------------------
    starts = [0] + [k for k in range(1, K) if evidence.session[k] != evidence.session[k - 1]]
    for a in (top, mid_ax, bottom):
        for k in starts[1:]:
            a.axvline(t0[k], color="0.6", lw=0.8, zorder=1)
    ends = starts[1:] + [K]
    for k0, k1 in zip(starts, ends):
        top.text((t0[k0] + t1[k1 - 1]) / 2, 1.01, f"session {evidence.session[k0]}",
                 transform=top.get_xaxis_transform(), ha="center", va="bottom", fontsize=7,
                 color="0.35", clip_on=False)
    if split is not None and 0 < split < K:
        for a in (top, mid_ax, bottom):
            a.axvline(t0[split], color="tab:red", lw=1.1, ls=":", zorder=4)
        box = {"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.5}
        top.text(t0[split], 0.97, "  test: filtered →", transform=top.get_xaxis_transform(),
                 fontsize=8, color="tab:red", va="top", bbox=box)
        top.text(t0[split], 0.97, "← train: smoothed  ", transform=top.get_xaxis_transform(),
                 fontsize=8, color="tab:red", va="top", ha="right", bbox=box)

    bar = fig.colorbar(mesh, cax=cax, ax=None if cax is not None else top)
    bar.set_label("belief ÷ its maximum\nat that time", fontsize=8)
    bar.ax.tick_params(labelsize=7)
    lane_patches = [Patch(color=c, label=n) for n, _, c in reversed(lanes)]  # top lane first
    perf = [plt.Line2D([], [], color="tab:green", lw=1.1, label="performance p")]
    if legend_axes is not None:
        for a, h in zip(legend_axes, (handles, perf, lane_patches)):
            a.legend(handles=h, loc="center left", fontsize=7.5, frameon=False)
    else:
        top.legend(handles=handles, fontsize=7, loc="lower left")
    if path is not None:
        fig.savefig(path, dpi=130, bbox_inches="tight")
        if ax is None:
            plt.close(fig)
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
        arr = np.empty((len(users), len(PERSONAL)))
        for j, col in enumerate(PERSONAL):
            given = df.loc[users, col]
            num = pd.to_numeric(given, errors="coerce").astype(np.float64)
            bad = (num.isna() & given.notna()) | np.isinf(num)
            if bad.any():
                user = bad.index[np.argmax(bad.to_numpy())]
                raise ValueError(f"{name}[{col!r}] of user {user!r} must be a finite number or "
                                 f"NaN, got {given[user]!r}")
            arr[:, j] = num.to_numpy()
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
    """Symmetric-log x and y axes over [lo, hi] with about five ticks, at powers of ten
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


def plot_forecasts(comparison, path: str | Path | None = None, *, users=None, models=None,
                   max_users: int = 4, max_models: int = 4):
    """Reported trust against the forecasts of a few models, one panel per user (test reports).

    Parameters
    ----------
    comparison : analysis.compare.Comparison
        What :func:`analysis.compare_models` returned.
    path : str or Path, optional
        Save the figure here (the suffix picks the format).
    users, models : sequences, optional
        Which to draw: by default the ``max_users`` users with the most test reports and the
        ``max_models`` models with the lowest mean RMSE_f (unscaled models are never drawn,
        as their numbers are not trust values), plus the best OPTIMo variant and persistence
        when they were compared.
        The best of the drawn probabilistic models also shows its central 80 % predictive
        interval as a band.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot(path is not None)
    table = comparison.table()
    ranked = pd.to_numeric(table["rmse_mean"], errors="coerce").dropna().sort_values()
    if models is None:
        models = list(ranked.index[:max_models])
        best_optimo = next((m for m in ranked.index if str(m).startswith("OPTIMo")), None)
        for extra in (best_optimo, "persistence"):
            if extra in ranked.index and extra not in models:
                models.append(extra)
    if not models:
        raise ValueError("no scaled model to draw")
    if users is None:
        counts = comparison.scores.groupby("user", sort=False)["n_f"].max()
        users = list(counts.sort_values(ascending=False, kind="stable").index[:max_users])
    band_model = next((m for m in models
                       if comparison.forecasts[(m, users[0])][1].probs is not None), None)
    cols = min(2, len(users))
    rows = math.ceil(len(users) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 3.2 * rows), squeeze=False,
                             sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colour = {name: "0.45" if name == "persistence" else colours[j % len(colours)]
              for j, name in enumerate(models)}
    from matplotlib.ticker import MaxNLocator

    for ax, user in zip(axes.flat, users):
        observed = comparison.forecasts[(models[0], user)][0]
        x = np.arange(1, observed.size + 1)
        if band_model is not None:
            probs = comparison.forecasts[(band_model, user)][1].probs
            cdf = np.cumsum(probs, axis=1)
            grid = (np.arange(probs.shape[1]) + 0.5) / probs.shape[1]
            lo = grid[np.argmax(cdf >= 0.1, axis=1)]
            hi = grid[np.argmax(cdf >= 0.9, axis=1)]
            ax.fill_between(x, lo, hi, color=colour[band_model], alpha=0.15, linewidth=0,
                            label=f"{band_model}: 80% interval")
        for name in models:
            point = comparison.forecasts[(name, user)][1].point
            ax.plot(x, point, marker=".", linewidth=1.3, label=name, color=colour[name],
                    linestyle="--" if name == "persistence" else "-")
        ax.plot(x, observed, "o", color="black", markersize=5, label="reported trust")
        ax.set_title(f"user {user}", fontsize=10)
        ax.set_xlabel("test report")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("trust")
    for ax in list(axes.flat)[len(users):]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8,
               frameon=False)
    fig.suptitle("Reported trust and forecasts on the test sessions", fontsize=11)
    fig.tight_layout(rect=(0, 0.1 if len(labels) > 4 else 0.06, 1, 0.97))
    if path is not None:
        fig.savefig(path, dpi=130)
        plt.close(fig)
    return fig
