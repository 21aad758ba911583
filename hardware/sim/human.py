"""Simulated human supervisors for the trust studies: a latent trust of their own, and the
interventions, critiques, feedback and ratings that a person would give.

The point of these supervisors is to test OPTIMo and TACtiC on trust that does **not** come
from OPTIMo's generative model (eqs 5.1-5.4). Their trust follows a different, deliberately
psychological process:

* **Experience-weighted, asymmetric.** Every second the person judges the robot's tracking
  (quality q in [0, 1] from the distance to the boundary they see: 1 within ``good`` metres, 0
  beyond their tolerance, linear between) and moves trust toward 1 at ``gain`` (1 - t) q per
  second and toward 0 at ``loss`` t (1 - q) per second. Losses are faster than gains
  (``loss > gain``: a failure weighs more than a success).
* **Recency.** Trust forgets toward a personal ``propensity`` at ``forgetting`` per second, so
  old experience fades and a person's disposition shows through.
* **Taking over costs trust.** While the person steers, the robot does nothing to earn trust:
  trust only decays, at ``loss`` times ``takeover_loss`` per second.
* **Peak-end reports.** The trust reported after a session mixes the end-of-session trust,
  the session's worst moment (``peak``) and its mean, rounded to the nearest anchor of the
  questionnaire (0, 0.25, ..., 1) with probability ``anchor``, plus a little noise.
* **Critiques with an idling bias** (§4.3.4). A prompt every 5-10 s is answered +1 / -1 when
  trust moved by more than ``critique_step`` since the last prompt, else 0; with probability
  ``misclick`` the person hastily presses +1 or -1 at random instead.
* **Interventions depend on error *and* trust.** The person takes over when the distance to the
  boundary exceeds a tolerance for longer than a reaction delay; the tolerance shrinks as trust
  falls (``tolerance`` x (``distrust`` + (1 - ``distrust``) t)), so a person who has stopped
  trusting the robot steps in at smaller errors. They steer back with bounded noise (the
  geometry of :class:`~hardware.sim.supervisor.ScriptedSupervisor`) and let go within
  ``release`` metres, holding on ``hold`` (1 - t) seconds longer when trust is low.
* **Teleoperating is imprecise.** Steering a whole session from the camera view (MANUAL,
  §3.3), the person follows the boundary as they perceive it: the point they aim for is off
  sideways by an error of s.d. ``teleop_error`` metres that wanders with a correlation time of
  ``teleop_memory`` seconds (:class:`~hardware.sim.supervisor.ScriptedSupervisor`'s
  ``teleop_error``). Steering back after taking over is left exact (a modelling choice, not
  a measurement).
* **Ratings.** After a block with an agent, the agent's collaborative effort is rated from the
  block's mean trust and how little the person had to steer.

Archetypes (:data:`ARCHETYPES`) set the personality; :func:`sample_person` draws a person of an
archetype with per-person randomness from a seed. None of these numbers come from the thesis
(it reports no such model); they are chosen so that the archetypes behave visibly differently
on the simulator's course, and the tests check the behaviours, not the numbers.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .maps import Map
from .supervisor import ScriptedSupervisor, SupervisorDecision
from .vehicle import VehicleParams

__all__ = ["ARCHETYPES", "HumanTrust", "Person", "SimulatedHuman", "sample_person"]

ANCHORS = np.linspace(0.0, 1.0, 5)


@dataclass(frozen=True)
class Person:
    """One simulated supervisor's personality (rates per second, distances in metres)."""

    archetype: str = "typical"
    initial: float = 0.6
    propensity: float = 0.6
    gain: float = 0.02
    loss: float = 0.08
    forgetting: float = 0.002
    takeover_loss: float = 0.3
    good: float = 1.5
    tolerance: float = 3.0
    distrust: float = 0.6
    reaction_delay: float = 0.6
    release: float = 1.0
    hold: float = 1.0
    steer_noise: float = 0.1
    teleop_error: float = 2.0
    teleop_memory: float = 4.0
    critique_step: float = 0.03
    misclick: float = 0.05
    prompt_gap: tuple[float, float] = (5.0, 10.0)
    peak: float = 0.3
    end: float = 0.5
    anchor: float = 0.5
    report_noise: float = 0.03

    def __post_init__(self) -> None:
        for name in ("initial", "propensity", "distrust", "takeover_loss", "misclick", "peak",
                     "end", "anchor"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"Person.{name} must be in [0, 1], got {v!r}")
        for name in ("gain", "loss", "forgetting", "reaction_delay", "hold", "steer_noise",
                     "teleop_error", "critique_step", "report_noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"Person.{name} must be a non-negative number, got {v!r}")
        if not (math.isfinite(self.teleop_memory) and self.teleop_memory > 0.0):
            raise ValueError(f"Person.teleop_memory must be a positive number, got "
                             f"{self.teleop_memory!r}")
        if not 0.0 < self.good < self.tolerance:
            raise ValueError(f"Person needs 0 < good ({self.good!r}) < tolerance "
                             f"({self.tolerance!r})")
        if not 0.0 < self.release < self.tolerance * self.distrust:
            raise ValueError(f"Person.release ({self.release!r}) must be positive and below the "
                             f"smallest tolerance, tolerance * distrust "
                             f"({self.tolerance * self.distrust!r})")
        lo, hi = self.prompt_gap
        if not 0.0 < lo <= hi:
            raise ValueError(f"Person.prompt_gap must be (low, high) with 0 < low <= high, "
                             f"got {self.prompt_gap!r}")
        if self.peak + self.end > 1.0:
            raise ValueError(f"Person.peak + Person.end must not exceed 1, got "
                             f"{self.peak + self.end!r}")

    def quality(self, distance: float) -> float:
        """How well the robot seems to track at ``distance`` metres from the boundary."""
        d = float(distance)
        return float(np.clip((self.tolerance - d) / (self.tolerance - self.good), 0.0, 1.0))

    def takeover_distance(self, trust: float) -> float:
        """The error (metres) beyond which this person takes over at a given trust."""
        return self.tolerance * (self.distrust + (1.0 - self.distrust) * float(trust))


#: Personalities: "typical", "cautious" (quick to lose trust, steps in early), "lenient" (slow
#: to lose trust, tolerant), "micromanager" (steps in at small errors, holds on, critiques
#: eagerly), "complacent" (trusts by disposition, reacts late).
ARCHETYPES: dict[str, Person] = {
    "typical": Person(),
    "cautious": Person("cautious", initial=0.45, propensity=0.4, gain=0.015, loss=0.15,
                       tolerance=2.5, distrust=0.5, reaction_delay=0.4, hold=2.0),
    "lenient": Person("lenient", initial=0.7, propensity=0.7, gain=0.03, loss=0.04,
                      tolerance=4.0, distrust=0.75, reaction_delay=0.9, hold=0.5,
                      misclick=0.03),
    "micromanager": Person("micromanager", initial=0.5, propensity=0.45, gain=0.015, loss=0.1,
                           good=1.0, tolerance=2.0, distrust=0.6, reaction_delay=0.3,
                           release=0.6, hold=2.5, critique_step=0.02, misclick=0.08),
    "complacent": Person("complacent", initial=0.8, propensity=0.8, gain=0.03, loss=0.03,
                         tolerance=4.5, distrust=0.8, reaction_delay=1.2, hold=0.3,
                         critique_step=0.05),
}


def sample_person(archetype: str, seed: int | np.random.Generator = 0,
                  spread: float = 0.2) -> Person:
    """A person of ``archetype`` with per-person randomness.

    Rates, distances and delays are scaled by independent log-normal factors of s.d.
    ``spread`` (in log units); initial trust and propensity move by Gaussian noise of s.d.
    ``spread`` / 2 (clipped into [0.05, 0.95]). The same seed gives the same person.
    """
    if archetype not in ARCHETYPES:
        raise ValueError(f"unknown archetype {archetype!r}; choose from {sorted(ARCHETYPES)}")
    if not (math.isfinite(spread) and spread >= 0):
        raise ValueError(f"spread must be a non-negative number, got {spread!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    base = ARCHETYPES[archetype]
    scaled = ("gain", "loss", "forgetting", "reaction_delay", "hold", "steer_noise")
    changes = {n: getattr(base, n) * float(np.exp(rng.normal(0, spread))) for n in scaled}
    # distances move together, so that good < release bound < tolerance keep their order
    distance = float(np.exp(rng.normal(0, spread)))
    changes.update(good=base.good * distance, tolerance=base.tolerance * distance,
                   release=base.release * distance)
    for n in ("initial", "propensity"):
        changes[n] = float(np.clip(getattr(base, n) + rng.normal(0, spread / 2), 0.05, 0.95))
    # drawn last, so the people drawn before teleoperation skill was modelled stay the same
    changes["teleop_error"] = base.teleop_error * float(np.exp(rng.normal(0, spread)))
    return dataclasses.replace(base, **changes)


class HumanTrust:
    """The latent trust of one :class:`Person` through a session (module docstring).

    ``experience(dt, distance, intervening)`` advances it by ``dt`` seconds; ``session_end``
    gives the report and starts the next session's record. Trust stays in [0, 1] by
    construction (each update is a convex move toward 0, 1 or the propensity).
    """

    def __init__(self, person: Person, rng: np.random.Generator) -> None:
        self.person = person
        self.rng = rng
        self.value = person.initial
        self._session: list[float] = [self.value]
        self._at_prompt = self.value
        self._next_prompt: float | None = None

    def experience(self, dt: float, distance: float, intervening: bool) -> float:
        p = self.person
        t = self.value
        if intervening:
            t -= p.loss * p.takeover_loss * t * dt
        else:
            q = p.quality(distance)
            t += (p.gain * (1.0 - t) * q - p.loss * t * (1.0 - q)) * dt
        t += p.forgetting * (p.propensity - t) * dt
        self.value = float(np.clip(t, 0.0, 1.0))
        self._session.append(self.value)
        return self.value

    def critique(self, now: float) -> float | None:
        """The critique given at time ``now`` (s) if a prompt is due, else None."""
        p = self.person
        if self._next_prompt is None:
            self._next_prompt = now + self.rng.uniform(*p.prompt_gap)
        if now < self._next_prompt:
            return None
        self._next_prompt = now + self.rng.uniform(*p.prompt_gap)
        change = self.value - self._at_prompt
        self._at_prompt = self.value
        if self.rng.random() < p.misclick:
            return float(self.rng.choice([-1.0, 1.0]))          # the idling bias
        if change > p.critique_step:
            return 1.0
        if change < -p.critique_step:
            return -1.0
        return 0.0

    def session_end(self) -> float:
        """The trust reported after a session (peak-end, anchored), and a fresh record."""
        p = self.person
        seen = np.asarray(self._session)
        raw = p.end * self.value + p.peak * seen.min() + (1 - p.end - p.peak) * seen.mean()
        if self.rng.random() < p.anchor:
            report = float(ANCHORS[np.argmin(np.abs(ANCHORS - raw))])
        else:
            report = float(np.clip(raw + self.rng.normal(0, p.report_noise), 0.0, 1.0))
        self._session = [self.value]
        self._at_prompt = self.value
        self._next_prompt = None
        return report


class SimulatedHuman:
    """A simulated person at the gamepad (module docstring), frame by frame.

    It has the shape of :class:`~hardware.sim.supervisor.ScriptedSupervisor` --
    ``update(t, x, y, heading, teleoperate=False) -> SupervisorDecision`` -- so a session runner
    can use either, and adds what a person in the trust studies does: :meth:`critique` when
    prompted, :meth:`session_end` (the trust report) and :meth:`rate_agent` after a block.

    Parameters
    ----------
    map_ : Map
        The course with its ground truth.
    person : Person
        The personality (e.g. :func:`sample_person`).
    seed : int or numpy.random.Generator
        Drives the steering noise, prompts, misclicks and reports (independent streams).
    vehicle : VehicleParams, optional
        For the steering geometry, as in the scripted supervisor.
    """

    def __init__(self, map_: Map, person: Person, seed: int | np.random.Generator = 0,
                 vehicle: VehicleParams | None = None, max_steer: float = 1.0) -> None:
        if not isinstance(person, Person):
            raise ValueError(f"person must be a Person, got {type(person).__name__}")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        hands, mind, rating = rng.spawn(3)
        self.person = person
        self.trust = HumanTrust(person, mind)
        self._rating_rng = rating
        # the scripted supervisor is only the hands here: pursuit steering with its noise
        self._hands = ScriptedSupervisor(
            map_, threshold=person.tolerance, release=person.release,
            reaction_delay=person.reaction_delay, noise=min(person.steer_noise, max_steer),
            teleop_error=person.teleop_error, teleop_memory=person.teleop_memory,
            vehicle=vehicle, max_steer=max_steer, seed=hands)
        # what the next rating is about; an off-course reset does not start a new block
        self._block_trust: list[float] = []
        self._block_steered: list[bool] = []
        self.reset()

    def on_map(self, map_: Map) -> SimulatedHuman:
        """The same person (same trust, same random streams) watching another course: for
        studies whose sessions fly different terrains."""
        other = object.__new__(SimulatedHuman)
        other.__dict__.update(self.__dict__)
        h = self._hands
        other._hands = ScriptedSupervisor(
            map_, threshold=h.threshold, release=h.release, reaction_delay=h.reaction_delay,
            noise=h.noise, noise_memory=h.noise_memory, teleop_error=h.teleop_error,
            teleop_memory=h.teleop_memory, vehicle=h.vehicle, max_steer=h.max_steer,
            seed=h._rng)
        other.reset()
        return other

    def reset(self) -> None:
        """Hand control back and forget any excursion (e.g. after the vehicle was reset)."""
        self._last_t: float | None = None
        self._astray_since: float | None = None
        self._back_since: float | None = None
        self._intervening = False

    @property
    def intervening(self) -> bool:
        return self._intervening

    def parameters(self) -> dict:
        return dataclasses.asdict(self.person)

    def update(self, t: float, x: float, y: float, heading: float, *, stalled: bool = False,
               teleoperate: bool = False) -> SupervisorDecision:
        """Experience the frame at time ``t`` and decide whether and how to steer.

        ``stalled`` (the vehicle stands still) counts as astray, as for the scripted supervisor.
        """
        steer = self._hands.update(t, x, y, heading, teleoperate=True,
                                   with_teleop_error=teleoperate)
        dist = steer.distance
        dt = 0.0 if self._last_t is None else t - self._last_t
        if dt < 0:
            raise ValueError(f"SimulatedHuman.update: time went back from {self._last_t} to {t}")
        self._last_t = t
        trust = self.trust.experience(dt, dist, self._intervening)
        p = self.person
        if teleoperate:
            self._intervening = True
        elif self._intervening:
            if dist <= p.release:
                if self._back_since is None:
                    self._back_since = t
                # a person who has stopped trusting the robot holds on a little longer
                if t - self._back_since >= p.hold * (1.0 - trust) - 1e-9:
                    self._intervening, self._back_since, self._astray_since = False, None, None
            else:
                self._back_since = None
        elif stalled or dist > p.takeover_distance(trust):
            if self._astray_since is None:
                self._astray_since = t
            if t - self._astray_since >= p.reaction_delay - 1e-9:
                self._intervening = True
        else:
            self._astray_since = None
        self._block_trust.append(trust)
        self._block_steered.append(self._intervening)
        if self._intervening:
            return SupervisorDecision(True, steer.command, dist)
        return SupervisorDecision(False, None, dist)

    def critique(self, t: float) -> float | None:
        """The answer to a trust-change prompt due at time ``t`` (None when none is due)."""
        return self.trust.critique(t)

    def session_end(self) -> float:
        """The trust feedback reported after a session."""
        return self.trust.session_end()

    def rate_agent(self) -> float:
        """Rating in [0, 1] of the agent's collaborative effort over the block since the last
        rating (or reset): mean trust and the share of time the robot drove itself, equally
        weighted, with a little noise."""
        if not self._block_trust:
            raise ValueError("rate_agent: no frames experienced since the last rating")
        mean_trust = float(np.mean(self._block_trust))
        autonomy = 1.0 - float(np.mean(self._block_steered))
        self._block_trust, self._block_steered = [], []
        noise = self._rating_rng.normal(0.0, self.person.report_noise)
        return float(np.clip(0.5 * mean_trust + 0.5 * autonomy + noise, 0.0, 1.0))
