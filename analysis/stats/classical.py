"""The classical (parametric) tests of the thesis's trust studies (§4.2.4, §4.3.4).

Thin wrappers over scipy and statsmodels that check their input, name what is wrong, and return
small frozen results:

* :func:`rm_anova` - one-way repeated-measures ANOVA (statsmodels ``AnovaRM``) plus the subject
  effect the thesis reports alongside it, Mauchly's sphericity test and the Greenhouse-Geisser
  correction;
* :func:`tukey_hsd` - Tukey's honestly significant difference, between-groups or, with a subject
  column, against the repeated-measures error term;
* :func:`paired_ttest`, :func:`one_sample_ttest` - Student t-tests with confidence intervals;
* :func:`pearson` - Pearson correlation with p-value and Fisher-z interval;
* :func:`stepwise_ols` - backward stepwise least squares with the §4.2.4 rule (drop the least
  significant term while its p > 0.10, re-admit a dropped term when its p < 0.05).

Sphericity, in brief: with ``k`` levels per subject and an orthonormal basis ``C`` (k x (k-1)) of
the contrasts, let ``T = C' S C`` where ``S`` is the sample covariance of the levels. Mauchly's
``W = det(T) / (tr(T) / (k-1)) ** (k-1)`` (1 under sphericity) gives
``chi2 = -(n - 1 - (2 p**2 + p + 2) / (6 p)) ln W`` with ``p = k - 1`` and ``p (p + 1) / 2 - 1``
degrees of freedom; the Greenhouse-Geisser ``epsilon = tr(T)**2 / (p tr(T**2))`` scales both
F degrees of freedom.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pandas as pd
from scipy import stats

from ._blocks import InputTypeError, check_alpha, lab, numeric_column, once_per_subject

__all__ = [
    "PearsonResult",
    "RmAnovaResult",
    "StepwiseResult",
    "TTestResult",
    "TukeyResult",
    "one_sample_ttest",
    "paired_ttest",
    "pearson",
    "rm_anova",
    "stepwise_ols",
    "tukey_hsd",
]

log = logging.getLogger(__name__)

Alternative = Literal["two-sided", "less", "greater"]


# --------------------------------------------------------------------------------------------
# helpers


def _check_columns(df: Any, columns: dict[str, str]) -> None:
    if not isinstance(df, pd.DataFrame):
        raise InputTypeError(f"df must be a pandas DataFrame, got {type(df).__name__}")
    for role, col in columns.items():
        if col not in df.columns:
            raise ValueError(f"{role} column {lab(col)} is not in df; columns are "
                             f"{list(df.columns)}")


def _check_numeric_column(df: pd.DataFrame, col: str) -> np.ndarray:
    return numeric_column(df, col)


def _check_labels(df: pd.DataFrame, col: str) -> None:
    if df[col].isna().any():
        row = df.index[np.flatnonzero(df[col].isna().to_numpy())[0]]
        raise ValueError(f"column {lab(col)} has a missing label at row {lab(row)}")


def _balanced_wide(df: pd.DataFrame, subject: str, within: str, dv: str) -> pd.DataFrame:
    """Subjects x levels table; raise unless each subject has each level exactly once."""
    _check_labels(df, subject)
    _check_labels(df, within)
    _check_numeric_column(df, dv)
    once_per_subject(df, subject, within, f"level of {lab(within)}",
                     "aggregate repeated measurements first")
    levels = list(pd.unique(df[within]))
    subjects = list(pd.unique(df[subject]))
    if len(levels) < 2:
        raise ValueError(f"column {lab(within)} needs at least two levels, has {levels}")
    if len(subjects) < 2:
        raise ValueError(f"column {lab(subject)} needs at least two subjects, has {subjects}")
    wide = df.pivot(index=subject, columns=within, values=dv).reindex(index=subjects,
                                                                      columns=levels)
    holes = wide.isna()
    if holes.to_numpy().any():
        s = wide.index[np.flatnonzero(holes.any(axis=1).to_numpy())[0]]
        lacking = [lv for lv in levels if pd.isna(wide.at[s, lv])]
        raise ValueError(f"subject {lab(s)} lacks level(s) {lacking} of {lab(within)}; repeated "
                         f"measures need every subject at every level")
    return wide


def _check_alternative(alternative: Any) -> Alternative:
    if alternative not in ("two-sided", "less", "greater"):
        raise ValueError(f"alternative must be 'two-sided', 'less' or 'greater', got "
                         f"{lab(alternative)}")
    return alternative


def _vector(x: Any, name: str) -> np.ndarray:
    try:
        v = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 1-D numeric sequence") from None
    if v.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {v.shape}")
    bad = ~np.isfinite(v)
    if bad.any():
        raise ValueError(f"{name} has {int(bad.sum())} NaN/infinite value(s), first at position "
                         f"{int(np.flatnonzero(bad)[0])}")
    return v


# --------------------------------------------------------------------------------------------
# repeated-measures ANOVA


@dataclass(frozen=True)
class RmAnovaResult:
    """Outcome of :func:`rm_anova`.

    Attributes
    ----------
    statistic, pvalue : float
        F of the within-subject factor and its uncorrected p-value.
    df : tuple of float
        ``(k - 1, (k - 1)(n - 1))``.
    gg_epsilon : float
        Greenhouse-Geisser epsilon in [1 / (k - 1), 1].
    gg_df : tuple of float
        ``epsilon * df``.
    gg_pvalue : float
        p-value of ``statistic`` on ``gg_df``.
    mauchly_w, mauchly_statistic, mauchly_pvalue : float or None
        Mauchly's W, its chi-square approximation and p-value; None when there are fewer subjects
        than levels (the contrast covariance is then singular). For two levels W = 1, p = 1.
    mauchly_df : int
        ``k (k - 1) / 2 - 1``.
    subject_statistic, subject_pvalue : float
        F and p-value of the between-subject effect against the same error term.
    subject_df : tuple of float
        ``(n - 1, (k - 1)(n - 1))``.
    level_means : pandas.Series, shape (k,)
        Mean of the dependent variable per level.
    n_subjects, n_levels : int
    anova_table : pandas.DataFrame
        statsmodels' ``AnovaRM`` table (``F Value``, ``Num DF``, ``Den DF``, ``Pr > F``).
    """

    statistic: float
    pvalue: float
    df: tuple[float, float]
    gg_epsilon: float
    gg_df: tuple[float, float]
    gg_pvalue: float
    mauchly_w: float | None
    mauchly_statistic: float | None
    mauchly_df: int
    mauchly_pvalue: float | None
    subject_statistic: float
    subject_pvalue: float
    subject_df: tuple[float, float]
    level_means: pd.Series
    n_subjects: int
    n_levels: int
    anova_table: pd.DataFrame = field(repr=False)


def _orthonormal_contrasts(k: int) -> np.ndarray:
    """k x (k-1) orthonormal basis of the vectors orthogonal to the ones vector (Helmert)."""
    C = np.zeros((k, k - 1))
    for j in range(1, k):
        C[:j, j - 1] = 1.0
        C[j, j - 1] = -float(j)
        C[:, j - 1] /= np.sqrt(j * (j + 1.0))
    return C


def rm_anova(df: pd.DataFrame, subject: str, within: str, dv: str) -> RmAnovaResult:
    """One-way repeated-measures ANOVA with Mauchly's test and Greenhouse-Geisser correction.

    Parameters
    ----------
    df : pandas.DataFrame
        Long table, one row per (subject, level).
    subject, within, dv : str
        Column names of the subject identifier, the within-subject factor and the dependent
        variable.

    Returns
    -------
    RmAnovaResult

    Raises
    ------
    ValueError
        On missing columns, NaN values, a subject lacking a level or having one twice, fewer than
        two levels or subjects, or no residual variation (every subject's profile is parallel).
    """
    from statsmodels.stats.anova import AnovaRM

    _check_columns(df, {"subject": subject, "within": within, "dv": dv})
    if len({subject, within, dv}) < 3:
        raise ValueError("subject, within and dv must be three different columns")
    wide = _balanced_wide(df, subject, within, dv)
    Y = wide.to_numpy(dtype=np.float64)
    n, k = Y.shape
    grand = Y.mean()
    ss_subj = k * float(np.sum((Y.mean(axis=1) - grand) ** 2))
    ss_treat = n * float(np.sum((Y.mean(axis=0) - grand) ** 2))
    ss_total = float(np.sum((Y - grand) ** 2))
    ss_err = ss_total - ss_subj - ss_treat
    df_err = (n - 1.0) * (k - 1.0)
    if ss_err <= 1e-12 * max(ss_total, 1e-300):
        raise ValueError(f"no residual variation in {lab(dv)}: every subject's levels differ by "
                         f"the same offsets, so F is undefined")
    tidy = pd.DataFrame({"_s": np.repeat(np.arange(n), k), "_w": np.tile(np.arange(k), n),
                         "_y": Y.reshape(-1)})
    table = AnovaRM(tidy, depvar="_y", subject="_s", within=["_w"]).fit().anova_table
    table = table.rename(index={"_w": str(within)})
    f_stat = float(table["F Value"].iloc[0])
    num, den = float(table["Num DF"].iloc[0]), float(table["Den DF"].iloc[0])
    p = float(table["Pr > F"].iloc[0])
    ms_err = ss_err / df_err
    f_subj = (ss_subj / (n - 1.0)) / ms_err
    p_subj = float(stats.f.sf(f_subj, n - 1.0, df_err))

    pdim = k - 1
    C = _orthonormal_contrasts(k)
    S = np.cov(Y, rowvar=False, ddof=1)
    T = C.T @ S @ C
    tr = float(np.trace(T))
    eps = float(tr**2 / (pdim * np.trace(T @ T))) if tr > 0 else 1.0
    eps = min(1.0, max(eps, 1.0 / pdim))  # rounding can step just outside the proven bounds
    gg_df = (eps * num, eps * den)
    gg_p = float(stats.f.sf(f_stat, *gg_df))
    mdf = pdim * (pdim + 1) // 2 - 1
    if pdim == 1:
        w, chi2, mp = 1.0, 0.0, 1.0
    elif n - 1 < pdim:
        log.info("rm_anova: %d subjects for %d levels, Mauchly's test is not computable", n, k)
        w = chi2 = mp = None
    else:
        sign, logdet = np.linalg.slogdet(T)
        if sign <= 0:
            w = chi2 = mp = None
            log.info("rm_anova: singular contrast covariance, Mauchly's test is not computable")
        else:
            log_w = logdet - pdim * np.log(tr / pdim)
            w = float(np.exp(log_w))
            factor = (n - 1.0) - (2.0 * pdim**2 + pdim + 2.0) / (6.0 * pdim)
            chi2 = float(max(0.0, -factor * log_w))
            mp = float(stats.chi2.sf(chi2, mdf))
    means = pd.Series(Y.mean(axis=0), index=pd.Index(wide.columns, name=within), name=dv)
    return RmAnovaResult(statistic=f_stat, pvalue=p, df=(num, den), gg_epsilon=eps, gg_df=gg_df,
                         gg_pvalue=gg_p, mauchly_w=w, mauchly_statistic=chi2, mauchly_df=mdf,
                         mauchly_pvalue=mp, subject_statistic=float(f_subj),
                         subject_pvalue=p_subj, subject_df=(n - 1.0, df_err), level_means=means,
                         n_subjects=n, n_levels=k, anova_table=table)


# --------------------------------------------------------------------------------------------
# Tukey HSD


@dataclass(frozen=True)
class TukeyResult:
    """Outcome of :func:`tukey_hsd`.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per pair with columns ``group1``, ``group2``, ``meandiff`` (mean of group2 minus
        mean of group1), ``statistic`` (studentized range ``|meandiff| / sqrt(MSE / n)`` for
        equal sizes, Tukey-Kramer otherwise), ``pvalue``, ``ci_low``, ``ci_high`` (simultaneous
        ``1 - alpha`` interval of ``meandiff``) and ``reject`` (bool).
    alpha : float
    df_error : float
        Degrees of freedom of the error term.
    mse : float
        Error mean square.
    repeated_measures : bool
        True if the error term came from a subject x group layout.
    """

    table: pd.DataFrame
    alpha: float
    df_error: float
    mse: float
    repeated_measures: bool

    @property
    def statistic(self) -> pd.Series:
        """Studentized range statistics, one per pair (index ``(group1, group2)``)."""
        return self.table.set_index(["group1", "group2"])["statistic"]

    @property
    def pvalue(self) -> pd.Series:
        """Family-wise p-values, one per pair (index ``(group1, group2)``)."""
        return self.table.set_index(["group1", "group2"])["pvalue"]


def tukey_hsd(df: pd.DataFrame, group: str, value: str, subject: str | None = None,
              alpha: float = 0.05) -> TukeyResult:
    """Tukey's range test for all pairs of groups.

    Parameters
    ----------
    df : pandas.DataFrame
        Long table.
    group, value : str
        Column of group labels and of the measured value.
    subject : str, optional
        If given, the design is repeated measures (every subject once per group) and the error
        term is the subject x group residual of the two-way layout, with ``(n-1)(k-1)`` degrees
        of freedom, as in a Tukey test following :func:`rm_anova`. Otherwise the groups are
        independent and statsmodels' ``pairwise_tukeyhsd`` (Tukey-Kramer for unequal sizes) is
        used.
    alpha : float, default 0.05
        Family-wise level of the intervals and of ``reject``.
    """
    alpha = check_alpha(alpha)
    cols = {"group": group, "value": value}
    if subject is not None:
        cols["subject"] = subject
    _check_columns(df, cols)
    if subject is None:
        from statsmodels.stats.multicomp import pairwise_tukeyhsd

        _check_labels(df, group)
        y = _check_numeric_column(df, value)
        labels = df[group].to_numpy()
        levels = list(pd.unique(df[group]))
        if len(levels) < 2:
            raise ValueError(f"column {lab(group)} needs at least two groups, has {levels}")
        sizes = df.groupby(group, sort=False).size()
        if (sizes < 2).all():
            raise ValueError(f"every group in {lab(group)} has a single value: no error variance")
        centred = y - df.groupby(group, sort=False)[value].transform("mean").to_numpy()
        if not np.any(np.abs(centred) > 1e-12 * max(1.0, float(np.abs(y).max()))):
            raise ValueError(f"column {lab(value)} has no variation within groups")
        res = pairwise_tukeyhsd(y, labels, alpha=alpha)
        uniq = list(res.groupsunique)
        pairs = [(uniq[i], uniq[j]) for i in range(len(uniq)) for j in range(i + 1, len(uniq))]
        counts = {g: int(sizes[g]) for g in uniq}
        mse = float(res.variance)
        se = np.array([np.sqrt(mse / 2.0 * (1.0 / counts[a] + 1.0 / counts[b]))
                       for a, b in pairs])
        table = pd.DataFrame({
            "group1": [a for a, _ in pairs], "group2": [b for _, b in pairs],
            "meandiff": np.asarray(res.meandiffs, dtype=np.float64),
            "statistic": np.abs(np.asarray(res.meandiffs, dtype=np.float64)) / se,
            "pvalue": np.asarray(res.pvalues, dtype=np.float64),
            "ci_low": np.asarray(res.confint, dtype=np.float64)[:, 0],
            "ci_high": np.asarray(res.confint, dtype=np.float64)[:, 1],
            "reject": np.asarray(res.reject, dtype=bool)})
        return TukeyResult(table=table, alpha=alpha, df_error=float(res.df_total), mse=mse,
                           repeated_measures=False)

    if len({subject, group, value}) < 3:
        raise ValueError("subject, group and value must be three different columns")
    wide = _balanced_wide(df, subject, group, value)
    Y = wide.to_numpy(dtype=np.float64)
    n, k = Y.shape
    resid = Y - Y.mean(axis=1, keepdims=True) - Y.mean(axis=0, keepdims=True) + Y.mean()
    df_err = (n - 1.0) * (k - 1.0)
    mse = float(np.sum(resid**2) / df_err)
    if mse <= 1e-300:
        raise ValueError(f"no residual variation in {lab(value)} after removing subject and group "
                         f"effects; the Tukey statistic is undefined")
    means = Y.mean(axis=0)
    levels = list(wide.columns)
    se = np.sqrt(mse / n)
    q_crit = float(stats.studentized_range.ppf(1.0 - alpha, k, df_err))
    rows = []
    for i in range(k):
        for j in range(i + 1, k):
            d = means[j] - means[i]
            q = abs(d) / se
            p = float(np.clip(stats.studentized_range.sf(q, k, df_err), 0.0, 1.0))
            rows.append({"group1": levels[i], "group2": levels[j], "meandiff": d, "statistic": q,
                         "pvalue": p, "ci_low": d - q_crit * se, "ci_high": d + q_crit * se,
                         "reject": q > q_crit})
    return TukeyResult(table=pd.DataFrame(rows), alpha=alpha, df_error=df_err, mse=mse,
                       repeated_measures=True)


# --------------------------------------------------------------------------------------------
# t-tests and correlation


@dataclass(frozen=True)
class TTestResult:
    """Outcome of :func:`paired_ttest` or :func:`one_sample_ttest`.

    Attributes
    ----------
    statistic, pvalue : float
        Student t and its p-value for ``alternative``.
    df : float
        ``n - 1``.
    estimate : float
        Mean difference (``a - b``) or mean minus ``popmean``.
    ci_low, ci_high : float
        ``confidence`` interval of ``estimate`` (one-sided alternatives give an infinite end).
    confidence : float
    alternative : str
    n : int
    """

    statistic: float
    pvalue: float
    df: float
    estimate: float
    ci_low: float
    ci_high: float
    confidence: float
    alternative: str
    n: int
    kind: str


def _ttest_from_scipy(res: Any, estimate: float, n: int, confidence: float, alternative: str,
                      kind: str) -> TTestResult:
    ci = res.confidence_interval(confidence_level=confidence)
    return TTestResult(statistic=float(res.statistic), pvalue=float(res.pvalue), df=float(res.df),
                       estimate=float(estimate), ci_low=float(ci.low),
                       ci_high=float(ci.high), confidence=confidence, alternative=alternative,
                       n=n, kind=kind)


def _check_confidence(confidence: Any) -> float:
    c = float(confidence)
    if not 0.0 < c < 1.0:
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {lab(confidence)}")
    return c


def paired_ttest(a: Sequence[float], b: Sequence[float], alternative: Alternative = "two-sided",
                 confidence: float = 0.95) -> TTestResult:
    """Paired Student t-test of ``mean(a - b) = 0`` (thesis §4.3.4).

    Raises
    ------
    ValueError
        If the samples differ in length, have fewer than two pairs, contain NaN, or all
        differences are equal (zero variance leaves t undefined).
    """
    alternative = _check_alternative(alternative)
    confidence = _check_confidence(confidence)
    x, y = _vector(a, "a"), _vector(b, "b")
    if x.size != y.size:
        raise ValueError(f"a and b must pair up: a has {x.size} values, b has {y.size}")
    if x.size < 2:
        raise ValueError(f"need at least two pairs, got {x.size}")
    d = x - y
    if np.ptp(d) == 0:
        raise ValueError("all paired differences a - b are equal, so their variance is zero and "
                         "t is undefined")
    res = stats.ttest_rel(x, y, alternative=alternative)
    return _ttest_from_scipy(res, float(d.mean()), x.size, confidence, alternative, "paired")


def one_sample_ttest(x: Sequence[float], popmean: float = 0.0,
                     alternative: Alternative = "two-sided",
                     confidence: float = 0.95) -> TTestResult:
    """One-sample Student t-test of ``mean(x) = popmean`` (thesis §4.2.4, prior trust vs 0.5)."""
    alternative = _check_alternative(alternative)
    confidence = _check_confidence(confidence)
    v = _vector(x, "x")
    if not np.isfinite(popmean):
        raise ValueError(f"popmean must be finite, got {lab(popmean)}")
    if v.size < 2:
        raise ValueError(f"need at least two values, got {v.size}")
    if np.ptp(v) == 0:
        raise ValueError("all values of x are equal, so their variance is zero and t is undefined")
    res = stats.ttest_1samp(v, popmean, alternative=alternative)
    return _ttest_from_scipy(res, float(v.mean() - popmean), v.size, confidence, alternative,
                             "one-sample")


@dataclass(frozen=True)
class PearsonResult:
    """Outcome of :func:`pearson`.

    Attributes
    ----------
    statistic : float
        Pearson's r.
    pvalue : float
        p-value of r = 0 under the t distribution with ``n - 2`` degrees of freedom.
    ci_low, ci_high : float
        Fisher-z ``confidence`` interval for r.
    n : int
    alternative : str
    confidence : float
    """

    statistic: float
    pvalue: float
    ci_low: float
    ci_high: float
    n: int
    alternative: str
    confidence: float


def pearson(x: Sequence[float], y: Sequence[float], alternative: Alternative = "two-sided",
            confidence: float = 0.95) -> PearsonResult:
    """Pearson product-moment correlation with its p-value and confidence interval."""
    alternative = _check_alternative(alternative)
    confidence = _check_confidence(confidence)
    u, v = _vector(x, "x"), _vector(y, "y")
    if u.size != v.size:
        raise ValueError(f"x and y must have the same length, got {u.size} and {v.size}")
    if u.size < 3:
        raise ValueError(f"need at least three pairs for a correlation test, got {u.size}")
    for name, w in (("x", u), ("y", v)):
        if np.ptp(w) == 0:
            raise ValueError(f"{name} is constant, so its correlation is undefined")
    res = stats.pearsonr(u, v, alternative=alternative)
    ci = res.confidence_interval(confidence_level=confidence)
    return PearsonResult(statistic=float(res.statistic), pvalue=float(res.pvalue),
                         ci_low=float(ci.low), ci_high=float(ci.high), n=int(u.size),
                         alternative=alternative, confidence=confidence)


# --------------------------------------------------------------------------------------------
# backward stepwise OLS


@dataclass(frozen=True)
class StepwiseResult:
    """Outcome of :func:`stepwise_ols`.

    Attributes
    ----------
    model : statsmodels RegressionResultsWrapper
        The final OLS fit (design columns named after the terms; dummies as ``term[level]``).
    terms : tuple of str
        Terms kept in the final model, in input order.
    removed : tuple of str
        Terms not in the final model.
    path : pandas.DataFrame
        One row per step: ``step`` (1, 2, ...), ``action`` (``"remove"`` or ``"enter"``),
        ``term``, ``pvalue`` (the term's F-test p-value that triggered the action), ``n_terms``
        (terms in the model after the step).
    term_pvalues : pandas.Series
        Final p-value of each kept term (partial F-test of dropping it).
    p_remove, p_enter : float
    """

    model: Any = field(repr=False)
    terms: tuple[str, ...]
    removed: tuple[str, ...]
    path: pd.DataFrame
    term_pvalues: pd.Series
    p_remove: float
    p_enter: float

    @property
    def r_squared(self) -> float:
        return float(self.model.rsquared)

    @property
    def rmse(self) -> float:
        """Root mean squared residual (divided by n, as a goodness-of-fit summary)."""
        return float(np.sqrt(np.mean(np.asarray(self.model.resid) ** 2)))


def _term_columns(df: pd.DataFrame, term: str) -> pd.DataFrame:
    col = df[term]
    if pd.api.types.is_bool_dtype(col):
        return pd.DataFrame({term: col.astype(np.float64)}, index=df.index)
    if pd.api.types.is_numeric_dtype(col):
        values = col.to_numpy(dtype=np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            row = df.index[np.flatnonzero(bad)[0]]
            raise ValueError(f"predictor {lab(term)} has {int(bad.sum())} NaN/infinite value(s), "
                             f"first at row {lab(row)}")
        return pd.DataFrame({term: values}, index=df.index)
    if col.isna().any():
        row = df.index[np.flatnonzero(col.isna().to_numpy())[0]]
        raise ValueError(f"categorical predictor {lab(term)} has a missing label at row {lab(row)}")
    levels = list(pd.unique(col)) if not isinstance(col.dtype, pd.CategoricalDtype) \
        else [lv for lv in col.cat.categories if (col == lv).any()]
    if len(levels) < 2:
        raise ValueError(f"categorical predictor {lab(term)} has a single level {levels}")
    return pd.DataFrame({f"{term}[{lv}]": (col == lv).to_numpy(dtype=np.float64)
                         for lv in levels[1:]}, index=df.index)


def stepwise_ols(df: pd.DataFrame, response: str, predictors: Sequence[str] | None = None, *,
                 p_remove: float = 0.10, p_enter: float = 0.05,
                 max_steps: int | None = None) -> StepwiseResult:
    """Backward stepwise least squares with re-entry (thesis §4.2.4).

    Starting from the model with every predictor (main effects only, no interactions), repeat:
    if some dropped term would enter with p < ``p_enter``, add the one with the smallest p;
    otherwise if some kept term has p > ``p_remove``, remove the one with the largest p;
    otherwise stop. A term's p-value is that of the partial F-test comparing the models with and
    without it (the t-test for a numeric term; all dummies at once for a categorical one), i.e.
    the change in the sum of squared errors that the thesis used as its criterion.

    Parameters
    ----------
    df : pandas.DataFrame
        One row per observation.
    response : str
        Numeric response column.
    predictors : sequence of str, optional
        Candidate terms (default: every other column). Numeric and boolean columns enter as one
        regressor; other columns are categorical and enter as treatment dummies against their
        first level.
    p_remove, p_enter : float
        Removal and entry thresholds; ``p_enter <= p_remove`` is required so that a term cannot
        be removed and re-admitted in the same model.
    max_steps : int, optional
        Safety cap on the number of steps (default ``10 * number of terms``).

    Returns
    -------
    StepwiseResult

    Raises
    ------
    ValueError
        On missing or non-finite data, thresholds outside (0, 1) or in the wrong order, or a full
        model whose design is rank deficient or leaves no residual degrees of freedom.
    """
    import statsmodels.api as sm

    _check_columns(df, {"response": response})
    y = _check_numeric_column(df, response)
    for name, val in (("p_remove", p_remove), ("p_enter", p_enter)):
        if not 0.0 < float(val) < 1.0:
            raise ValueError(f"{name} must lie strictly between 0 and 1, got {lab(val)}")
    if p_enter > p_remove:
        raise ValueError(f"p_enter ({p_enter}) must not exceed p_remove ({p_remove}), or a term "
                         f"could cycle in and out")
    if predictors is None:
        predictors = [c for c in df.columns if c != response]
    predictors = list(predictors)
    if not predictors:
        raise ValueError("there are no predictors")
    if len(set(predictors)) != len(predictors):
        raise ValueError(f"predictors has repeated names: {predictors}")
    for p in predictors:
        if p == response:
            raise ValueError(f"the response {lab(response)} cannot also be a predictor")
        if p not in df.columns:
            raise ValueError(f"predictor {lab(p)} is not in df; columns are {list(df.columns)}")
    blocks = {p: _term_columns(df, p) for p in predictors}
    n = len(y)

    def design(terms: Sequence[str]) -> pd.DataFrame:
        parts = [pd.DataFrame({"const": np.ones(n)}, index=df.index)]
        parts += [blocks[t] for t in terms]
        return pd.concat(parts, axis=1)

    full = design(predictors)
    rank = int(np.linalg.matrix_rank(full.to_numpy()))
    if rank < full.shape[1]:
        raise ValueError(f"the full model's design has rank {rank} < {full.shape[1]} columns "
                         f"(collinear predictors, or more parameters than the {n} observations)")
    if n - full.shape[1] < 1:
        raise ValueError(f"the full model has {full.shape[1]} parameters for {n} observations: "
                         f"no residual degrees of freedom")

    fits: dict[frozenset[str], Any] = {}

    def fit(terms: Sequence[str]):
        key = frozenset(terms)
        if key not in fits:
            fits[key] = sm.OLS(y, design([t for t in predictors if t in key])).fit()
        return fits[key]

    def partial_p(big: Sequence[str], small: Sequence[str]) -> float:
        fb, fs = fit(big), fit(small)
        q = fb.df_model - fs.df_model
        F = ((fs.ssr - fb.ssr) / q) / (fb.ssr / fb.df_resid) if fb.ssr > 0 else np.inf
        return float(stats.f.sf(max(F, 0.0), q, fb.df_resid)) if np.isfinite(F) else 0.0

    current = list(predictors)
    steps: list[dict[str, Any]] = []
    seen = {frozenset(current)}
    cap = 10 * len(predictors) if max_steps is None else int(max_steps)
    while len(steps) < cap:
        out = [t for t in predictors if t not in current]
        entry = {t: partial_p(current + [t], current) for t in out}
        if entry and min(entry.values()) < p_enter:
            t = min(entry, key=entry.get)  # type: ignore[arg-type]
            nxt = [u for u in predictors if u in current or u == t]
            action, pv = "enter", entry[t]
        else:
            removal = {t: partial_p(current, [u for u in current if u != t]) for t in current}
            if not removal or max(removal.values()) <= p_remove:
                break
            t = max(removal, key=removal.get)  # type: ignore[arg-type]
            nxt = [u for u in current if u != t]
            action, pv = "remove", removal[t]
        if frozenset(nxt) in seen:
            log.warning("stepwise_ols: step %d would revisit an earlier model; stopping",
                        len(steps) + 1)
            break
        seen.add(frozenset(nxt))
        current = nxt
        steps.append({"step": len(steps) + 1, "action": action, "term": t, "pvalue": pv,
                      "n_terms": len(current)})
    else:
        log.warning("stepwise_ols: stopped after max_steps=%d steps", cap)
    final = fit(current)
    pvals = pd.Series({t: partial_p(current, [u for u in current if u != t]) for t in current},
                      name="pvalue", dtype=np.float64)
    path = pd.DataFrame(steps, columns=["step", "action", "term", "pvalue", "n_terms"])
    return StepwiseResult(model=final, terms=tuple(current),
                          removed=tuple(t for t in predictors if t not in current), path=path,
                          term_pvalues=pvals, p_remove=float(p_remove), p_enter=float(p_enter))
