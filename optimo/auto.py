"""A default that chooses for itself: the transition family, and pooled, personal or archetype
models, by forward chaining inside the training sessions (never the test sessions).

The package's models differ in where they are right. The thesis's transition (eq 5.1 with fixed
noise scales) is what simulated supervisors of the thesis's kind follow; trust that relaxes to a
performance-dependent level ("rev": :class:`optimo.cpds.RevertingPropagation`, both noise scales
fitted) fits turn-based studies; the intervention as a cause of trust ("adv": :mod:`optimo.advice`,
w_it held at 0) fits studies where not taking the robot's advice lowers trust. One Θ for all
users can beat personal models when each user's data are few, and archetypes can beat both when
users come in kinds. No choice wins everywhere, so :func:`fit_auto` makes it from the data:

1. **The fold.** Each user's last training session is held out; everything is fitted to the
   sessions before it (:func:`optimo.cohort.inner_split`).
2. **Candidates.** For each family in ``families``: the pooled fit; users fitted under a
   population centred on it, at the spread :func:`optimo.fit_cohort` chooses
   (``"cohort"``); users fitted under the archetypes of :func:`optimo.fit_archetypes`
   (``"archetypes"``). Each forecasts the held-out session's reports from the end of the inner
   sessions (the predictive mean), and scores the sum of squared errors over the users.
   Archetypes are tried for the family whose pooled or cohort candidate did best only.
3. **The choice** is the candidate with the least error, ties going to the simpler one
   (pooled before cohort before archetypes; thesis before rev before adv); its model is then
   fitted to every training session.

Two shortcuts keep this at the cost of about one cohort fit per family: the inner pooled fits
climb from the pooled fits to all training sessions (so their hills are found with the held-out
session in view, though they climb to the inner sessions' own optimum), and the archetypes'
components are those learned from all training sessions (only the users are fitted again on the
inner sessions). Both lean the comparison toward the candidates they touch, a little; the test
sessions are never seen. :class:`AutoFit` says what was chosen and why.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

log = logging.getLogger(__name__)

#: The transition families by name, as fit options (:func:`optimo.fit`).
FAMILIES: dict[str, dict] = {
    "thesis": {},
    "rev": {"sigma_t": "fit", "sigma_f": "fit", "w_tr": "fit"},
    "adv": {"sigma_t": "fit", "sigma_f": "fit", "w_tr": "fit", "w_ti": "fit",
            "prior_sd": {"w_it": 1e-3}},
}
#: Ways of sharing strength across users, simplest first.
MODES = ("pooled", "cohort", "archetypes")


@dataclass(frozen=True, eq=False)
class AutoFit:
    """What :func:`fit_auto` chose and the models of the choice.

    Attributes
    ----------
    family, mode : str
        The chosen transition family (:data:`FAMILIES`) and way of sharing (:data:`MODES`).
    models : dict
        User -> the chosen candidate's model, fitted to every training session.
    scores : DataFrame
        One row per candidate (family, mode): held-out rmse_f of the inner fold, users and
        reports scored, and whether it was chosen.
    fits : dict
        (family, mode) -> the full-training fit of each candidate that was made.
    """

    family: str
    mode: str
    models: dict
    scores: pd.DataFrame
    fits: dict = field(default_factory=dict)

    @property
    def reason(self) -> str:
        """One sentence, computed from the scores: what won and by how much."""
        return choice_reason(self.scores)


def choose(errors: Mapping) -> tuple[tuple[str, str], pd.DataFrame]:
    """The candidate with the least summed held-out squared error (ties to the simpler one)
    and the table of scores; ``errors`` maps (family, mode) to per-user error arrays (users
    in one order for all) and the number of reports they cover, as ``(array, reports)``."""
    rows = []
    for (family, mode), (err, reports) in errors.items():
        total = float(np.sum(err))
        rows.append({"family": family, "mode": mode, "sse": total, "reports": int(reports),
                     "users": int(np.size(err)),
                     "rmse": math.sqrt(total / reports) if reports and math.isfinite(total)
                     else math.inf})
    table = pd.DataFrame(rows)
    fam_rank = {f: n for n, f in enumerate(FAMILIES)}
    mode_rank = {m: n for n, m in enumerate(MODES)}
    table["_order"] = [(s, mode_rank.get(m, 9), fam_rank.get(f, 9))
                       for s, m, f in zip(table["sse"], table["mode"], table["family"])]
    best = min(range(len(table)), key=lambda n: table["_order"].iloc[n])
    table["chosen"] = False
    table.loc[best, "chosen"] = True
    table = table.drop(columns="_order").set_index(["family", "mode"])
    return (str(table.index[best][0]), str(table.index[best][1])), table


def gather_errors(candidates: Mapping, modes=MODES) -> dict:
    """The inner fold's errors of every candidate: pooled and cohort for every family
    (:class:`optimo.candidates.Candidates`), and archetypes for the family whose pooled or
    cohort candidate did best (an archetype fit per family would cost as much as the rest
    together)."""
    errors = {}
    for name, c in candidates.items():
        for mode in modes:
            if mode == "archetypes":
                continue
            scored = c.inner_error(mode)
            if scored is not None:
                errors[(name, mode)] = scored
    if "archetypes" in modes and errors:
        best = min(errors, key=lambda key: float(np.sum(errors[key][0])))[0]
        scored = candidates[best].inner_error("archetypes")
        if scored is not None:
            errors[(best, "archetypes")] = scored
    return errors


def choice_reason(scores: pd.DataFrame) -> str:
    """The choice in words, from the inner-fold scores."""
    ranked = scores.sort_values("rmse")
    chosen = scores[scores["chosen"]].iloc[0]
    fam, mode = scores[scores["chosen"]].index[0]
    others = ranked[~ranked["chosen"]]
    text = (f"{fam} family, {mode}: held-out rmse_f {chosen['rmse']:.4f} on the last training "
            f"session of {int(chosen['users'])} users ({int(chosen['reports'])} reports)")
    if len(others):
        (f2, m2), nxt = others.index[0], others.iloc[0]
        text += f", against {nxt['rmse']:.4f} for the next best ({f2}, {m2})"
    return text


def fit_auto(train: Mapping, restarts: int = 10, seed: int | None = 0, jobs: int = 1, *,
             families: Mapping[str, dict] | None = None, modes=MODES, window_s: float = 3.0,
             bins: int = 300, coarse_bins: int | None = 60, prior=None) -> AutoFit:
    """Choose the family and the way of sharing by forward chaining (module docstring), and
    fit the choice to every training session.

    Parameters
    ----------
    train : mapping
        User -> training :class:`~optimo.Evidence` (sessions in order; the last one of each user
        with two or more is the inner fold's).
    restarts, seed, jobs, window_s, bins, coarse_bins, prior :
        As in :func:`optimo.fit_cohort`.
    families : mapping, optional
        Name -> fit options (default :data:`FAMILIES`).
    modes : sequence
        Ways of sharing to consider (default all of :data:`MODES`).
    """
    from .candidates import Candidates

    families = dict(FAMILIES if families is None else families)
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        raise ValueError(f"modes must be among {MODES}, got {list(modes)}")
    if not families:
        raise ValueError("families must name at least one family")
    cands = {name: Candidates(train, restarts=restarts, seed=seed, jobs=jobs, window_s=window_s,
                              bins=bins, coarse_bins=coarse_bins, prior=prior, **opts)
             for name, opts in families.items()}
    errors = gather_errors(cands, modes)
    if not errors:
        raise ValueError("no user has two training sessions with a report in the last: "
                         "nothing to choose by")
    (family, mode), table = choose(errors)
    models = cands[family].models(mode)
    log.info("fit_auto chose %s", choice_reason(table))
    return AutoFit(family, mode, models, table,
                   {(f, m): cands[f].made(m) for f in cands for m in modes
                    if cands[f].made(m) is not None})


__all__ = ["AutoFit", "FAMILIES", "MODES", "choice_reason", "choose", "fit_auto",
           "gather_errors"]
