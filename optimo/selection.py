"""Choosing fit settings by held-out likelihood inside the training data (never the test data).

Settings that a likelihood fit cannot choose for itself -- how strong the population prior is, a
fixed noise scale, the window length's model -- are compared by how well a model fitted with them
predicts training evidence it has not seen. :func:`cross_validate` uses forward chaining, the
cross-validation of sequences: for each fold s = 1..S-1 of the S training sessions, Θ is fitted to
sessions 0..s-1 and scores session s by the log-likelihood of all its evidence, filtered from the
belief at the end of session s-1 (so the score is a prediction of the future, as in §5.3.1). With
several users (a pooled or cohort setting), every user's sessions are chained alike and the scores
add up. The candidate with the highest total wins.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .beliefs import ImpossibleEvidenceError
from .evidence import Evidence

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class CrossValidation:
    """Held-out log-likelihoods of candidate settings.

    Attributes
    ----------
    scores : DataFrame
        One row per (candidate, fold): ``candidate``, ``fold`` (the scored session's index),
        ``loglik`` (summed over users) and ``steps`` scored.
    best : str
        Name of the candidate with the highest total held-out log-likelihood.
    candidates : dict
        Name -> the settings tried.
    """

    scores: pd.DataFrame
    best: str
    candidates: dict

    def table(self) -> pd.DataFrame:
        """Per candidate: total held-out log-likelihood, per scored step, and folds."""
        g = self.scores.groupby("candidate", sort=False)
        out = pd.DataFrame({"loglik": g["loglik"].sum(), "steps": g["steps"].sum(),
                            "folds": g["fold"].nunique()})
        out["per_step"] = out["loglik"] / out["steps"]
        return out.sort_values("loglik", ascending=False)


def cross_validate(train: Evidence | Sequence[Evidence], candidates: Mapping[str, dict],
                   first: int = 1, pooled: bool | None = None, **fit_options) -> CrossValidation:
    """Score candidate settings of :func:`optimo.fit` by forward-chaining cross-validation.

    Parameters
    ----------
    train : Evidence or sequence of Evidence
        One user's training sessions, or several users' (scored together).
    candidates : mapping
        Name -> keyword arguments of :func:`optimo.fit` to compare (e.g.
        ``{"tight": {"population": pop.widened(0.5)}, "default": {}}``).
    first : int
        Number of sessions the first fold trains on (at least 1).
    pooled : bool, optional
        With several sequences: fit one Θ to all of them per fold (True), or one per sequence
        (False). Defaults to True for several sequences.
    **fit_options :
        Passed to every fit (e.g. ``restarts``, ``bins``, ``window_s``).

    Returns
    -------
    CrossValidation
    """
    from .fitting import fit

    seqs = [train] if isinstance(train, Evidence) else list(train)
    if not seqs or any(not isinstance(s, Evidence) or len(s) == 0 for s in seqs):
        raise ValueError("train must be a non-empty Evidence or a list of them")
    if not candidates:
        raise ValueError("candidates must name at least one set of fit settings")
    sessions = min(len(s.session_ids) for s in seqs)
    if not 1 <= first < sessions:
        raise ValueError(f"first must be in [1, {sessions - 1}] for {sessions} sessions, got "
                         f"{first!r}")
    pooled = len(seqs) > 1 if pooled is None else pooled
    rows = []
    for name, settings in candidates.items():
        options = {**fit_options, **dict(settings)}
        for fold in range(first, sessions):
            past = [s.sessions(0, fold) for s in seqs]
            future = [s.sessions(fold, fold + 1) for s in seqs]
            models = [fit(past, **options)] * len(seqs) if pooled else [
                fit(p, **options) for p in past]
            total = 0.0
            for model, p, f in zip(models, past, future):
                try:
                    prior = model.filter(p).last
                    total += model.filter(f, prior=prior).loglik
                except ImpossibleEvidenceError:     # the future is impossible for this fit
                    total = -np.inf
            rows.append({"candidate": name, "fold": fold, "loglik": float(total),
                         "steps": int(sum(len(f) for f in future))})
            log.info("cross-validation %s, fold %d: held-out loglik %.3f", name, fold, total)
    scores = pd.DataFrame(rows)
    totals = scores.groupby("candidate", sort=False)["loglik"].sum()
    best = str(totals.idxmax()) if np.isfinite(totals.max()) else str(totals.index[0])
    return CrossValidation(scores, best, {k: dict(v) for k, v in candidates.items()})


__all__ = ["CrossValidation", "cross_validate"]
