"""Trust models compared under one protocol (thesis §5.4, Table 5-2), on any frame log.

:func:`compare_models` splits every user's sessions into training and test sessions
(:func:`split_frames`), fits each model on the training sessions of all users, forecasts every
trust report of the test sessions (:mod:`analysis.baselines.base` states the protocol), and
scores the forecasts per user:

=============== ==========================================================================
``rmse_f``      root-mean-square error of the point forecasts (None for an unscaled model)
``rho``         Pearson correlation of point forecasts and reports, ``rho_pvalue`` its
                two-sided p-value (None with fewer than three reports or a constant series)
``crps_f``      continuous ranked probability score of the predictive distribution over the
                feedback grid (probabilistic models only; lower is better)
``logloss_f``   mean negative log predictive density of the reports, nats (the grid bin's
                probability over its width; can be negative; lower is better)
``n_f``         number of test reports
=============== ==========================================================================

:meth:`Comparison.table` summarises them as Table 5-2 does: avg (std) RMSE over users, the
percentage of users whose forecasts correlate significantly and positively with their reports
(two-sided p < alpha and rho > 0; alpha = 0.10 as in the thesis) and the average rho among them,
plus mean CRPS and log-loss. The thesis gave the aggregated models one RMSE over all users'
reports; here every model has per-user scores, so that all can be ranked over users.
:meth:`Comparison.ranking` ranks the models within each user by a score and runs the Friedman
test and Nemenyi's post hoc test over users (:mod:`analysis.stats`), for a CD diagram.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from .baselines.base import GRID, Forecast, NotApplicable, TrustModel, UserSplit

log = logging.getLogger(__name__)

#: Scores of one (model, user), in table order.
SCORES = ("rmse_f", "rho", "rho_pvalue", "crps_f", "logloss_f", "n_f")


def split_frames(frames: pd.DataFrame, train_sessions: int = 5,
                 initial: Mapping | pd.Series | None = None, *,
                 validate: bool = True) -> tuple[list[UserSplit], dict]:
    """Each user's first ``train_sessions`` sessions (in log order) as training, the rest test.

    Parameters
    ----------
    frames : DataFrame
        A frame log in the schema of :mod:`datasets.schema` (validated here), extra columns
        kept.
    train_sessions : int
        Training sessions per user (the thesis: 5 of 10).
    initial : mapping, optional
        User -> a trust report made before the first session.
    validate : bool
        Check ``frames`` against the schema first (off for :func:`evidence_frames`, whose
        ``agent_ok`` holds fractions).

    Returns
    -------
    (splits, skipped)
        The users that can be scored, and user -> why one cannot (no test session, or no
        report in the test sessions).
    """
    from datasets.schema import validate_frames

    if isinstance(train_sessions, bool) or not isinstance(train_sessions, int) \
            or train_sessions < 1:
        raise ValueError(f"train_sessions must be a positive integer, got {train_sessions!r}")
    if validate:
        frames = validate_frames(frames)
    initial = dict(initial) if initial is not None else {}
    splits, skipped = [], {}
    for user, rows in frames.groupby("user", sort=False):
        sessions = list(pd.unique(rows["session"]))
        if len(sessions) <= train_sessions:
            skipped[user] = (f"{len(sessions)} session(s), none left to test after "
                             f"{train_sessions} training sessions")
            continue
        in_train = rows["session"].isin(sessions[:train_sessions])
        split = UserSplit(user, rows[in_train], rows[~in_train],
                          None if initial.get(user) is None else float(initial[user]))
        if split.targets.empty:
            skipped[user] = "no trust report in the test sessions"
            continue
        splits.append(split)
    return splits, skipped


def evidence_frames(evidence: Mapping) -> pd.DataFrame:
    """A frame log with one row per window of user -> :class:`optimo.Evidence` (time = the
    window's start), so that evidence can be compared like frames. ``agent_ok`` holds the
    window's performance p, a fraction that every model reads as a mean (outside the schema,
    which wants 0 or 1 per frame, so these frames are not validated)."""
    parts = []
    for user, ev in evidence.items():
        if np.isnan(ev.i).any():
            raise ValueError(f"user {user!r}: evidence with unobserved interventions cannot be "
                             "compared as frames")
        parts.append(pd.DataFrame({"user": user, "session": ev.session, "time": ev.start,
                                   "agent_ok": ev.p, "intervening": ev.i, "external": ev.e,
                                   "critique": ev.c, "feedback": ev.f}))
    if not parts:
        raise ValueError("no users in the evidence")
    return pd.concat(parts, ignore_index=True)


def _rows_and_initial(data) -> tuple[pd.DataFrame, Mapping | None, bool]:
    """(frames, initial reports, whether the frames need validating)."""
    from datasets.hybrid_vr import HybridTrustData

    if isinstance(data, HybridTrustData):
        return data.frames, data.initial_trust, True
    if isinstance(data, pd.DataFrame):
        return data, None, True
    if isinstance(data, Mapping):
        return evidence_frames(data), None, False
    raise TypeError("data must be a frame log (DataFrame), HybridTrustData or a mapping of "
                    f"user -> Evidence, got {type(data).__name__}")


def score(observed: np.ndarray, forecast: Forecast) -> dict:
    """The scores of :data:`SCORES` for one user's reports (module docstring)."""
    from optimo.evaluation import crps_discrete

    f = np.asarray(observed, dtype=float)
    if f.shape != forecast.point.shape:
        raise ValueError(f"{forecast.point.size} forecasts for {f.size} reports")
    out = dict.fromkeys(SCORES)
    out["n_f"] = int(f.size)
    if f.size == 0:
        return out
    if forecast.scaled:
        out["rmse_f"] = float(np.sqrt(np.mean((forecast.point - f) ** 2)))
    if f.size >= 3 and np.ptp(f) > 0 and np.ptp(forecast.point) > 0:
        r = stats.pearsonr(forecast.point, f)
        out["rho"], out["rho_pvalue"] = float(r.statistic), float(r.pvalue)
    if forecast.probs is not None:
        out["crps_f"] = float(np.mean(crps_discrete(forecast.probs, GRID, f)))
        width = 1.0 / GRID.size
        bins = np.minimum((f / width).astype(int), GRID.size - 1)
        with np.errstate(divide="ignore"):
            dens = np.log(forecast.probs[np.arange(f.size), bins] / width)
        out["logloss_f"] = float(-np.mean(dens))
    return out


@dataclass(frozen=True, eq=False)
class Comparison:
    """What :func:`compare_models` found.

    Attributes
    ----------
    scores : DataFrame
        One row per (model, user): ``model``, ``user``, the scores of :data:`SCORES` and any
        model-specific scores (OPTIMo's ``acc_i``...).
    forecasts : dict
        (model, user) -> (reports, :class:`~analysis.baselines.base.Forecast`).
    models : list of str
        The models scored, in the order given.
    not_applicable : dict
        Model -> why it could not be fitted to this data (e.g. a column it needs is absent).
    skipped_users : dict
        User -> why the user is not scored.
    seconds : dict
        Model -> seconds spent fitting and forecasting (a fit shared by several models is
        counted where it was first made).
    notes : dict
        Model -> what it chose, for models that choose for themselves (``OPTIMo_auto``).
    alpha : float
        Significance level of the correlation columns.
    """

    scores: pd.DataFrame
    forecasts: dict
    models: list
    not_applicable: dict = field(default_factory=dict)
    skipped_users: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    alpha: float = 0.10
    notes: dict = field(default_factory=dict)

    @property
    def users(self) -> list:
        return list(dict.fromkeys(self.scores["user"]))

    def table(self) -> pd.DataFrame:
        """Table 5-2: per model, avg and std of RMSE over users, % of users with a significant
        positive rho, the average of those rho, mean CRPS and log-loss, and the users scored."""
        rows = []
        for name in self.models:
            s = self.scores[self.scores["model"] == name]
            rmse = pd.to_numeric(s["rmse_f"], errors="coerce").dropna()
            rho = pd.to_numeric(s["rho"], errors="coerce")
            p = pd.to_numeric(s["rho_pvalue"], errors="coerce")
            sig = (p < self.alpha) & (rho > 0)
            crps = pd.to_numeric(s["crps_f"], errors="coerce").dropna()
            loss = pd.to_numeric(s["logloss_f"], errors="coerce").dropna()
            rows.append({
                "model": name,
                "rmse_mean": float(rmse.mean()) if len(rmse) else None,
                "rmse_std": float(rmse.std(ddof=1)) if len(rmse) > 1 else None,
                "rho_sig_fraction": float(sig.mean()) if len(s) else None,
                "rho_sig_mean": float(rho[sig].mean()) if sig.any() else None,
                "crps_mean": float(crps.mean()) if len(crps) else None,
                "logloss_mean": float(loss.mean()) if len(loss) else None,
                "users": int(len(s)),
                "seconds": self.seconds.get(name),
            })
        return pd.DataFrame(rows).set_index("model")

    def ranking(self, metric: str = "rmse_f", alpha: float = 0.05):
        """(FriedmanResult, NemenyiResult) over users of the models that have ``metric`` for
        every user (lower is better), or None when fewer than two models or users qualify."""
        from .stats import friedman, nemenyi

        wide = self.scores.pivot(index="user", columns="model", values=metric)
        wide = wide.apply(pd.to_numeric, errors="coerce")
        keep = [m for m in self.models if m in wide.columns and wide[m].notna().all()]
        wide = wide[keep]
        if wide.shape[1] < 2 or wide.shape[0] < 2:
            return None
        try:
            fr = friedman(wide, better="min")
        except ValueError as err:        # e.g. every user ties every model
            log.warning("no ranking by %s: %s", metric, err)
            return None
        return fr, nemenyi(fr, alpha=alpha)

    def to_json(self) -> dict:
        """Everything as plain JSON types: per model the table's numbers and per-user rows
        (None where a score is undefined, the string "inf" where a log-loss is infinite)."""
        table = self.table()
        out = {"alpha": self.alpha, "users": [_plain(u) for u in self.users],
               "not_applicable": self.not_applicable, "notes": self.notes,
               "skipped_users": {str(k): v for k, v in self.skipped_users.items()},
               "models": {}}
        for name in self.models:
            rows = self.scores[self.scores["model"] == name].drop(columns="model")
            out["models"][name] = {
                **{k: _plain(v) for k, v in table.loc[name].items()},
                "per_user": [{k: _plain(v) for k, v in r.items()}
                             for r in rows.to_dict("records")],
            }
        ranked = self.ranking()
        if ranked is not None:
            fr, ne = ranked
            out["ranking"] = {"metric": "rmse_f", "friedman_pvalue": float(fr.pvalue),
                              "mean_ranks": {k: float(v) for k, v in fr.mean_ranks.items()},
                              "nemenyi_cd": float(ne.cd)}
        return out

    def to_markdown(self) -> str:
        """The Table 5-2 summary as a Markdown table (numbers to two or three decimals)."""
        table = self.table()
        lines = [f"| model | avg (std) RMSE_f | % sign. rho (alpha = {self.alpha:.2f}) | "
                 "avg sign. rho | CRPS | log-loss | users |",
                 "|---|---|---|---|---|---|---|"]
        for name, r in table.iterrows():
            rmse = "(unscaled)" if r["rmse_mean"] is None or _nan(r["rmse_mean"]) else (
                f"{r['rmse_mean']:.3f}" + ("" if _nan(r["rmse_std"])
                                           else f" ({r['rmse_std']:.3f})"))
            lines.append(f"| {name} | {rmse} | {_pct(r['rho_sig_fraction'])} | "
                         f"{_num(r['rho_sig_mean'], 2)} | {_num(r['crps_mean'], 3)} | "
                         f"{_num(r['logloss_mean'], 2)} | {int(r['users'])} |")
        for name, why in self.not_applicable.items():
            lines.append(f"| {name} | not applicable: {why} | | | | | |")
        text = "\n".join(lines) + "\n"
        if self.notes:
            text += "\n" + "\n".join(f"{name} {note}." for name, note in self.notes.items()) + "\n"
        return text

    def __repr__(self) -> str:
        return (f"Comparison({len(self.models)} models x {len(self.users)} users; "
                f"best RMSE_f: {self.best()})")

    def best(self, metric: str = "rmse_mean") -> str | None:
        """The model with the lowest ``metric`` of :meth:`table`."""
        col = pd.to_numeric(self.table()[metric], errors="coerce").dropna()
        return None if col.empty else str(col.idxmin())


def _nan(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _num(v, digits: int) -> str:
    return "—" if _nan(v) else f"{v:.{digits}f}"


def _pct(v) -> str:
    return "—" if _nan(v) else f"{100 * v:.1f}%"


def _plain(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        if math.isinf(v):         # an impossible report's log-loss: kept, as JSON allows no inf
            return "inf" if v > 0 else "-inf"
        return None if math.isnan(v) else float(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if v is None or isinstance(v, (int, str, bool)):
        return v
    return str(v)


def default_models(jobs: int = 1, restarts: int = 10, seed: int = 0, progress: bool = False,
                   names: Sequence[str] | None = None) -> list[TrustModel]:
    """The models called ``names`` (from :func:`model_names`; :func:`default_names` when
    omitted), built with shared OPTIMo fits: variants of one window and family share one
    :class:`~analysis.baselines.optimo_models.OPTIMoFits` (the pooled fit, the inner fold),
    and ``OPTIMo_auto`` shares those of the fine window."""
    from .baselines import optimo_models
    from .baselines.registry import build

    chosen = list(names) if names is not None else default_names()
    unknown = [n for n in chosen if n not in model_names()]
    if unknown:
        raise ValueError(f"unknown model(s) {unknown}; choose from {model_names()}")
    shared: dict = {}

    def fits(window, family):
        if (window, family) not in shared:
            shared[(window, family)] = optimo_models.OPTIMoFits(
                window, restarts=restarts, seed=seed, jobs=jobs, progress=progress,
                **optimo_models.FAMILIES[family])
        return shared[(window, family)]

    out = []
    for name in chosen:
        if name == "OPTIMo_auto":
            out.append(optimo_models.OPTIMoAuto(
                {"thesis" if fam == "" else fam: fits("fine", fam)
                 for fam in optimo_models.FAMILIES}, name=name))
        elif name.startswith("OPTIMo_"):
            parts = name.split("_")
            window, mode, family = parts[1], parts[2], "_".join(parts[3:])
            out.append(optimo_models.OPTIMoModel(mode, fits=fits(window, family), name=name))
        else:
            out.append(build(name))
    return out


def model_names() -> list[str]:
    """Names :func:`default_models` and ``trustseek compare --models`` accept, in table order:
    ``OPTIMo_auto`` (:mod:`optimo.auto`), ``OPTIMo_<window>_<mode>`` as in the thesis (and the
    mode ``archetypes``, :mod:`optimo.archetypes`), ``OPTIMo_<window>_<mode>_rev`` with mean
    reversion and fitted noise scales, ``OPTIMo_<window>_<mode>_adv`` with the
    intervention as a cause of trust as well
    (:data:`analysis.baselines.optimo_models.FAMILIES`), then the baselines."""
    from .baselines.optimo_models import FAMILIES, MODES
    from .baselines.registry import NAMES

    optimo_names = [f"OPTIMo_{w}_{m}" + (f"_{family}" if family else "")
                    for family in FAMILIES for w in ("fine", "coarse") for m in MODES]
    return ["OPTIMo_auto"] + optimo_names + list(NAMES)


def default_names() -> list[str]:
    """What a comparison runs unless told otherwise (:data:`DEFAULT_NAMES`)."""
    return list(DEFAULT_NAMES)


#: The default models: the automatic choice; the thesis's six OPTIMo variants (Table 5-2);
#: the pooled fits of the two families beyond the thesis; the "adv" family's personal
#: variants (cohort and archetypes); every baseline.
DEFAULT_NAMES = (
    "OPTIMo_auto",
    "OPTIMo_fine_cohort", "OPTIMo_fine_alone", "OPTIMo_fine_pooled",
    "OPTIMo_coarse_cohort", "OPTIMo_coarse_alone", "OPTIMo_coarse_pooled",
    "OPTIMo_fine_pooled_rev", "OPTIMo_fine_pooled_adv", "OPTIMo_fine_cohort_adv",
    "OPTIMo_fine_archetypes_adv",
    "persistence", "ARMAV_online", "ARMAV_perf", "ARMAV_aggr", "DeltaT_online", "DeltaT_gt",
    "DeltaT_aggr", "AUTC", "Beta_person", "Beta_population",
)


def compare_models(data, models: Sequence[TrustModel | str] | None = None,
                   train_sessions: int = 5, jobs: int = 1, *, alpha: float = 0.10,
                   restarts: int = 10, seed: int = 0, progress: bool = False) -> Comparison:
    """Fit and score trust models under the protocol of Table 5-2.

    Parameters
    ----------
    data : DataFrame, HybridTrustData or mapping of user -> Evidence
        A frame log (extra columns such as ``performance`` and ``accuracy`` are passed on to
        the models that read them), the hybrid VR data set as :func:`datasets.read_hybrid_trust`
        gives it (its reports before the first trial go to ``UserSplit.initial_f``), or
        evidence windows (compared as one frame per window).
    models : sequence of TrustModel or names, optional
        Models, or names from :func:`model_names` (default: :func:`default_names`).
    train_sessions : int
        Training sessions per user; the rest are test sessions.
    jobs : int
        Processes for OPTIMo's cohort fits (models built from names). Results do not depend
        on it.
    alpha : float
        Significance level of the correlation columns (0.10 as in Table 5-2).
    restarts, seed :
        Of the OPTIMo fits built from names.
    progress : bool
        Show progress bars (per model, and OPTIMo's per round and user).

    Returns
    -------
    Comparison
    """
    if not (isinstance(alpha, float) and 0 < alpha < 1):
        raise ValueError(f"alpha must be a number in (0, 1), got {alpha!r}")
    frames, initial, check = _rows_and_initial(data)
    splits, skipped = split_frames(frames, train_sessions, initial, validate=check)
    if not splits:
        raise ValueError(f"no user can be scored: {skipped}")
    if models is None:
        models = default_models(jobs, restarts, seed, progress)
    elif any(isinstance(m, str) for m in models):
        names = [m for m in models if isinstance(m, str)]
        built = iter(default_models(jobs, restarts, seed, progress, names))
        models = [next(built) if isinstance(m, str) else m for m in models]
    names = [m.name for m in models]
    if len(set(names)) != len(names):
        raise ValueError(f"model names must be unique, got {names}")
    _prefit(models, splits, jobs, progress)
    rows, forecasts, not_applicable, seconds, notes = [], {}, {}, {}, {}
    bar = _progress(models, progress, "models")
    for model in bar:
        began = time.perf_counter()
        if progress:
            bar.set_postfix_str(model.name)
        try:
            model.fit(splits)
        except NotApplicable as why:
            not_applicable[model.name] = str(why)
            log.info("%s is not applicable: %s", model.name, why)
            continue
        if hasattr(model, "describe_choice"):
            notes[model.name] = model.describe_choice()
        for split, forecast in zip(splits, _forecasts(model, splits, jobs, progress)):
            observed = split.targets["feedback"].to_numpy(dtype=float)
            forecasts[(model.name, split.user)] = (observed, forecast)
            rows.append({"model": model.name, "user": split.user,
                         **score(observed, forecast), **forecast.scores})
        seconds[model.name] = time.perf_counter() - began
    scored = [n for n in names if n not in not_applicable]
    if not scored:
        raise ValueError("no model could be fitted to this data: " + "; ".join(
            f"{name}: {why}" for name, why in not_applicable.items()))
    table = pd.DataFrame(rows, columns=None if rows else ["model", "user", *SCORES])
    return Comparison(table, forecasts, scored, not_applicable, skipped, seconds, alpha, notes)


def _forecasts(model, splits, jobs: int, progress: bool) -> list:
    """``model.predict`` of every split, in order; an OPTIMo variant's users are spread over
    ``jobs`` processes (each forecast is the same wherever it is made)."""
    from .baselines.optimo_models import OPTIMoModel

    if jobs < 2 or not isinstance(model, OPTIMoModel) or len(splits) < 2 * jobs:
        return [model.predict(s) for s in _progress(splits, progress, model.name, leave=False)]
    from joblib import Parallel, delayed

    chunks = [list(c) for c in np.array_split(np.arange(len(splits)), jobs)]
    parts = Parallel(n_jobs=jobs)(
        delayed(_predict_chunk)(model, [splits[n] for n in chunk]) for chunk in chunks)
    return [f for part in parts for f in part]


def _predict_chunk(model, splits) -> list:
    return [model.predict(s) for s in splits]


def _prefit(models, splits, jobs: int, progress: bool) -> None:
    """With ``jobs`` > 1, the OPTIMo fits the models share (one per window and family) are made
    side by side in worker processes (each on one thread of the likelihood engine) before the
    models are scored; every fit is the same whatever the process or thread it runs in."""
    from .baselines.optimo_models import OPTIMoAuto, OPTIMoModel

    if jobs < 2:
        return
    needs: dict = {}
    for model in models:
        if isinstance(model, OPTIMoAuto):
            for fits in model.family_fits.values():
                needs.setdefault(id(fits), [fits, set()])[1].update({"pooled", "inner"})
        elif isinstance(model, OPTIMoModel):
            needs.setdefault(id(model.fits), [model.fits, set()])[1].add(model.mode)
    if len(needs) < 2:
        return
    from joblib import Parallel, delayed

    # the costliest first (archetypes, then cohorts), so that the last ones to start are short
    cost = {"archetypes": 4, "cohort": 2, "alone": 1, "inner": 1, "pooled": 1}
    order = sorted(needs.values(), key=lambda item: -sum(cost[m] for m in item[1]))
    log.info("fitting %d shared OPTIMo fits in %d processes", len(order), jobs)
    made = Parallel(n_jobs=min(jobs, len(order)))(
        delayed(_make_fits)(fits, splits, sorted(modes)) for fits, modes in order)
    for (fits, _), candidates in zip(order, made):
        fits.adopt(splits, candidates)


def _make_fits(fits, splits, modes):
    """In a worker: the shared fits' :class:`optimo.candidates.Candidates` with ``modes`` made
    (``inner`` the inner fold), on one engine thread."""
    candidates = fits.candidates(splits)
    candidates.jobs = 1
    for mode in modes:
        if mode == "inner":
            candidates.inner()
        else:
            candidates.models(mode)
    return candidates


def _progress(items, show: bool, desc: str, leave: bool = True):
    if not show:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, desc=desc, leave=leave, unit="model" if desc == "models" else "user")


def write_json(comparison: Comparison, path) -> None:
    """:meth:`Comparison.to_json` to ``path`` (indented)."""
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(comparison.to_json(), fh, indent=2, allow_nan=False)


__all__ = ["Comparison", "SCORES", "compare_models", "default_models", "evidence_frames",
           "model_names", "score", "split_frames", "write_json"]
