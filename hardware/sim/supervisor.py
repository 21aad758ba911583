"""A scripted supervisor that watches the simulated vehicle against the exact ground truth.

The aerial coverage study (thesis §3.3) paired every agent with a person holding a gamepad: they
watched the camera view, held a shoulder button to take over when the robot strayed, steered it
back with the analog stick and let go once it was on track again.  APEX learns from exactly those
interventions (eqs 3.2-3.4), so to exercise it without people this module scripts the behaviour
from the simulator's ground truth:

1. **watch** -- every frame, measure the vehicle's distance to the nearest ground-truth boundary
   (:func:`~hardware.sim.metrics.distance_to_boundaries`, the distance the task metrics score);
2. **take over** -- once that distance has stayed above ``threshold`` for ``reaction_delay``
   seconds (a person needs a moment to notice and react), or the vehicle has stood still that
   long (an agent that sends no commands lets the vehicle stop after its command time-out,
   however close to the boundary);
3. **steer back** -- pure pursuit of a point on the boundary ``lookahead`` metres ahead along
   the course, plus bounded, slowly varying noise (an imprecise thumb on the stick);
4. **release** -- as soon as the vehicle is back within ``release`` metres of the boundary and
   moving.

The command is in the agent's units: a normalised turn rate in ``[-max_steer, max_steer]``,
positive to the left, that the vehicle multiplies by its maximum turn rate.  In ``teleoperate``
mode (the MANUAL configuration of §3.3) the supervisor steers on every frame.

Defaults
--------
Scaled to the simulator's defaults (a 34.6 m x 26.0 m camera footprint, 5 m/s, 0.8 rad/s, 10 Hz)
and to the off-course monitor (reset after 5 s beyond 6 m):

* ``threshold = 3.0 m`` -- the tracking tolerance of the task metrics: the steady offsets of a
  tracker that follows the boundary (under 2 m on the course's forest path and coastline) do
  not trigger it, and it leaves room before the 6 m at which the monitor starts counting
  towards a reset;
* ``reaction_delay = 0.5 s`` -- 2.5 m of flight, a person's time to notice and press the
  button; a shorter excursion is tolerated.  A tracker that turns away at full rate reaches
  6 m about a second after crossing 3 m, and with the minimum turning radius of 6.25 m a late
  take-over cannot stop the vehicle from looping out far beyond that: with 3.5 m and 1.0 s,
  CONST was reset 2-5 times per 3-minute course session (seeds 0-2), with 3.0 m and 0.5 s
  never;
* ``release = 1.0 m`` -- back over the boundary line;
* ``lookahead = 8.0 m`` -- well inside the 13 m the camera sees ahead; with pure pursuit the
  vehicle rejoins the boundary within about two look-ahead distances;
* ``noise = 0.1`` with ``noise_memory = 0.8`` -- the stick is off by at most a tenth of full
  deflection, correlated over about half a second.
* ``teleop_error = 0`` -- the scripted supervisor aims at the exact boundary even when it steers
  the whole session; :class:`~hardware.sim.human.SimulatedHuman` gives its people an aiming
  error while they teleoperate (see there).

What these do to the CONST agent on the course is measured in :mod:`hardware.sim`'s docstring.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .maps import Map
from .metrics import _nearest_on_polyline, distance_to_boundaries
from .vehicle import VehicleParams

logger = logging.getLogger(__name__)

__all__ = ["ScriptedSupervisor", "SupervisorDecision"]


@dataclass(frozen=True)
class SupervisorDecision:
    """What the supervisor does on one frame.

    Attributes
    ----------
    intervening : bool
        True while the supervisor holds control.
    command : float or None
        Its steering command (normalised turn rate, positive left) when intervening, else None.
    distance : float
        Distance (metres) from the vehicle to the nearest ground-truth boundary.
    """

    intervening: bool
    command: float | None
    distance: float


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    v = float(value)
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        raise ValueError(f"ScriptedSupervisor.{name} must be "
                         f"{'non-negative' if allow_zero else 'positive'}, got {value!r}")
    return v


class ScriptedSupervisor:
    """Takes over when the vehicle strays from the ground truth and steers it back.

    Parameters
    ----------
    map_ : Map
        The course, with its ground-truth boundaries and route.
    threshold : float
        Distance to the nearest boundary (metres) beyond which the vehicle counts as astray.
    reaction_delay : float
        Seconds the vehicle must stay astray before the supervisor takes over (0: at once).
    release : float
        Distance (metres, smaller than ``threshold``) within which the supervisor lets go.
    lookahead : float
        Metres ahead along the course of the point it aims for.
    noise : float
        Bound on the steering noise, in command units (``0 <= noise <= max_steer``).
    noise_memory : float
        In ``[0, 1)``: each frame's noise is ``noise_memory`` times the last plus the rest of a
        fresh uniform draw on ``[-noise, noise]``, so it stays within the bound and varies
        smoothly (0: independent draws).
    max_steer : float
        Largest command magnitude, in ``(0, 1]``.
    teleop_error : float
        Standard deviation (metres) of a sideways error in the aimed-for point while
        teleoperating (``update(..., teleoperate=True)``): the boundary as a person perceives
        it from the camera view over a whole session of steering, with no agent's path to
        correct against.  The error is a stationary Ornstein-Uhlenbeck process in time; 0 (the
        default) aims at the exact boundary.
    teleop_memory : float
        Correlation time (seconds, > 0) of that error.
    vehicle : VehicleParams, optional
        Speed and maximum turn rate used to turn the pursuit curvature into a normalised
        command; default ``VehicleParams()``.
    seed : int or numpy.random.Generator
        Source of the noise.

    Examples
    --------
    >>> sup = ScriptedSupervisor(map_, seed=0)                    # doctest: +SKIP
    >>> d = sup.update(t, x, y, heading)                          # doctest: +SKIP
    >>> cmd = d.command if d.intervening else agent_command       # doctest: +SKIP
    """

    def __init__(self, map_: Map, *, threshold: float = 3.0, reaction_delay: float = 0.5,
                 release: float = 1.0, lookahead: float = 8.0, noise: float = 0.1,
                 noise_memory: float = 0.8, max_steer: float = 1.0,
                 teleop_error: float = 0.0, teleop_memory: float = 4.0,
                 vehicle: VehicleParams | None = None,
                 seed: int | np.random.Generator = 0) -> None:
        if not isinstance(map_, Map):
            raise ValueError(f"ScriptedSupervisor.map_ must be a Map, got {type(map_).__name__}")
        self.map = map_
        self.threshold = _positive("threshold", threshold)
        self.reaction_delay = _positive("reaction_delay", reaction_delay, allow_zero=True)
        self.release = _positive("release", release)
        if self.release >= self.threshold:
            raise ValueError(f"ScriptedSupervisor.release ({release!r}) must be smaller than "
                             f"threshold ({threshold!r})")
        self.lookahead = _positive("lookahead", lookahead)
        self.max_steer = _positive("max_steer", max_steer)
        if self.max_steer > 1.0:
            raise ValueError(f"ScriptedSupervisor.max_steer must lie in (0, 1], got {max_steer!r}")
        self.noise = _positive("noise", noise, allow_zero=True)
        if self.noise > self.max_steer:
            raise ValueError(f"ScriptedSupervisor.noise ({noise!r}) must not exceed max_steer "
                             f"({max_steer!r})")
        m = float(noise_memory)
        if not (math.isfinite(m) and 0.0 <= m < 1.0):
            raise ValueError(f"ScriptedSupervisor.noise_memory must lie in [0, 1), got "
                             f"{noise_memory!r}")
        self.noise_memory = m
        self.teleop_error = _positive("teleop_error", teleop_error, allow_zero=True)
        self.teleop_memory = _positive("teleop_memory", teleop_memory)
        self.vehicle = VehicleParams() if vehicle is None else vehicle
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError("ScriptedSupervisor.vehicle must be a VehicleParams, got "
                             f"{type(self.vehicle).__name__}")
        if isinstance(seed, np.random.Generator):
            self._rng = seed
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0:
            self._rng = np.random.default_rng(int(seed))
        else:
            raise ValueError(f"ScriptedSupervisor.seed must be a non-negative int or a "
                             f"numpy.random.Generator, got {seed!r}")
        self._route = map_.route
        self._route_dir = np.diff(map_.route, axis=0)
        self._route_dir /= np.hypot(*self._route_dir.T)[:, None]
        self.reset()

    # -- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget any excursion in progress and hand control back (e.g. after a reset)."""
        self._astray_since: float | None = None
        self._intervening = False
        self._noise = 0.0
        self._aim: float | None = None      # the teleoperation error (m), drawn on first use
        self._aim_t: float | None = None

    @property
    def intervening(self) -> bool:
        """Whether the supervisor held control after the last :meth:`update`."""
        return self._intervening

    def parameters(self) -> dict[str, float]:
        """The settings, for reports (``metrics.json``)."""
        return {"threshold": self.threshold, "reaction_delay": self.reaction_delay,
                "release": self.release, "lookahead": self.lookahead, "noise": self.noise,
                "noise_memory": self.noise_memory, "max_steer": self.max_steer,
                "teleop_error": self.teleop_error, "teleop_memory": self.teleop_memory}

    # -- geometry ------------------------------------------------------------------------------
    def target(self, x: float, y: float, offset: float = 0.0) -> np.ndarray:
        """The boundary point the supervisor aims for from ``(x, y)``.

        It is the ground-truth point nearest to a probe ``lookahead`` metres ahead of the
        vehicle along the course direction (the route tangent at the route point nearest the
        vehicle).  The probe keeps the vehicle's sideways offset, so the target lies on the
        boundary on the vehicle's side (for a road, the nearer edge), and near a task switch it
        moves on to the next segment's boundary by itself.  ``offset`` (metres) moves the
        point sideways, to the left of the course direction for positive values.
        """
        p = np.array([[x, y]], dtype=np.float64)
        _, j = _nearest_on_polyline(p, self._route)
        probe = p[0] + self.lookahead * self._route_dir[j[0]]
        best, point = np.inf, probe
        for b in self.map.boundaries:
            d, k = _nearest_on_polyline(probe[None, :], b)
            if d[0] < best:
                a, ab = b[k[0]], b[k[0] + 1] - b[k[0]]
                t = float(np.clip(np.dot(probe - a, ab) / max(float(np.dot(ab, ab)), 1e-12),
                                  0.0, 1.0))
                best, point = float(d[0]), a + t * ab
        if offset:
            ux, uy = self._route_dir[j[0]]
            point = point + offset * np.array([-uy, ux])
        return point

    def steering(self, x: float, y: float, heading: float, offset: float = 0.0) -> float:
        """Noise-free pursuit command towards :meth:`target`, in ``[-max_steer, max_steer]``.

        Pure pursuit: the arc through the vehicle tangent to its heading and through the target
        has curvature ``2 sin(alpha) / L`` (``alpha`` the bearing of the target off the heading,
        ``L`` its distance); times the speed that is a turn rate, divided by the maximum turn
        rate a normalised command.  A target behind the vehicle gets a full turn towards it.
        ``offset`` moves the target sideways (:meth:`target`).
        """
        tx, ty = self.target(x, y, offset)
        dx, dy = tx - x, ty - y
        dist = math.hypot(dx, dy)
        if dist < 1e-9:
            return 0.0
        alpha = math.remainder(math.atan2(dy, dx) - heading, 2 * math.pi)
        if abs(alpha) >= math.pi / 2:
            return math.copysign(self.max_steer, alpha)
        rate = 2.0 * self.vehicle.speed * math.sin(alpha) / dist
        u = rate / self.vehicle.max_turn_rate
        return float(np.clip(u, -self.max_steer, self.max_steer))

    def _teleop_offset(self, t: float) -> float:
        """The aiming error at time ``t``: exact Ornstein-Uhlenbeck steps between frames, a
        draw from its stationary law at the first."""
        z = float(self._rng.standard_normal())
        if self._aim is None or self._aim_t is None:
            self._aim = self.teleop_error * z
        else:
            a = math.exp(-max(t - self._aim_t, 0.0) / self.teleop_memory)
            self._aim = a * self._aim + math.sqrt(1.0 - a * a) * self.teleop_error * z
        self._aim_t = t
        return self._aim

    # -- the per-frame decision ----------------------------------------------------------------
    def update(self, t: float, x: float, y: float, heading: float, *,
               stalled: bool = False, teleoperate: bool = False,
               with_teleop_error: bool | None = None) -> SupervisorDecision:
        """Watch the pose at time ``t`` (seconds) and decide whether and how to steer.

        Parameters
        ----------
        t : float
            Session time; calls must come in increasing time.
        x, y, heading : float
            Vehicle pose (metres, radians counter-clockwise from ``+x``).
        stalled : bool
            The vehicle stands still (its commands timed out); counts as astray.
        teleoperate : bool
            Steer regardless of the distance (the MANUAL configuration).
        with_teleop_error : bool, optional
            Aim with the ``teleop_error`` (default: when ``teleoperate``).  A caller that uses
            ``teleoperate=True`` to get a command on every frame and decides for itself whether
            to use it (:class:`~hardware.sim.human.SimulatedHuman`) says here whether the
            person is teleoperating.

        Returns
        -------
        SupervisorDecision
        """
        for name, v in (("t", t), ("x", x), ("y", y), ("heading", heading)):
            if not math.isfinite(v):
                raise ValueError(f"ScriptedSupervisor.update: {name} must be finite, got {v!r}")
        dist = float(distance_to_boundaries(np.array([[x, y]]), self.map.boundaries)[0])
        # the hand's jitter evolves every frame, whether or not it is on the stick, so the noise
        # is a fixed function of the seed and the frame count
        fresh = self._rng.uniform(-self.noise, self.noise) if self.noise > 0 else 0.0
        self._noise = self.noise_memory * self._noise + (1.0 - self.noise_memory) * fresh
        if teleoperate:
            self._intervening = True
            self._astray_since = None
        elif self._intervening:
            if dist <= self.release and not stalled:
                logger.debug("t=%.1f s: supervisor releases control (%.1f m)", t, dist)
                self._intervening = False
                self._astray_since = None
        elif dist > self.threshold or stalled:
            if self._astray_since is None:
                self._astray_since = t
            if t - self._astray_since >= self.reaction_delay - 1e-9:
                logger.debug("t=%.1f s: supervisor takes over (%.1f m%s for %.1f s)", t, dist,
                             ", stalled" if stalled else "", t - self._astray_since)
                self._intervening = True
        else:
            self._astray_since = None
        if not self._intervening:
            return SupervisorDecision(False, None, dist)
        aiming = teleoperate if with_teleop_error is None else bool(with_teleop_error)
        offset = self._teleop_offset(t) if aiming and self.teleop_error > 0 else 0.0
        u = self.steering(x, y, heading, offset) + self._noise
        return SupervisorDecision(True, float(np.clip(u, -self.max_steer, self.max_steer)), dist)
