"""Terrain maps for the planar simulator: an image, its scale and exact ground truth.

A :class:`Map` is what SightedTurtleSim (thesis §2.6.2) loads as its environment: a top-down
image of the terrain plus the metres each map pixel spans.  On top of that the simulator needs
what a satellite picture lacks, namely the *ground truth* of the study tasks (§3.3.3): the
terrain boundaries a perfect tracker would fly over, the course (``route``) whose coverage is
scored, and the task segments with their task-switch points.

Coordinates
-----------
World coordinates are metres with ``x`` to the east (image right) and ``y`` to the north (image
up); headings are radians counter-clockwise from ``+x``.  Map pixels use OpenCV's continuous
convention, integer coordinates at pixel centres: column ``u = x / mpp`` and row
``v = (H - 1) - y / mpp``.

Procedural terrains
-------------------
Every generated terrain is laid out along one smooth *guide curve* that is the graph of a
function ``y = f(x)``; its slope is a sum of sinusoids with random phases (a different family
per terrain, from nearly straight for the highway to strongly meandering for the coastline).
Because the guide is a graph over ``x``, every region of the picture is an interval per image
column between two *offset curves* (the guide shifted along its normal by a fixed lateral
distance), so the rendered regions coincide with the ground-truth polylines up to the sampling
of pixel centres.  Texture, distractors (parallel edges, side veins, tree crowns) and blur are
added afterwards and never move the labelled regions.  The same seed always produces the same
map, bit for bit.

A ``course`` chains several terrains along one guide curve; each terrain occupies an interval
of arc length and the junctions are the task-switch points.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

logger = logging.getLogger(__name__)

BOUNDARY_TYPES = ("edge", "strip")
APPEARANCE_TYPES = ("hue", "grayscale", "hue_value")

#: sampling step of the guide curve in metres (fine enough that linear interpolation between
#: samples is exact to well below a millimetre at the curvatures used here)
_FINE = 0.05
#: spacing of the stored ground-truth and route polylines, metres
_POLY_STEP = 0.25
#: shortest route length of one terrain or course segment, metres
MIN_SEGMENT_M = 20.0


# ----------------------------------------------------------------------------------------------
# the Map container
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Segment:
    """One task segment of a map's course.

    Attributes
    ----------
    terrain : str
        Terrain name (``"coastline"``, ``"highway"``, ...).
    start, end : float
        Arc-length interval of the route in metres, ``0 <= start < end``.
    boundary_type : str
        ``"edge"`` (one contour, e.g. a shoreline) or ``"strip"`` (a band with two contours,
        e.g. a road), the tracker's T_b that suits the segment.
    appearance : str
        Appearance type T_a that suits the segment: ``"hue"``, ``"grayscale"`` or ``"hue_value"``.
    """

    terrain: str
    start: float
    end: float
    boundary_type: str = "edge"
    appearance: str = "hue"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.start) and np.isfinite(self.end) and 0 <= self.start < self.end):
            raise ValueError(f"segment {self.terrain!r}: need 0 <= start < end, got "
                             f"start={self.start}, end={self.end}")
        if self.boundary_type not in BOUNDARY_TYPES:
            raise ValueError(f"segment {self.terrain!r}: boundary_type must be one of "
                             f"{BOUNDARY_TYPES}, got {self.boundary_type!r}")
        if self.appearance not in APPEARANCE_TYPES:
            raise ValueError(f"segment {self.terrain!r}: appearance must be one of "
                             f"{APPEARANCE_TYPES}, got {self.appearance!r}")


def _frozen_polyline(points: np.ndarray, name: str) -> np.ndarray:
    arr = np.array(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 2:
        raise ValueError(f"{name}: expected an (n >= 2, 2) array of points, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains non-finite coordinates")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Map:
    """A terrain image with its scale and ground truth.

    Attributes
    ----------
    name : str
        Terrain or file name.
    image : ndarray, shape (H, W, 3), uint8
        BGR picture of the terrain seen from above (read-only).
    metres_per_pixel : float
        Ground size of one map pixel.
    boundaries : tuple of ndarray, each shape (n_i, 2), float64
        Ground-truth boundary polylines in world metres ``(x, y)``: the contours a perfect
        tracker follows (both edges of a road, the waterline of a coast).
    route : ndarray, shape (m, 2), float64
        The course in travel order, world metres; coverage is scored on it and the vehicle
        starts at its first point heading along it.
    segments : tuple of Segment
        Task segments covering ``[0, route length]`` in order; junctions are task switches.
    seed : int or None
        Seed of a generated map (None for a loaded one).
    boundary_segments : tuple of int
        Index of the segment each boundary belongs to (same length as ``boundaries``); empty
        means every boundary belongs to every segment.
    """

    name: str
    image: np.ndarray
    metres_per_pixel: float
    boundaries: tuple[np.ndarray, ...]
    route: np.ndarray
    segments: tuple[Segment, ...]
    seed: int | None = None
    boundary_segments: tuple[int, ...] = ()
    _route_s: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"map {self.name!r}: image must be (H, W, 3) uint8 BGR, got "
                             f"shape {img.shape} dtype {img.dtype}")
        img = np.array(img, order="C", copy=True)  # never freeze the caller's array
        img.setflags(write=False)
        object.__setattr__(self, "image", img)
        mpp = float(self.metres_per_pixel)
        if not (np.isfinite(mpp) and mpp > 0):
            raise ValueError(f"map {self.name!r}: metres_per_pixel must be positive, got {mpp}")
        object.__setattr__(self, "metres_per_pixel", mpp)
        if len(self.boundaries) == 0:
            raise ValueError(f"map {self.name!r}: boundaries must hold at least one polyline")
        bnd = tuple(_frozen_polyline(b, f"map {self.name!r} boundaries[{k}]")
                    for k, b in enumerate(self.boundaries))
        object.__setattr__(self, "boundaries", bnd)
        route = _frozen_polyline(self.route, f"map {self.name!r} route")
        object.__setattr__(self, "route", route)
        steps = np.hypot(*np.diff(route, axis=0).T)
        if np.any(steps <= 0):
            raise ValueError(f"map {self.name!r}: route has repeated consecutive points")
        s = np.concatenate([[0.0], np.cumsum(steps)])
        s.setflags(write=False)
        object.__setattr__(self, "_route_s", s)
        segs = tuple(self.segments)
        if not segs:
            raise ValueError(f"map {self.name!r}: segments must not be empty")
        if abs(segs[0].start) > 1e-9:
            raise ValueError(f"map {self.name!r}: segments[0] must start at 0")
        for k in range(1, len(segs)):
            if abs(segs[k].start - segs[k - 1].end) > 1e-6:
                raise ValueError(f"map {self.name!r}: segments[{k}] starts at {segs[k].start} "
                                 f"but segments[{k - 1}] ends at {segs[k - 1].end}")
        if abs(segs[-1].end - s[-1]) > max(1e-6, 1e-6 * s[-1]):
            raise ValueError(f"map {self.name!r}: last segment ends at {segs[-1].end} but the "
                             f"route is {s[-1]:.6f} m long")
        object.__setattr__(self, "segments", segs)
        bs = tuple(int(i) for i in self.boundary_segments)
        if bs and (len(bs) != len(bnd) or min(bs) < 0 or max(bs) >= len(segs)):
            raise ValueError(f"map {self.name!r}: boundary_segments must give a segment index "
                             f"in [0, {len(segs)}) for each of the {len(bnd)} boundaries")
        object.__setattr__(self, "boundary_segments", bs)

    # geometry ---------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the image in pixels."""
        return self.image.shape[0], self.image.shape[1]

    @property
    def extent(self) -> tuple[float, float]:
        """World size ``(width, height)`` in metres spanned by the pixel centres."""
        h, w = self.shape
        return (w - 1) * self.metres_per_pixel, (h - 1) * self.metres_per_pixel

    def world_to_map(self, xy: np.ndarray) -> np.ndarray:
        """World metres ``(..., 2)`` to continuous map pixel coordinates ``(u, v)``."""
        xy = np.asarray(xy, dtype=np.float64)
        u = xy[..., 0] / self.metres_per_pixel
        v = (self.shape[0] - 1) - xy[..., 1] / self.metres_per_pixel
        return np.stack([u, v], axis=-1)

    def map_to_world(self, uv: np.ndarray) -> np.ndarray:
        """Continuous map pixel coordinates ``(..., 2)`` to world metres ``(x, y)``."""
        uv = np.asarray(uv, dtype=np.float64)
        x = uv[..., 0] * self.metres_per_pixel
        y = ((self.shape[0] - 1) - uv[..., 1]) * self.metres_per_pixel
        return np.stack([x, y], axis=-1)

    def world_to_map_affine(self) -> np.ndarray:
        """The (2, 3) affine matrix taking world ``(x, y, 1)`` to map pixels ``(u, v)``."""
        k = 1.0 / self.metres_per_pixel
        return np.array([[k, 0.0, 0.0], [0.0, -k, self.shape[0] - 1.0]])

    # the course -------------------------------------------------------------------------------
    @property
    def route_length(self) -> float:
        """Arc length of the route in metres."""
        return float(self._route_s[-1])

    @property
    def route_arclength(self) -> np.ndarray:
        """Cumulative arc length at each route vertex, shape (m,)."""
        return self._route_s

    def route_pose(self, s: float) -> tuple[float, float, float]:
        """Position and tangent heading ``(x, y, heading)`` at arc length ``s`` of the route."""
        rs = self._route_s
        if not (np.isfinite(s) and 0 <= s <= rs[-1]):
            raise ValueError(f"s must lie in [0, {rs[-1]:.3f}], got {s}")
        k = int(np.clip(np.searchsorted(rs, s, side="right") - 1, 0, len(rs) - 2))
        a, b = self.route[k], self.route[k + 1]
        t = (s - rs[k]) / (rs[k + 1] - rs[k])
        p = a + t * (b - a)
        return float(p[0]), float(p[1]), float(np.arctan2(b[1] - a[1], b[0] - a[0]))

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """Where a session starts: the first route point, heading along the route."""
        return self.route_pose(0.0)

    @property
    def task_switches(self) -> np.ndarray:
        """Arc lengths of the task-switch points (starts of all segments but the first)."""
        return np.array([sg.start for sg in self.segments[1:]], dtype=np.float64)

    def segment_boundaries(self, i: int) -> tuple[np.ndarray, ...]:
        """Ground-truth polylines of segment ``i``."""
        if not 0 <= i < len(self.segments):
            raise ValueError(f"segment index {i} out of range [0, {len(self.segments)})")
        if not self.boundary_segments:
            return self.boundaries
        return tuple(b for b, k in zip(self.boundaries, self.boundary_segments) if k == i)

    def segment_index(self, s: float | np.ndarray) -> np.ndarray | int:
        """Index of the segment containing route arc length ``s`` (clamped to the ends)."""
        starts = np.array([sg.start for sg in self.segments])
        idx = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(starts) - 1)
        return int(idx) if np.ndim(idx) == 0 else idx


# ----------------------------------------------------------------------------------------------
# the guide curve
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Guide:
    """Densely sampled guide curve ``y = f(x)`` with slope and arc length per sample."""

    x: np.ndarray
    y: np.ndarray
    slope: np.ndarray
    s: np.ndarray  # arc length measured from x = 0 (negative before)

    def offset(self, w: float) -> tuple[np.ndarray, np.ndarray]:
        """Samples of the curve shifted by ``w`` metres along its left normal."""
        c = 1.0 / np.sqrt(1.0 + self.slope**2)
        return self.x - w * self.slope * c, self.y + w * c

    def offset_at(self, w: float, xq: np.ndarray) -> np.ndarray:
        """``y`` of the offset curve at abscissae ``xq`` (it stays a graph for small ``w``)."""
        xo, yo = self.offset(w)
        near = np.nonzero((xo >= xq.min() - 1.0) & (xo <= xq.max() + 1.0))[0]
        lo, hi = int(near[0]), int(near[-1]) + 1
        if np.any(np.diff(xo[lo:hi]) <= 0):
            raise RuntimeError(f"offset {w} m exceeds the guide's radius of curvature")
        return np.interp(xq, xo[lo:hi], yo[lo:hi])

    def polyline(self, w: float, s0: float, s1: float) -> np.ndarray:
        """World polyline of the offset curve ``w`` for guide arc length ``[s0, s1]``."""
        xo, yo = self.offset(w)
        n = max(2, int(np.ceil((s1 - s0) / _POLY_STEP)) + 1)
        sq = np.linspace(s0, s1, n)
        return np.stack([np.interp(sq, self.s, xo), np.interp(sq, self.s, yo)], axis=1)


def _slope_family(rng: np.random.Generator, amplitude: float, wavelengths: tuple[float, float],
                  n_harmonics: int) -> Callable[[np.ndarray], np.ndarray]:
    """A random slope function: a sum of sinusoids with total amplitude ``amplitude``."""
    lam = rng.uniform(wavelengths[0], wavelengths[1], size=n_harmonics)
    weights = rng.uniform(0.5, 1.0, size=n_harmonics)
    amps = amplitude * weights / weights.sum()
    phase = rng.uniform(0.0, 2 * np.pi, size=n_harmonics)

    def g(x: np.ndarray) -> np.ndarray:
        return np.sum(amps[:, None] * np.sin(2 * np.pi * x[None, :] / lam[:, None]
                                             + phase[:, None]), axis=0)

    return g


def _build_guide(rng: np.random.Generator, slopes: Sequence[Callable[[np.ndarray], np.ndarray]],
                 lengths: Sequence[float], margin: float, blend: float
                 ) -> tuple[_Guide, list[float], list[float]]:
    """Chain slope functions over arc-length intervals into one guide curve.

    Returns the guide, the arc-length boundaries of the segments (``len(lengths) + 1`` values
    from 0 to the total) and the abscissae where each segment starts.
    """
    xs_parts: list[np.ndarray] = []
    g_parts: list[np.ndarray] = []
    x_starts: list[float] = []
    # the part before x = 0 belongs to the first segment (rendered, not scored)
    xpre = np.arange(-margin, 0.0, _FINE)
    xs_parts.append(xpre)
    g_parts.append(slopes[0](xpre))
    x0 = 0.0
    for k, (gk, length) in enumerate(zip(slopes, lengths)):
        x_starts.append(x0)
        xk = x0 + np.arange(0.0, length + (margin if k == len(lengths) - 1 else 0.0) + _FINE,
                            _FINE)
        gk_val = gk(xk)
        if k > 0:
            # smooth hand-over from the previous family over ``blend`` metres of x, shortened
            # on a short segment so the hand-over ends inside it (a segment ends at x no
            # sooner than 0.4 of its length for the slopes used here, |slope| <= 2); a hand-over
            # cut off by the next segment would leave a kink in the guide
            t = np.clip((xk - x0) / min(blend, 0.4 * length), 0.0, 1.0)
            w = t * t * (3 - 2 * t)
            gk_val = (1 - w) * slopes[k - 1](xk) + w * gk_val
        ds = np.sqrt(1.0 + gk_val**2) * _FINE
        s_local = np.concatenate([[0.0], np.cumsum(ds[:-1])])
        keep = s_local < (length if k < len(lengths) - 1 else length + margin)
        xk, gk_val = xk[keep], gk_val[keep]
        x0 = float(xk[-1] + _FINE)
        xs_parts.append(xk)
        g_parts.append(gk_val)
    x = np.concatenate(xs_parts)
    g = np.concatenate(g_parts)
    # integrate slope to height (trapezoid) and slope-weighted step to arc length
    dy = 0.5 * (g[1:] + g[:-1]) * np.diff(x)
    y = np.concatenate([[0.0], np.cumsum(dy)])
    ds = np.hypot(np.diff(x), dy)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    i0 = int(np.searchsorted(x, 0.0))
    s = s - s[i0]
    y = y - y[i0]
    s_bounds = [0.0] + [float(np.interp(xs, x, s)) for xs in x_starts[1:]]
    s_bounds.append(s_bounds[-1] + float(lengths[-1]))
    return _Guide(x=x, y=y, slope=g, s=s), s_bounds, x_starts


# ----------------------------------------------------------------------------------------------
# rendering helpers
# ----------------------------------------------------------------------------------------------


class _Canvas:
    """A column range of the map being painted, with the guide's per-column geometry."""

    def __init__(self, guide: _Guide, X: np.ndarray, Y: np.ndarray, mpp: float):
        self.guide = guide
        self.X = X  # (nc,) world x of each column
        self.Y = Y  # (H,) world y of each row
        self.mpp = mpp
        self.fy = np.interp(X, guide.x, guide.y)
        slope = np.interp(X, guide.x, guide.slope)
        self.cos = 1.0 / np.sqrt(1.0 + slope**2)
        self.s = np.interp(X, guide.x, guide.s)  # guide arc length per column
        self._cache: dict[float, np.ndarray] = {}
        self._lateral: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.Y.size, self.X.size

    def edge(self, w: float) -> np.ndarray:
        """Per-column ``y`` of the offset curve ``w`` (shape (nc,))."""
        if w not in self._cache:
            self._cache[w] = self.guide.offset_at(w, self.X)
        return self._cache[w]

    def left_of(self, w: float) -> np.ndarray:
        """Mask (H, nc) of points lying left of (north of) offset curve ``w``."""
        return self.Y[:, None] > self.edge(w)[None, :]

    def band(self, w0: float, w1: float) -> np.ndarray:
        """Mask of the band between offset curves ``w0 < w1``."""
        return self.left_of(w0) & ~self.left_of(w1)

    def band_approx(self, w0: float, w1: float) -> np.ndarray:
        """Like :meth:`band` but from the first-order lateral field (for far distractors)."""
        d = self.lateral()
        return (d > w0) & (d <= w1)

    def lateral(self) -> np.ndarray:
        """Approximate signed lateral distance to the guide (first order), for texturing."""
        if self._lateral is None:
            self._lateral = ((self.Y[:, None] - self.fy[None, :])
                             * self.cos[None, :]).astype(np.float32)
        return self._lateral

    def world_to_px(self, xy: np.ndarray) -> np.ndarray:
        """World metres to pixel coordinates of this canvas (for cv2 drawing)."""
        u = (xy[..., 0] - self.X[0]) / self.mpp
        v = (self.Y[0] - xy[..., 1]) / self.mpp
        return np.stack([u, v], axis=-1)


def _noise(rng: np.random.Generator, shape: tuple[int, int], scale_px: float) -> np.ndarray:
    """Smooth zero-mean, unit-variance value noise with feature size ``scale_px`` pixels."""
    h, w = shape
    scale = max(float(scale_px), 1.0)
    gh, gw = int(np.ceil(h / scale)) + 3, int(np.ceil(w / scale)) + 3
    grid = rng.standard_normal((gh, gw)).astype(np.float32)
    big = cv2.resize(grid, (int(np.ceil(gw * scale)), int(np.ceil(gh * scale))),
                     interpolation=cv2.INTER_CUBIC)
    out = big[int(scale):int(scale) + h, int(scale):int(scale) + w]
    sd = float(out.std())
    return (out - out.mean()) / (sd if sd > 0 else 1.0)


def _fill(mask: np.ndarray, img: np.ndarray, colour: np.ndarray) -> None:
    img[mask] = colour[mask] if colour.ndim == 3 else colour


def _shade(base_bgr: Sequence[float], gain: np.ndarray, jitter: np.ndarray | None = None
           ) -> np.ndarray:
    """Colour field ``base * gain (+ jitter)``, shape (H, nc, 3) float32."""
    out = np.asarray(base_bgr, dtype=np.float32)[None, None, :] * gain[..., None]
    if jitter is not None:
        out = out + jitter[..., None]
    return out


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return a * (1 - t[..., None]) + b * t[..., None]


def _scale(metres: float, mpp: float) -> float:
    return metres / mpp


def _polyline_px(cv: _Canvas, pts: np.ndarray) -> np.ndarray:
    return np.round(cv.world_to_px(pts) * 16).astype(np.int32).reshape(-1, 1, 2)


# ----------------------------------------------------------------------------------------------
# terrain styles
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Style:
    name: str
    boundary_type: str
    appearance: str
    slope_amplitude: float
    wavelengths: tuple[float, float]
    n_harmonics: int
    truth_offsets: tuple[float, ...]
    render: Callable[[_Canvas, np.random.Generator], np.ndarray]


def _render_coastline(cv: _Canvas, rng: np.random.Generator) -> np.ndarray:
    # water (right of the shoreline) vs land; the land's brightness straddles the water's so
    # only hue separates the two
    shape = cv.shape
    mpp = cv.mpp
    d = cv.lateral()
    water = ~cv.left_of(0.0)
    n_big = _noise(rng, shape, _scale(25, mpp))
    n_mid = _noise(rng, shape, _scale(6, mpp))
    n_fine = _noise(rng, shape, _scale(0.8, mpp))
    patch = _noise(rng, shape, _scale(18, mpp))
    green = _shade((62, 122, 82), 1.0 + 0.28 * n_mid + 0.08 * n_fine)
    brown = _shade((70, 104, 132), 1.0 + 0.28 * n_mid + 0.08 * n_fine)
    land = _mix(green, brown, np.clip(0.5 + 0.6 * patch, 0, 1))
    deep = _shade((168, 112, 44), 1.0 + 0.06 * n_big + 0.03 * n_fine)
    shallow = _shade((165, 122, 62), 1.0 + 0.04 * n_fine)
    water_img = _mix(deep, shallow, np.exp(-np.abs(d) / 3.0).astype(np.float32))
    img = np.where(water[..., None], water_img, land)
    return img


def _render_fjord(cv: _Canvas, rng: np.random.Generator) -> np.ndarray:
    # dark water against dark conifers and grey rock; narrow side veins (streams) cut into the
    # land from the shore and compete with the waterline
    shape = cv.shape
    mpp = cv.mpp
    water = ~cv.left_of(0.0)
    n_mid = _noise(rng, shape, _scale(5, mpp))
    n_fine = _noise(rng, shape, _scale(0.7, mpp))
    rock_t = np.clip(0.5 + 0.7 * _noise(rng, shape, _scale(15, mpp)), 0, 1)
    conifer = _shade((42, 78, 46), 1.0 + 0.3 * n_mid + 0.12 * n_fine)
    rock = _shade((118, 122, 128), 1.0 + 0.18 * n_mid + 0.1 * n_fine)
    land = _mix(conifer, rock, rock_t * 0.8)
    water_img = _shade((112, 82, 30), 1.0 + 0.06 * _noise(rng, shape, _scale(20, mpp))
                       + 0.03 * n_fine)
    img = np.where(water[..., None], water_img, land)
    # side veins: tapering streams leaving the shore into the land at an oblique angle
    vein_layer = np.zeros(shape, np.uint8)
    g = cv.guide
    s_lo, s_hi = float(cv.s[0]), float(cv.s[-1])
    s_v = s_lo + rng.uniform(10, 30)
    while s_v < s_hi:
        x0 = np.interp(s_v, g.s, g.x)
        y0 = np.interp(s_v, g.s, g.y)
        tang = np.arctan(np.interp(s_v, g.s, g.slope))
        lean = rng.uniform(np.deg2rad(35), np.deg2rad(70))
        # into the land (left of travel), leaning forwards or backwards
        ang = tang + (lean if rng.uniform() < 0.5 else np.pi - lean)
        length = rng.uniform(8, 20)
        width0 = rng.uniform(2.0, 3.5)
        bend = rng.uniform(-0.025, 0.025)  # curvature of the stream, 1/m
        n = 24
        t = np.linspace(-2.0, length, n)
        heading = ang + bend * np.maximum(t, 0.0)
        steps = np.diff(t)
        px = x0 + np.concatenate([[t[0] * np.cos(ang)],
                                  t[0] * np.cos(ang) + np.cumsum(steps * np.cos(heading[1:]))])
        py = y0 + np.concatenate([[t[0] * np.sin(ang)],
                                  t[0] * np.sin(ang) + np.cumsum(steps * np.sin(heading[1:]))])
        pts = cv.world_to_px(np.stack([px, py], axis=1))
        for k in range(n - 1):
            wk = width0 * (1.0 - 0.75 * k / (n - 2))
            a = np.round(pts[k] * 16).astype(int)
            b = np.round(pts[k + 1] * 16).astype(int)
            cv2.line(vein_layer, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 255,
                     thickness=max(1, round(wk / mpp)), lineType=cv2.LINE_8, shift=4)
        s_v += rng.uniform(25, 50)
    vein = (vein_layer > 0) & ~water
    img[vein] = water_img[vein]
    return img


def _render_highway(cv: _Canvas, rng: np.random.Generator) -> np.ndarray:
    # a grey two-lane road (strip: edges at +-5 m) through harvested stubble fields of nearly
    # the same hue but much brighter; farther out, green and yellow crops, a dark hedgerow and
    # a dirt service road all run parallel and compete with the road edges
    shape = cv.shape
    mpp = cv.mpp
    d = cv.lateral()
    n_fine = _noise(rng, shape, _scale(0.6, mpp))
    n_mid = _noise(rng, shape, _scale(8, mpp))
    rows = np.sin(2 * np.pi * d / 1.6).astype(np.float32)  # crop rows along the road
    tex = 1.0 + 0.04 * n_mid + 0.06 * rows + 0.05 * n_fine
    stubble = _shade((122, 160, 190), tex)
    green = _shade((90, 180, 120), tex)
    yellow = _shade((84, 168, 190), tex)
    img = stubble
    fields = [(-60.0, -32.0, green), (-32.0, -28.0, None), (-28.0, -14.0, green),
              (13.0, 26.0, green), (30.0, 40.0, yellow), (40.0, 60.0, stubble)]
    for w0, w1, col in fields:
        m = cv.band_approx(w0, w1)
        if col is None:  # service road (dirt)
            col = _shade((98, 128, 150), 1.0 + 0.08 * n_fine)
        _fill(m, img, col)
    hedge = cv.band_approx(26.0, 30.0)
    crowns = _noise(rng, shape, _scale(1.5, mpp))
    _fill(hedge, img, _shade((40, 78, 50), 1.0 + 0.25 * crowns))
    shoulder = cv.band(-6.5, -5.0) | cv.band(5.0, 6.5)
    _fill(shoulder, img, _shade((140, 152, 162), 1.0 + 0.07 * n_fine))
    road = cv.band(-5.0, 5.0)
    # asphalt with a faint warm cast, the hue of the stubble next to it
    asphalt = _shade((86, 91, 97), 1.0 + 0.05 * n_fine + 0.03 * n_mid)
    for ch in range(3):
        asphalt[..., ch] += 2.0 * _noise(rng, shape, _scale(0.5, mpp))
    _fill(road, img, asphalt)
    white = np.array((225, 228, 230), np.float32)
    edge_lines = cv.band(-4.7, -4.4) | cv.band(4.4, 4.7)
    img[edge_lines] = white
    dashes = (np.mod(cv.s, 9.0) < 3.0)[None, :]
    centre = cv.band(-0.15, 0.15) & dashes
    img[centre] = white
    return img


def _render_forest(cv: _Canvas, rng: np.random.Generator) -> np.ndarray:
    # a narrow tan dirt path (strip: edges at +-2 m) through dark canopy with brown forest-floor
    # gaps (same hue as the path, darker); tree crowns overhang and hide parts of the path
    shape = cv.shape
    mpp = cv.mpp
    n_fine = _noise(rng, shape, _scale(0.5, mpp))
    n_mid = _noise(rng, shape, _scale(3, mpp))
    canopy = _shade((38, 84, 42), 1.0 + 0.22 * n_mid + 0.1 * n_fine)
    gaps = _noise(rng, shape, _scale(9, mpp)) > 0.3
    floor = _shade((46, 70, 96), 1.0 + 0.15 * n_mid + 0.1 * n_fine)
    img = np.where(gaps[..., None], floor, canopy)
    path = cv.band(-2.0, 2.0)
    _fill(path, img, _shade((78, 148, 198), 1.0 + 0.07 * n_mid + 0.06 * n_fine))
    # crowns of trees growing beside the path overhang it and hide part of its width (and now
    # and then all of it, where crowns from both sides meet); they reuse the canopy texture
    crown_mask = np.zeros(shape, np.uint8)
    g = cv.guide
    s_lo, s_hi = float(cv.s[0]), float(cv.s[-1])
    n_crowns = int((s_hi - s_lo) / 2.5)
    s_c = rng.uniform(s_lo, s_hi, n_crowns)
    lat = rng.choice([-1.0, 1.0], n_crowns) * rng.uniform(2.6, 6.5, n_crowns)
    rad = rng.uniform(2.0, 4.0, n_crowns)
    sl = np.interp(s_c, g.s, g.slope)
    c = 1.0 / np.sqrt(1.0 + sl**2)
    xc = np.interp(s_c, g.s, g.x) - lat * sl * c
    yc = np.interp(s_c, g.s, g.y) + lat * c
    centres = cv.world_to_px(np.stack([xc, yc], axis=1))
    for (cu, cvv), r in zip(centres, rad):
        cv2.circle(crown_mask, (round(cu * 16), round(cvv * 16)), round(r / mpp * 16), 255,
                   thickness=-1, lineType=cv2.LINE_8, shift=4)
    # soft crown rims: darker towards the edge of each crown
    rim = cv2.GaussianBlur(crown_mask.astype(np.float32) / 255.0, (0, 0), 0.6 / mpp)
    crowns = crown_mask > 0
    crown_img = canopy * (0.8 + 0.35 * rim)[..., None]
    img[crowns] = crown_img[crowns]
    return img


def _render_snow(cv: _Canvas, rng: np.random.Generator) -> np.ndarray:
    # low-contrast grey ice (right of the edge) against snow, blurred; both are colourless, and
    # a faint tint of the light wanders over the scene regardless of the edge, so hue only
    # sees the tint
    shape = cv.shape
    mpp = cv.mpp
    ice = ~cv.left_of(0.0)
    n_big = _noise(rng, shape, _scale(20, mpp))
    n_fine = _noise(rng, shape, _scale(0.6, mpp))
    snow_img = _shade((236, 236, 236), 1.0 + 0.02 * n_big, 7.0 * n_fine)
    ice_img = _shade((210, 210, 210), 1.0 + 0.02 * n_big, 7.0 * n_fine)
    img = np.where(ice[..., None], ice_img, snow_img)
    tint_b = _noise(rng, shape, _scale(12, mpp))
    tint_r = _noise(rng, shape, _scale(12, mpp))
    img[..., 0] += 4.0 * tint_b
    img[..., 2] += 4.0 * tint_r
    sigma = 1.2 / mpp
    return cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, sigmaY=sigma)


STYLES: dict[str, _Style] = {
    "coastline": _Style("coastline", "edge", "hue", 2.0, (60.0, 160.0), 4, (0.0,),
                        _render_coastline),
    "highway": _Style("highway", "strip", "grayscale", 0.10, (600.0, 1200.0), 2, (-5.0, 5.0),
                      _render_highway),
    "forest_path": _Style("forest_path", "strip", "hue_value", 0.45, (90.0, 200.0), 3, (-2.0, 2.0),
                          _render_forest),
    "fjord": _Style("fjord", "edge", "hue", 0.6, (100.0, 250.0), 3, (0.0,), _render_fjord),
    "snow_ice": _Style("snow_ice", "edge", "grayscale", 0.5, (100.0, 300.0), 3, (0.0,),
                       _render_snow),
}

#: terrain names accepted by :func:`generate`, plus ``"course"``
TERRAINS: tuple[str, ...] = tuple(STYLES)


# ----------------------------------------------------------------------------------------------
# generators
# ----------------------------------------------------------------------------------------------


def _build(name: str, seed: int, parts: Sequence[tuple[str, float]], metres_per_pixel: float,
           margin: float, blend: float = 10.0, wedge: float = 1.5) -> Map:
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not (np.isfinite(metres_per_pixel) and metres_per_pixel > 0):
        raise ValueError(f"metres_per_pixel must be positive, got {metres_per_pixel}")
    if not (np.isfinite(margin) and margin >= 10.0):
        raise ValueError(f"margin must be at least 10 m, got {margin}")
    for terrain, length in parts:
        if terrain not in STYLES:
            raise ValueError(f"unknown terrain {terrain!r}; choose from {TERRAINS}")
        if not (np.isfinite(length) and length >= MIN_SEGMENT_M):
            raise ValueError(f"length of {terrain!r} must be at least {MIN_SEGMENT_M:g} m, "
                             f"got {length:g}")
    seeds = np.random.SeedSequence(int(seed)).spawn(1 + len(parts))
    rng_guide = np.random.default_rng(seeds[0])
    styles = [STYLES[t] for t, _ in parts]
    slopes = [_slope_family(rng_guide, st.slope_amplitude, st.wavelengths, st.n_harmonics)
              for st in styles]
    guide, s_bounds, _ = _build_guide(rng_guide, slopes, [ln for _, ln in parts],
                                             margin, blend=30.0)
    mpp = float(metres_per_pixel)
    # canvas: world x in [-margin, x_end + margin], y around the guide
    x_lo, x_hi = -margin, float(guide.x[-1])
    y_lo = float(guide.y.min()) - margin
    y_hi = float(guide.y.max()) + margin
    W = int(np.ceil((x_hi - x_lo) / mpp)) + 1
    H = int(np.ceil((y_hi - y_lo) / mpp)) + 1
    # shift the world so that the map's bottom-left pixel centre is the origin
    dx, dy = -x_lo, -y_lo
    guide = _Guide(x=guide.x + dx, y=guide.y + dy, slope=guide.slope, s=guide.s)
    X_all = np.arange(W) * mpp
    Y_all = (H - 1 - np.arange(H)) * mpp
    img = np.zeros((H, W, 3), np.float32)
    # each terrain after the first takes over along a V-shaped seam: it appears first far to the
    # sides and closes in on the route, reaching it at the task-switch point, so the seam never
    # crosses the camera view square on (which a tracker would follow as a boundary)
    d_max = (H - 1) * mpp
    s_cols = np.interp(X_all, guide.x, guide.s)
    for k, st in enumerate(styles):
        s_lo = -np.inf if k == 0 else s_bounds[k] - wedge * d_max - blend
        s_hi = np.inf if k == len(styles) - 1 else s_bounds[k + 1] + blend
        cols = np.nonzero((s_cols >= s_lo) & (s_cols <= s_hi))[0]
        if cols.size == 0:
            continue
        c0, c1 = int(cols[0]), int(cols[-1]) + 1
        cv = _Canvas(guide, X_all[c0:c1], Y_all, mpp)
        part = st.render(cv, np.random.default_rng(seeds[1 + k]))
        if k == 0:
            img[:, c0:c1] = part
            continue
        u = ((cv.s[None, :] - s_bounds[k]) + wedge * np.abs(cv.lateral())) / blend + 0.5
        u = np.clip(u, 0.0, 1.0)
        alpha = (u * u * (3 - 2 * u))[..., None]
        img[:, c0:c1] = img[:, c0:c1] * (1 - alpha) + part * alpha
    image = np.clip(np.rint(img), 0, 255).astype(np.uint8)

    boundaries: list[np.ndarray] = []
    owner: list[int] = []
    segments: list[Segment] = []
    for k, st in enumerate(styles):
        s0, s1 = s_bounds[k], s_bounds[k + 1]
        for w in st.truth_offsets:
            boundaries.append(guide.polyline(w, s0, s1))
            owner.append(k)
        segments.append(Segment(st.name, s0, s1, st.boundary_type, st.appearance))
    route = guide.polyline(0.0, 0.0, s_bounds[-1])
    # recompute the end from the polyline so segments and route agree to rounding
    rs = float(np.sum(np.hypot(*np.diff(route, axis=0).T)))
    last = segments[-1]
    segments[-1] = Segment(last.terrain, last.start, rs, last.boundary_type, last.appearance)
    logger.debug("generated %s: %dx%d px, route %.1f m", name, W, H, rs)
    return Map(name=name, image=image, metres_per_pixel=mpp, boundaries=tuple(boundaries),
               route=route, segments=tuple(segments), seed=int(seed),
               boundary_segments=tuple(owner))


def coastline(seed: int = 0, length: float = 400.0, metres_per_pixel: float = 0.25,
              margin: float = 60.0) -> Map:
    """A strongly meandering shoreline: water (blue) to the right of travel, land to the left.

    Land is a patchwork of green and brown whose brightness straddles the water's, so the
    boundary is visible in hue but not in grayscale.  Edge boundary; ground truth is the
    waterline.

    Parameters
    ----------
    seed : int
        Seed of the layout and textures; equal seeds give identical maps.
    length : float
        Route length in metres (at least 20).
    metres_per_pixel : float
        Map resolution.
    margin : float
        Extra terrain in metres around the route (keeps the camera on the map).
    """
    return _build("coastline", seed, [("coastline", length)], metres_per_pixel, margin)


def highway(seed: int = 0, length: float = 400.0, metres_per_pixel: float = 0.25,
            margin: float = 60.0) -> Map:
    """A nearly straight grey road (10 m, strip) among crop fields with competing parallel edges.

    Ground truth is the two asphalt edges at +-5 m from the centreline.  The road runs through
    bright stubble of nearly its own hue; crop borders (-14 m, +13 m), a dark hedgerow
    (+26..30 m) and a dirt service road (-32..-28 m) run parallel to it.  Grayscale isolates the
    road; hue sees only the crop borders.
    Parameters as for :func:`coastline`.
    """
    return _build("highway", seed, [("highway", length)], metres_per_pixel, margin)


def forest_path(seed: int = 0, length: float = 400.0, metres_per_pixel: float = 0.25,
                margin: float = 60.0) -> Map:
    """A narrow (4 m) tan dirt path winding through dark canopy, partly hidden by tree crowns.

    Strip boundary; ground truth is the two path edges at +-2 m, also where crowns hide them.
    Brown forest-floor gaps share the path's hue but are darker.  Parameters as for
    :func:`coastline`.
    """
    return _build("forest_path", seed, [("forest_path", length)], metres_per_pixel, margin)


def fjord(seed: int = 0, length: float = 400.0, metres_per_pixel: float = 0.25,
          margin: float = 60.0) -> Map:
    """A fjord shore: dark water against conifers and rock, with distracting side veins.

    Narrow streams (2-3.5 m wide at the mouth, tapering, 8-20 m long) branch off the shore into
    the land; they are not part of the ground truth, which is the main waterline (edge
    boundary). Parameters as for :func:`coastline`.
    """
    return _build("fjord", seed, [("fjord", length)], metres_per_pixel, margin)


def snow_ice(seed: int = 0, length: float = 400.0, metres_per_pixel: float = 0.25,
             margin: float = 60.0) -> Map:
    """A low-contrast, colourless ice/snow edge, blurred (Gaussian sigma 1.2 m).

    Ice (to the right of travel) is 26 grey levels darker than snow; both are grey and a faint
    wandering tint, unrelated to the edge, is all that hue can see.  Edge boundary.
    Parameters as for :func:`coastline`.
    """
    return _build("snow_ice", seed, [("snow_ice", length)], metres_per_pixel, margin)


#: terrains of the default course, in travel order (Figure 3-2)
COURSE_SEGMENTS: tuple[str, ...] = ("highway", "forest_path", "coastline")


def course(seed: int = 0, segments: Sequence[str] = COURSE_SEGMENTS,
           segment_length: float | Sequence[float] = 150.0, metres_per_pixel: float = 0.25,
           margin: float = 60.0) -> Map:
    """Several terrains chained along one guide curve, like the study's flight course (§3.3.2).

    The default follows Figure 3-2: a highway, a forest path, then a curvy coastline.  Each
    junction is a task-switch point (``Map.task_switches``); the pictures cross-fade over 20 m
    around it.

    Parameters
    ----------
    seed : int
        Seed of layout and textures.
    segments : sequence of str
        Terrain names in travel order (from :data:`TERRAINS`).
    segment_length : float or sequence of float
        Route length of each segment in metres.
    metres_per_pixel, margin : float
        As for :func:`coastline`.
    """
    names = list(segments)
    if not names:
        raise ValueError("segments must name at least one terrain")
    lengths = ([float(segment_length)] * len(names) if np.ndim(segment_length) == 0
               else [float(v) for v in segment_length])  # type: ignore[union-attr]
    if len(lengths) != len(names):
        raise ValueError(f"segment_length has {len(lengths)} entries for {len(names)} segments")
    return _build("course", seed, list(zip(names, lengths)), metres_per_pixel, margin)


_GENERATORS: dict[str, Callable[..., Map]] = {
    "coastline": coastline, "highway": highway, "forest_path": forest_path, "fjord": fjord,
    "snow_ice": snow_ice,
}


def generate(name: str, seed: int = 0, length: float = 400.0,
             metres_per_pixel: float = 0.25, margin: float = 60.0) -> Map:
    """Generate a terrain by name (one of :data:`TERRAINS` or ``"course"``).

    For ``"course"`` the default three segments share ``length`` equally, so it must be at least
    three times :data:`MIN_SEGMENT_M`.
    """
    if name == "course":
        need = len(COURSE_SEGMENTS) * MIN_SEGMENT_M
        if not (np.isfinite(length) and length >= need):
            raise ValueError(f"length of a course must be at least {need:g} m (each of its "
                             f"{len(COURSE_SEGMENTS)} segments at least {MIN_SEGMENT_M:g} m), "
                             f"got {length:g}")
        return course(seed, segment_length=length / 3.0, metres_per_pixel=metres_per_pixel,
                      margin=margin)
    if name not in _GENERATORS:
        raise ValueError(f"unknown map {name!r}; choose from {TERRAINS + ('course',)}")
    return _GENERATORS[name](seed=seed, length=length, metres_per_pixel=metres_per_pixel,
                             margin=margin)


# ----------------------------------------------------------------------------------------------
# loading a map from files
# ----------------------------------------------------------------------------------------------


def load_map(image_path: str | Path, polyline_json: str | Path) -> Map:
    """Load any PNG/JPEG plus a JSON description of its scale and ground truth.

    The JSON object holds::

        {
          "metres_per_pixel": 0.3,              # required, > 0
          "units": "pixel",                     # "pixel" (u, v image coords) or "metre" (x, y)
          "boundaries": [[[u, v], ...], ...],   # required: one or more polylines
          "route": [[u, v], ...],               # optional; default: the first boundary
          "segments": [                         # optional; default: one edge/hue segment
            {"terrain": "coast", "end": 120.0, "boundary_type": "edge", "appearance": "hue"},
            ...                                 # "end" in metres of route arc length
          ],
          "name": "my map"                      # optional; default: the image file stem
        }

    Raises
    ------
    FileNotFoundError
        If either file is missing.
    ValueError
        If the image cannot be decoded or a JSON key is missing or malformed (named).
    """
    image_path, polyline_json = Path(image_path), Path(polyline_json)
    for p in (image_path, polyline_json):
        if not p.is_file():
            raise FileNotFoundError(f"no such file: {p}")
    img = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{image_path}: cannot decode image")
    try:
        spec = json.loads(polyline_json.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{polyline_json}: invalid JSON ({exc})") from exc
    if not isinstance(spec, dict):
        raise ValueError(f"{polyline_json}: top level must be an object")  # noqa: TRY004
    if "metres_per_pixel" not in spec:
        raise ValueError(f"{polyline_json}: missing key 'metres_per_pixel'")
    try:
        mpp = float(spec["metres_per_pixel"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{polyline_json}: 'metres_per_pixel' must be a number") from exc
    if not (np.isfinite(mpp) and mpp > 0):
        raise ValueError(f"{polyline_json}: 'metres_per_pixel' must be positive, got {mpp}")
    units = spec.get("units", "pixel")
    if units not in ("pixel", "metre"):
        raise ValueError(f"{polyline_json}: 'units' must be 'pixel' or 'metre', got {units!r}")
    h = img.shape[0]

    def to_world(pts: object, key: str) -> np.ndarray:
        try:
            arr = np.asarray(pts, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{polyline_json}: '{key}' must be a list of [a, b] pairs") from exc
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 2:
            raise ValueError(f"{polyline_json}: '{key}' must hold at least two [a, b] points, "
                             f"got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{polyline_json}: '{key}' holds non-finite coordinates")
        if units == "pixel":
            return np.stack([arr[:, 0] * mpp, (h - 1 - arr[:, 1]) * mpp], axis=1)
        return arr

    if "boundaries" not in spec:
        raise ValueError(f"{polyline_json}: missing key 'boundaries'")
    if not isinstance(spec["boundaries"], list) or not spec["boundaries"]:
        raise ValueError(f"{polyline_json}: 'boundaries' must be a non-empty list of polylines")
    bnds = tuple(to_world(b, f"boundaries[{k}]") for k, b in enumerate(spec["boundaries"]))
    route = to_world(spec["route"], "route") if "route" in spec else bnds[0]
    keep = np.concatenate([[True], np.any(np.diff(route, axis=0) != 0, axis=1)])
    route = route[keep]
    length = float(np.sum(np.hypot(*np.diff(route, axis=0).T)))
    segs: list[Segment] = []
    raw = spec.get("segments")
    if raw is None:
        segs.append(Segment("custom", 0.0, length))
    else:
        if not isinstance(raw, list) or not raw:
            raise ValueError(f"{polyline_json}: 'segments' must be a non-empty list")
        start = 0.0
        for k, sg in enumerate(raw):
            if not isinstance(sg, dict):
                raise ValueError(f"{polyline_json}: segments[{k}] must be an object")  # noqa: TRY004
            end = length if k == len(raw) - 1 else sg.get("end")
            if end is None:
                raise ValueError(f"{polyline_json}: segments[{k}] needs an 'end'")
            try:
                segs.append(Segment(str(sg.get("terrain", f"segment{k}")), start, float(end),
                                    sg.get("boundary_type", "edge"), sg.get("appearance", "hue")))
            except ValueError as exc:
                raise ValueError(f"{polyline_json}: segments[{k}]: {exc}") from exc
            start = float(end)
    return Map(name=str(spec.get("name", image_path.stem)), image=img, metres_per_pixel=mpp,
               boundaries=bnds, route=route, segments=tuple(segs), seed=None)
