"""Task metrics of the boundary-tracking studies and the off-course monitor.

The aerial coverage study (thesis §3.3.3) scores each session by

* the **coverage score**: how much of the course the camera swath passed over;
* the **mean distance to ground truth** of the travelled path;
* the **agent failure ratio**: the fraction of frames on which the tracker produced no
  command;
* the **supervisor intervention ratio**: the fraction of frames under manual control;

and the campus patrol (§3.4.3) replaces the distance, which needs localisation, by the mean
angular difference between headings and ground-truth headings (:func:`heading_error`).

A mean distance mixes a few large excursions with steady small offsets, so the metrics also
report the **tracking accuracy**: the fraction of frames on which the vehicle is within
:data:`TRACKING_TOLERANCE_M` (3 m) of the nearest ground-truth boundary
(:func:`tracking_accuracy`); see "Defaults" in :mod:`hardware.sim` for what it measured on
good and wrong tracker settings.

Coverage is measured on the route polyline: a route point counts as covered once it lies
inside the camera footprint of at least one frame, and the score is the covered fraction of
route samples spaced at most ``spacing`` metres apart, so it is a fraction of course *length*.

The :class:`OffCourseMonitor` reproduces the studies' safeguard (§3.3.2): it warns when the
vehicle is farther than a threshold from every ground-truth boundary (or stands still) and,
when that lasts longer than a grace period, resets the session to its last checkpoint on the
route.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .maps import Map

logger = logging.getLogger(__name__)


def _points(a: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _resample(poly: np.ndarray, spacing: float) -> np.ndarray:
    seg = np.hypot(*np.diff(poly, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, math.ceil(s[-1] / spacing) + 1)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, poly[:, 0]), np.interp(q, s, poly[:, 1])], axis=1)


def _nearest_on_polyline(points: np.ndarray, poly: np.ndarray, chunk: int = 256
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Exact distance from each point to a polyline and the segment index achieving it."""
    a = poly[:-1]
    ab = poly[1:] - a
    ab2 = np.einsum("ij,ij->i", ab, ab)
    ab2 = np.where(ab2 > 0, ab2, 1.0)
    dist = np.empty(len(points))
    idx = np.empty(len(points), dtype=np.intp)
    for k in range(0, len(points), chunk):
        p = points[k:k + chunk]
        ap = p[:, None, :] - a[None, :, :]
        t = np.clip(np.einsum("nij,ij->ni", ap, ab) / ab2[None, :], 0.0, 1.0)
        d = ap - t[..., None] * ab[None, :, :]
        d2 = np.einsum("nij,nij->ni", d, d)
        j = np.argmin(d2, axis=1)
        idx[k:k + chunk] = j
        dist[k:k + chunk] = np.sqrt(d2[np.arange(len(p)), j])
    return dist, idx


def distance_to_boundaries(points: np.ndarray, boundaries: Sequence[np.ndarray]) -> np.ndarray:
    """Distance in metres from each point to the nearest ground-truth polyline.

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        World positions.
    boundaries : sequence of ndarray, each shape (m_i, 2)
        Ground-truth polylines (``Map.boundaries``).

    Returns
    -------
    ndarray, shape (n,)
        Exact point-to-segment distances, minimised over all segments of all polylines.
    """
    pts = _points(points, "points")
    if len(boundaries) == 0:
        raise ValueError("boundaries must hold at least one polyline")
    best = np.full(len(pts), np.inf)
    for k, b in enumerate(boundaries):
        d, _ = _nearest_on_polyline(pts, _points(b, f"boundaries[{k}]"))
        best = np.minimum(best, d)
    return best


def mean_distance_to_ground_truth(path: np.ndarray, boundaries: Sequence[np.ndarray]) -> float:
    """Mean over path samples of the distance to the nearest ground-truth boundary (§3.3.3)."""
    pts = _points(path, "path")
    if len(pts) == 0:
        raise ValueError("path must hold at least one point")
    return float(np.mean(distance_to_boundaries(pts, boundaries)))


#: distance to the ground truth (metres) within which a frame counts as on track
TRACKING_TOLERANCE_M = 3.0


def tracking_accuracy(path: np.ndarray, boundaries: Sequence[np.ndarray],
                      tolerance: float = TRACKING_TOLERANCE_M) -> float:
    """Fraction of path samples within ``tolerance`` metres of the nearest ground-truth boundary.

    Parameters
    ----------
    path : ndarray, shape (n, 2)
        Vehicle positions, one per frame.
    boundaries : sequence of ndarray
        Ground-truth polylines.
    tolerance : float
        Largest distance (metres) that still counts as on track; a sample exactly at the
        tolerance counts.

    Returns
    -------
    float
        In ``[0, 1]``.
    """
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance must be a non-negative number of metres, got {tolerance}")
    pts = _points(path, "path")
    if len(pts) == 0:
        raise ValueError("path must hold at least one point")
    return float(np.mean(distance_to_boundaries(pts, boundaries) <= tolerance))


def boundary_heading(points: np.ndarray, boundaries: Sequence[np.ndarray]) -> np.ndarray:
    """Direction (radians) of the nearest ground-truth segment at each point.

    A polyline's direction is its vertex order, so for generated maps it is the direction of
    travel.
    """
    pts = _points(points, "points")
    best = np.full(len(pts), np.inf)
    ang = np.zeros(len(pts))
    for k, b in enumerate(boundaries):
        b = _points(b, f"boundaries[{k}]")
        d, j = _nearest_on_polyline(pts, b)
        seg = b[j + 1] - b[j]
        better = d < best
        best = np.where(better, d, best)
        ang = np.where(better, np.arctan2(seg[:, 1], seg[:, 0]), ang)
    return ang


def heading_error(path: np.ndarray, headings: np.ndarray, boundaries: Sequence[np.ndarray],
                  undirected: bool = False) -> np.ndarray:
    """Absolute angle between the vehicle heading and the nearest boundary's direction.

    This is the frontal-run replacement for the distance metric (§3.4.3), with the simulator's
    exact ground truth in place of post-hoc tracker headings.

    Parameters
    ----------
    path : ndarray, shape (n, 2)
    headings : ndarray, shape (n,)
        Vehicle headings in radians.
    boundaries : sequence of ndarray
    undirected : bool
        If True the boundary direction is taken modulo pi (error in ``[0, pi/2]``).

    Returns
    -------
    ndarray, shape (n,)
        Errors in radians, in ``[0, pi]``.
    """
    pts = _points(path, "path")
    h = np.asarray(headings, dtype=np.float64)
    if h.shape != (len(pts),) or not np.all(np.isfinite(h)):
        raise ValueError(f"headings must be finite with shape ({len(pts)},), got {h.shape}")
    err = np.abs(np.angle(np.exp(1j * (h - boundary_heading(pts, boundaries)))))
    if undirected:
        err = np.minimum(err, np.pi - err)
    return err


def _ratio(flags: np.ndarray, name: str) -> float:
    f = np.asarray(flags)
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-d array")
    if not np.all(np.isin(f, (0, 1))):
        raise ValueError(f"{name} must hold only 0/1 (or booleans)")
    return float(np.mean(f.astype(np.float64)))


def failure_ratio(agent_ok: np.ndarray) -> float:
    """Fraction of frames on which the agent produced no command (``1 - mean(agent_ok)``)."""
    return 1.0 - _ratio(agent_ok, "agent_ok")


def intervention_ratio(intervening: np.ndarray) -> float:
    """Fraction of frames under supervisor control (``mean(intervening)``)."""
    return _ratio(intervening, "intervening")


def _inside_convex(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Points inside (or on) a convex polygon given counter-clockwise."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    e = b - a
    rel = points[:, None, :] - a[None, :, :]
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    return np.all(cross >= -1e-9, axis=1)


def coverage(route: np.ndarray, footprints: Sequence[np.ndarray] | np.ndarray,
             spacing: float = 0.5) -> float:
    """Fraction of the course seen by the camera swath (§3.3.3).

    Parameters
    ----------
    route : ndarray, shape (m, 2)
        Course polyline (``Map.route``).
    footprints : sequence of ndarray, each shape (4, 2), or ndarray (n, 4, 2)
        Ground polygons in view, one per frame, convex and counter-clockwise (as returned by
        the cameras' ``footprint``).
    spacing : float
        Route sampling step in metres.

    Returns
    -------
    float
        Covered fraction of route samples, in ``[0, 1]``.
    """
    r = _points(route, "route")
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be positive, got {spacing}")
    fps = np.asarray(footprints, dtype=np.float64)
    if fps.ndim != 3 or fps.shape[1:] != (4, 2):
        raise ValueError(f"footprints must have shape (n, 4, 2), got {fps.shape}")
    samples = _resample(r, spacing)
    covered = np.zeros(len(samples), dtype=bool)
    for fp in fps:
        lo, hi = fp.min(axis=0), fp.max(axis=0)
        cand = np.nonzero(~covered & np.all((samples >= lo) & (samples <= hi), axis=1))[0]
        if cand.size:
            covered[cand[_inside_convex(samples[cand], fp)]] = True
    return float(np.mean(covered))


@dataclass(frozen=True)
class TaskMetrics:
    """Session-level (or segment-level) scores.

    Attributes
    ----------
    coverage : float
        Covered fraction of the course (or segment) length, ``[0, 1]``.
    mean_distance : float
        Mean distance of the path to the nearest ground-truth boundary, metres.
    tracking_accuracy : float
        Fraction of frames within :data:`TRACKING_TOLERANCE_M` of the nearest ground-truth
        boundary.
    heading_error : float
        Mean absolute heading error to the nearest boundary's direction, radians.
    failure_ratio : float
        Fraction of frames without an agent command.
    intervention_ratio : float
        Fraction of frames under supervisor control.
    n_frames : int
        Frames scored.
    n_resets : int
        Off-course resets during the session.
    """

    coverage: float
    mean_distance: float
    tracking_accuracy: float
    heading_error: float
    failure_ratio: float
    intervention_ratio: float
    n_frames: int
    n_resets: int = 0

    def as_dict(self) -> dict[str, float | int]:
        """Plain dictionary (for JSON)."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def task_metrics(map_: Map, path: np.ndarray, headings: np.ndarray,
                 footprints: np.ndarray, agent_ok: np.ndarray, intervening: np.ndarray,
                 n_resets: int = 0, route: np.ndarray | None = None,
                 boundaries: Sequence[np.ndarray] | None = None) -> TaskMetrics:
    """All metrics of one session from per-frame arrays.

    Parameters
    ----------
    map_ : Map
        The course.
    path : ndarray, shape (n, 2)
        Vehicle positions at each frame.
    headings : ndarray, shape (n,)
        Vehicle headings at each frame.
    footprints : ndarray, shape (n, 4, 2)
        Camera footprint of each frame.
    agent_ok, intervening : ndarray, shape (n,)
        0/1 frame flags.
    n_resets : int
        Off-course resets that happened.
    route, boundaries : optional
        Restrict the coverage to part of the route and the distance to some boundaries
        (used for per-segment scores); default the whole map.
    """
    route = map_.route if route is None else route
    boundaries = map_.boundaries if boundaries is None else boundaries
    return TaskMetrics(
        coverage=coverage(route, footprints),
        mean_distance=mean_distance_to_ground_truth(path, boundaries),
        tracking_accuracy=tracking_accuracy(path, boundaries),
        heading_error=float(np.mean(heading_error(path, headings, boundaries))),
        failure_ratio=failure_ratio(agent_ok),
        intervention_ratio=intervention_ratio(intervening),
        n_frames=len(path),
        n_resets=int(n_resets),
    )


# ----------------------------------------------------------------------------------------------
# off-course monitor
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MonitorEvent:
    """Verdict of :meth:`OffCourseMonitor.update` for one frame.

    Attributes
    ----------
    status : str
        ``"ok"``, ``"warning"`` (off course, within the grace period) or ``"reset"``.
    distance : float
        Distance to the nearest ground-truth boundary, metres.
    progress : float
        Route arc length reached so far (metres).
    reset_pose : tuple of float or None
        ``(x, y, heading)`` to teleport to when ``status == "reset"``.
    """

    status: str
    distance: float
    progress: float
    reset_pose: tuple[float, float, float] | None = None


class OffCourseMonitor:
    """Warns when the vehicle leaves the course and resets it to the last checkpoint.

    Parameters
    ----------
    map_ : Map
        Course with its ground truth.
    threshold : float
        Off-course distance in metres. The default, 6 m, lies between how far the tracker's
        default settings stray and how far a tracker that follows a wrong edge stays away (the
        highway's crop border is 8 m beyond the road's edge): in 29 of the 30 good sessions of
        "Defaults" in :mod:`hardware.sim` the vehicle came at most 7.0 m from the ground truth
        and stayed beyond 6 m for at most 1.7 s, well within the grace period.
    grace : float
        Seconds off course before a reset.
    checkpoint_spacing : float
        Checkpoints are placed along the route every this many metres, plus at every
        task-switch point.
    wrong_way : float
        Heading difference from the route direction (radians) beyond which the vehicle counts
        as going the wrong way.
    """

    def __init__(self, map_: Map, threshold: float = 6.0, grace: float = 5.0,
                 checkpoint_spacing: float = 50.0, wrong_way: float = 2 * math.pi / 3):
        self.wrong_way = float(wrong_way)
        for name, v in (("threshold", threshold), ("grace", grace),
                        ("checkpoint_spacing", checkpoint_spacing), ("wrong_way", wrong_way)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"OffCourseMonitor.{name} must be positive, got {v}")
        self.map = map_
        self.threshold = float(threshold)
        self.grace = float(grace)
        cps = np.arange(0.0, map_.route_length, checkpoint_spacing)
        self.checkpoints = np.unique(np.concatenate([cps, map_.task_switches]))
        self._route = map_.route
        self._rs = map_.route_arclength
        self.reset()

    def reset(self) -> None:
        """Back to the start of the course."""
        self._off_since: float | None = None
        self._progress = 0.0
        self._checkpoint = 0.0
        self.n_resets = 0

    @property
    def last_checkpoint(self) -> float:
        """Arc length of the last checkpoint reached."""
        return self._checkpoint

    def _project(self, x: float, y: float) -> float:
        # search the route near the current progress so loops and close passes do not jump
        lo = np.searchsorted(self._rs, self._progress - 30.0)
        hi = np.searchsorted(self._rs, self._progress + 60.0) + 1
        lo, hi = max(0, lo - 1), min(len(self._route), hi + 1)
        seg = self._route[lo:hi]
        _, j = _nearest_on_polyline(np.array([[x, y]]), seg)
        a, b = seg[j[0]], seg[j[0] + 1]
        ab = b - a
        t = float(np.clip(np.dot([x, y] - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0))
        return float(self._rs[lo + j[0]] + t * math.hypot(*ab))

    def update(self, t: float, x: float, y: float, heading: float | None = None,
               stalled: bool = False) -> MonitorEvent:
        """Check the pose at time ``t`` (seconds) and say what to do.

        Besides straying farther than ``threshold`` from the ground truth, two more conditions
        count as off course: flying the course the wrong way (``heading`` more than
        ``wrong_way`` radians from the route's direction, when a heading is given) and
        standing still (``stalled``: the commands timed out), so a session whose agent has
        turned back or given up is reset too.
        """
        dist = float(distance_to_boundaries(np.array([[x, y]]), self.map.boundaries)[0])
        here = self._project(x, y)
        wrong_way = False
        if heading is not None:
            tangent = self.map.route_pose(min(max(here, 0.0), self.map.route_length))[2]
            wrong_way = abs(math.remainder(heading - tangent, 2 * math.pi)) > self.wrong_way
        if dist <= self.threshold and not stalled and not wrong_way:
            if self._off_since is not None:
                logger.info("t=%.1f s: back on course (%.1f m from the boundary)", t, dist)
            self._off_since = None
            self._progress = max(self._progress, here)
            passed = self.checkpoints[self.checkpoints <= self._progress]
            self._checkpoint = float(passed[-1]) if passed.size else 0.0
            return MonitorEvent("ok", dist, self._progress)
        if self._off_since is None:
            self._off_since = t
            what = ("off course" if dist > self.threshold else
                    "stalled" if stalled else "going the wrong way")
            logger.warning("t=%.1f s: %s, %.1f m from the boundary (reset in %.0f s)",
                           t, what, dist, self.grace)
        if t - self._off_since >= self.grace - 1e-9:
            self.n_resets += 1
            pose = self.map.route_pose(self._checkpoint)
            logger.warning("t=%.1f s: no recovery after %.0f s; reset to the checkpoint at "
                           "%.0f m", t, self.grace, self._checkpoint)
            self._off_since = None
            self._progress = self._checkpoint
            return MonitorEvent("reset", dist, self._progress, pose)
        return MonitorEvent("warning", dist, self._progress)
