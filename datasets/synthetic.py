"""Synthetic frame logs sampled from the OPTIMo DBN itself (thesis §5.2, eqs 5.1-5.4).

The sampler imitates the protocol of the trust-dynamics study (§4.3): minute-long sessions in
which an agent steers while occasionally failing, a supervisor who intervenes, answers
trust-change prompts every 5-10 s with a -1/0/+1 critique and reports absolute trust after each
session. Everything the supervisor does is drawn from OPTIMo's own CPDs, so a model with the
generating parameters is the correct model of the data, and the true latent trust is returned
alongside.

Generation of one user, in order:

1. **Frames and agent failures.** Frame n of a session is at time n / fps seconds (each session's
   clock starts at 0). ``agent_ok`` follows a two-state Markov chain (working / failing): a
   failure episode lasts on average ``fail_run_s`` seconds (it ends with probability
   ``1 - exp(-1 / (fail_run_s fps))`` per frame) and the working episodes are scaled so the
   long-run failing fraction of session s is q_s; the first frame is drawn from that stationary
   split. The q_s spread out over ``fail_frac = (lo, hi)`` by stratified sampling (one draw in
   each of S equal slices of the range, in random session order), so every user sees easy and
   hard sessions and the windowed performance p_k covers flawless, mixed and failed windows.
2. **External causes.** Task switches arrive as a Poisson process of rate ``switch_rate`` per
   second; each sets ``external = 1`` on the frame at or just before it.
3. **Windows.** :func:`optimo.evidence.windows` turns these frames into p_k and e_k exactly as the
   model will see them.
4. **Trust.** t_0 is uniform on [0, 1] (``prior=None``) or the given value; then
   t_k ~ eq 5.1 given t_{k-1} and (p_k, p_{k-1}) with p_0 := p_1 over the concatenated sessions,
   via :meth:`optimo.cpds.TrustPropagation.sample` (or, for parameters with a reversion rate
   ``w_tr`` other than 0, :meth:`optimo.cpds.RevertingPropagation.sample`). For parameters whose
   interventions move trust (``w_ti`` other than 0, :mod:`optimo.advice`) each window draws
   i_k from S(w_ib + w_it t_{k-1} + w_ie e_k) first and then t_k with the mean moved by
   w_ti i_k (step 5's draw of i_k is then this one).
5. **Supervisor.** i_k ~ Bernoulli(S(logit)) of eq 5.2; a critique c_k ~ eq 5.3 in each window
   holding a prompt (prompts at U(5, 10) s gaps from the session start; each answered with
   probability ``answer_rate``; when W exceeds the gap only the first prompt of a window is
   answered, so c_k keeps eq 5.3's distribution; the window is the one holding the prompt's
   frame); f_k ~ eq 5.4 (a normal around t_k truncated
   to [0, 1]) in the last window of each session.
6. **Back to frames.** ``intervening = 1`` on one contiguous run of frames (random length and
   position) inside each window with i_k = 1; the critique on the prompt's frame (the first frame
   at or after the prompt time); the feedback on the session's last frame.

Steps 1-2 (and the prompt times of step 5) do not involve the supervisor; they are
:class:`SessionProtocol` and :func:`protocol_frames`, which :mod:`datasets.reputation` reuses for
supervisors whose trust follows another process.

The returned :class:`SyntheticUser` holds the frames, ``evidence = windows(frames, W)`` (checked
against the sampled i, c, f) and the true trust t_0..t_K.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from scipy.special import expit
from scipy.stats import truncnorm

from optimo.cpds import Critique, Intervention, trust_propagation
from optimo.evidence import FRAME_COLUMNS, Evidence, windows
from optimo.params import BOUNDS, Params

if TYPE_CHECKING:  # the reputation sampler imports this module
    from .reputation import ReputationParams

log = logging.getLogger(__name__)

SeedLike = int | np.random.SeedSequence | np.random.Generator | None


@dataclass(frozen=True, eq=False)
class SyntheticUser:
    """One sampled user.

    Attributes
    ----------
    frames : DataFrame
        Frame log with the columns of :data:`optimo.evidence.FRAME_COLUMNS` (schema of
        :mod:`datasets.schema`); N rows.
    evidence : Evidence
        ``optimo.evidence.windows(frames, window_s)``: K steps.
    trust : ndarray, shape (K + 1,)
        True latent trust t_0 (before the first window) .. t_K (read-only).
    params : Params or ReputationParams
        Generating parameters: Θ of eqs 5.1-5.4 from :func:`sample_user`, the supervisor of
        :mod:`datasets.reputation` from its sampler.
    window_s : float
        Window length W used for sampling.
    user : object
        The user label written in ``frames``.
    session_fail : ndarray, shape (S,)
        Long-run failing fraction q_s of each session's agent (read-only).
    """

    frames: pd.DataFrame
    evidence: Evidence
    trust: np.ndarray
    params: Params | ReputationParams
    window_s: float
    user: object
    session_fail: np.ndarray


def cohort_base() -> Params:
    """Centre of the synthetic cohort: Table 5-1's trust dynamics, milder reactions.

    The propagation weights are those of Table 5-1 (+0.0064 per flawless 3-s window, -0.0089
    per failed one). Table 5-1's intervention and critique weights make both nearly
    deterministic; here the intervention logit falls from +6 at t = 0 to -6 at t = 1 (50 % at
    t = 0.5), a trust drop of 0.01 adds +2, a task switch +3; a critique needs a trust change
    beyond o_c = 0.002 with slope k_c = 400, and a prompt is misanswered with probability
    b_c = 0.02 per wrong button.
    """
    return Params(w_tb=-0.0089, w_tp=0.0153, w_td=0.0029, w_ib=6.0, w_it=-12.0, w_id=-200.0,
                  w_ie=3.0, o_c=0.002, k_c=400.0, b_c=0.02)


def sample_params(rng: np.random.Generator, base: Params | None = None,
                  spread: float = 0.25, max_tries: int = 1000) -> Params:
    """Perturb ``base`` into one user's parameters.

    Every weight is multiplied by exp(spread z), z ~ N(0, 1) independently (signs are kept),
    except ``w_ib``, which is re-derived from the perturbed 50 %-intervention trust
    t* = -w_ib / w_it, shifted by 0.4 spread z. Draws are rejected (not clipped) until the
    result is inside :data:`optimo.params.BOUNDS`, t* is in [0.15, 0.85] (so interventions are
    neither always nor never) and the break-even performance -w_tb / w_tp of eq 5.1 is in
    [0.2, 0.9] (so trust can both rise and fall). With ``base.w_ti`` != 0, ``w_id`` is -w_it
    (the tie of :mod:`optimo.params`). ``spread = 0`` returns ``base``.
    """
    base = cohort_base() if base is None else base
    if not (math.isfinite(spread) and spread >= 0):
        raise ValueError(f"spread must be a finite number >= 0, got {spread!r}")
    if spread == 0:
        return base
    if base.w_it == 0:
        raise ValueError("base.w_it must be non-zero to define the 50 %-intervention trust")
    t_star0 = -base.w_ib / base.w_it
    names = ("w_tb", "w_tp", "w_td", "w_it", "w_id", "w_ie", "o_c", "k_c", "b_c")
    for _ in range(max_tries):
        z = rng.standard_normal(len(names) + 1)
        vals = {n: getattr(base, n) * math.exp(spread * zi) for n, zi in zip(names, z)}
        t_star = t_star0 + 0.4 * spread * z[-1]
        vals["w_ib"] = -t_star * vals["w_it"]
        if base.w_ti != 0.0:    # the tie of optimo.params (same draws, so same streams)
            vals["w_id"] = -vals["w_it"]
        inside = all(BOUNDS[n][0] <= v <= BOUNDS[n][1] for n, v in vals.items())
        break_even = -vals["w_tb"] / vals["w_tp"] if vals["w_tp"] != 0 else np.inf
        if inside and 0.15 <= t_star <= 0.85 and 0.2 <= break_even <= 0.9:
            return base.replace(**vals)
    raise ValueError(f"no perturbation of the base parameters met the sanity limits in "
                     f"{max_tries} tries; reduce spread ({spread}) or check base")


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


@dataclass(frozen=True)
class SessionProtocol:
    """The study protocol of §4.3 as the synthetic samplers run it (validated, no randomness).

    :func:`sample_user` and :func:`datasets.reputation.sample_reputation_user` share it, so their
    sessions, agent failures, task switches and critique prompts come from the same machinery
    (:func:`protocol_frames`); only the supervisor differs.

    Attributes
    ----------
    sessions : int
        Number of sessions S (labelled 0 .. S-1).
    session_s : float
        Length of each session in seconds.
    fps : float
        Frame rate; each session holds :attr:`n_frames` = round(session_s fps) frames.
    fail_run_s : float
        Mean length of one agent failure episode in seconds.
    switch_rate : float
        Task switches (external causes) per second; 0 disables them.
    prompt_s : (lo, hi)
        Range of the gaps between critique prompts in seconds.
    answer_rate : float in [0, 1]
        Probability that a prompt is answered.

    Raises
    ------
    ValueError
        Naming the first setting out of its range.
    """

    sessions: int = 10
    session_s: float = 60.0
    fps: float = 10.0
    fail_run_s: float = 2.0
    switch_rate: float = 1.0 / 20.0
    prompt_s: tuple[float, float] = (5.0, 10.0)
    answer_rate: float = 1.0

    def __post_init__(self) -> None:
        for name in ("session_s", "fps", "fail_run_s"):
            object.__setattr__(self, name, _check_positive(name, getattr(self, name)))
        sessions = self.sessions
        if int(sessions) != sessions or sessions < 1:
            raise ValueError(f"sessions must be a positive integer, got {sessions!r}")
        object.__setattr__(self, "sessions", int(sessions))
        if self.n_frames < 1:
            raise ValueError(f"session_s * fps must give at least one frame, got "
                             f"{self.session_s} * {self.fps}")
        if not (math.isfinite(self.switch_rate) and self.switch_rate >= 0):
            raise ValueError(f"switch_rate must be a finite number >= 0, got "
                             f"{self.switch_rate!r}")
        gap = (float(self.prompt_s[0]), float(self.prompt_s[1]))
        if not (0 < gap[0] <= gap[1] and math.isfinite(gap[1])):
            raise ValueError(f"prompt_s must be (lo, hi) with 0 < lo <= hi, got "
                             f"{self.prompt_s!r}")
        object.__setattr__(self, "prompt_s", gap)
        if not 0.0 <= self.answer_rate <= 1.0:
            raise ValueError(f"answer_rate must be in [0, 1], got {self.answer_rate!r}")

    @property
    def n_frames(self) -> int:
        """Frames per session."""
        return round(self.session_s * self.fps)

    def check_window(self, window_s: float) -> float:
        """``window_s`` as a float, checked to be positive and to hold at least one frame."""
        window_s = _check_positive("window_s", window_s)
        if window_s * self.fps < 1.0:
            raise ValueError(f"window_s * fps must be >= 1 so every window holds a frame, got "
                             f"{window_s} * {self.fps}")
        return window_s


def session_fail_fractions(rng: np.random.Generator, sessions: int,
                           fail_frac: tuple[float, float],
                           session_fail: Sequence[float] | None) -> np.ndarray:
    """The long-run failing fraction q_s of each session's agent, shape (S,).

    ``session_fail`` when given; otherwise one stratified draw per session from ``fail_frac``
    (step 1 of the module docstring).
    """
    if session_fail is not None:
        q = np.array(session_fail, dtype=float)  # a copy: it is frozen later
        if q.shape != (sessions,):
            raise ValueError(f"session_fail must hold one fraction per session ({sessions}), "
                             f"got shape {q.shape}")
    else:
        lo, hi = (float(v) for v in fail_frac)
        if not lo <= hi:
            raise ValueError(f"fail_frac must be (lo, hi) with lo <= hi, got {fail_frac!r}")
        q = lo + (hi - lo) * (rng.permutation(sessions) + rng.random(sessions)) / sessions
        q = np.clip(q, lo, hi)  # guards only against rounding at hi
    bad = ~((q >= 0) & (q < 1))
    if bad.any():
        name = "session_fail" if session_fail is not None else "fail_frac"
        raise ValueError(f"{name}: failing fractions must be in [0, 1); got {q[bad].tolist()}")
    return q


def failure_chain(rng: np.random.Generator, n: int, q: float, fail_run_s: float,
                  fps: float) -> np.ndarray:
    """agent_ok (0/1 float) of n frames from the two-state chain with failing fraction q."""
    ok = np.ones(n)
    if q == 0.0:
        return ok
    leave_fail = -math.expm1(-1.0 / (fail_run_s * fps))  # P(failing -> working) per frame
    # Stationary split q = a / (a + leave_fail) with a = P(working -> failing) per frame.
    leave_ok = q * leave_fail / (1.0 - q)
    if leave_ok > 1.0:
        raise ValueError(f"failing fraction {q} is too high for fail_run_s={fail_run_s} at "
                         f"{fps} fps: working episodes would be shorter than one frame")
    failing = rng.random() < q
    pos = 0
    while pos < n:
        length = int(rng.geometric(leave_fail if failing else leave_ok))
        if failing:
            ok[pos:pos + length] = 0.0
        pos += length
        failing = not failing
    return ok


def prompt_frames(rng: np.random.Generator, n: int, fps: float,
                  gap: tuple[float, float]) -> np.ndarray:
    """Frame indices of the critique prompts of one session (first frame at/after each prompt)."""
    lo, hi = gap
    out = []
    t = 0.0
    last = (n - 1) / fps
    while True:
        t += rng.uniform(lo, hi)
        if t > last:
            return np.array(out, dtype=np.int64)
        out.append(min(n - 1, math.ceil(t * fps)))


def protocol_frames(rng: np.random.Generator, protocol: SessionProtocol, q: np.ndarray,
                    user: object) -> tuple[pd.DataFrame, list[np.ndarray]]:
    """The supervisor-free part of a frame log: steps 1-2 of the module docstring.

    Parameters
    ----------
    rng : Generator
        Source of the draws (per session: task switches, agent failures, prompts, in that order).
    protocol : SessionProtocol
    q : ndarray, shape (S,)
        Failing fraction of each session (:func:`session_fail_fractions`).
    user : object
        Label written to the ``user`` column.

    Returns
    -------
    frames : DataFrame
        S * n_frames rows in the columns of :data:`optimo.evidence.FRAME_COLUMNS`, with
        ``agent_ok`` and ``external`` drawn, ``intervening`` 0 and no critique or feedback.
    prompts : list of S int arrays
        Frame indices (within each session) of the critique prompts.
    """
    n_frames, fps = protocol.n_frames, protocol.fps
    ok, ext, prompts = [], [], []
    for s in range(protocol.sessions):
        switches = np.zeros(n_frames)
        if protocol.switch_rate > 0:
            n_switch = rng.poisson(protocol.switch_rate * n_frames / fps)
            switches[np.floor(rng.uniform(0.0, n_frames / fps, n_switch) * fps)
                     .astype(np.int64).clip(0, n_frames - 1)] = 1.0
        ext.append(switches)
        ok.append(failure_chain(rng, n_frames, float(q[s]), protocol.fail_run_s, fps))
        prompts.append(prompt_frames(rng, n_frames, fps, protocol.prompt_s))
    n_all = protocol.sessions * n_frames
    frames = pd.DataFrame({
        "user": [user] * n_all, "session": np.repeat(np.arange(protocol.sessions), n_frames),
        "time": np.tile(np.arange(n_frames) / fps, protocol.sessions),
        "agent_ok": np.concatenate(ok), "intervening": np.zeros(n_all),
        "external": np.concatenate(ext), "critique": np.full(n_all, np.nan),
        "feedback": np.full(n_all, np.nan),
    })
    return frames[list(FRAME_COLUMNS)], prompts


def window_steps(frames: pd.DataFrame, window_s: float,
                 protocol: SessionProtocol) -> tuple[Evidence, np.ndarray]:
    """``windows(frames, window_s)`` and the step index of every frame (the same arithmetic).

    Returns
    -------
    evidence : Evidence
        K steps, ``K = S * (steps per session)``.
    step : int ndarray, shape (S * n_frames,)
        The window each frame falls in, non-decreasing.
    """
    evidence = windows(frames, window_s)
    time = np.arange(protocol.n_frames) / protocol.fps
    local = np.floor((time - time[0]) / window_s).astype(np.int64)
    per_session = int(local[-1]) + 1
    if len(evidence) != protocol.sessions * per_session:  # pragma: no cover - windowing change
        raise RuntimeError("window count disagrees with optimo.evidence.windows")
    step = (np.arange(protocol.sessions)[:, None] * per_session + local[None, :]).ravel()
    return evidence, step


def sample_user(params: Params, *, window_s: float = 3.0, sessions: int = 10,
                session_s: float = 60.0, fps: float = 10.0, seed: SeedLike = None,
                prior: float | None = None, fail_frac: tuple[float, float] = (0.0, 0.8),
                fail_run_s: float = 2.0, session_fail: Sequence[float] | None = None,
                switch_rate: float = 1.0 / 20.0, prompt_s: tuple[float, float] = (5.0, 10.0),
                answer_rate: float = 1.0, user: object = "u0") -> SyntheticUser:
    """Sample one user's frame log from the OPTIMo DBN (see the module docstring for the steps).

    Parameters
    ----------
    params : Params
        Θ, sigma_t and sigma_f of eqs 5.1-5.4.
    window_s : float
        Window length W in seconds; ``window_s * fps >= 1`` so no window is empty.
    sessions : int
        Number of sessions S (labelled 0 .. S-1).
    session_s : float
        Length of each session in seconds; it holds round(session_s fps) frames.
    fps : float
        Frame rate.
    seed : int, SeedSequence, Generator or None
        Source of all randomness (``np.random.default_rng(seed)``); the same int seed gives the
        same user.
    prior : float in [0, 1] or None
        Initial trust t_0; None draws it uniformly (OPTIMo's default prior).
    fail_frac : (lo, hi)
        Range of the per-session failing fractions q_s, 0 <= lo <= hi < 1.
    fail_run_s : float
        Mean length of one agent failure episode in seconds.
    session_fail : sequence of S floats, optional
        Explicit q_s per session (overrides ``fail_frac``).
    switch_rate : float
        Task switches (external causes) per second; 0 disables them.
    prompt_s : (lo, hi)
        Range of the gaps between critique prompts, seconds (the study's 5-10 s).
    answer_rate : float in [0, 1]
        Probability that a prompt is answered.
    user : object
        Label written to the ``user`` column.

    Returns
    -------
    SyntheticUser
    """
    if not isinstance(params, Params):
        raise TypeError(f"params must be an optimo.params.Params, got {type(params).__name__}")
    protocol = SessionProtocol(sessions=sessions, session_s=session_s, fps=fps,
                               fail_run_s=fail_run_s, switch_rate=switch_rate,
                               prompt_s=prompt_s, answer_rate=answer_rate)
    window_s = protocol.check_window(window_s)
    if prior is not None and not (0.0 <= float(prior) <= 1.0):
        raise ValueError(f"prior must be None or a trust value in [0, 1], got {prior!r}")
    sessions, n_frames = protocol.sessions, protocol.n_frames

    rng = np.random.default_rng(seed)
    q = session_fail_fractions(rng, sessions, fail_frac, session_fail)

    # (a) frames, agent failures, external causes, prompt frames
    frames, prompts = protocol_frames(rng, protocol, q, user)

    # (b) windows as the model sees them; frame -> step map with the same arithmetic
    ev0, step = window_steps(frames, window_s, protocol)
    n_steps = len(ev0)
    per_session = n_steps // sessions

    # (c) latent trust and the supervisor's observations
    trust = np.empty(n_steps + 1)
    trust[0] = rng.uniform() if prior is None else float(prior)
    ks = np.arange(n_steps)
    if params.w_ti == 0.0:
        propagation = trust_propagation(params, ev0.p)   # eq 5.1, with reversion if w_tr != 0
        for k in range(n_steps):
            trust[k + 1] = float(propagation.sample(trust[k], k, rng))
        t_now, t_prev = trust[1:], trust[:-1]
        logit = Intervention(np.full(n_steps, np.nan), ev0.e, params).logit(t_now, t_prev, ks)
        i = (rng.random(n_steps) < expit(logit)).astype(float)
    else:
        # the intervention moves trust (optimo.advice): i_k from t_{k-1}, then t_k given i_k
        moves = [trust_propagation(params, ev0.p, None, np.full(n_steps, u)) for u in (0.0, 1.0)]
        i = np.empty(n_steps)
        for k in range(n_steps):
            z = params.w_ib + params.w_it * trust[k] + params.w_ie * ev0.e[k]
            i[k] = float(rng.random() < expit(z))
            trust[k + 1] = float(moves[int(i[k])].sample(trust[k], k, rng))
        t_now, t_prev = trust[1:], trust[:-1]

    lp_down, lp_zero, _ = Critique(np.full(n_steps, np.nan), params).log_probs(t_now - t_prev)
    p_down, p_zero = np.exp(lp_down), np.exp(lp_zero)
    u = rng.random(n_steps)
    c_all = np.where(u < p_down, -1.0, np.where(u < p_down + p_zero, 0.0, 1.0))
    c = np.full(n_steps, np.nan)
    crit_col = np.full(len(frames), np.nan)
    for s in range(sessions):
        pf = prompts[s]
        if pf.size == 0:
            continue
        answered = pf[rng.random(pf.size) < protocol.answer_rate]
        rows = s * n_frames + answered
        steps, first = np.unique(step[rows], return_index=True)
        c[steps] = c_all[steps]
        crit_col[rows[first]] = c_all[steps]

    last_steps = (np.arange(sessions) + 1) * per_session - 1
    f = np.full(n_steps, np.nan)
    t_last = trust[last_steps + 1]
    sf = params.sigma_f
    f[last_steps] = truncnorm.rvs(-t_last / sf, (1.0 - t_last) / sf, loc=t_last, scale=sf,
                                  size=sessions, random_state=rng)

    # (d) write the window-level draws back onto frames
    interv = np.zeros(len(frames))
    starts = np.searchsorted(step, ks, side="left")
    stops = np.searchsorted(step, ks, side="right")
    for k in np.flatnonzero(i):
        n_k = stops[k] - starts[k]
        length = int(rng.integers(1, n_k + 1))
        first = starts[k] + int(rng.integers(0, n_k - length + 1))
        interv[first:first + length] = 1.0
    feedback = np.full(len(frames), np.nan)
    feedback[(np.arange(sessions) + 1) * n_frames - 1] = f[last_steps]
    frames["intervening"] = interv
    frames["critique"] = crit_col
    frames["feedback"] = feedback

    # (e) the evidence the model will see, checked against the draws
    ev = windows(frames, window_s)
    for name, want in (("p", ev0.p), ("e", ev0.e), ("i", i), ("c", c), ("f", f)):
        if not np.array_equal(getattr(ev, name), want, equal_nan=True):  # pragma: no cover
            raise RuntimeError(f"sampled {name} disagrees with windows(frames) of the sample")
    log.debug("sampled user %r: %d sessions, %d frames, %d windows", user, sessions, len(frames),
              n_steps)
    trust.flags.writeable = False
    q.flags.writeable = False
    return SyntheticUser(frames=frames, evidence=ev, trust=trust, params=params,
                         window_s=window_s, user=user, session_fail=q)


def sample_cohort(n_users: int, seed: int | None = 0, base: Params | None = None,
                  spread: float = 0.25, **kwargs) -> list[SyntheticUser]:
    """Sample ``n_users`` users with individually perturbed parameters.

    User j (label ``f"u{j:02d}"``) gets its own child of ``np.random.SeedSequence(seed)``, which
    drives both :func:`sample_params` (perturbing ``base``, by default :func:`cohort_base`, with
    ``spread``) and :func:`sample_user` (called with ``**kwargs``). So the first users of a
    larger cohort equal a smaller cohort with the same seed.

    Returns
    -------
    list of SyntheticUser
    """
    if int(n_users) != n_users or n_users < 0:
        raise ValueError(f"n_users must be a non-negative integer, got {n_users!r}")
    for key in ("seed", "user"):
        if key in kwargs:
            raise ValueError(f"sample_cohort sets {key!r} itself; do not pass it")
    out = []
    for j, child in enumerate(np.random.SeedSequence(seed).spawn(int(n_users))):
        rng = np.random.default_rng(child)
        params = sample_params(rng, base, spread)
        out.append(sample_user(params, seed=rng, user=f"u{j:02d}", **kwargs))
    return out
