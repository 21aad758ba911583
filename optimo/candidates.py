"""One family's fits of a cohort, made once and shared: the pooled Θ, the users alone, the cohort,
the archetypes, and the inner fold's forecast errors of each (what :mod:`optimo.auto` chooses by).

A comparison runs several variants of one family (pooled, cohort, archetypes, the automatic
choice); :class:`Candidates` makes each fit the first time one of them asks and keeps it. The
pooled fit is the centre of the cohort and the archetypes, and the inner fold's pooled fit climbs
from it; the cohort's spread and the automatic choice read the same inner-fold errors.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping

import numpy as np

from .cohort import _forecast_errors, inner_errors, inner_split, spread_by_rule

log = logging.getLogger(__name__)


class Candidates:
    """The fits of one family on ``train`` (user -> training Evidence), made on first use.

    Parameters
    ----------
    train : mapping
        User -> training :class:`~optimo.Evidence`.
    restarts, seed, jobs, window_s, bins, coarse_bins, prior :
        As in :func:`optimo.fit_cohort` (``jobs``: threads of the likelihood engine).
    pooled_ml : bool
        Refine the pooled Θ by maximum likelihood (:func:`optimo.fit_pooled`).
    **options
        The family's fit options (:data:`optimo.auto.FAMILIES`) and any others of
        :func:`optimo.fit` (``bins``...).
    """

    def __init__(self, train: Mapping, restarts: int = 10, seed: int | None = 0, jobs: int = 1,
                 *, window_s: float = 3.0, bins: int = 300, coarse_bins: int | None = 60,
                 prior=None, pooled_ml: bool = True, progress: bool = False,
                 **options) -> None:
        self.train = dict(train)
        self.users = list(self.train)
        self.restarts, self.seed, self.jobs = restarts, seed, jobs
        self.common = dict(window_s=window_s, bins=bins, coarse_bins=coarse_bins, prior=prior,
                           **options)
        self.pooled_ml, self.progress = pooled_ml, progress
        self._made: dict = {}
        self._inner = None
        self._inner_done = False

    # the full-training fits -------------------------------------------------------------------

    def pooled(self):
        if "pooled" not in self._made:
            from threadpoolctl import threadpool_limits

            import optimo

            with threadpool_limits(limits=1):
                self._made["pooled"] = optimo.fit_pooled(
                    list(self.train.values()), self.restarts, self.seed, ml=self.pooled_ml,
                    threads=self.jobs, **self.common)
        return self._made["pooled"]

    def alone(self) -> dict:
        if "alone" not in self._made:
            from .fitting import REFINE_BINS
            from .many import fit_many

            many = fit_many(list(self.train.values()), restarts=self.restarts, seed=self.seed,
                            threads=self.jobs, refine_bins=REFINE_BINS, **self.common)
            self._made["alone"] = dict(zip(self.users, many.models))
        return self._made["alone"]

    def cohort(self):
        """The cohort fit at the spread the inner fold chooses (:func:`spread_by_rule`)."""
        if "cohort" not in self._made:
            import optimo

            scores = self.inner()
            if scores is None:
                spread, choice = "cv", None     # fit_cohort says why it could not choose
            else:
                spread, choice = spread_by_rule(scores)
            fit = optimo.fit_cohort(self.train, self.restarts, self.seed, self.jobs,
                                    alone=False, centre=self.pooled(), spread=spread,
                                    progress=self.progress, **self.common)
            if choice is not None:
                summary = {**fit.summary, "spread": spread, "spread_choice": choice}
                fit = dataclasses.replace(fit, summary=summary)
            self._made["cohort"] = fit
        return self._made["cohort"]

    def archetypes(self):
        if "archetypes" not in self._made:
            import optimo

            self._made["archetypes"] = optimo.fit_archetypes(
                self.train, restarts=self.restarts, seed=self.seed, jobs=self.jobs,
                centre=self.pooled(), **self.common)
        return self._made["archetypes"]

    def made(self, mode: str):
        """The fit of ``mode`` if it was made, else None."""
        return self._made.get(mode)

    def models(self, mode: str) -> dict:
        """User -> model of ``mode`` ("pooled", "alone", "cohort" or "archetypes")."""
        if mode == "pooled":
            return dict.fromkeys(self.users, self.pooled())
        if mode == "alone":
            return self.alone()
        if mode == "cohort":
            return dict(self.cohort().models)
        if mode == "archetypes":
            return dict(self.archetypes().models)
        raise ValueError(f"unknown mode {mode!r}")

    # the inner fold ---------------------------------------------------------------------------

    def inner(self) -> dict | None:
        """:func:`optimo.cohort.inner_errors` of this family (None when fewer than three users
        can be scored), made once."""
        if not self._inner_done:
            from .cohort import Setup

            o = self.common
            seqs = list(self.train.values())
            setup = Setup.of(seqs, "default", o["window_s"], o.get("sigma_t"), o.get("sigma_f"),
                             o.get("w_tr"), o.get("w_ti"), o.get("prior"), o.get("prior_sd"),
                             o["bins"], o["coarse_bins"])
            self._inner = inner_errors(self.train, self.users, self.pooled(),
                                       template=setup.template, base=setup.base,
                                       options=setup.options, work=setup.work,
                                       stall=(10, 1e-4), jobs=self.jobs)
            self._inner_done = True
        return self._inner

    def inner_error(self, mode: str) -> tuple[np.ndarray, int] | None:
        """Per-user squared errors of ``mode``'s forecasts of the inner fold and the reports
        they cover, or None when the fold cannot be made."""
        scores = self.inner()
        if scores is None:
            return None
        reports = scores["reports"]
        if mode == "pooled":
            return scores["errors"][0.0], reports
        if mode == "cohort":
            spread, _ = spread_by_rule(scores)
            return scores["errors"][spread], reports
        if mode == "archetypes":
            return self._archetype_inner(scores), reports
        raise ValueError(f"no inner fold for mode {mode!r}")

    def _archetype_inner(self, scores) -> np.ndarray:
        """Users fitted on their inner sessions under the archetypes of all training sessions
        (the components are not learned again), forecasting the held-out session."""
        from .many import fit_many, template_objective

        fit = self.archetypes()
        o = fit.options
        inner, held, scored = inner_split(self.train, self.users)
        template, _, _ = template_objective(inner[:1], o["base"], **{
            k: o["fit"][k] for k in ("window_s", "sigma_t", "sigma_f", "w_tr", "w_ti",
                                     "prior_sd", "prior")}, bins=o["work"])
        starts = [[template.point(fit.models[u].params)] for u in self.users]
        refit = fit_many(inner, priors=[fit.mixture] * len(inner), starts=starts,
                         population=o["base"], bins=o["work"], coarse_bins=None,
                         stall=o["stall"], threads=self.jobs, **o["fit"])
        return _forecast_errors(refit.models, inner, held, scored)


__all__ = ["Candidates"]
