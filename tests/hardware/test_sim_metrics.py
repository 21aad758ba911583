"""Task metrics against closed forms and independent oracles; the off-course monitor."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from matplotlib.path import Path as MplPath
from scipy.spatial import cKDTree

from hardware.sim import metrics
from hardware.sim.maps import Map, Segment


def test_distance_closed_forms():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]], float)
    pts = np.array([[5, 5], [5, -3], [12, 12], [10, 4], [-1, 5]], float)
    expected = [5.0, 3.0, math.hypot(2, 2), 0.0, 1.0]
    np.testing.assert_allclose(metrics.distance_to_boundaries(pts, [square]), expected,
                               atol=1e-12)
    # nearest of several polylines
    two = [np.array([[0, 0], [1, 0]], float), np.array([[0, 5], [1, 5]], float)]
    np.testing.assert_allclose(metrics.distance_to_boundaries(np.array([[0.5, 4.0]]), two), 1.0)
    assert metrics.mean_distance_to_ground_truth(pts, [square]) == pytest.approx(
        np.mean(expected))


def _dense_distance(curve: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Oracle: the polyline sampled every millimetre, nearest sample by k-d tree."""
    seg = np.diff(curve, axis=0)
    dense = np.concatenate([curve[i] + np.linspace(0, 1, int(np.hypot(*seg[i]) / 1e-3) + 2,
                                                   endpoint=False)[:, None] * seg[i]
                            for i in range(len(seg))] + [curve[-1:]])
    return cKDTree(dense).query(pts)[0]


def test_distance_matches_dense_sampling_oracle():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 4 * np.pi, 200)
    curve = np.stack([t * 10, 8 * np.sin(t)], axis=1)
    pts = rng.uniform([0, -20], [125, 20], size=(300, 2))
    ref = _dense_distance(curve, pts)
    got = metrics.distance_to_boundaries(pts, [curve])
    np.testing.assert_allclose(got, ref, atol=1e-3)
    assert np.all(got <= ref + 1e-12)


def test_coverage_against_point_in_polygon_oracle():
    rng = np.random.default_rng(4)
    route = np.stack([np.linspace(0, 200, 50), 10 * np.sin(np.linspace(0, 6, 50))], axis=1)
    fps = []
    for _ in range(25):
        c = rng.uniform([0, -15], [200, 15])
        ang = rng.uniform(0, np.pi)
        hw, hh = rng.uniform(3, 12, size=2)
        f, r = np.array([np.cos(ang), np.sin(ang)]), np.array([np.sin(ang), -np.cos(ang)])
        fps.append(np.array([c - hw * r - hh * f, c + hw * r - hh * f, c + hw * r + hh * f,
                             c - hw * r + hh * f]))
    got = metrics.coverage(route, fps, spacing=0.25)
    # oracle: the same route samples tested with matplotlib's point-in-polygon
    samples = metrics._resample(route, 0.25)
    inside = np.zeros(len(samples), bool)
    for fp in fps:
        inside |= MplPath(fp).contains_points(samples, radius=1e-9)
    assert got == pytest.approx(inside.mean(), abs=2.0 / len(samples))
    assert 0.05 < got < 0.95


def test_coverage_of_half_a_straight_route():
    route = np.array([[0.0, 0.0], [100.0, 0.0]])
    fp = np.array([[[-1, -5], [50, -5], [50, 5], [-1, 5]]], float)
    assert metrics.coverage(route, fp, spacing=0.1) == pytest.approx(0.5, abs=0.002)
    assert metrics.coverage(route, np.zeros((1, 4, 2)) + 500) == 0.0


def test_tracking_accuracy_closed_form():
    # a straight boundary on y = 0: the fraction of points with |y| <= 3
    line = np.array([[0.0, 0.0], [100.0, 0.0]])
    y = np.array([0.0, -1.0, 2.9, 3.0, -3.1, 7.0, 12.0, 0.5])
    pts = np.stack([np.linspace(10, 90, len(y)), y], axis=1)
    assert metrics.TRACKING_TOLERANCE_M == 3.0
    assert metrics.tracking_accuracy(pts, [line]) == 5 / 8
    assert metrics.tracking_accuracy(pts, [line], tolerance=0.0) == 1 / 8
    assert metrics.tracking_accuracy(pts, [line], tolerance=20.0) == 1.0
    # the nearest of two boundaries counts: with a second one at y = 10, y = 7 and 12 are on track
    assert metrics.tracking_accuracy(pts, [line, line + [0.0, 10.0]]) == 7 / 8
    with pytest.raises(ValueError, match="tolerance"):
        metrics.tracking_accuracy(pts, [line], tolerance=-1.0)
    with pytest.raises(ValueError, match="path"):
        metrics.tracking_accuracy(np.zeros((0, 2)), [line])


def test_tracking_accuracy_matches_dense_sampling_oracle():
    rng = np.random.default_rng(5)
    t = np.linspace(0, 3 * np.pi, 150)
    curve = np.stack([t * 12, 6 * np.sin(t)], axis=1)
    pts = rng.uniform([0, -12], [110, 12], size=(400, 2))
    ref = _dense_distance(curve, pts)
    for tol in (1.0, 3.0, 5.0):
        clear = np.abs(ref - tol) > 2e-3             # leave out points the oracle cannot settle
        got = metrics.tracking_accuracy(pts[clear], [curve], tolerance=tol)
        assert got == np.mean(ref[clear] <= tol)
        assert 0.05 < got < 0.95


def test_heading_error_on_a_circle():
    # boundary: a counter-clockwise circle; path on it with heading off by a fixed angle
    th = np.linspace(0, 2 * np.pi, 721)
    circle = np.stack([50 * np.cos(th), 50 * np.sin(th)], axis=1)
    ang = np.linspace(0.1, 6.0, 40)
    path = np.stack([50 * np.cos(ang), 50 * np.sin(ang)], axis=1)
    delta = 0.3
    headings = ang + np.pi / 2 + delta
    err = metrics.heading_error(path, headings, [circle])
    np.testing.assert_allclose(err, delta, atol=np.pi / 720)
    # flying it backwards is an error of pi, or 0 when direction is ignored
    back = metrics.heading_error(path, ang - np.pi / 2, [circle], undirected=True)
    np.testing.assert_allclose(back, 0.0, atol=np.pi / 720)


def test_ratios():
    assert metrics.failure_ratio(np.array([1, 1, 0, 1])) == 0.25
    assert metrics.intervention_ratio(np.array([True, False])) == 0.5
    with pytest.raises(ValueError, match="agent_ok"):
        metrics.failure_ratio(np.array([1, 2]))
    with pytest.raises(ValueError, match="intervening"):
        metrics.intervention_ratio(np.array([]))


def _line_map() -> Map:
    img = np.zeros((10, 10, 3), np.uint8)
    line = np.stack([np.linspace(0, 300, 301), np.zeros(301)], axis=1)
    return Map("line", img, 1.0, (line,), line, (Segment("a", 0.0, 150.0),
                                                  Segment("b", 150.0, 300.0)))


def test_monitor_warns_then_resets_to_the_last_checkpoint(caplog):
    m = _line_map()
    mon = metrics.OffCourseMonitor(m, threshold=10.0, grace=3.0, checkpoint_spacing=50.0)
    assert list(mon.checkpoints) == [0, 50, 100, 150, 200, 250]
    t = 0.0
    for x in np.arange(0, 130, 5.0):  # fly along the line to x = 125
        ev = mon.update(t, x, 1.0, heading=0.0)
        assert ev.status == "ok"
        t += 0.5
    assert mon.last_checkpoint == 100
    with caplog.at_level(logging.WARNING, logger="hardware.sim.metrics"):
        statuses = [mon.update(t + k * 0.5, 130.0, 20.0, heading=0.0) for k in range(8)]
    assert [e.status for e in statuses[:6]] == ["warning"] * 6
    assert statuses[6].status == "reset"
    assert statuses[6].reset_pose == pytest.approx((100.0, 0.0, 0.0))
    assert mon.n_resets == 1
    assert any("off course" in r.message for r in caplog.records)
    assert any("reset" in r.message for r in caplog.records)


def test_monitor_wrong_way_and_stall():
    m = _line_map()
    mon = metrics.OffCourseMonitor(m, threshold=10.0, grace=1.0)
    assert mon.update(0.0, 20.0, 0.0, heading=math.pi).status == "warning"
    assert mon.update(1.0, 19.0, 0.0, heading=math.pi).status == "reset"
    mon.reset()
    assert mon.update(0.0, 20.0, 0.0, stalled=True).status == "warning"
    assert mon.update(0.5, 20.0, 0.0).status == "ok"  # moving again: back on course
