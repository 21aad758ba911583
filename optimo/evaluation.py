"""Held-out evaluation of a personalised model (thesis §5.3.1), plus proper scores.

The model filters the training sessions, then predicts the test sessions starting from the last
training belief, exactly as if the test sessions ran live. For each observed factor the most
probable value (MLE) is compared with what the user did:

* ``acc_i``, ``acc_c`` -- fraction of steps where the MLE equals the observed intervention /
  critique (chance is about 0.5 / 0.33);
* ``rmse_f`` -- root-mean-square error of the MLE feedback; ``rho`` and ``rho_pvalue`` --
  Pearson correlation between MLE and reported feedback and its two-sided p-value.

Beyond the thesis, the whole predictive distributions are scored: mean log-loss of the observed
intervention and critique, the continuous ranked probability score (CRPS) of the feedback,
CRPS = E|X - f| - E|X - X'| / 2 with X, X' independent draws from the predictive distribution
over the 100 feedback bin centres, and ``rmse_f_mean``, the error of the predictive mean (the
point forecast that minimises the expected squared error). Lower is better for these.

Evidence the model calls impossible does not stop an evaluation. Where a step's evidence has
probability 0 under the model, that step's observations are dropped from the conditioning (the
belief moves on by the transition alone) and the step is counted in ``impossible``; an observed
target with predictive probability 0 counts there too and makes its log-loss infinite.

A statistic that is not defined for the data (no observed critique, fewer than three feedback
reports, constant feedback) is ``None``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from .beliefs import ImpossibleEvidenceError, Prediction
from .evidence import Evidence

SCORES = ("acc_i", "acc_c", "rmse_f", "rmse_f_mean", "rho", "rho_pvalue", "logloss_i",
          "logloss_c", "crps_f", "n_i", "n_c", "n_f")


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Test-set scores of one model (see the module docstring for definitions).

    ``impossible`` maps "train" and each target ("i", "c", "f") to the steps whose evidence (or
    observed target) had probability 0 under the model.
    """

    acc_i: float | None
    acc_c: float | None
    rmse_f: float | None
    rmse_f_mean: float | None
    rho: float | None
    rho_pvalue: float | None
    logloss_i: float | None
    logloss_c: float | None
    crps_f: float | None
    n_i: int
    n_c: int
    n_f: int
    pred_i: Prediction | None
    pred_c: Prediction | None
    pred_f: Prediction | None
    impossible: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """The scores (no predictions), plus ``impossible``: the number of impossible steps."""
        out = {n: getattr(self, n) for n in SCORES}
        out["impossible"] = sum(len(v) for v in self.impossible.values())
        return out

    def __repr__(self) -> str:
        def fmt(v):
            return "None" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)

        shown = ("acc_i", "acc_c", "rmse_f", "logloss_i", "logloss_c", "crps_f")
        body = ", ".join(f"{n}={fmt(getattr(self, n))}" for n in shown)
        extra = sum(len(v) for v in self.impossible.values())
        return (f"Evaluation({body}; n_i={self.n_i}, n_c={self.n_c}, n_f={self.n_f}"
                + (f"; {extra} impossible steps" if extra else "") + ")")


def crps_discrete(probs: np.ndarray, points: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """CRPS of discrete distributions ``probs`` (n, m) on ``points`` (m,) at ``observed`` (n,)."""
    probs = np.atleast_2d(probs)
    observed = np.asarray(observed, dtype=float).reshape(-1)
    spread = np.abs(points[:, None] - points[None, :])
    term1 = np.sum(probs * np.abs(points[None, :] - observed[:, None]), axis=1)
    term2 = 0.5 * np.einsum("nm,mk,nk->n", probs, spread, probs)
    return term1 - term2


def _blind(ev: Evidence, step: int, keep: str | None = None) -> Evidence:
    """``ev`` with the observations of ``step`` removed (all but ``keep``)."""
    fields = {n: np.array(getattr(ev, n), copy=True) for n in ("i", "c", "f")}
    for name, arr in fields.items():
        if name != keep:
            arr[step] = np.nan
    return Evidence(p=ev.p, i=fields["i"], e=ev.e, c=fields["c"], f=fields["f"],
                    session=ev.session, start=ev.start)


def _tolerant(call, ev: Evidence, dropped: list, keep: str | None = None):
    """``call(ev)``, dropping the observations of steps the model calls impossible."""
    for _ in range(len(ev) + 1):
        try:
            return call(ev)
        except ImpossibleEvidenceError as exc:
            if exc.step is None or exc.step in dropped:
                raise
            dropped.append(int(exc.step))
            ev = _blind(ev, int(exc.step), keep)
    raise ImpossibleEvidenceError("evidence stayed impossible after dropping every step")


def _log_loss(p_obs: np.ndarray, steps: np.ndarray, dropped: list) -> float:
    zero = p_obs <= 0
    dropped.extend(int(k) for k in steps[zero])
    if zero.any():
        return math.inf
    return float(-np.mean(np.log(p_obs))) + 0.0     # + 0.0: a perfect score prints as 0, not -0


def evaluate(model, train_ev: Evidence, test_ev: Evidence,
             targets: str = "all") -> Evaluation:
    """Score ``model`` on ``test_ev`` after filtering ``train_ev`` (§5.3.1).

    Parameters
    ----------
    model : OPTIMo or ModelAverage
        A (usually personalised) model: anything with ``filter`` and ``predict``.
    train_ev, test_ev : Evidence
        Training and test steps; the test predictions start from the last training belief.
    targets : {"all", "observed"}
        ``"observed"`` predicts only the targets ``test_ev`` observes somewhere (the others'
        predictions and scores are None): a log without critiques is not asked to forecast
        them, which saves a pass per model.
    """
    if targets not in ("all", "observed"):
        raise ValueError(f"targets must be 'all' or 'observed', got {targets!r}")
    impossible: dict[str, list] = {"train": [], "i": [], "c": [], "f": []}
    prior = _tolerant(model.filter, train_ev, impossible["train"]).last
    wanted = [t for t in ("i", "c", "f")
              if targets == "all" or np.isfinite(getattr(test_ev, t)).any()]
    preds = {t: _tolerant(lambda ev, t=t: model.predict(ev, t, prior=prior), test_ev,
                          impossible[t], keep=t)
             for t in wanted}
    pred_i, pred_c, pred_f = preds.get("i"), preds.get("c"), preds.get("f")

    seen_i = ~np.isnan(test_ev.i)
    i = test_ev.i[seen_i]
    acc_i = logloss_i = None
    if i.size:
        acc_i = float(np.mean(pred_i.mle[seen_i] == i))
        p_obs = np.where(i == 1, pred_i.probs[seen_i], 1 - pred_i.probs[seen_i])
        logloss_i = _log_loss(p_obs, np.flatnonzero(seen_i), impossible["i"])

    seen_c = ~np.isnan(test_ev.c)
    c = test_ev.c[seen_c]
    acc_c = logloss_c = None
    if c.size:
        acc_c = float(np.mean(pred_c.mle[seen_c] == c))
        p_obs = pred_c.probs[seen_c, (c + 1).astype(int)]
        logloss_c = _log_loss(p_obs, np.flatnonzero(seen_c), impossible["c"])

    seen_f = ~np.isnan(test_ev.f)
    f = test_ev.f[seen_f]
    rmse = rmse_mean = rho = rho_p = crps = None
    if f.size:
        est = pred_f.mle[seen_f]
        rmse = float(np.sqrt(np.mean((est - f) ** 2)))
        rmse_mean = float(np.sqrt(np.mean((pred_f.probs[seen_f] @ pred_f.outcomes - f) ** 2)))
        crps = float(np.mean(crps_discrete(pred_f.probs[seen_f], pred_f.outcomes, f)))
        if f.size >= 3 and np.ptp(f) > 0 and np.ptp(est) > 0:
            r = stats.pearsonr(est, f)
            rho, rho_p = float(r.statistic), float(r.pvalue)
    return Evaluation(acc_i=acc_i, acc_c=acc_c, rmse_f=rmse, rmse_f_mean=rmse_mean, rho=rho,
                      rho_pvalue=rho_p, logloss_i=logloss_i, logloss_c=logloss_c, crps_f=crps,
                      n_i=int(i.size), n_c=int(c.size), n_f=int(f.size), pred_i=pred_i,
                      pred_c=pred_c, pred_f=pred_f,
                      impossible={k: sorted(set(v)) for k, v in impossible.items() if v})


@dataclass(frozen=True, eq=False)
class CohortEvaluation:
    """Evaluations of several models over the users of a cohort.

    ``results`` maps (model name, user) to an :class:`Evaluation`.
    """

    results: dict

    def to_frame(self) -> pd.DataFrame:
        """One row per (model, user) with the scores of :data:`SCORES` and ``impossible``."""
        rows = [{"model": name, "user": user, **ev.as_dict()}
                for (name, user), ev in self.results.items()]
        return pd.DataFrame(rows)

    def mean(self) -> pd.DataFrame:
        """Per model, the mean of each score over users (``None`` scores left out)."""
        table = self.to_frame()
        cols = [c for c in SCORES if not c.startswith("n_")] + ["impossible"]
        table[cols] = table[cols].apply(pd.to_numeric, errors="coerce")
        return table.groupby("model", sort=False)[cols].mean()

    def __repr__(self) -> str:
        models = list(dict.fromkeys(name for name, _ in self.results))
        users = list(dict.fromkeys(user for _, user in self.results))
        return f"CohortEvaluation({len(models)} models x {len(users)} users: {models})"


def evaluate_cohort(models: Mapping, train: Mapping, test: Mapping) -> CohortEvaluation:
    """Evaluate named models on every user of a cohort (§5.3.1 protocol per user).

    Parameters
    ----------
    models : mapping
        Model name -> either one model used for every user (e.g. a pooled fit) or a mapping
        user -> that user's model (e.g. ``CohortFit.models``).
    train, test : mapping
        User -> training and test :class:`~optimo.Evidence`; the users of ``test`` are scored.
    """
    results = {}
    for name, chosen in models.items():
        for user in test:
            model = chosen[user] if isinstance(chosen, Mapping) else chosen
            results[(name, user)] = evaluate(model, train[user], test[user])
    return CohortEvaluation(results)


__all__ = ["CohortEvaluation", "Evaluation", "crps_discrete", "evaluate", "evaluate_cohort"]
