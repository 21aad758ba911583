"""Terrain maps: determinism, exactness of the ground truth, loading from files."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hardware.sim import maps

LENGTH = 120.0


@pytest.fixture(scope="module")
def terrains() -> dict[str, maps.Map]:
    return {name: maps.generate(name, seed=3, length=LENGTH) for name in maps.TERRAINS}


def _column_y(poly: np.ndarray, x: np.ndarray) -> np.ndarray:
    order = np.argsort(poly[:, 0])
    return np.interp(x, poly[order, 0], poly[order, 1])


def _transitions(m: maps.Map, is_a: np.ndarray, poly: np.ndarray, band_px: int = 12
                 ) -> np.ndarray:
    """Per column, the world y where a boolean class flips near the polyline, minus truth.

    The class image is searched in a window of ``band_px`` rows around the polyline; the flip
    is placed halfway between the two pixel centres that differ.
    """
    h, w = m.shape
    mpp = m.metres_per_pixel
    u = np.arange(w)
    x = u * mpp
    inside = (x > poly[:, 0].min() + 1.0) & (x < poly[:, 0].max() - 1.0)
    errs = []
    for col in u[inside][::3]:
        y_true = _column_y(poly, np.array([col * mpp]))[0]
        v_true = (h - 1) - y_true / mpp
        lo, hi = int(v_true) - band_px, int(v_true) + band_px
        cls = is_a[lo:hi, col]
        flips = np.nonzero(cls[1:] != cls[:-1])[0]
        assert flips.size >= 1, f"no class change near the boundary in column {col}"
        k = flips[np.argmin(np.abs(lo + flips + 0.5 - v_true))]
        v_flip = lo + k + 0.5
        errs.append(v_flip - v_true)
    return np.array(errs) * mpp


def test_generation_is_deterministic():
    a = maps.generate("fjord", seed=7, length=80.0)
    b = maps.generate("fjord", seed=7, length=80.0)
    c = maps.generate("fjord", seed=8, length=80.0)
    assert np.array_equal(a.image, b.image)
    assert all(np.array_equal(p, q) for p, q in zip(a.boundaries, b.boundaries))
    assert np.array_equal(a.route, b.route)
    assert not np.array_equal(a.route, c.route)


def test_course_is_deterministic_and_chains_segments():
    a = maps.course(seed=2, segment_length=60.0)
    b = maps.course(seed=2, segment_length=60.0)
    assert np.array_equal(a.image, b.image)
    assert [s.terrain for s in a.segments] == ["highway", "forest_path", "coastline"]
    assert len(a.task_switches) == 2
    # contiguous segments of the requested lengths, covering the whole route
    lengths = [s.end - s.start for s in a.segments]
    np.testing.assert_allclose(lengths, 60.0, atol=0.3)
    assert a.segments[-1].end == pytest.approx(a.route_length)
    # each segment's ground truth starts where the segment starts on the route
    for i, sg in enumerate(a.segments):
        for b_ in a.segment_boundaries(i):
            x, y, _ = a.route_pose(sg.start)
            assert np.hypot(*(b_[0] - [x, y])) <= 5.0 + 1e-6


@pytest.mark.parametrize("seed", range(8))
def test_shortest_course_segments_hand_over_smoothly(seed):
    # with 20 m segments the 30 m hand-over between slope families used to be cut off by the
    # next segment, leaving a kink too sharp for the offset ground truth (seeds 0, 1, 4, 6)
    m = maps.course(seed=seed, segment_length=20.0)
    assert [s.terrain for s in m.segments] == ["highway", "forest_path", "coastline"]
    # turning radius along the route, from the heading change between 1 m chords: wider than
    # each segment's ground-truth offsets (highway edges 5 m, forest path edges 2 m out) and,
    # on the coastline, far from a kink
    pts = m.route[::4]                              # 0.25 m spacing -> 1 m
    heading = np.unwrap(np.arctan2(*np.diff(pts, axis=0).T[::-1]))
    radius = 1.0 / np.maximum(np.abs(np.diff(heading)), 1e-12)
    s = np.arange(1, len(radius) + 1, dtype=float)
    for sg, need in zip(m.segments, (5.0, 2.0, 1.0)):
        assert radius[(s >= sg.start) & (s <= sg.end)].min() > need, sg.terrain


def test_route_geometry(terrains):
    for name, m in terrains.items():
        assert m.route_length == pytest.approx(LENGTH, abs=0.05), name
        x0, y0, h0 = m.start_pose
        assert (x0, y0) == pytest.approx(tuple(m.route[0]))
        step = m.route[1] - m.route[0]
        assert h0 == pytest.approx(np.arctan2(step[1], step[0]))
        # the route stays on the map with room for a camera footprint around it
        w_m, h_m = m.extent
        assert m.route[:, 0].min() > 30 and m.route[:, 0].max() < w_m - 30
        assert m.route[:, 1].min() > 30 and m.route[:, 1].max() < h_m - 30


def test_world_map_round_trip(terrains):
    m = terrains["coastline"]
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 50, size=(20, 2))
    np.testing.assert_allclose(m.map_to_world(m.world_to_map(xy)), xy, atol=1e-12)
    A = m.world_to_map_affine()
    uv = xy @ A[:, :2].T + A[:, 2]
    np.testing.assert_allclose(uv, m.world_to_map(xy), atol=1e-12)
    # bottom-left pixel centre is the world origin, x grows to the right, y upwards
    np.testing.assert_allclose(m.world_to_map(np.array([0.0, 0.0])), [0, m.shape[0] - 1])


def test_coastline_waterline_is_the_ground_truth(terrains):
    m = terrains["coastline"]
    img = m.image.astype(int)
    water = img[..., 0] > img[..., 2] + 40  # blue well above red: an independent colour rule
    err = _transitions(m, water, m.boundaries[0])
    # rendered regions are sampled at pixel centres: within one pixel of the truth
    assert np.max(np.abs(err)) <= m.metres_per_pixel + 1e-9
    # water lies to the right of travel (below the curve here, since travel is eastwards)
    x = m.route[len(m.route) // 2]
    u, v = np.round(m.world_to_map(x)).astype(int)
    assert water[v + 8, u] and not water[v - 8, u]


def test_blurred_snow_edge_sits_on_the_ground_truth(terrains):
    m = terrains["snow_ice"]
    gray = cv2.cvtColor(m.image, cv2.COLOR_BGR2GRAY).astype(float)
    # a symmetric blur keeps the half-way level of a step on the step; the slow +-2 % drift of
    # brightness (about +-5 grey levels) against the edge's slope at its centre
    # (26 / (sqrt(2 pi) 1.2 m), about 9 levels per metre) may move it by up to ~0.6 m
    err = _transitions(m, gray < (210 + 236) / 2, m.boundaries[0], band_px=16)
    assert np.median(np.abs(err)) <= m.metres_per_pixel
    assert np.max(np.abs(err)) <= 1.2


def test_highway_road_edges_are_the_ground_truth(terrains):
    m = terrains["highway"]
    gray = cv2.cvtColor(m.image, cv2.COLOR_BGR2GRAY).astype(float)
    # asphalt (about 92) against the gravel shoulder (about 152); the white edge line lies
    # 0.3-0.6 m inside the road, so search only outwards from the asphalt
    assert len(m.boundaries) == 2
    for poly in m.boundaries:
        err = _transitions(m, gray < 122, poly, band_px=2)
        assert np.max(np.abs(err)) <= m.metres_per_pixel + 1e-9
    # the two edges are 10 m apart
    mid = len(m.boundaries[0]) // 2
    gap = np.min(np.hypot(*(m.boundaries[1] - m.boundaries[0][mid]).T))
    assert gap == pytest.approx(10.0, abs=0.05)


def test_forest_path_edges_are_parallel_offsets(terrains):
    m = terrains["forest_path"]
    left, right = m.boundaries
    # every vertex of one edge is 4 m from the other edge (offset curves of the guide)
    from hardware.sim.metrics import distance_to_boundaries

    d = distance_to_boundaries(left[5:-5], [right])
    np.testing.assert_allclose(d, 4.0, atol=0.01)
    # and the route runs half-way between them
    np.testing.assert_allclose(distance_to_boundaries(m.route[5:-5], [left]), 2.0, atol=0.01)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="unknown map"):
        maps.generate("moon")
    with pytest.raises(ValueError, match="length"):
        maps.coastline(length=5.0)
    with pytest.raises(ValueError, match="seed"):
        maps.coastline(seed=-1)
    with pytest.raises(ValueError, match="segment_length"):
        maps.course(segments=("highway", "fjord"), segment_length=[50.0])


def test_load_map_round_trip(tmp_path, terrains):
    m = terrains["fjord"]
    png = tmp_path / "fjord.png"
    cv2.imwrite(str(png), m.image)
    spec = {
        "metres_per_pixel": m.metres_per_pixel,
        "boundaries": [m.world_to_map(b).tolist() for b in m.boundaries],
        "route": m.world_to_map(m.route).tolist(),
        "segments": [{"terrain": "fjord", "boundary_type": "edge", "appearance": "hue"}],
    }
    js = tmp_path / "fjord.json"
    js.write_text(json.dumps(spec))
    got = maps.load_map(png, js)
    assert np.array_equal(got.image, m.image)
    np.testing.assert_allclose(got.boundaries[0], m.boundaries[0], atol=1e-9)
    np.testing.assert_allclose(got.route, m.route, atol=1e-9)
    assert got.route_length == pytest.approx(m.route_length)
    assert got.name == "fjord" and got.seed is None
    # metre units are taken as they are
    spec2 = {"metres_per_pixel": 0.5, "units": "metre", "boundaries": [[[1, 2], [3, 4]]]}
    js.write_text(json.dumps(spec2))
    got2 = maps.load_map(png, js)
    np.testing.assert_allclose(got2.boundaries[0], [[1, 2], [3, 4]])


@pytest.mark.parametrize("spec, key", [
    ({"boundaries": [[[0, 0], [1, 1]]]}, "metres_per_pixel"),
    ({"metres_per_pixel": -1, "boundaries": [[[0, 0], [1, 1]]]}, "metres_per_pixel"),
    ({"metres_per_pixel": 1}, "boundaries"),
    ({"metres_per_pixel": 1, "boundaries": [[[0, 0]]]}, r"boundaries\[0\]"),
    ({"metres_per_pixel": 1, "boundaries": [[[0, 0], [1, 1]]], "units": "feet"}, "units"),
    ({"metres_per_pixel": 1, "boundaries": [[[0, 0], [9, 0]]],
      "segments": [{"end": 4.0, "appearance": "sonar"}, {}]}, r"segments\[0\]"),
])
def test_load_map_names_the_bad_key(tmp_path, spec, key):
    png = tmp_path / "m.png"
    cv2.imwrite(str(png), np.zeros((20, 20, 3), np.uint8))
    js = tmp_path / "m.json"
    js.write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=key):
        maps.load_map(png, js)


def test_load_map_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        maps.load_map(tmp_path / "none.png", tmp_path / "none.json")
