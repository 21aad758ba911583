"""Overlay: boundary line and arrows land where the geometry says."""

import math

import numpy as np
import pytest

from tracker import BoundaryTracker, draw_overlay
from tracker.overlay import AGENT_COLOR, HUMAN_COLOR, LINE_COLOR

H, W = 120, 160


def _result(synth, point=(50, 60), angle=0.2):
    rng = np.random.default_rng(0)
    img = synth.paint(synth.half_plane(H, W, point, angle), (90, 90, 90), (160, 160, 160), 3.0,
                      rng)
    trk = BoundaryTracker()
    trk.set_discrete(appearance="grayscale")
    return img, trk.step(img)


def _is(img, color, tol=40):
    return np.all(np.abs(img.astype(int) - np.array(color)) <= tol, axis=2)


def test_line_drawn_along_the_fit(synth):
    img, res = _result(synth)
    before = img.copy()
    out = draw_overlay(img, res, None)
    np.testing.assert_array_equal(img, before)  # input untouched
    a, b = res.line.ends
    blue = _is(out, LINE_COLOR)
    for t in np.linspace(0.1, 0.9, 9):
        x, y = np.rint(a + t * (b - a)).astype(int)
        assert blue[y - 1:y + 2, x - 1:x + 2].any()
    # nothing else is blue: every blue pixel is within 3 px of the line
    ys, xs = np.nonzero(blue)
    d = np.abs((xs - a[0]) * (b[1] - a[1]) - (ys - a[1]) * (b[0] - a[0])) / np.linalg.norm(b - a)
    assert d.max() < 3.0


@pytest.mark.parametrize("cmd, side", [(1.0, "left"), (-1.0, "right"), (0.0, "up")])
def test_arrows_point_in_the_commanded_direction(synth, cmd, side):
    img, res = _result(synth, point=(20, 60), angle=0.0)  # line far to the left
    plain = draw_overlay(img, res, None)
    out = draw_overlay(img, res, cmd, human_cmd=-cmd)
    ox, oy = res.perception.origin
    agent = _is(out, AGENT_COLOR, 30) & ~_is(plain, AGENT_COLOR, 30)
    human = _is(out, HUMAN_COLOR, 60)
    assert agent.any() and human.any()
    ya, xa = np.nonzero(agent)
    _, xh = np.nonzero(human)
    if side == "left":
        assert xa.mean() < ox - 10 and xh.mean() > ox + 10
    elif side == "right":
        assert xa.mean() > ox + 10 and xh.mean() < ox - 10
    else:
        assert abs(xa.mean() - ox) < 3 and ya.mean() < oy - 10
    # arrow tip distance matches 0.35 * min(h, w)
    r = np.hypot(xa - ox, ya - oy).max()
    assert r == pytest.approx(0.35 * min(H, W), abs=3)
    angle = math.atan2(ox - xa[np.argmax(np.hypot(xa - ox, ya - oy))],
                       oy - ya[np.argmax(np.hypot(xa - ox, ya - oy))])
    assert angle == pytest.approx(cmd * math.pi / 2, abs=0.15)


def test_no_human_arrow_without_human_command(synth):
    img, res = _result(synth)
    out = draw_overlay(img, res, 0.3)
    assert not _is(out, HUMAN_COLOR, 60).any()


def test_failed_result_draws_no_line():
    img = np.full((H, W, 3), 90, np.uint8)
    res = BoundaryTracker().step(img)
    assert not res.ok
    out = draw_overlay(img, res, None, human_cmd=0.5)
    assert not _is(out, LINE_COLOR).any() and _is(out, HUMAN_COLOR, 60).any()


def test_overlay_rejects_mismatched_input(synth):
    img, res = _result(synth)
    with pytest.raises(ValueError, match="shape"):
        draw_overlay(img[:50], res, 0.0)
    with pytest.raises(ValueError, match="TrackResult"):
        draw_overlay(img, None, 0.0)
    with pytest.raises(ValueError, match="agent_cmd"):
        draw_overlay(img, res, float("nan"))


def _lab(bgr) -> np.ndarray:
    import cv2

    return cv2.cvtColor(np.uint8([[bgr]]), cv2.COLOR_BGR2LAB)[0, 0].astype(float) * \
        np.array([100 / 255, 1, 1]) - np.array([0, 128, 128])


# blue water and green/brown land as the simulator paints them (coastline, fjord), and the
# tracker tests' own water and land
TERRAIN = {"deep water": (168, 112, 44), "shallow water": (165, 122, 62),
           "fjord water": (95, 70, 40), "green land": (62, 122, 82), "brown land": (70, 104, 132),
           "test water": (190, 90, 30), "test land": (50, 150, 70)}


def test_agent_arrow_colour_stands_apart_from_the_line_and_the_terrain():
    # CIE 1976 colour difference (OpenCV's L*a*b*): ~2.3 is a just-noticeable difference
    def delta(a, b):
        return float(np.linalg.norm(_lab(a) - _lab(b)))

    assert delta(AGENT_COLOR, LINE_COLOR) > 100
    assert delta(AGENT_COLOR, HUMAN_COLOR) > 60
    for name, colour in TERRAIN.items():
        if "water" in name:
            assert delta(AGENT_COLOR, colour) > 80, name


def test_arrow_along_the_line_keeps_both_visible(synth):
    # water left, land right, the boundary straight up through the image centre
    rng = np.random.default_rng(1)
    img = synth.paint(synth.half_plane(H, W, (W / 2, H / 2), 0.0), synth.LAND, synth.WATER, 3.0,
                      rng)
    trk = BoundaryTracker()
    res = trk.step(img)
    assert res.ok
    out = draw_overlay(img, res, 0.0)
    ox, oy = res.perception.origin
    agent = _is(out, AGENT_COLOR, 30)
    line = _is(out, LINE_COLOR, 40)
    ys, xs = np.nonzero(agent)
    # the arrow covers the line from the centre upwards and is drawn on top of it
    assert ys.min() < oy - 0.3 * min(H, W) and abs(xs.mean() - ox) < 3
    # the line shows below the arrow and beyond its tip
    below = line[int(oy) + 5:, :].any(axis=1).mean()
    above = line[:max(1, int(ys.min()) - 2), :].any(axis=1).mean()
    assert below > 0.9 and above > 0.5
    # the arrow has an outline: dark pixels right next to it on both sides
    row = int(oy - 0.2 * min(H, W))
    cols = np.nonzero(agent[row])[0]
    side = out[row, [cols.min() - 1, cols.max() + 1]].astype(int)
    assert side.max() < 60
