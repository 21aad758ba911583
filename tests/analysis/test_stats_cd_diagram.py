"""CD diagrams: files are written, and the geometry has no collisions (checked on the renderer)."""

import numpy as np
import pytest

import analysis

pytest.importorskip("matplotlib")


def _result(k, n=20, names=None, seed=0, alpha=0.05):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, k)) + np.linspace(0, 2.0, k)
    return analysis.nemenyi(x, alpha, treatments=names or [f"T{i}" for i in range(k)])


LONG = ["APEX white-box adaptive agent with trust seeking", "CONST (expert-tuned)",
        "MANUAL teleoperation", "APEX black-box", "Trust-aware mild conservative agent B",
        "Trust-aware strong conservative agent A", "Plain APEX agent C"]


def _boxes(fig):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    renderer = fig.canvas.get_renderer()
    texts = [t for ax in fig.axes for t in ax.texts]
    lines = [ln for ax in fig.axes for ln in ax.lines]
    return renderer, [t.get_window_extent(renderer) for t in texts], \
        [ln.get_window_extent(renderer) for ln in lines], texts


def _overlap(a, b, slack=0.5):
    return (a.x0 + slack < b.x1 and b.x0 + slack < a.x1 and
            a.y0 + slack < b.y1 and b.y0 + slack < a.y1)


def _check_clean(fig):
    _, tboxes, lboxes, texts = _boxes(fig)
    W, H = fig.bbox.width, fig.bbox.height
    for box, t in zip(tboxes, texts):
        assert box.x0 >= -0.5 and box.x1 <= W + 0.5, f"{t.get_text()!r} leaves the figure"
        assert box.y0 >= -0.5 and box.y1 <= H + 0.5, f"{t.get_text()!r} leaves the figure"
    for i in range(len(tboxes)):
        for j in range(i + 1, len(tboxes)):
            assert not _overlap(tboxes[i], tboxes[j]), \
                f"{texts[i].get_text()!r} overlaps {texts[j].get_text()!r}"
        for lb in lboxes:
            assert not _overlap(tboxes[i], lb), f"a line crosses {texts[i].get_text()!r}"


@pytest.mark.parametrize("k, names, best", [
    (4, None, "left"), (2, None, "left"), (7, LONG, "left"), (7, LONG, "right"),
    (12, None, "right"),
])
def test_diagram_has_no_collisions(k, names, best):
    fig = analysis.cd_diagram(_result(k, names=names), best=best, title="Nemenyi, alpha = 0.05")
    _check_clean(fig)


def test_cliques_are_drawn_as_one_thick_bar_each():
    res = _result(6, n=15, alpha=0.10)
    fig = analysis.cd_diagram(res)
    ax = fig.axes[0]
    thick = [ln for ln in ax.lines if ln.get_linewidth() > 2.5]
    groups = [c for c in res.cliques if len(c) > 1]
    assert len(thick) == len(groups)
    spans = sorted((min(ln.get_xdata()), max(ln.get_xdata())) for ln in thick)
    want = sorted((min(res.mean_ranks[list(c)]) - 1, max(res.mean_ranks[list(c)]) - 1)
                  for c in groups)
    for (lo, hi), (a, b) in zip(spans, want):
        assert lo < a and hi > b  # each bar covers its clique's ranks (axis starts at rank 1)
        assert lo > a - 0.2 and hi < b + 0.2


def test_best_side_puts_rank_one_on_that_side():
    res = _result(5)
    for best in ("left", "right"):
        fig = analysis.cd_diagram(res, best=best)
        _, tboxes, _, texts = _boxes(fig)
        ticks = {t.get_text(): b for t, b in zip(texts, tboxes) if t.get_text().isdigit()}
        assert (ticks["1"].x0 < ticks["5"].x0) == (best == "left")


@pytest.mark.parametrize("better", ["min", "max"])
def test_axis_caption_says_lower_ranks_are_better(better):
    # treatment T2 has the best scores in both directions of the metric: lowest for "min",
    # highest for "max"; either way it gets rank 1, so the caption holds for both
    rng = np.random.default_rng(3)
    x = rng.normal(size=(25, 4)) + np.array([1.0, 0.5, 0.0, 1.5]) * (1 if better == "min" else -1)
    res = analysis.nemenyi(x, better=better, treatments=["T0", "T1", "T2", "T3"])
    assert res.mean_ranks.idxmin() == "T2"
    for best in ("left", "right"):
        fig = analysis.cd_diagram(res, best=best)
        _, tboxes, _, texts = _boxes(fig)
        box = {t.get_text(): b for t, b in zip(texts, tboxes)}
        cap = box["mean rank (lower is better)"]
        # over the middle of the rank axis, above its tick labels and below the CD label
        assert cap.y0 > max(box[str(t)].y1 for t in range(1, 5))
        assert cap.y1 < box[f"CD = {res.cd:.2f}"].y0
        middle = (box["1"].x0 + box["1"].x1 + box["4"].x0 + box["4"].x1) / 4
        assert abs((cap.x0 + cap.x1) / 2 - middle) < 2


@pytest.mark.parametrize("suffix, magic", [(".png", b"\x89PNG"), (".svg", b"<?xml")])
def test_saves_png_and_svg(tmp_path, suffix, magic):
    path = tmp_path / f"cd{suffix}"
    analysis.cd_diagram(_result(5, names=LONG[:5]), path=path)
    assert path.read_bytes().startswith(magic)


def test_draws_into_a_given_axes_and_bonferroni_dunn():
    from matplotlib.figure import Figure

    fig = Figure(figsize=(14, 6))
    a1, a2 = fig.subplots(2, 1)
    res = _result(5, names=LONG[:5])
    assert analysis.cd_diagram(res, ax=a1) is fig
    bd = analysis.bonferroni_dunn(res, control=LONG[0])
    analysis.cd_diagram(bd, ax=a2)
    _check_clean(fig)
    bold = [t for t in a2.texts if t.get_fontweight() == "bold"]
    assert len(bold) == 1 and bold[0].get_text().startswith("APEX white-box")


def test_refuses_what_it_cannot_draw(tmp_path):
    res = _result(4)
    with pytest.raises(ValueError, match="no single critical difference"):
        analysis.cd_diagram(analysis.holm(res, control="T0"))
    with pytest.raises(ValueError, match="best"):
        analysis.cd_diagram(res, best="top")
    with pytest.raises(ValueError, match="suffix"):
        analysis.cd_diagram(res, path=tmp_path / "cd")
    with pytest.raises(ValueError, match="cannot save"):
        analysis.cd_diagram(res, path=tmp_path / "cd.xyz")
    with pytest.raises(ValueError, match="NemenyiResult"):
        analysis.cd_diagram(analysis.friedman(np.eye(3) + 1))
