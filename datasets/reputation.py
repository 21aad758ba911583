"""Synthetic frame logs from supervisors whose trust does *not* follow OPTIMo (eqs 5.1-5.4).

:mod:`datasets.synthetic` draws everything a supervisor does from OPTIMo's own CPDs, so OPTIMo
is the right model of its data by construction. This module keeps the same session protocol
(§4.3: minute-long sessions, agent failure episodes, task switches, critique prompts every
5-10 s, a trust report after each session; :class:`datasets.synthetic.SessionProtocol`) but
replaces the supervisor with one built from other ideas about trust, so that a model can be
tried on data it was not written for. Frame n of a session lasts Δ = 1 / fps seconds and
``ok_n`` is its ``agent_ok``.

**Trust: Beta reputation with forgetting.** The supervisor counts the robot's successes and
failures as evidence (in seconds of operation), forgets old evidence with half-life h, and reads
trust as the mean of a Beta distribution whose prior is their propensity π, worth m seconds::

    λ   = 2 ** (-Δ / h)                               (forgetting per frame)
    α_n = λ α_{n-1} + g_s Δ ok_n                      (successes)
    β_n = λ β_{n-1} + g_f Δ (1 - ok_n)                (failures; g_f > g_s: failures weigh more)
    τ_n = (α_n + m π) / (α_n + β_n + m)

α = β = 0 before the first session, so τ starts at π; the pause of ``break_s`` seconds before
each later session decays α and β by 2 ** (-break_s / h), pulling trust back toward π. Since
α and β start at 0 they never exceed their steady values g_s / (1 - λ) and g_f / (1 - λ), so
trust rises on every flawless frame and falls on every failing one. The latent trust returned
per window is τ at the window's last frame (t_0 = π).

**Interventions: failures now, distrust, task switches.** The supervisor perceives the robot
with a reaction delay of d = round(reaction_s fps) frames. When the robot was in control on
frame n - 1, they take over on frame n with probability 1 - exp(-r_n Δ), where::

    r_n = base_rate * exp(failure_boost * (1 - ok_{n-d}) + distrust_boost * (1 - τ_{n-d}))

(frames before the session's start count as working, with the trust held at the session's
start), and also with probability ``switch_grab`` when frame n - d holds a task switch. Once
steering, they let go on each later frame with probability 1 - exp(-Δ / hold_s), so a takeover
lasts ``hold_s fps`` frames on average. Every session starts with the robot in control.

**Critiques: the sign of the trust change since the last prompt.** At a prompt on frame n the
intended answer is sign(τ_n - τ_ref) when \\|τ_n - τ_ref\\| > ``dead_zone`` and 0 otherwise;
τ_ref is trust at the previous prompt of the session (answered or not), or at the session's
start. With probability ``idle`` the supervisor presses "unchanged" whatever they meant (the
idling bias of §4.3.4); otherwise, with probability ``misclick``, one of the two other buttons
(equally likely). A prompt is answered with probability ``answer_rate``.

**Feedback: anchored, on a personal grid.** At the end of a session the supervisor recalls
b = (1 - peak_end) τ_end + peak_end τ_low, where τ_low is the session's lowest trust (a
peak-end memory of the worst moment), pulls it toward their previous report (the first session:
toward π) with weight ``anchor``, adds normal noise of s.d. ``report_sd``, clips to [0, 1] and
rounds to the nearest multiple of ``grid`` (e.g. 0.1, or 0/.25/.5/.75/1 for 0.25).

Nothing here is eq 5.1-5.4: trust moves by amounts that depend on how much evidence the
supervisor holds, interventions follow failures as they happen (not only trust), critiques
describe a change over a prompt interval rather than over one window, and reports are
quantised, sticky and biased toward bad moments.

:func:`sample_reputation_cohort` draws each user's parameters from archetypes
(:data:`ARCHETYPES`, weights :data:`ARCHETYPE_WEIGHTS`) with a log-normal / logit-normal spread
(:func:`sample_reputation_params`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from .synthetic import (
    SeedLike,
    SessionProtocol,
    SyntheticUser,
    protocol_frames,
    session_fail_fractions,
    window_steps,
)

log = logging.getLogger(__name__)

#: Report grids a cohort's users choose from (uniformly): 20, 10 or 4 steps over [0, 1].
GRIDS = (0.05, 0.1, 0.25)

# Parameters perturbed on a log scale and on a logit scale by sample_reputation_params.
_LOG_SCALE = ("prior_s", "half_life_s", "success_gain", "failure_gain", "reaction_s",
              "base_rate", "failure_boost", "distrust_boost", "hold_s", "dead_zone", "report_sd")
_LOGIT_SCALE = ("propensity", "peak_end", "switch_grab", "misclick", "idle", "anchor")


@dataclass(frozen=True)
class ReputationParams:
    """One out-of-model supervisor (see the module docstring for how each value is used).

    The defaults are the centre of the ``"typical"`` archetype.

    Attributes
    ----------
    propensity : float in (0, 1)
        π: trust before any evidence, and the prior mean it relaxes to.
    prior_s : float > 0
        m: weight of the propensity prior, in seconds of evidence.
    half_life_s : float > 0
        h: evidence loses half its weight after this many seconds.
    success_gain, failure_gain : float >= 0
        g_s, g_f: evidence per second of a working / failing robot.
    peak_end : float in [0, 1]
        Weight of the session's lowest trust in the recalled trust a report starts from.
    reaction_s : float >= 0
        Reaction delay of interventions, seconds.
    base_rate : float >= 0
        Takeovers per second of a working robot at full trust.
    failure_boost, distrust_boost : float >= 0
        Log-rate added by a (perceived) failing frame and per unit of distrust 1 - τ.
    hold_s : float > 0
        Mean length of a takeover, seconds.
    switch_grab : float in [0, 1]
        Probability of taking over at a task switch.
    dead_zone : float >= 0
        Trust changes up to this size are critiqued as "unchanged".
    misclick : float in [0, 1]
        Probability of pressing one of the two unintended critique buttons.
    idle : float in [0, 1]
        Probability of pressing "unchanged" whatever was intended.
    grid : float in (0, 1]
        Step of the report grid; 1 / grid must be a whole number.
    anchor : float in [0, 1)
        Pull of a report toward the previous one.
    report_sd : float >= 0
        Noise of a report before clipping and rounding.
    archetype : str
        Label of the archetype the parameters were drawn from (informational).

    Raises
    ------
    ValueError
        Naming the first parameter out of its range.
    """

    propensity: float = 0.6
    prior_s: float = 10.0
    half_life_s: float = 30.0
    success_gain: float = 1.0
    failure_gain: float = 2.0
    peak_end: float = 0.3
    reaction_s: float = 0.5
    base_rate: float = 0.01
    failure_boost: float = 2.5
    distrust_boost: float = 2.5
    hold_s: float = 1.5
    switch_grab: float = 0.8
    dead_zone: float = 0.02
    misclick: float = 0.05
    idle: float = 0.2
    grid: float = 0.05
    anchor: float = 0.3
    report_sd: float = 0.05
    archetype: str = "typical"

    def __post_init__(self) -> None:
        rules = {  # name: (lowest, highest, lowest allowed?, highest allowed?)
            "propensity": (0.0, 1.0, False, False), "prior_s": (0.0, math.inf, False, False),
            "half_life_s": (0.0, math.inf, False, False),
            "success_gain": (0.0, math.inf, True, False),
            "failure_gain": (0.0, math.inf, True, False),
            "peak_end": (0.0, 1.0, True, True), "reaction_s": (0.0, math.inf, True, False),
            "base_rate": (0.0, math.inf, True, False),
            "failure_boost": (0.0, math.inf, True, False),
            "distrust_boost": (0.0, math.inf, True, False),
            "hold_s": (0.0, math.inf, False, False), "switch_grab": (0.0, 1.0, True, True),
            "dead_zone": (0.0, math.inf, True, False), "misclick": (0.0, 1.0, True, True),
            "idle": (0.0, 1.0, True, True), "grid": (0.0, 1.0, False, True),
            "anchor": (0.0, 1.0, True, False), "report_sd": (0.0, math.inf, True, False),
        }
        for name, (lo, hi, lo_ok, hi_ok) in rules.items():
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"ReputationParams.{name} must be a number, got "
                                 f"{value!r}") from None
            above = value >= lo if lo_ok else value > lo
            below = value <= hi if hi_ok else value < hi
            if not (math.isfinite(value) and above and below):
                span = f"{'[' if lo_ok else '('}{lo}, {hi}{']' if hi_ok else ')'}"
                raise ValueError(f"ReputationParams.{name} must be in {span}, got {value!r}")
            object.__setattr__(self, name, value)
        steps = 1.0 / self.grid
        if abs(steps - round(steps)) > 1e-9 * steps:
            raise ValueError(f"ReputationParams.grid must divide [0, 1] into whole steps "
                             f"(1 / grid an integer), got {self.grid!r}")

    @property
    def grid_steps(self) -> int:
        """Number of grid steps over [0, 1] (reports are multiples of 1 / grid_steps)."""
        return round(1.0 / self.grid)

    def replace(self, **changes: object) -> ReputationParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


#: Archetype centres. ``typical``: the defaults. ``cautious``: low propensity, failures weigh
#: heavily and are remembered long, quick to take over, fine-grained reports. ``lenient``: high
#: propensity, failures weigh little and are forgotten soon, slow to react, lazy critiques,
#: sticky reports. ``micromanager``: takes over often and for long whatever the robot does.
ARCHETYPES: dict[str, ReputationParams] = {
    "typical": ReputationParams(),
    "cautious": ReputationParams(propensity=0.4, prior_s=15.0, half_life_s=45.0,
                                 failure_gain=4.0, peak_end=0.5, reaction_s=0.3,
                                 failure_boost=3.5, distrust_boost=3.5, dead_zone=0.01,
                                 anchor=0.2, archetype="cautious"),
    "lenient": ReputationParams(propensity=0.75, half_life_s=20.0, failure_gain=1.2,
                                peak_end=0.15, reaction_s=0.8, base_rate=0.005,
                                failure_boost=2.0, distrust_boost=1.5, switch_grab=0.5,
                                dead_zone=0.04, idle=0.4, anchor=0.5, archetype="lenient"),
    "micromanager": ReputationParams(propensity=0.5, reaction_s=0.2, base_rate=0.05,
                                     failure_boost=3.5, distrust_boost=2.0, hold_s=3.0,
                                     switch_grab=0.95, misclick=0.1, archetype="micromanager"),
}

#: How often a cohort user comes from each archetype.
ARCHETYPE_WEIGHTS: dict[str, float] = {"typical": 0.4, "cautious": 0.2, "lenient": 0.2,
                                       "micromanager": 0.2}


def sample_reputation_params(rng: np.random.Generator, archetype: str | None = None,
                             spread: float = 0.25,
                             weights: Mapping[str, float] | None = None) -> ReputationParams:
    """One cohort user's parameters.

    The archetype is ``archetype``, or drawn with probabilities ``weights`` (by default
    :data:`ARCHETYPE_WEIGHTS`). Its centre (:data:`ARCHETYPES`) is perturbed independently per
    parameter: the positive scales (``prior_s``, ``half_life_s``, the gains, ``reaction_s``,
    ``base_rate``, the boosts, ``hold_s``, ``dead_zone``, ``report_sd``) are multiplied by
    exp(spread z) and the fractions (``propensity``, ``peak_end``, ``switch_grab``,
    ``misclick``, ``idle``, ``anchor``) move by spread z on the logit scale, z ~ N(0, 1). The
    report grid is drawn uniformly from :data:`GRIDS`. ``spread = 0`` keeps the centre's values
    (the grid is still drawn).

    Raises
    ------
    ValueError
        For an unknown archetype, negative or zero weights, or a bad spread.
    """
    if not (math.isfinite(spread) and spread >= 0):
        raise ValueError(f"spread must be a finite number >= 0, got {spread!r}")
    weights = ARCHETYPE_WEIGHTS if weights is None else dict(weights)
    names = list(weights)
    unknown = [n for n in names + ([archetype] if archetype else []) if n not in ARCHETYPES]
    if unknown:
        raise ValueError(f"unknown archetype(s) {unknown}; known: {list(ARCHETYPES)}")
    w = np.array([float(weights[n]) for n in names])
    if not (w.size and np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0):
        raise ValueError(f"weights must be finite, >= 0 and not all 0, got {weights!r}")
    name = archetype if archetype is not None else names[int(rng.choice(len(names),
                                                                        p=w / w.sum()))]
    centre = ARCHETYPES[name]
    z = rng.standard_normal(len(_LOG_SCALE) + len(_LOGIT_SCALE))
    vals = {}
    if spread > 0:  # (spread 0 keeps the centre exactly; the logit round trip would not)
        vals = {n: getattr(centre, n) * math.exp(spread * zi) for n, zi in zip(_LOG_SCALE, z)}
        for n, zi in zip(_LOGIT_SCALE, z[len(_LOG_SCALE):]):
            x = getattr(centre, n)
            vals[n] = 1.0 / (1.0 + math.exp(-(math.log(x / (1.0 - x)) + spread * zi)))
    vals["grid"] = GRIDS[int(rng.integers(len(GRIDS)))]
    return centre.replace(**vals)


def _leaky_sum(x: np.ndarray, decay: float, start: float) -> np.ndarray:
    """y_n = decay * y_{n-1} + x_n with y_{-1} = start."""
    return lfilter([1.0], [1.0, -decay], x, zi=[decay * start])[0]


def _reputation(ok: np.ndarray, prm: ReputationParams, fps: float, alpha: float,
                beta: float) -> tuple[np.ndarray, float, float]:
    """Trust τ_n of one session's frames from its agent_ok, and the closing α, β."""
    dt = 1.0 / fps
    lam = 2.0 ** (-dt / prm.half_life_s)
    a = _leaky_sum(prm.success_gain * dt * ok, lam, alpha)
    b = _leaky_sum(prm.failure_gain * dt * (1.0 - ok), lam, beta)
    m = prm.prior_s
    return (a + m * prm.propensity) / (a + b + m), float(a[-1]), float(b[-1])


def _delayed(x: np.ndarray, d: int, before: float) -> np.ndarray:
    """x shifted d frames later; the first d frames see ``before``."""
    if d == 0:
        return x
    return np.concatenate([np.full(min(d, x.size), before), x[:-d]])[:x.size]


def _takeovers(rng: np.random.Generator, ok: np.ndarray, ext: np.ndarray, tau: np.ndarray,
               tau_start: float, prm: ReputationParams, fps: float) -> np.ndarray:
    """The ``intervening`` flags of one session's frames."""
    d = round(prm.reaction_s * fps)
    fail_seen = 1.0 - _delayed(ok, d, 1.0)
    distrust_seen = 1.0 - _delayed(tau, d, tau_start)
    switch_seen = _delayed(ext, d, 0.0) == 1.0
    rate = prm.base_rate * np.exp(prm.failure_boost * fail_seen
                                  + prm.distrust_boost * distrust_seen)
    p_start = -np.expm1(-rate / fps)
    p_end = -math.expm1(-1.0 / (prm.hold_s * fps))
    u, v = rng.random(ok.size), rng.random(ok.size)
    start = (u < p_start) | (switch_seen & (v < prm.switch_grab))
    flags = np.zeros(ok.size)
    steering = False
    for n in range(ok.size):
        steering = u[n] >= p_end if steering else bool(start[n])
        flags[n] = steering
    return flags


def _critiques(rng: np.random.Generator, prompts: np.ndarray, tau: np.ndarray,
               tau_start: float, prm: ReputationParams) -> np.ndarray:
    """The button pressed at each prompt of one session (-1, 0 or +1)."""
    ref = np.concatenate([[tau_start], tau[prompts[:-1]]]) if prompts.size else prompts
    change = tau[prompts] - ref
    meant = np.where(np.abs(change) > prm.dead_zone, np.sign(change), 0.0)
    u_idle, u_miss, u_other = (rng.random(prompts.size) for _ in range(3))
    # The two buttons other than `meant`, in order: -1 -> (0, +1), 0 -> (-1, +1), +1 -> (-1, 0).
    other = np.where(u_other < 0.5, np.where(meant == -1.0, 0.0, -1.0),
                     np.where(meant == 1.0, 0.0, 1.0))
    pressed = np.where(u_miss < prm.misclick, other, meant)
    return np.where(u_idle < prm.idle, 0.0, pressed)


def sample_reputation_user(params: ReputationParams | None = None, *, window_s: float = 3.0,
                           sessions: int = 10, session_s: float = 60.0, fps: float = 10.0,
                           seed: SeedLike = None, fail_frac: tuple[float, float] = (0.0, 0.8),
                           fail_run_s: float = 2.0, session_fail: Sequence[float] | None = None,
                           switch_rate: float = 1.0 / 20.0,
                           prompt_s: tuple[float, float] = (5.0, 10.0),
                           answer_rate: float = 1.0, break_s: float = 30.0,
                           user: object = "r0") -> SyntheticUser:
    """Sample one out-of-model supervisor's frame log (see the module docstring).

    The frames do not depend on ``window_s``: the same seed gives the same frames for any W,
    and only ``evidence`` and the per-window ``trust`` change.

    Parameters
    ----------
    params : ReputationParams, optional
        The supervisor; the ``"typical"`` defaults when None.
    window_s : float
        Window length W of the returned evidence; ``window_s * fps >= 1``.
    sessions, session_s, fps, fail_frac, fail_run_s, session_fail, switch_rate, prompt_s, \
answer_rate
        The session protocol, as in :func:`datasets.synthetic.sample_user`.
    seed : int, SeedSequence, Generator or None
        Source of all randomness (``np.random.default_rng(seed)``).
    break_s : float >= 0
        Pause between sessions, during which the supervisor forgets but sees nothing.
    user : object
        Label written to the ``user`` column.

    Returns
    -------
    SyntheticUser
        ``trust`` is τ at the end of each window (t_0 = π); ``params`` is the
        :class:`ReputationParams` used.
    """
    params = ReputationParams() if params is None else params
    if not isinstance(params, ReputationParams):
        raise TypeError(f"params must be a ReputationParams, got {type(params).__name__}")
    protocol = SessionProtocol(sessions=sessions, session_s=session_s, fps=fps,
                               fail_run_s=fail_run_s, switch_rate=switch_rate,
                               prompt_s=prompt_s, answer_rate=answer_rate)
    window_s = protocol.check_window(window_s)
    if not (math.isfinite(break_s) and break_s >= 0):
        raise ValueError(f"break_s must be a finite number >= 0, got {break_s!r}")
    rng = np.random.default_rng(seed)
    q = session_fail_fractions(rng, protocol.sessions, fail_frac, session_fail)
    frames, prompts = protocol_frames(rng, protocol, q, user)

    n = protocol.n_frames
    ok_all = frames["agent_ok"].to_numpy()
    ext_all = frames["external"].to_numpy()
    tau_all = np.empty(len(frames))
    interv = np.zeros(len(frames))
    crit = np.full(len(frames), np.nan)
    feedback = np.full(len(frames), np.nan)
    alpha = beta = 0.0
    report = params.propensity  # what the first report is anchored to
    for s in range(protocol.sessions):
        if s > 0:
            keep = 2.0 ** (-break_s / params.half_life_s)
            alpha, beta = alpha * keep, beta * keep
        m = params.prior_s
        tau_start = (alpha + m * params.propensity) / (alpha + beta + m)
        rows = slice(s * n, (s + 1) * n)
        ok = ok_all[rows]
        tau, alpha, beta = _reputation(ok, params, protocol.fps, alpha, beta)
        tau_all[rows] = tau
        interv[rows] = _takeovers(rng, ok, ext_all[rows], tau, tau_start, params, protocol.fps)

        pf = prompts[s]
        pressed = _critiques(rng, pf, tau, tau_start, params)
        answered = rng.random(pf.size) < protocol.answer_rate
        crit[s * n + pf[answered]] = pressed[answered]

        recalled = (1.0 - params.peak_end) * tau[-1] + params.peak_end * tau.min()
        noisy = ((1.0 - params.anchor) * recalled + params.anchor * report
                 + params.report_sd * rng.standard_normal())
        report = round(min(1.0, max(0.0, noisy)) * params.grid_steps) / params.grid_steps
        feedback[(s + 1) * n - 1] = report
    frames["intervening"] = interv
    frames["critique"] = crit
    frames["feedback"] = feedback

    ev, step = window_steps(frames, window_s, protocol)
    last_frame = np.searchsorted(step, np.arange(len(ev)), side="right") - 1
    trust = np.concatenate([[params.propensity], tau_all[last_frame]])
    trust.flags.writeable = False
    q.flags.writeable = False
    log.debug("sampled reputation user %r (%s): %d sessions, %d frames, %d windows", user,
              params.archetype, protocol.sessions, len(frames), len(ev))
    return SyntheticUser(frames=frames, evidence=ev, trust=trust, params=params,
                         window_s=window_s, user=user, session_fail=q)


def sample_reputation_cohort(n_users: int, seed: int | None = 0, window_s: float = 3.0,
                             spread: float = 0.25, weights: Mapping[str, float] | None = None,
                             **kwargs: object) -> list[SyntheticUser]:
    """Sample ``n_users`` out-of-model supervisors with individual parameters.

    User j (label ``f"r{j:02d}"``) gets its own child of ``np.random.SeedSequence(seed)``,
    which draws its parameters (:func:`sample_reputation_params` with ``spread`` and
    ``weights``) and then its log (:func:`sample_reputation_user` with ``window_s`` and
    ``**kwargs``). So the first users of a larger cohort equal a smaller cohort with the same
    seed.

    Returns
    -------
    list of SyntheticUser
    """
    if int(n_users) != n_users or n_users < 0:
        raise ValueError(f"n_users must be a non-negative integer, got {n_users!r}")
    for key in ("seed", "user", "params"):
        if key in kwargs:
            raise ValueError(f"sample_reputation_cohort sets {key!r} itself; do not pass it")
    out = []
    for j, child in enumerate(np.random.SeedSequence(seed).spawn(int(n_users))):
        rng = np.random.default_rng(child)
        params = sample_reputation_params(rng, spread=spread, weights=weights)
        out.append(sample_reputation_user(params, seed=rng, window_s=window_s,
                                          user=f"r{j:02d}", **kwargs))
    return out

