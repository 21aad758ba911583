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
        Model -> seconds spent fitting and forecasting.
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
               "not_applicable": self.not_applicable,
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
        return "\n".join(lines) + "\n"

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
    omitted), built with shared OPTIMo fits: variants that differ only in mode cost one fit."""
    from .baselines import optimo_models
    from .baselines.registry import build

    chosen = list(names) if names is not None else default_names()
    unknown = [n for n in chosen if n not in model_names()]
    if unknown:
        raise ValueError(f"unknown model(s) {unknown}; choose from {model_names()}")
    shared: dict = {}
    out = []
    for name in chosen:
        if name.startswith("OPTIMo_"):
            parts = name.split("_")
            window, mode, family = parts[1], parts[2], "_".join(parts[3:])
            if (window, family) not in shared:
                shared[(window, family)] = optimo_models.OPTIMoFits(
                    window, restarts=restarts, seed=seed, jobs=jobs, progress=progress,
                    **optimo_models.FAMILIES[family])
            out.append(optimo_models.OPTIMoModel(mode, fits=shared[(window, family)],
                                                 name=name))
        else:
            out.append(build(name))
    return out


def model_names() -> list[str]:
    """Names :func:`default_models` and ``trustseek compare --models`` accept, in table order:
    ``OPTIMo_<window>_<mode>`` as in the thesis, ``OPTIMo_<window>_<mode>_rev`` with mean
    reversion and fitted noise scales, ``OPTIMo_<window>_<mode>_adv`` with the
    intervention as a cause of trust as well
    (:data:`analysis.baselines.optimo_models.FAMILIES`), then the baselines."""
    from .baselines.optimo_models import FAMILIES, MODES
    from .baselines.registry import NAMES

    optimo_names = [f"OPTIMo_{w}_{m}" + (f"_{family}" if family else "")
                    for family in FAMILIES for w in ("fine", "coarse") for m in MODES]
    return optimo_names + list(NAMES)


def default_names() -> list[str]:
    """What a comparison runs unless told otherwise: the thesis's OPTIMo variants, two
    reverting ones at W = 3 s (``OPTIMo_fine_alone_rev``, the best of all on reputation-driven
    cohorts, and ``OPTIMo_fine_pooled_rev``), the pooled one whose interventions move trust
    (``OPTIMo_fine_pooled_adv``, the best OPTIMo on the hybrid VR data) and every baseline. A
    reverting fit runs on the exact engine, 5-12 times slower than the thesis's model on
    100-window users (``benchmarks/optimo_reversion.py``); the other variants are there by
    name."""
    names = model_names()
    thesis = [n for n in names if n.startswith("OPTIMo_") and len(n.split("_")) == 3]
    return thesis + ["OPTIMo_fine_alone_rev", "OPTIMo_fine_pooled_rev",
                     "OPTIMo_fine_pooled_adv"] + [n for n in names if not n.startswith("OPTIMo_")]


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
    rows, forecasts, not_applicable, seconds = [], {}, {}, {}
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
        for split in _progress(splits, progress, model.name, leave=False):
            forecast = model.predict(split)
            observed = split.targets["feedback"].to_numpy(dtype=float)
            forecasts[(model.name, split.user)] = (observed, forecast)
            rows.append({"model": model.name, "user": split.user,
                         **score(observed, forecast), **forecast.scores})
        seconds[model.name] = time.perf_counter() - began
    scored = [n for n in names if n not in not_applicable]
    table = pd.DataFrame(rows, columns=None if rows else ["model", "user", *SCORES])
    return Comparison(table, forecasts, scored, not_applicable, skipped, seconds, alpha)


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
