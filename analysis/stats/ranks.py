"""Per-subject, per-metric rankings of treatments (thesis §3.3.3).

The thesis's user studies score every agent configuration for every participant on several
metrics, each with its own good direction (shorter distance to ground truth is better, higher
coverage is better, ...). Instead of weighting the metrics into one score, the evaluation ranks the
configurations within each participant separately for each metric and averages those ranks. The
result of :func:`rank_table` holds those per-block ranks, the "block" being one (subject, metric)
pair, and the mean ranks that the Friedman test, the Nemenyi post hoc test and the Kemeny-Young
aggregation then work on.

Passing a RankTable to those tests treats every (subject, metric) pair as one block, i.e. ``N`` =
subjects x metrics, which is how the thesis aggregates its metrics. Blocks from the same subject
are not independent, so p-values from such pooled tables are descriptive rather than exact; use
:meth:`RankTable.for_metric` (or a single metric) for a test per metric.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ._blocks import (
    InputTypeError,
    check_better,
    lab,
    numeric_column,
    once_per_subject,
    rank_rows,
)

__all__ = ["RankTable", "rank_table"]


@dataclass(frozen=True)
class RankTable:
    """Within-subject ranks of treatments on one or more metrics.

    Attributes
    ----------
    ranks : pandas.DataFrame, shape (n_subjects * n_metrics, k)
        One row per block, indexed by a ``(subject, metric)`` MultiIndex (level names are the
        subject column's name and ``"metric"``), one column per treatment; 1 = best, ties get the
        average of the ranks they span.
    mean_ranks : pandas.Series, shape (k,)
        Mean rank of every treatment over all blocks, i.e. averaged across subjects and metrics.
    mean_ranks_by_metric : pandas.DataFrame, shape (n_metrics, k)
        Mean rank over subjects, one row per metric.
    subject_mean_ranks : pandas.DataFrame, shape (n_subjects, k)
        Every subject's ranks averaged over the metrics (not re-ranked).
    metrics : Mapping[str, str]
        The metric directions that were used (``"min"`` or ``"max"`` is better).
    """

    ranks: pd.DataFrame
    mean_ranks: pd.Series
    mean_ranks_by_metric: pd.DataFrame
    subject_mean_ranks: pd.DataFrame
    metrics: Mapping[str, str]

    @property
    def treatments(self) -> tuple[Hashable, ...]:
        """The treatment labels, in column order."""
        return tuple(self.ranks.columns)

    def for_metric(self, metric: str) -> RankTable:
        """Return the table restricted to one metric's blocks."""
        if metric not in self.metrics:
            raise ValueError(f"metric {lab(metric)} is not in this table; metrics: "
                             f"{list(self.metrics)}")
        sub = self.ranks.xs(metric, level="metric", drop_level=False)
        by_metric = self.mean_ranks_by_metric.loc[[metric]]
        subject = sub.droplevel("metric")
        return RankTable(ranks=sub, mean_ranks=by_metric.iloc[0].rename("mean_rank"),
                         mean_ranks_by_metric=by_metric, subject_mean_ranks=subject,
                         metrics={metric: self.metrics[metric]})

    def orderings(self) -> list[list[tuple[Hashable, ...]]]:
        """Each block's ranking as an ordering, best first, ties grouped in tuples.

        The output is accepted by :func:`analysis.stats.kemeny.kemeny_young`.
        """
        out: list[list[tuple[Hashable, ...]]] = []
        labels = self.treatments
        for row in self.ranks.to_numpy(dtype=np.float64):
            groups: dict[float, list[Hashable]] = {}
            for label, r in zip(labels, row):
                groups.setdefault(float(r), []).append(label)
            out.append([tuple(groups[r]) for r in sorted(groups)])
        return out


def rank_table(df: pd.DataFrame, subject: str, treatment: str,
               metrics: Mapping[str, str]) -> RankTable:
    """Rank treatments within each subject, separately for every metric.

    Parameters
    ----------
    df : pandas.DataFrame
        Long table with one row per (subject, treatment) and one numeric column per metric.
    subject, treatment : str
        Names of the columns identifying the subject (participant, data set) and the treatment
        (agent configuration, algorithm).
    metrics : Mapping[str, {"min", "max"}]
        Metric column -> which direction is better, e.g. ``{"coverage": "max", "dist_gt": "min"}``.

    Returns
    -------
    RankTable
        Blocks are (subject, metric) pairs; treatments keep their order of first appearance.

    Raises
    ------
    ValueError
        If a column is missing, a direction is not "min"/"max", a metric value is NaN/infinite or
        non-numeric, a subject lacks a treatment or has it twice, or there is only one treatment.
    """
    if not isinstance(df, pd.DataFrame):
        raise InputTypeError(f"df must be a pandas DataFrame, got {type(df).__name__}")
    if not isinstance(metrics, Mapping) or not metrics:
        raise ValueError("metrics must be a non-empty mapping of column name -> 'min' or 'max'")
    if subject == treatment:
        raise ValueError(f"subject and treatment must be different columns, both are "
                         f"{lab(subject)}")
    missing = [c for c in (subject, treatment, *metrics) if c not in df.columns]
    if missing:
        raise ValueError(f"df has no column(s) {missing}; columns are {list(df.columns)}")
    if "metric" in (subject, treatment):
        raise ValueError("'metric' is reserved for the metric level of the result's index; "
                         "rename that column")
    for m, d in metrics.items():
        check_better(d, name=f"metrics[{lab(m)}]")
        numeric_column(df, m, "metric column",
                       lambda row: f"subject {lab(df.at[row, subject])}, "
                                   f"treatment {lab(df.at[row, treatment])}")
    for col in (subject, treatment):
        if df[col].isna().any():
            row = df.index[np.flatnonzero(df[col].isna().to_numpy())[0]]
            raise ValueError(f"column {lab(col)} has a missing label at row {lab(row)}")

    treatments = list(pd.unique(df[treatment]))
    subjects = list(pd.unique(df[subject]))
    if len(treatments) < 2:
        raise ValueError(f"need at least two treatments to rank, column {lab(treatment)} has only "
                         f"{treatments}")
    once_per_subject(df, subject, treatment, "treatment",
                     "give one row per (subject, treatment)")
    counts = df.groupby(subject, sort=False)[treatment].nunique()
    short = counts[counts < len(treatments)]
    if len(short):
        s = short.index[0]
        have = set(df.loc[df[subject] == s, treatment])
        lacking = [t for t in treatments if t not in have]
        raise ValueError(f"subject {lab(s)} lacks treatment(s) {lacking}; every subject must have "
                         f"every treatment ({len(short)} incomplete subject(s) in all)")

    rows: list[np.ndarray] = []
    index: list[tuple[Hashable, str]] = []
    by_metric: dict[str, np.ndarray] = {}
    per_subject = np.zeros((len(subjects), len(treatments)))
    for m, d in metrics.items():
        wide = df.pivot(index=subject, columns=treatment, values=m).reindex(
            index=subjects, columns=treatments)
        ranked = rank_rows(wide.to_numpy(dtype=np.float64), d)  # type: ignore[arg-type]
        rows.append(ranked)
        index.extend((s, m) for s in subjects)
        by_metric[m] = ranked.mean(axis=0)
        per_subject += ranked
    tr_index = pd.Index(treatments, name=treatment)
    ranks = pd.DataFrame(np.vstack(rows), columns=tr_index,
                         index=pd.MultiIndex.from_tuples(index, names=[subject, "metric"]))
    mean_ranks = pd.Series(ranks.to_numpy().mean(axis=0), index=tr_index, name="mean_rank")
    mean_by_metric = pd.DataFrame(np.vstack(list(by_metric.values())), columns=tr_index,
                                  index=pd.Index(list(metrics), name="metric"))
    subject_means = pd.DataFrame(per_subject / len(metrics), columns=tr_index,
                                 index=pd.Index(subjects, name=subject))
    return RankTable(ranks=ranks, mean_ranks=mean_ranks, mean_ranks_by_metric=mean_by_metric,
                     subject_mean_ranks=subject_means, metrics=dict(metrics))
