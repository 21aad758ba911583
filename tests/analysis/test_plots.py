"""Figures: the parameter-recovery panels show exactly the input pairs; belief plots."""

from __future__ import annotations

import warnings

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from analysis.plots import plot_parameter_recovery  # noqa: E402
from optimo import PERSONAL  # noqa: E402


def _cohort(n: int, seed: int = 0) -> tuple[pd.DataFrame, pd.DataFrame]:
    rng = np.random.default_rng(seed)
    scale = np.array([0.01, 0.02, 0.003, 5, 12, 250, 3, 0.002, 400, 0.02])
    true = pd.DataFrame(np.abs(rng.normal(1, 0.2, (n, 10))) * scale, columns=list(PERSONAL),
                        index=[f"u{j:02d}" for j in range(n)])
    fitted = true * rng.lognormal(0, 0.3, (n, 10))
    return true, fitted


def _panels(fig) -> dict[str, object]:
    return {ax.get_title().split()[0]: ax for ax in fig.axes}


def _points(ax) -> np.ndarray:
    return np.asarray(ax.collections[0].get_offsets(), dtype=float)


def test_recovery_panels_show_the_input_pairs(tmp_path):
    true, fitted = _cohort(7)
    fitted.loc["u03", "k_c"] = 0.0                   # an ignored-critique fit
    fitted.loc["u05", "k_c"] = 3e4                   # and a very steep one
    path = tmp_path / "recovery.png"
    fig = plot_parameter_recovery(true, fitted, path)
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 1000
    assert img[..., :3].std() > 0.05                  # not a blank canvas
    panels = _panels(fig)
    assert sorted(panels) == sorted(PERSONAL)
    for name, ax in panels.items():
        pts = _points(ax)
        expected = np.column_stack([true[name], fitted[name]])
        np.testing.assert_allclose(pts[np.lexsort(pts.T)], expected[np.lexsort(expected.T)])
        # every point inside the square box, and the dashed line is y = x across it
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert (x0, x1) == (y0, y1)
        assert np.all((pts >= x0) & (pts <= x1))
        line = ax.lines[0]
        np.testing.assert_array_equal(line.get_xdata(), line.get_ydata())
        assert min(line.get_xdata()) <= x0 and max(line.get_xdata()) >= x1
    assert panels["k_c"].get_xscale() == "symlog"     # 0 .. 3e4 spans decades
    assert panels["w_tb"].get_xscale() == "linear"
    assert panels["w_id"].get_xscale() == "linear"    # 7 values within a factor of 2


def test_recovery_leaves_out_unknown_values_and_says_so(tmp_path):
    true, fitted = _cohort(6)
    fitted.loc["u02", "w_id"] = np.nan
    true.loc["u04", "w_id"] = np.nan
    fitted["b_c"] = np.nan
    fig = plot_parameter_recovery(true, fitted, tmp_path / "r.png")
    panels = _panels(fig)
    ax = panels["w_id"]
    assert "4 of 6 users" in ax.get_title()
    keep = ~true.index.isin(["u02", "u04"])
    np.testing.assert_allclose(np.sort(_points(ax)[:, 0]), np.sort(true["w_id"][keep]))
    assert len(_points(panels["b_c"])) == 0
    assert any("no finite pair" in t.get_text() for t in panels["b_c"].texts)
    assert len(_points(panels["w_tb"])) == 6 and "of" not in panels["w_tb"].get_title()


@pytest.mark.parametrize("exact", [False, True])
def test_recovery_of_a_single_user(tmp_path, exact):
    true, fitted = _cohort(1)
    if exact:                                       # a perfect fit: every pair on y = x
        fitted = true.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # e.g. matplotlib's "identical xlims"
        fig = plot_parameter_recovery(true, fitted, tmp_path / "one.png", title="one user")
    assert fig._suptitle.get_text() == "one user"
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        (x, y), = _points(ax)
        assert lo < min(x, y) <= max(x, y) < hi


@pytest.mark.parametrize("change, match", [
    (lambda t, f: (t.drop(columns="k_c"), f), r"true is missing .*k_c"),
    (lambda t, f: (t, f.drop(index="u01")), r"only in true \['u01'\]"),
    (lambda t, f: (t, f.assign(o_c=np.inf)), r"fitted\['o_c'\] of user 'u00'"),
    (lambda t, f: (t.astype(object).assign(w_tb=["x", 1.0, 2.0]), f), r"true\['w_tb'\].*'x'"),
    (lambda t, f: (t.iloc[:0], f.iloc[:0]), "no user"),
])
def test_recovery_rejects_bad_frames(tmp_path, change, match):
    true, fitted = change(*_cohort(3))
    with pytest.raises(ValueError, match=match):
        plot_parameter_recovery(true, fitted, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


# --------------------------------------------------------------------------------------------
# belief plots
# --------------------------------------------------------------------------------------------

def _evidence():
    from optimo import Evidence

    # three sessions of 4, 2 and 3 windows of W = 3 s; the second starts its clock at 1.5 s
    start = np.array([0, 3, 6, 9, 1.5, 4.5, 0, 3, 6], dtype=float)
    session = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2])
    c = np.array([1, np.nan, -1, 0, np.nan, -1, np.nan, 1, np.nan])
    f = np.array([np.nan, 0.4, np.nan, np.nan, 0.7, np.nan, np.nan, np.nan, 0.2])
    return Evidence(p=np.linspace(0, 1, 9), i=np.array([0, 1, 1, 0, 0, 0, 1, np.nan, 0]),
                    e=np.array([0, 0, 0, 0, 1, 0, 0, 0, 0]), c=c, f=f, session=session,
                    start=start)


def _beliefs(k: int, b: int = 50, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    probs = rng.random((k, b)) ** 4
    return probs / probs.sum(axis=1, keepdims=True)


def test_window_times_put_sessions_back_to_back():
    from analysis.plots import window_times

    t0, t1 = window_times(_evidence())              # W inferred: smallest step, 3 s
    # session 0 fills [0, 12), session 1 (clock from 1.5 s) [12, 18), session 2 [18, 27)
    np.testing.assert_allclose(t0, [0, 3, 6, 9, 12, 15, 18, 21, 24])
    np.testing.assert_allclose(t1, t0 + 3)
    t0, _ = window_times(_evidence(), window_s=5.0)
    np.testing.assert_allclose(t0, [0, 3, 6, 9, 14, 17, 22, 25, 28])
    with pytest.raises(ValueError, match="window_s"):
        window_times(_evidence(), window_s=0.0)


def _labelled(fig):
    return {c.get_label(): c for a in fig.axes for c in a.collections if c.get_label()
            and not c.get_label().startswith("_")}


def test_belief_plot_time_axis_sessions_and_markers(tmp_path):
    from matplotlib.colors import to_rgb

    from analysis.plots import plot_beliefs

    ev = _evidence()
    probs = _beliefs(len(ev))
    path = tmp_path / "b.png"
    fig = plot_beliefs(ev, probs, path, split=6, title="t")
    assert mpimg.imread(path).shape[1] > 1000
    top, perf, events = fig.axes[:3]
    # the belief columns sit on the seconds of their windows, not on step numbers
    mesh = top.collections[0]
    xs = np.unique(mesh.get_coordinates()[..., 0])
    np.testing.assert_allclose(xs, np.arange(0, 28, 3))
    assert "time (s)" in events.get_xlabel()
    assert perf.get_ylabel() and top.get_ylabel() == "trust"
    assert [t.get_text() for t in events.get_yticklabels()] == ["intervention i", "external e"]
    # a colour bar for the shading
    assert any("belief" in a.get_ylabel() for a in fig.axes[3:])
    # session boundaries at 12 s and 18 s in every panel, the split at window 6 (18 s)
    for a in (top, perf, events):
        grey = sorted(ln.get_xdata()[0] for ln in a.lines if ln.get_linestyle() == "-"
                      and ln.get_color() == "0.6")
        assert grey == [12.0, 18.0]
        assert [ln.get_xdata()[0] for ln in a.lines if ln.get_linestyle() == ":"] == [18.0]
    labels = [t.get_text() for t in top.texts]
    assert {"session 0", "session 1", "session 2"} <= set(labels)
    # critiques sit on the expected-trust line at their window's middle; feedback at its value
    mean = probs @ ((np.arange(50) + 0.5) / 50)
    mid = np.arange(9) * 3 + 1.5
    marks = _labelled(fig)
    for name, value in (("critique +1 (trust gained)", 1), ("critique −1 (trust lost)", -1),
                        ("critique 0 (unchanged)", 0)):
        sel = ev.c == value
        np.testing.assert_allclose(marks[name].get_offsets(), np.column_stack([mid, mean])[sel])
    seen = ~np.isnan(ev.f)
    np.testing.assert_allclose(marks["feedback f"].get_offsets(),
                               np.column_stack([mid[seen], ev.f[seen]]))
    # a lost-trust critique cannot be mistaken for a feedback diamond: other shape, other colour
    lost, fb = marks["critique −1 (trust lost)"], marks["feedback f"]
    assert not np.allclose(lost.get_paths()[0].vertices[:4], fb.get_paths()[0].vertices[:4])
    distance = np.linalg.norm(np.subtract(lost.get_facecolor()[0][:3], to_rgb("tab:red")))
    assert distance > 0.5
    np.testing.assert_allclose(fb.get_facecolor()[0][:3], to_rgb("tab:red"))
    # interventions and external causes: one bar per window where they happened
    bars = [c for c in events.collections]
    assert len(bars) == 2
    spans = [np.sort(np.unique(p.vertices[:, 0].round(6))) for p in bars[0].get_paths()]
    assert [s[0] for s in spans] == [3.0, 6.0, 18.0]


def test_belief_plot_rejects_mismatched_beliefs(tmp_path):
    from analysis.plots import plot_beliefs

    ev = _evidence()
    with pytest.raises(ValueError, match="K = 9"):
        plot_beliefs(ev, _beliefs(8), tmp_path / "x.png")
    with pytest.raises(ValueError, match="split"):
        plot_beliefs(ev, _beliefs(9), tmp_path / "x.png", split=12)
