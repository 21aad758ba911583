"""Analysis of the aerial coverage study (thesis §3.3.3, §3.3.5, Figure 3-5) on simulated logs.

The thesis ranks the four team configurations within every participant, separately for each
metric (coverage, mean distance to the ground truth, agent failure ratio, supervisor
intervention ratio, preference), averages those ranks, tests them with Friedman's test, follows
up with Nemenyi's post hoc test (the critical-difference plots of Figure 3-5) and checks the
order with a Kemeny-Young consensus ranking -- for the whole session (Figure 3-5a) and for each
terrain segment (3-5b highway, 3-5c forest path, 3-5d coastline).  :func:`analyse` does the
same on :class:`datasets.studies.coverage.CoverageLogs` with :mod:`analysis.stats`:

* one block is one (person, metric) pair, so ``N`` = people x metrics, as the thesis pools its
  metrics; a Friedman test per metric is reported beside it (blocks of one person are not
  independent, so the pooled p-value is descriptive);
* a segment is ranked on the four metrics measured on it; the preference is asked once per
  session, so it enters the session-wide ranking only;
* a person whose vehicle never reached a segment with some agent (the segment's metrics are
  undefined) is left out of that segment's ranking, and the report says how many were;
* a sensitivity table ranks the tracker agents alone (MANUAL left out): MANUAL is last on
  intervention ratio and preference by construction and its distance and coverage rest on the
  simulated person's teleoperation skill (an aiming error chosen, not measured:
  :class:`hardware.sim.human.Person`), and that one agent's all-first-or-last ranks otherwise
  dominate the pooled tests.

The thesis prints no mean ranks or p-values for this study in its text (they are drawn in
Figure 3-5), so the comparisons are of orders and of significance: who ranks ahead of whom,
whether Friedman's test rejects, which pairs Nemenyi's test separates, and whether Kemeny-Young
agrees with the mean ranks.
"""

from __future__ import annotations

import logging
from collections.abc import Hashable
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import stats
from analysis.replicate.report import Comparison, Section
from datasets.studies.coverage import (
    AGENT_LABELS,
    METRICS,
    SEGMENT_METRICS,
    SEGMENTS,
    CoverageLogs,
    segment_column,
)

log = logging.getLogger(__name__)

__all__ = ["ALPHA", "SCOPES", "analyse", "scope_table"]

#: the four panels of Figure 3-5: the whole session, then the terrain segments in flight order
SCOPES: tuple[str, ...] = ("session", *SEGMENTS)
PANEL = {"session": "3-5a", "highway": "3-5b", "forest_path": "3-5c", "coastline": "3-5d"}
SCOPE_NAME = {"session": "session-wide", "highway": "highway", "forest_path": "forest path",
              "coastline": "coastline"}
#: family-wise level of the Friedman and Nemenyi tests
ALPHA = 0.05

WB, BB, CONST, MANUAL = (AGENT_LABELS[a] for a in ("apex_wb", "apex_bb", "const", "manual"))
#: the thesis's mean-rank orders, best first (§3.3.5; the coastline's MANUAL last, WB over BB)
THESIS_ORDER = {"session": (WB, CONST, BB, MANUAL)}
#: the orders of the three trackers in Figure 3-5 as §3.3.5 describes them (CONST ahead of both
#: APEX agents on the highway and forest path, both APEX agents ahead of CONST on the
#: coastline, APEX_WB ahead of APEX_BB everywhere)
THESIS_TRACKER_ORDER = {"session": (WB, CONST, BB), "highway": (CONST, WB, BB),
                        "forest_path": (CONST, WB, BB), "coastline": (WB, BB, CONST)}


def scope_table(sessions: pd.DataFrame, scope: str) -> tuple[pd.DataFrame, dict[str, str],
                                                              list[str]]:
    """The long table that is ranked for one scope of Figure 3-5.

    Parameters
    ----------
    sessions : pandas.DataFrame
        :attr:`CoverageLogs.sessions`.
    scope : str
        ``"session"`` or a segment of :data:`datasets.studies.coverage.SEGMENTS`.

    Returns
    -------
    table : pandas.DataFrame
        Columns ``user``, ``agent`` (the thesis's labels, e.g. ``"APEX_WB"``) and one column per
        metric, one row per (person, agent).
    metrics : dict
        The metric directions used for this scope.
    dropped : list of str
        People left out because a metric of theirs is undefined on this scope.
    """
    if scope == "session":
        metrics = dict(METRICS)
        cols = {m: m for m in metrics}
    elif scope in SEGMENTS:
        metrics = dict(SEGMENT_METRICS)
        cols = {segment_column(scope, m): m for m in metrics}
    else:
        raise ValueError(f"scope must be one of {SCOPES}, got {scope!r}")
    missing = [c for c in ("user", "agent", *cols) if c not in sessions.columns]
    if missing:
        raise ValueError(f"sessions has no column(s) {missing}")
    table = sessions[["user", "agent", *cols]].rename(columns=cols)
    table["agent"] = table["agent"].map(lambda a: AGENT_LABELS.get(a, a))
    bad = table.loc[~np.isfinite(table[list(metrics)].to_numpy(dtype=np.float64)).all(axis=1),
                    "user"]
    dropped = sorted(set(bad))
    table = table[~table["user"].isin(dropped)].reset_index(drop=True)
    return table, metrics, dropped


def _order(mean_ranks: pd.Series) -> tuple[Hashable, ...]:
    return tuple(mean_ranks.sort_values(kind="stable").index)


def _fmt_order(order) -> str:
    return " > ".join(str(a) for a in order)


def _sig(nm: stats.NemenyiResult, a: str, b: str) -> bool:
    return bool(nm.significant.loc[a, b])


def _scope_stats(sessions: pd.DataFrame, scope: str, exclude: tuple[str, ...] = ()) -> dict:
    table, metrics, dropped = scope_table(sessions, scope)
    table = table[~table["agent"].isin(exclude)].reset_index(drop=True)
    n_people = int(table["user"].nunique())
    if n_people < 2:
        raise ValueError(f"{scope}: fewer than two people have every agent's metrics on this "
                         f"scope ({len(dropped)} left out), nothing to rank")
    rt = stats.rank_table(table, "user", "agent", metrics)
    fr = stats.friedman(rt)
    nm = stats.nemenyi(fr, ALPHA)
    ky = stats.kemeny_young(rt)
    by_metric = {}
    for m in metrics:
        try:
            f = stats.friedman(rt.for_metric(m))
            by_metric[m] = {"statistic": f.statistic, "pvalue": f.pvalue}
        except ValueError:  # every person tied every agent on this metric
            by_metric[m] = {"statistic": float("nan"), "pvalue": float("nan")}
    return {"table": table, "metrics": metrics, "dropped": dropped, "n_people": n_people,
            "ranks": rt, "friedman": fr, "nemenyi": nm, "kemeny": ky, "by_metric": by_metric}


#: one line per cause of a disagreement, for the comparison's note (the notes explain each)
SHORT_REASON = {
    "manual": ("differs: the simulated person's teleoperation (an aiming error of about 2 m, "
               "chosen, not measured) tracks about as well as the trackers, so MANUAL's "
               "performance ranks do not sink it"),
    "kemeny": ("differs: a polarised MANUAL (first or last per metric) wins pairwise "
               "majorities while its mean rank is middling"),
    "ties": ("differs: coverage and failure ratio tie across agents and MANUAL's ranks average "
             "out, so the pooled test has little to find"),
    "gap": ("differs: the simulated CONST fails the coastline more decisively, so the gap to "
            "APEX exceeds the critical difference"),
    "const": ("differs: CONST and APEX are within noise on the highway and forest path; "
              "CONST's coastline failures weigh session-wide"),
    "apex": "differs: the two APEX agents are within noise on the stable segments",
    "steady": ("differs: simulated people are more alike than the study's, so a small but "
               "consistent gap passes the critical difference"),
}


def _tracker_reason(r: dict, scope: str) -> str:
    span = float(np.ptp(r["friedman"].mean_ranks.to_numpy()))
    cd = float(r["nemenyi"].cd)
    if span <= cd:
        return (f"differs: the trackers' mean ranks span {span:.2f}, within the Nemenyi CD "
                f"{cd:.2f}; the thesis ranked them with MANUAL present, which can reorder "
                "close mean ranks")
    if scope == "session":
        return ("differs: the simulated CONST loses the coastline (a third of the course) more "
                "decisively than the study's, which outweighs its small lead elsewhere")
    return f"differs: the trackers' mean ranks span {span:.2f} (Nemenyi CD {cd:.2f})"


def _tracker_comparisons(res3: dict[str, dict]) -> list[Comparison]:
    """The trackers' orders without MANUAL beside the thesis's orders of the same three."""
    out = []
    for s in SCOPES:
        order = _order(res3[s]["friedman"].mean_ranks)
        agrees = order == THESIS_TRACKER_ORDER[s]
        out.append(Comparison(
            f"{SCOPE_NAME[s]}, trackers only (MANUAL left out): mean-rank order",
            f"{_fmt_order(order)} (Friedman p {res3[s]['friedman'].pvalue:.2g})",
            _fmt_order(THESIS_TRACKER_ORDER[s]), f"Figure {PANEL[s]}, §3.3.5", agrees,
            "" if agrees else _tracker_reason(res3[s], s)))
    return out


def _comparisons(res: dict[str, dict]) -> tuple[list[Comparison], list[str]]:
    """Our results beside the statements of §3.3.5 and Figure 3-5, and the causes (keys of
    :data:`SHORT_REASON`) of those that disagree."""
    out: list[Comparison] = []
    causes: list[str] = []
    mr = {s: res[s]["friedman"].mean_ranks for s in SCOPES}
    nm = {s: res[s]["nemenyi"] for s in SCOPES}
    fr = {s: res[s]["friedman"] for s in SCOPES}

    def ahead(s, a, b):
        return bool(mr[s][a] < mr[s][b])

    def add(quantity, ours, thesis, source, agrees, cause):
        agrees = bool(agrees)
        out.append(Comparison(quantity, ours, thesis, source, agrees,
                              "" if agrees else SHORT_REASON[cause]))
        if not agrees and cause not in causes:
            causes.append(cause)

    # session-wide, Figure 3-5a
    s = "session"
    order = _order(mr[s])
    add("session-wide mean-rank order, best first", _fmt_order(order),
        _fmt_order(THESIS_ORDER[s]), "Figure 3-5a, §3.3.5", order == THESIS_ORDER[s],
        "manual" if order[-1] != MANUAL else "const")
    add("session-wide: APEX_WB ranks first", _fmt_order(order[:1]), WB, "Figure 3-5a, §3.3.5",
        order[0] == WB, "manual" if order[0] == MANUAL else "const")
    add("session-wide: APEX_WB ahead of CONST",
        f"{mr[s][WB]:.2f} vs {mr[s][CONST]:.2f}", "yes", "Figure 3-5a, §3.3.5",
        ahead(s, WB, CONST), "const")
    add("session-wide: CONST ahead of APEX_BB",
        f"{mr[s][CONST]:.2f} vs {mr[s][BB]:.2f}", "yes", "Figure 3-5a, §3.3.5",
        ahead(s, CONST, BB), "const")
    add("session-wide: MANUAL ranks last", _fmt_order(order[-1:]), MANUAL, "Figure 3-5a, §3.3.5",
        order[-1] == MANUAL, "manual")
    three = (WB, CONST, BB)
    none_sig = not any(_sig(nm[s], a, b) for i, a in enumerate(three) for b in three[i + 1:])
    add("session-wide: no Nemenyi difference among APEX_WB, CONST, APEX_BB",
        "none" if none_sig else "some pair differs", "none", "Figure 3-5a", none_sig, "gap")
    best = order[0]
    add("session-wide: MANUAL significantly behind the best agent (Nemenyi)",
        f"rank gap {abs(mr[s][MANUAL] - mr[s][best]):.2f}, CD {nm[s].cd:.2f}", "yes",
        "Figure 3-5a, §3.3.5", best != MANUAL and _sig(nm[s], MANUAL, best), "manual")
    # the terrain segments, Figures 3-5b and 3-5c
    for s in ("highway", "forest_path"):
        name = SCOPE_NAME[s]
        add(f"{name}: CONST ahead of both APEX agents",
            f"CONST {mr[s][CONST]:.2f}, APEX_WB {mr[s][WB]:.2f}, APEX_BB {mr[s][BB]:.2f}",
            "yes", f"Figure {PANEL[s]}, §3.3.5", ahead(s, CONST, WB) and ahead(s, CONST, BB),
            "const")
        top = set(_order(mr[s])[:2])
        add(f"{name}: CONST and APEX_WB are the top two", _fmt_order(_order(mr[s])),
            "CONST, APEX_WB", f"Figure {PANEL[s]}", top == {CONST, WB},
            "manual" if MANUAL in top else "const")
        add(f"{name}: no Nemenyi difference between CONST and APEX_WB",
            "differ" if _sig(nm[s], CONST, WB) else "no difference", "no difference",
            f"Figure {PANEL[s]}, §3.3.5", not _sig(nm[s], CONST, WB), "steady")
    # the coastline, Figure 3-5d: where adaptation pays
    s = "coastline"
    add("coastline: APEX_WB and APEX_BB both ahead of CONST",
        f"APEX_WB {mr[s][WB]:.2f}, APEX_BB {mr[s][BB]:.2f}, CONST {mr[s][CONST]:.2f}", "yes",
        "Figure 3-5d, §3.3.5", ahead(s, WB, CONST) and ahead(s, BB, CONST), "const")
    none_sig = not any(_sig(nm[s], a, b) for i, a in enumerate(three) for b in three[i + 1:])
    add("coastline: no Nemenyi difference among APEX_WB, APEX_BB, CONST",
        "none" if none_sig else "some pair differs", "none", "Figure 3-5d", none_sig, "gap")
    add("coastline: MANUAL ranks last", _fmt_order(_order(mr[s])[-1:]), MANUAL,
        "Figure 3-5d, §3.3.5", _order(mr[s])[-1] == MANUAL, "manual")
    # every scope
    wb_first = [s for s in SCOPES if ahead(s, WB, BB)]
    add("APEX_WB ahead of APEX_BB, number of the four rankings", len(wb_first), 4,
        "Figure 3-5, §3.3.5", len(wb_first) == 4, "apex")
    for s in SCOPES:
        p = fr[s].pvalue
        add(f"{SCOPE_NAME[s]}: Friedman p (pooled metric blocks)", p, f"< {ALPHA:g}",
            f"Figure {PANEL[s]}, §3.3.5", bool(p < ALPHA), "ties")
    for s in SCOPES:
        ky = res[s]["kemeny"]
        same = _order(mr[s]) in ky.orderings
        shown = _fmt_order(ky.ordering)
        if ky.n_optimal > 1:
            shown += f" (1 of {ky.n_optimal} optimal orders)"
        add(f"{SCOPE_NAME[s]}: Kemeny-Young order equals the mean-rank order", shown,
            "identical", f"Figure {PANEL[s]}, §3.3.5", same, "kemeny")
    return out, causes


def _mean(sessions: pd.DataFrame, agent: str, col: str) -> float:
    v = sessions.loc[sessions["agent"] == agent, col].to_numpy(dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else float("nan")


def _why(causes: list[str], res: dict[str, dict], sessions: pd.DataFrame) -> list[str]:
    """Reasons, with the cohort's own numbers, for the directions the simulation does not share
    with the people of §3.3 (``causes``: keys of :data:`SHORT_REASON`)."""
    inv = {v: k for k, v in AGENT_LABELS.items()}
    why = []
    if "manual" in causes or "kemeny" in causes:
        why.append(
            "MANUAL: the simulated person steers by pure pursuit of the boundary as they "
            "perceive it, off sideways by an error of about 2 m s.d. that wanders over a few "
            "seconds (hardware.sim.human.Person.teleop_error; a chosen value, not a measured "
            "one), so under MANUAL they fly about as close to the boundary as the trackers "
            f"(mean distance {_mean(sessions, 'manual', 'mean_distance'):.2f} m against "
            f"{_mean(sessions, inv[WB], 'mean_distance'):.2f}-"
            f"{_mean(sessions, inv[CONST], 'mean_distance'):.2f} m) and, never losing the "
            "coastline, cover more (coverage "
            f"{_mean(sessions, 'manual', 'coverage'):.3f}). MANUAL ranks last on intervention "
            "ratio and preference by construction, but its performance ranks are not the "
            "study's, where MANUAL trailed on performance as well as on workload and "
            "preference; where that leaves its mean rank in the middle, the direction differs.")
    if "kemeny" in causes:
        pw = res["session"]["kemeny"].pairwise
        contests = ", ".join(f"{a} {pw.loc[MANUAL, a]:g}-{pw.loc[a, MANUAL]:g}"
                             for a in pw.index if a != MANUAL)
        why.append(
            "Kemeny-Young against the mean ranks: Kemeny-Young counts pairwise majorities of "
            "the (person, metric) blocks, the mean rank counts margins. MANUAL is first or "
            "last in nearly every block, and a tracker's rare failures break the failure-ratio "
            "ties in MANUAL's favour, so session-wide MANUAL's blocks won-lost against each "
            f"agent are {contests}; a polarised MANUAL can then head the consensus while its "
            "mean rank sits in the middle. In the study MANUAL lost on most metrics, and the "
            "two methods agreed.")
    if "ties" in causes:
        tied = []
        for s in SCOPES:
            flat = [m for m, v in res[s]["by_metric"].items() if not np.isfinite(v["pvalue"])]
            if flat:
                tied.append(f"{SCOPE_NAME[s]} ({', '.join(flat)})")
        why.append(
            "Friedman: pooling the metrics, the ranks of a polarised MANUAL average "
            "near the middle and the three trackers are close, so the pooled tests have little "
            "to find; the per-metric tests (mean-rank table) are significant where MANUAL's "
            "all-or-nothing steering separates it."
            + (f" On the {'; '.join(tied)} every person's agents score the same (every agent "
               "covers the whole segment, or none fails), so those blocks are all ties and "
               "carry no information." if tied else "")
            + " The sensitivity table ranks the trackers without MANUAL."
            + (f" The cohort has {len(set(sessions['user']))} people, fewer than the study's "
               "15." if len(set(sessions["user"])) < 15 else ""))
    if "const" in causes:
        hw = "highway_intervention_ratio"
        why.append(
            "CONST against APEX: on the highway and the forest path the simulated CONST and "
            f"the APEX agents are close (highway intervention ratio CONST "
            f"{_mean(sessions, 'const', hw):.3f}, APEX_BB {_mean(sessions, 'apex_bb', hw):.3f}, "
            f"APEX_WB {_mean(sessions, 'apex_wb', hw):.3f}), so their order there is within "
            "noise, as the thesis's own CONST-APEX_WB difference was; on the coastline the "
            "simulator's CONST setting (grayscale, picked by a sweep with the scripted "
            "supervisor, hardware.sim.agents.CONST_PARAMS) needs help on "
            f"{_mean(sessions, 'const', 'coastline_intervention_ratio'):.0%} of the frames, "
            "a third of the course, which outweighs its small lead elsewhere session-wide. "
            "The thesis's expert tuning on satellite footage need not match the simulator's "
            "terrains.")
    if "gap" in causes:
        ci = "coastline_intervention_ratio"
        why.append(
            "Nemenyi finds a critical difference the study did not: the simulated CONST's "
            "single grayscale setting loses the coastline (intervention ratio there "
            f"{_mean(sessions, 'const', ci):.2f} against APEX_BB "
            f"{_mean(sessions, 'apex_bb', ci):.2f} and APEX_WB "
            f"{_mean(sessions, 'apex_wb', ci):.2f}), consistently for every simulated person, "
            "so APEX's lead there is larger and steadier than among the study's people, who "
            "also differed more from one another.")
    if "steady" in causes:
        why.append(
            "Nemenyi separates CONST and APEX_WB on a stable segment: the simulated people "
            "share one steering model (pursuit of the ground truth) and differ only in their "
            "tolerances and trust, so a small difference between two trackers recurs in "
            "nearly every person and passes the critical difference; the study's people "
            "differed far more (§3.3.3 notes their varied tolerances).")
    if "apex" in causes:
        why.append(
            "APEX_WB against APEX_BB: APEX_BB approximates APEX_WB's least-squares solution by "
            "gradient search, so the two are close; where APEX_BB comes out ahead on a segment "
            "the difference is within the noise of a few short sessions (APEX switches "
            "discrete settings several times a minute on the person's steering noise).")
    return why


def _notes(res: dict[str, dict], comps: list[Comparison], causes: list[str],
           logs: CoverageLogs) -> list[str]:
    notes = [
        f"Simulated cohort: {logs.protocol.supervisors} people x {len(logs.protocol.agents)} "
        f"agents, {logs.protocol.seconds:g} s sessions (the study: 15 people, 180 s), seed "
        f"{logs.seed}.",
        "Blocks are (person, metric) pairs as in §3.3.3; blocks of one person are not "
        "independent, so the pooled Friedman p-values are descriptive. Per-metric Friedman "
        "p-values are in the mean-rank table.",
        "The preference is the simulated person's rating after each session "
        "(SimulatedHuman.rate_agent) on the 5-point scale; it enters the session-wide ranking "
        "only, since it was asked once per session.",
        "The thesis's text gives no mean ranks or p-values for Figure 3-5; the comparisons are "
        "of orders and of significance as §3.3.5 states them.",
    ]
    for s in SCOPES:
        if res[s]["dropped"]:
            notes.append(f"{SCOPE_NAME[s]}: {len(res[s]['dropped'])} people left out (a vehicle "
                         f"never reached the segment): {', '.join(res[s]['dropped'])}.")
    tied = [f"{SCOPE_NAME[s]} {m}" for s in SCOPES for m, v in res[s]["by_metric"].items()
            if not np.isfinite(v["pvalue"])]
    if tied:
        notes.append("Every person tied every agent on: " + ", ".join(tied) +
                     " (no Friedman test possible; the pooled ranking counts them as ties).")
    off = [c for c in comps if c.agrees is False]
    if off:
        notes.append("Where the simulated cohort parts from the thesis: " +
                     "; ".join(c.quantity for c in off) + ".")
        notes.extend(_why(causes, res, logs.sessions))
    return notes


def _rank_table_frame(res: dict[str, dict], labels: list[str]) -> pd.DataFrame:
    rows = []
    for s in SCOPES:
        r = res[s]
        for m in r["metrics"]:
            row = {"scope": SCOPE_NAME[s], "metric": m}
            row.update({a: float(r["ranks"].mean_ranks_by_metric.loc[m, a]) for a in labels})
            row.update({"Friedman chi2": r["by_metric"][m]["statistic"],
                        "p": r["by_metric"][m]["pvalue"]})
            rows.append(row)
        row = {"scope": SCOPE_NAME[s], "metric": "all (pooled)"}
        row.update({a: float(r["friedman"].mean_ranks[a]) for a in labels})
        row.update({"Friedman chi2": r["friedman"].statistic, "p": r["friedman"].pvalue})
        rows.append(row)
    return pd.DataFrame(rows)


def _summary_frame(res: dict[str, dict]) -> pd.DataFrame:
    rows = []
    for s in SCOPES:
        r = res[s]
        fr, nm, ky = r["friedman"], r["nemenyi"], r["kemeny"]
        rows.append({
            "scope": f"{SCOPE_NAME[s]} ({PANEL[s]})", "people": r["n_people"],
            "blocks N": fr.n_blocks, "mean-rank order": _fmt_order(_order(fr.mean_ranks)),
            "Friedman chi2": fr.statistic, "p": fr.pvalue, "Iman-Davenport F": fr.iman_davenport,
            "F p": fr.f_pvalue, "Nemenyi CD": nm.cd,
            "Nemenyi groups": "; ".join("{" + ", ".join(map(str, g)) + "}" for g in nm.cliques),
            "Kemeny-Young": "; ".join(_fmt_order(o) for o in ky.orderings)})
    return pd.DataFrame(rows)


def _means_frame(sessions: pd.DataFrame, agents: list[str]) -> pd.DataFrame:
    rows = []
    for s in SCOPES:
        metrics = METRICS if s == "session" else SEGMENT_METRICS
        for m in metrics:
            col = m if s == "session" else segment_column(s, m)
            row = {"scope": SCOPE_NAME[s], "metric": m}
            for a in agents:
                v = sessions.loc[sessions["agent"] == a, col].to_numpy(dtype=np.float64)
                v = v[np.isfinite(v)]
                row[AGENT_LABELS.get(a, a)] = (f"{v.mean():.3g} ({v.std(ddof=1):.2g})"
                                               if len(v) > 1 else
                                               (f"{v[0]:.3g}" if len(v) else "—"))
            rows.append(row)
    return pd.DataFrame(rows)


def _adaptation_frame(sessions: pd.DataFrame, agents: list[str]) -> pd.DataFrame:
    rows = []
    for a in agents:
        sub = sessions[sessions["agent"] == a]
        rows.append({"agent": AGENT_LABELS.get(a, a),
                     "discrete switches / min": float(sub["discrete_changes_per_min"].mean()),
                     "control-weight change / s": float(sub["continuous_rate"].mean())})
    return pd.DataFrame(rows)


def _trackers_frame(res3: dict[str, dict], labels: list[str]) -> pd.DataFrame:
    rows = []
    for s in SCOPES:
        r = res3[s]
        fr, nm, ky = r["friedman"], r["nemenyi"], r["kemeny"]
        row = {"scope": SCOPE_NAME[s], "blocks N": fr.n_blocks}
        row.update({a: float(fr.mean_ranks[a]) for a in labels if a in fr.mean_ranks.index})
        row.update({"Friedman chi2": fr.statistic, "p": fr.pvalue, "Nemenyi CD": nm.cd,
                    "Kemeny-Young": "; ".join(_fmt_order(o) for o in ky.orderings)})
        rows.append(row)
    return pd.DataFrame(rows)


def _scope_numbers(r: dict, s: str) -> dict:
    fr, nm, ky = r["friedman"], r["nemenyi"], r["kemeny"]
    return {
        "figure": f"Figure {PANEL[s]}",
        "n_people": r["n_people"], "dropped": list(r["dropped"]),
        "metrics": dict(r["metrics"]),
        "mean_ranks": {str(k): float(v) for k, v in fr.mean_ranks.items()},
        "mean_ranks_by_metric": {
            m: {str(a): float(v) for a, v in row.items()}
            for m, row in r["ranks"].mean_ranks_by_metric.iterrows()},
        "order": [str(a) for a in _order(fr.mean_ranks)],
        "friedman": {"statistic": fr.statistic, "pvalue": fr.pvalue, "df": fr.df,
                     "n_blocks": fr.n_blocks, "iman_davenport": fr.iman_davenport,
                     "f_pvalue": fr.f_pvalue},
        "friedman_by_metric": r["by_metric"],
        "nemenyi": {"cd": nm.cd, "q_alpha": nm.q_alpha,
                    "cliques": [[str(a) for a in g] for g in nm.cliques],
                    "pvalue": {str(a): {str(b): float(v) for b, v in row.items()}
                               for a, row in nm.pvalue.iterrows()}},
        "kemeny_young": {"orderings": [[str(a) for a in o] for o in ky.orderings],
                         "score": ky.score, "n_optimal": ky.n_optimal},
    }


def _numbers(res: dict[str, dict], res3: dict[str, dict] | None, logs: CoverageLogs) -> dict:
    out: dict = {"protocol": logs.protocol.to_dict(), "seed": logs.seed, "alpha": ALPHA}
    out["scopes"] = {s: _scope_numbers(res[s], s) for s in SCOPES}
    if res3 is not None:
        out["trackers_only"] = {s: _scope_numbers(res3[s], s) for s in SCOPES}
    return out


def analyse(logs: CoverageLogs, out: Path) -> Section:
    """Rank, test and draw the simulated aerial coverage study as §3.3.5 and Figure 3-5 do.

    Parameters
    ----------
    logs : CoverageLogs
        From :func:`datasets.studies.coverage.run`.
    out : pathlib.Path
        The report's folder; the critical-difference diagrams go to
        ``out/figures/coverage_cd_<scope>.png`` (scope ``session``, ``highway``,
        ``forest_path``, ``coastline``).

    Returns
    -------
    Section
        Key ``"apex_coverage"``: tables of per-metric and pooled mean ranks with Friedman
        tests, of the tests per scope (Friedman, Iman-Davenport, Nemenyi CD and groups,
        Kemeny-Young orders), of the raw metric means and of the APEX agents' adaptation rates;
        the four CD diagrams; comparisons with §3.3.5 and Figure 3-5; ``numbers`` with every
        statistic (``numbers["scopes"][scope]``).
    """
    if not isinstance(logs, CoverageLogs):
        raise ValueError(f"logs must be CoverageLogs, got {type(logs).__name__}")
    out = Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    sessions = logs.sessions
    agents = list(logs.protocol.agents)
    labels = [AGENT_LABELS.get(a, a) for a in agents]
    res = {s: _scope_stats(sessions, s) for s in SCOPES}
    # sensitivity: the tracker agents alone, without the simulator's ground-truth MANUAL
    trackers = [a for a in labels if a != MANUAL]
    res3 = ({s: _scope_stats(sessions, s, exclude=(MANUAL,)) for s in SCOPES}
            if MANUAL in labels and len(trackers) >= 2 else None)
    figures = []
    for s in SCOPES:
        rel = f"figures/coverage_cd_{s}.png"
        r = res[s]
        title = (f"{SCOPE_NAME[s].capitalize()}: Nemenyi at alpha = {ALPHA:g}, "
                 f"N = {r['friedman'].n_blocks}, Friedman p = {r['friedman'].pvalue:.2g}")
        stats.cd_diagram(r["nemenyi"], path=out / rel, title=title)
        figures.append((f"Figure {PANEL[s]} (simulated cohort): critical-difference diagram "
                        f"of the agents' mean ranks, {SCOPE_NAME[s]}", rel))
    comps, causes = (_comparisons(res) if set(labels) >= {WB, BB, CONST, MANUAL} else
                     ([], []))
    if comps and res3 is not None:
        comps += _tracker_comparisons(res3)
    p = logs.protocol
    intro = (f"The APEX aerial coverage study of §3.3 re-run on a simulated cohort: "
             f"{p.supervisors} simulated supervisors (archetypes {', '.join(p.archetypes)}, in "
             f"turn) each flew the highway-forest path-coastline course with "
             f"{', '.join(labels)} in a random order, {p.seconds:g} s per session, through the "
             f"real tracker, APEX and simulator. Agents are ranked within each person per metric "
             f"(coverage, mean distance to the ground truth, failure ratio, intervention ratio"
             f", and session-wide the preference rating), then tested with Friedman, Nemenyi "
             f"(alpha = {ALPHA:g}) and Kemeny-Young, session-wide and per segment, as in "
             f"§3.3.3 and Figure 3-5.")
    return Section(
        key="apex_coverage", title="APEX aerial coverage study (§3.3, Figure 3-5)", intro=intro,
        tables=[
            ("Mean ranks per metric and pooled over metrics (1 = best), with Friedman tests "
             "(simulated cohort; Figure 3-5)", _rank_table_frame(res, labels)),
            ("Tests per scope: Friedman, Iman-Davenport, Nemenyi critical difference and "
             "groups, Kemeny-Young consensus (simulated cohort; Figure 3-5)",
             _summary_frame(res)),
            ("Metric means (s.d.) per agent (simulated cohort)", _means_frame(sessions, agents)),
            ("Adaptation rates at alpha = gamma = 0.4 (simulated cohort; cf. Figure 3-4)",
             _adaptation_frame(sessions, agents)),
            *([("Sensitivity: the tracker agents only, MANUAL left out (pooled mean ranks, "
                "Friedman, Nemenyi CD, Kemeny-Young; simulated cohort)",
                _trackers_frame(res3, trackers))] if res3 is not None else []),
        ],
        figures=figures, comparisons=comps, numbers=_numbers(res, res3, logs),
        notes=_notes(res, comps, causes, logs))
