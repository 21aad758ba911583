"""A default that chooses for itself: the transition family, and pooled, personal or archetype
models, by forward chaining inside the training sessions (never the test sessions).

The package's models differ in where they are right. The thesis's transition (eq 5.1 with fixed
noise scales) is what simulated supervisors of the thesis's kind follow; trust that relaxes to a
performance-dependent level ("rev": :class:`optimo.cpds.RevertingPropagation`, both noise scales
fitted) fits turn-based studies; the intervention as a cause of trust ("adv": :mod:`optimo.advice`,
w_it held at 0) fits studies where not taking the robot's advice lowers trust. One Θ for all
users can beat personal models when each user's data are few, and archetypes can beat both when
users come in kinds. No choice wins everywhere, so :func:`fit_auto` makes it from the data:

1. **The fold.** Each user's later training sessions are held out (the second half, as the
   comparison holds out the sessions after the training ones; :data:`optimo.cohort.INNER_FOLD`);
   everything is fitted to the sessions before them (:func:`optimo.cohort.inner_split`).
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
    text = (f"{fam} family, {mode}: held-out rmse_f {chosen['rmse']:.4f} on the later "
            f"training sessions of {int(chosen['users'])} user(s) ({int(chosen['reports'])} "
            f"reports)")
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
        User -> training :class:`~optimo.Evidence` (sessions in order; the later half of each
        user with two or more is the inner fold's).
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


#: What :func:`fit_family` fits when the training sessions cannot be split into a fold with
#: a report to forecast: the thesis's transition, the plain default.
FALLBACK_FAMILY = "thesis"

#: Options a family sets, and their defaults in :func:`optimo.fit`.
_FAMILY_OPTIONS = {"sigma_t": None, "sigma_f": None, "w_tr": None, "w_ti": None,
                   "prior_sd": None}


def fit_family(ev, family: str = "auto", **options):
    """:func:`optimo.fit` with a transition family by name, or chosen by forward chaining.

    ``family`` is a name of :data:`FAMILIES` or ``"auto"``. With ``"auto"`` every family is
    fitted to the earlier half of each sequence's sessions (:func:`optimo.cohort.inner_split`),
    forecasts the reports of the later half from the end of the earlier (the predictive
    mean), and the family with the least summed squared error (ties to the simpler) is
    fitted to all sessions. Only the evidence given is read: pass the training sessions.
    When no sequence has two sessions with a report in the later ones there is nothing to
    choose by, and :data:`FALLBACK_FAMILY` is fitted (the summary says so).

    The returned model's ``summary["family"]`` holds the family, the reason in words and,
    for ``"auto"``, the held-out scores of every family.
    """
    from .cohort import _forecast_errors, inner_split
    from .evidence import Evidence
    from .fitting import fit

    if family != "auto" and family not in FAMILIES:
        raise ValueError(f"family must be 'auto' or one of {list(FAMILIES)}, got {family!r}")
    clash = sorted(k for k, default in _FAMILY_OPTIONS.items()
                   if options.get(k, default) is not default)
    if clash:
        raise ValueError(f"family={family!r} sets {', '.join(clash)}; leave them unset")
    base = {k: v for k, v in options.items() if k not in _FAMILY_OPTIONS}
    if family != "auto":
        model = fit(ev, **base, **FAMILIES[family])
        model.summary["family"] = {"family": family, "reason": "given"}
        return model
    seqs = [ev] if isinstance(ev, Evidence) else list(ev)
    if not seqs or any(not isinstance(s, Evidence) or len(s) == 0 for s in seqs):
        raise ValueError("ev must be a non-empty Evidence or a non-empty list of them")
    train = dict(enumerate(seqs))
    inner, held, scored = inner_split(train, list(train))
    inner_ev = [inner[n] for n in range(len(seqs))]
    errors = {}
    if scored:
        for name, opts in FAMILIES.items():
            model = fit(inner_ev if len(seqs) > 1 else inner_ev[0], **base, **opts)
            err = _forecast_errors(dict.fromkeys(range(len(seqs)), model), inner, held, scored)
            reports = int(sum(np.isfinite(held[n].f).sum() for n in scored))
            errors[(name, "pooled" if len(seqs) > 1 else "personal")] = (err, reports)
    if not errors:
        chosen, reason, scores = FALLBACK_FAMILY, (
            "no sequence has two sessions with a report in the later ones: nothing to choose "
            f"by, so the {FALLBACK_FAMILY} family"), None
    else:
        (chosen, _), table = choose(errors)
        reason = choice_reason(table)
        scores = {f: (None if not math.isfinite(r) else r)
                  for (f, _), r in table["rmse"].items()}
    log.info("fit_family chose %s", reason)
    model = fit(ev, **base, **FAMILIES[chosen])
    model.summary["family"] = {"family": chosen, "reason": reason, "rmse": scores}
    return model


__all__ = ["AutoFit", "FALLBACK_FAMILY", "FAMILIES", "MODES", "choice_reason", "choose",
           "fit_auto", "fit_family", "gather_errors"]
