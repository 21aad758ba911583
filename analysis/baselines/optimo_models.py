"""OPTIMo variants in the shape of the comparison (:mod:`.base`), as in Table 5-2 and beyond.

A variant is a window length and a way of sharing strength across users:

========== ==========================================================================
window     ``"fine"``: W = 3 s, the real-time model; ``"coarse"``: one window per session
           (W = the longest training session, rounded up to a whole second, at least 1 s; the
           thesis's 150 s for one-minute sessions did the same), or a number of seconds
mode       ``"cohort"``: personalised under a population learned from every user
           (:func:`optimo.fit_cohort`); ``"alone"``: each user under the default population
           only; ``"pooled"``: one Θ for all users
========== ==========================================================================

All three modes come out of one :func:`optimo.fit_cohort` run (its first round is the users
alone, and it fits the pooled Θ beside), so variants that differ only in mode share a
:class:`OPTIMoFits` and cost one fit; without a cohort variant the users are fitted alone (with
the seeds a cohort fit would give them) and the pooled Θ with restarts of its own.

The pooled Θ is then refined by maximum likelihood, one climb from its maximum a posteriori
value (``pooled_ml=True``, the default). The default population is a prior for *one* user's Θ,
scaled to W-second windows; the pooled likelihood holds every user's data, and the thesis's
aggregate model had no prior. Where the windows are not W seconds of a continuous task (a
turn-based study has one window per trial) that prior is also the wrong scale. On the VR data
(100 users, trials 1-5 -> 6-10, "rev" family) the climb moves w_tr from 0.053 to 0.104 and the
test rmse_f of the predictive mean from 0.0709 to 0.0675 (persistence 0.0925). Starting from
the MAP value keeps the climb away from the poor optima that unregularised restarts can find.

Forecasts follow :func:`optimo.evaluate`: the model filters the training windows, then predicts
each test window's feedback from the test evidence without the reports; a report is forecast by
the window that holds it: the whole predictive distribution over the feedback grid, and as the
point forecast its mean (``point="mean"``, the default) or its most probable value
(``point="mle"``, what Table 5-2 scored). The mean is the default because RMSE_f is a squared
error, which the predictive mean minimises in expectation and the mode does not; it is also
what the other probabilistic baselines forecast (the Beta model's mean), so all of them are
scored alike. The scores hold the other one too (``rmse_f_mle`` or ``rmse_f_mean``), and
OPTIMo's intervention and critique accuracies and log-losses (:func:`optimo.evaluate`).

**The intervention as a cause ("adv" family).** With ``w_ti`` (:mod:`optimo.advice`) the
window's intervention moves trust: on the hybrid VR data, not taking the robot's advice lowers
the trust reported after the trial. Fitted by the joint likelihood of interventions and
reports, the pooled Θ makes the intervention also a steep symptom of low trust
(w_it = -21) and forecasts the held-out reports no better than the "rev" family (test rmse_f
of the predictive mean 0.0690 with 30 restarts, against 0.0676); the intervention's evidence
about trust then fights its effect. Holding w_it at 0 (a prior of sd 0.001: whether the
supervisor intervenes does not depend on their trust, and the intervention only acts through
the transition) gives 0.0636, 31 % below persistence's 0.0925 (pooled, 10 restarts, seed 0;
w_ti = -0.126, w_tr = 0.297). The price is the intervention forecast: P(i_k) then depends on
the external cause alone. Where interventions are symptoms of trust the family loses: on ten
users sampled from OPTIMo itself (``sample_cohort(10, seed=3)``, 60-s sessions) its pooled fit
scores 0.142 against the "rev" family's 0.095 (persistence 0.190), having set the
interventions' evidence aside. It is a variant for data whose interventions act on trust, for
the comparison to rank, not a replacement. Its cohort variant learns the population of
(Θ, σ_t, σ_f, w_tr, w_ti) with w_it held at 0 in every user and in the population
(:func:`optimo.fit_cohort` takes the family's ``prior_sd`` as part of each user's likelihood).

**The cohort variants of "rev" and "adv" on turn-based data.** With the empirical Bayes rounds
of an earlier :func:`optimo.fit_cohort` they did badly: on the first 25 VR users
``OPTIMo_fine_cohort_adv`` scored 0.263 and ``OPTIMo_fine_cohort_rev`` 0.140 against persistence's
0.098 and the pooled "adv" fit's 0.080, in about 18 minutes each (the rounds did not converge).
Centred on the pooled fit, with the spread chosen by forward chaining, ``OPTIMo_fine_cohort_adv``
scored 0.079, 0.059, 0.063 and 0.058 on the four 25-user parts of the VR data (pooled "adv" 0.080,
0.058, 0.063, 0.059) and 0.063 on all 100 (pooled 0.064); it is a default model, as are the
"adv" archetypes.

A report made before the first session (``UserSplit.initial_f``) is not used: the fits start
from a uniform belief, and the test forecasts from the last training belief.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from optimo.auto import FAMILIES as _FAMILIES

from .base import GRID, Forecast, NotApplicable, UserSplit

#: Window length of the fine variant, seconds (thesis §5.3).
FINE_WINDOW_S = 3.0
MODES = ("cohort", "alone", "pooled", "archetypes")
#: Families of fit options by name suffix: "" the thesis's model and noise scales (σ_t = 0.005
#: per 3 s, σ_f = 0.1); "rev" beyond the thesis, with mean reversion (``w_tr``) and both noise
#: scales fitted with Θ; "adv" that and the intervention as a cause of trust instead of a
#: symptom (module docstring): ``w_ti`` fitted and ``w_it`` held at 0
#: (:data:`optimo.auto.FAMILIES`, whose "thesis" is the empty suffix here).
FAMILIES = {"" if name == "thesis" else name: options for name, options in _FAMILIES.items()}


def session_window(splits: Sequence[UserSplit]) -> float:
    """W of the coarse variant: the longest training session, rounded up, at least 1 s."""
    longest = 0.0
    for s in splits:
        span = s.train.groupby("session", sort=False)["time"].agg(lambda t: t.max() - t.min())
        longest = max(longest, float(span.max()) if len(span) else 0.0)
    return float(max(1.0, math.floor(longest) + 1.0))


class OPTIMoFits:
    """The fits of one window and family, shared by the variants that differ only in mode.

    The pooled Θ (:func:`optimo.fit_pooled`) is fitted once and is the centre of the cohort and
    archetype fits; the users alone are fitted together (:func:`optimo.many.fit_many`).

    Parameters
    ----------
    window : "fine", "coarse" or float
        The window length (see the module docstring).
    restarts, seed, jobs :
        As in :func:`optimo.fit_cohort` (``jobs``: threads of the likelihood engine; the
        results do not depend on it).
    pooled_ml : bool
        Refine the pooled Θ by maximum likelihood from its MAP value (module docstring).
    **options
        Further fit options (``sigma_t``, ``sigma_f``, ``w_tr``, ``w_ti``, ``prior_sd``,
        ``bins``...).
    """

    def __init__(self, window: str | float = "fine", restarts: int = 10, seed: int | None = 0,
                 jobs: int = 1, progress: bool = False, pooled_ml: bool = True,
                 **options) -> None:
        if not (window in ("fine", "coarse") or (isinstance(window, (int, float))
                                                  and not isinstance(window, bool)
                                                  and math.isfinite(window) and window > 0)):
            raise ValueError(f"window must be 'fine', 'coarse' or a positive number of seconds, "
                             f"got {window!r}")
        self.window, self.restarts, self.seed, self.jobs = window, restarts, seed, jobs
        self.progress, self.options, self.pooled_ml = progress, options, bool(pooled_ml)
        self.modes: set[str] = set()
        self.window_s: float | None = None
        self.result = None
        self._fitted_on: list | None = None

    def label(self) -> str:
        return self.window if isinstance(self.window, str) else f"W{self.window:g}"

    def fit(self, splits: Sequence[UserSplit]):
        """The fits on ``splits`` (made once per list of splits; :class:`optimo.candidates.
        Candidates`): ``pooled``, ``alone``, ``models`` (the cohort's) and ``archetypes``, each
        as the modes need."""
        c = self.candidates(splits)
        self.result = _Fits(c.alone() if "alone" in self.modes else {}, c.pooled(),
                            dict(c.cohort().models) if "cohort" in self.modes else {},
                            c.archetypes() if "archetypes" in self.modes else None)
        return self.result

    def adopt(self, splits: Sequence[UserSplit], candidates) -> None:
        """Take ``candidates`` made elsewhere (a worker process) for ``splits``."""
        self.candidates(splits)
        candidates.jobs = self.jobs
        self._candidates = candidates

    def candidates(self, splits: Sequence[UserSplit]):
        """The :class:`optimo.candidates.Candidates` of ``splits`` (made once per list)."""
        import optimo
        from optimo.candidates import Candidates

        if self._fitted_on is not None and len(self._fitted_on) == len(splits) and all(
                a is b for a, b in zip(self._fitted_on, splits)):
            return self._candidates
        if self.window == "fine":
            w = FINE_WINDOW_S
        elif self.window == "coarse":
            w = session_window(splits)
        else:
            w = float(self.window)
        train = {s.user: optimo.windows(s.train, w) for s in splits}
        self._candidates = Candidates(train, self.restarts, self.seed, self.jobs, window_s=w,
                                      pooled_ml=self.pooled_ml, progress=self.progress,
                                      **self.options)
        self.window_s, self._fitted_on, self.result = w, list(splits), None
        return self._candidates


@dataclass(frozen=True)
class _Fits:
    """What :class:`OPTIMoFits` made: the users alone, the pooled Θ, the cohort's users and
    the archetype fit (each empty or None where no variant needed it)."""

    alone: dict
    pooled: object
    models: dict
    archetypes: object = None


class OPTIMoModel:
    """An OPTIMo variant as a :class:`~.base.TrustModel`.

    Parameters
    ----------
    mode : {"cohort", "alone", "pooled"}
        How strength is shared across users (module docstring).
    window : "fine", "coarse" or float
        The window length, when ``fits`` is not given.
    fits : OPTIMoFits, optional
        A fit shared with other modes of the same window and options.
    name : str, optional
        Name in tables (default ``OPTIMo_<window>_<mode>``).
    point : {"mean", "mle"}
        The point forecast of a report: the predictive mean or the most probable value.
    **options
        Options of a new :class:`OPTIMoFits` (``restarts``, ``seed``, ``jobs``, ``sigma_t``...).
    """

    def __init__(self, mode: str = "cohort", window: str | float = "fine",
                 fits: OPTIMoFits | None = None, name: str | None = None, point: str = "mean",
                 **options) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if point not in ("mean", "mle"):
            raise ValueError(f"point must be 'mean' or 'mle', got {point!r}")
        self.mode, self.point = mode, point
        self.fits = fits if fits is not None else OPTIMoFits(window, **options)
        self.fits.modes.add(mode)
        self.name = name or f"OPTIMo_{self.fits.label()}_{mode}"
        self._models: dict = {}

    def fit(self, splits: Sequence[UserSplit]) -> OPTIMoModel:
        self._models = self.fits.candidates(splits).models(self.mode)
        return self

    def model(self, user):
        """The fitted model of ``user``."""
        if user not in self._models:
            raise KeyError(f"{self.name} was not fitted to user {user!r}")
        return self._models[user]

    def _window_s(self) -> float:
        return self.fits.window_s

    def predict(self, split: UserSplit) -> Forecast:
        import optimo

        w = self._window_s()
        train_ev = optimo.windows(split.train, w)
        test_ev = optimo.windows(split.test, w)
        scores = optimo.evaluate(self.model(split.user), train_ev, test_ev, targets="observed")
        index = report_windows(split.test, test_ev, w)
        probs = scores.pred_f.probs[index]
        if not np.allclose(scores.pred_f.outcomes, GRID):
            raise AssertionError("OPTIMo's feedback grid is not the comparison's")
        extra = {k: v for k, v in scores.as_dict().items()
                 if k in ("acc_i", "acc_c", "logloss_i", "logloss_c") and v is not None}
        if self.point == "mean":
            point = probs @ GRID
            extra["rmse_f_mle"] = scores.rmse_f
        else:
            point = scores.pred_f.mle[index]
            extra["rmse_f_mean"] = scores.rmse_f_mean
        return Forecast(point=point, probs=probs, scores=extra)


class OPTIMoAuto(OPTIMoModel):
    """OPTIMo whose transition family and way of sharing are chosen per data set by forward
    chaining inside the training sessions (:mod:`optimo.auto`): each candidate forecasts every
    user's later training sessions from the earlier ones, and the least squared error wins.

    Parameters
    ----------
    fits : mapping
        Family name (:data:`optimo.auto.FAMILIES`) -> the :class:`OPTIMoFits` of the fine
        window with that family's options (shared with the other variants of a comparison).
    modes : sequence
        Ways of sharing to choose among (:data:`optimo.auto.MODES`).
    name, point :
        As in :class:`OPTIMoModel`.
    """

    def __init__(self, fits, modes=None, name: str = "OPTIMo_auto", point: str = "mean") -> None:
        from optimo.auto import MODES as AUTO_MODES

        if point not in ("mean", "mle"):
            raise ValueError(f"point must be 'mean' or 'mle', got {point!r}")
        self.family_fits = dict(fits)
        if not self.family_fits:
            raise ValueError("fits must name at least one family")
        self.auto_modes = tuple(AUTO_MODES if modes is None else modes)
        self.mode, self.point, self.name = "auto", point, name
        self.choice: tuple | None = None
        self.scores = None
        self._models: dict = {}

    def fit(self, splits: Sequence[UserSplit]) -> OPTIMoAuto:
        from optimo.auto import choose, gather_errors

        errors = gather_errors({f: fits.candidates(splits)
                                for f, fits in self.family_fits.items()}, self.auto_modes)
        if not errors:
            raise NotApplicable(f"{self.name} needs users with two or more training sessions "
                                f"and a report in the last one, to choose by")
        self.choice, self.scores = choose(errors)
        family, mode = self.choice
        self._models = self.family_fits[family].candidates(splits).models(mode)
        return self

    def describe_choice(self) -> str:
        """What was chosen and why, in one sentence computed from the inner-fold scores."""
        from optimo.auto import choice_reason

        if self.scores is None:
            return f"{self.name} is not fitted"
        return "chose the " + choice_reason(self.scores)

    def predict(self, split: UserSplit) -> Forecast:
        out = super().predict(split)
        return Forecast(point=out.point, probs=out.probs,
                        scores={**out.scores, "auto_choice": "/".join(self.choice)})

    def _window_s(self) -> float:
        return self.family_fits[self.choice[0]].window_s


def report_windows(frames: pd.DataFrame, ev, window_s: float) -> np.ndarray:
    """Index into ``ev`` -- the windows of ``frames`` -- of the window holding each report of
    ``frames`` (rows with feedback, in order), assigned as :func:`optimo.windows` assigns frames:
    step floor((time - first time of the session) / W) of its session."""
    labels = np.asarray(ev.session, dtype=object)
    first = {}
    for j, sess in enumerate(labels):
        first.setdefault(sess, j)
    t0 = frames.groupby("session", sort=False)["time"].transform("first").to_numpy(dtype=float)
    has = frames["feedback"].notna().to_numpy()
    step = np.floor((frames["time"].to_numpy(dtype=float)[has] - t0[has]) / window_s)
    base = np.array([first[s] for s in frames["session"].to_numpy()[has]], dtype=np.int64)
    return base + step.astype(np.int64)
