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

**The cohort variants of "rev" and "adv" on turn-based data** did badly where measured: on the
first 25 VR users (``trustseek compare``, trials 1-5 -> 6-10) ``OPTIMo_fine_cohort_adv`` scored
0.263 and ``OPTIMo_fine_cohort_rev`` 0.140 against persistence's 0.098, the pooled "adv" fit's
0.080 and the users alone with "adv" 0.117, and each took about 18 minutes (ten rounds, not
converged; in the last, many users' fits ended on the bounds of w_td and the noise scales).
Five reports per user inform 13 parameters weakly; why the empirical Bayes rounds end worse
than the users alone there is not established (on 12 of those users, four rounds gave 0.108
against 0.112 alone). Neither is a default model.

A report made before the first session (``UserSplit.initial_f``) is not used: the fits start
from a uniform belief, and the test forecasts from the last training belief.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .base import GRID, Forecast, UserSplit

#: Window length of the fine variant, seconds (thesis §5.3).
FINE_WINDOW_S = 3.0
MODES = ("cohort", "alone", "pooled")
#: Families of fit options by name suffix: "" the thesis's model and noise scales (σ_t = 0.005
#: per 3 s, σ_f = 0.1); "rev" beyond the thesis, with mean reversion (``w_tr``) and both noise
#: scales fitted with Θ; "adv" that and the intervention as a cause of trust instead of a
#: symptom (module docstring): ``w_ti`` fitted and ``w_it`` held at 0.
FAMILIES = {"": {}, "rev": {"sigma_t": "fit", "sigma_f": "fit", "w_tr": "fit"},
            "adv": {"sigma_t": "fit", "sigma_f": "fit", "w_tr": "fit", "w_ti": "fit",
                    "prior_sd": {"w_it": 1e-3}}}


def session_window(splits: Sequence[UserSplit]) -> float:
    """W of the coarse variant: the longest training session, rounded up, at least 1 s."""
    longest = 0.0
    for s in splits:
        span = s.train.groupby("session", sort=False)["time"].agg(lambda t: t.max() - t.min())
        longest = max(longest, float(span.max()) if len(span) else 0.0)
    return float(max(1.0, math.floor(longest) + 1.0))


class OPTIMoFits:
    """One :func:`optimo.fit_cohort` run shared by the variants that differ only in mode.

    Parameters
    ----------
    window : "fine", "coarse" or float
        The window length (see the module docstring).
    restarts, seed, jobs :
        As in :func:`optimo.fit_cohort`.
    pooled_ml : bool
        Refine the pooled Θ by maximum likelihood from its MAP value (module docstring).
    **options
        Further options of :func:`optimo.fit_cohort` (``sigma_t``, ``sigma_f``, ``bins``, ...).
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
        """The cohort fit on ``splits`` (computed once per list of splits)."""
        import optimo

        if self._fitted_on is not None and len(self._fitted_on) == len(splits) and all(
                a is b for a, b in zip(self._fitted_on, splits)):
            return self.result
        if self.window == "fine":
            w = FINE_WINDOW_S
        elif self.window == "coarse":
            w = session_window(splits)
        else:
            w = float(self.window)
        train = {s.user: optimo.windows(s.train, w) for s in splits}
        options = dict(self.options)
        if "cohort" in self.modes:
            self.result = optimo.fit_cohort(train, restarts=self.restarts, seed=self.seed,
                                            jobs=self.jobs, window_s=w,
                                            pooled="pooled" in self.modes,
                                            progress=self.progress, **options)
        else:
            self.result = _without_cohort(train, self.modes, self.restarts, self.seed,
                                          self.jobs, w, options)
        if self.pooled_ml and self.result.pooled is not None:
            start = self.result.pooled.params
            # what the MAP fit held fixed stays fixed, at the values it held
            fixed = {n: getattr(start, n) for n in ("sigma_t", "sigma_f", "w_tr", "w_ti")
                     if options.get(n) != "fit"}
            ml = optimo.fit(list(train.values()), restarts=0, seed=self.seed, population=None,
                            init=[start], window_s=w, coarse_bins=None,
                            **{**options, **fixed})
            self.result = dataclasses.replace(self.result, pooled=ml)
        self.window_s, self._fitted_on = w, list(splits)
        return self.result


@dataclass(frozen=True)
class _Fits:
    """The users alone and the pooled Θ, fitted as :func:`optimo.fit_cohort`'s first round and
    pooled fit would be, without the rounds of a cohort."""

    alone: dict
    pooled: object


def _fit_alone(ev, seed, window_s, options):
    from threadpoolctl import threadpool_limits

    import optimo

    # one BLAS thread wherever it runs, as optimo.cohort's users: equal fits for any jobs
    with threadpool_limits(limits=1):
        return optimo.fit(ev, seed=seed, window_s=window_s, **options)


def _without_cohort(train: dict, modes: set, restarts: int, seed, jobs: int, window_s: float,
                    options: dict) -> _Fits:
    import optimo

    alone = {}
    if "alone" in modes:
        # the seeds fit_cohort gives its users, so "alone" is the same with or without a cohort
        seeds = np.random.SeedSequence(seed).spawn(len(train))
        tasks = [(ev, np.random.default_rng(s), window_s, {"restarts": restarts, **options})
                 for ev, s in zip(train.values(), seeds)]
        if jobs > 1:
            from joblib import Parallel, delayed

            out = Parallel(n_jobs=jobs)(delayed(_fit_alone)(*t) for t in tasks)
        else:
            out = [_fit_alone(*t) for t in tasks]
        alone = dict(zip(train, out))
    pooled = None
    if "pooled" in modes:
        pooled = optimo.fit(list(train.values()), restarts=restarts, seed=seed,
                            window_s=window_s, **options)
    return _Fits(alone, pooled)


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
        result = self.fits.fit(splits)
        if self.mode == "cohort":
            self._models = dict(result.models)
        elif self.mode == "alone":
            self._models = dict(result.alone)
        else:
            self._models = {s.user: result.pooled for s in splits}
        return self

    def model(self, user):
        """The fitted model of ``user``."""
        if user not in self._models:
            raise KeyError(f"{self.name} was not fitted to user {user!r}")
        return self._models[user]

    def predict(self, split: UserSplit) -> Forecast:
        import optimo

        w = self.fits.window_s
        train_ev = optimo.windows(split.train, w)
        test_ev = optimo.windows(split.test, w)
        scores = optimo.evaluate(self.model(split.user), train_ev, test_ev)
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
