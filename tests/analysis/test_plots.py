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
