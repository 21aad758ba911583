"""Analysis of the TACtiC study (thesis §6.2.4: Figures 6-6, 6-7, 6-8 and Table 6-1) on
simulated logs.

§6.2.4 reads the study four ways, and :func:`analyse` does each on
:class:`datasets.studies.tactic_study.TacticLogs` with :mod:`analysis.stats` and :mod:`optimo`:

* **a typical interaction** (Figure 6-6): one person's block with the mildly conservative agent
  B -- interventions and critiques, the live trust belief, the trust shift against the person's
  Δt- and Δt+, and the conservative state;
* **the trained trust models** (Table 6-1): each person's OPTIMo scored on the modelling
  sessions it was trained on (predictions from the uniform prior) and on the evaluation
  sessions (:func:`optimo.evaluate`: predictions continue from the last training belief), as
  RMSE_f, acc_i and acc_c (§5.3.1), mean and s.d. across people;
* **per metric** (Figure 6-7): coverage (performance), intervention frequency (workload), the
  rating of the agent's collaborative effort and the post-session trust feedback, each
  averaged over a person's block with an agent; mean and s.d. per agent, the per-person
  differences A - C and B - C as box plots, and a Friedman test per metric;
* **aggregate rankings** (Figure 6-8): the agents ranked within each person on the objective
  metrics (coverage, workload) and separately on the subjective ones (rating, feedback);
  one block is one (person, metric) pair, as :func:`analysis.stats.rank_table` pools metrics
  and as the thesis did. Friedman's test, Nemenyi's post hoc test at alpha = 0.05 (the CD
  diagrams) and the Kemeny-Young consensus order of those blocks.

The comparisons with the thesis are of directions: who ranks first (Hypotheses 1 and 2: agent B
on both facets), the signs of the differences in Figure 6-7, whether Friedman's tests reach the
thesis's significance, whether Nemenyi separates B subjectively. Where the simulated cohort goes
the other way, a note says so and names the mechanism of the simulation behind it.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import stats
from analysis.replicate.report import Comparison, Section
from datasets.studies.tactic_study import TacticLogs

log = logging.getLogger(__name__)

__all__ = ["ALPHA", "METRICS", "OBJECTIVE", "SUBJECTIVE", "analyse", "model_scores",
           "per_agent_table", "trace_user"]

#: family-wise level of Nemenyi's test (§6.2.4)
ALPHA = 0.05
#: objective facet (Hypothesis 1): performance and workload, with their better direction
OBJECTIVE: dict[str, str] = {"coverage": "max", "intervention_frequency": "min"}
#: subjective facet (Hypothesis 2): perceived collaboration and trust
SUBJECTIVE: dict[str, str] = {"rating": "max", "feedback": "max"}
#: the panels of Figure 6-7, in order
METRICS: dict[str, str] = {**OBJECTIVE, **SUBJECTIVE}
LABEL = {"coverage": "coverage (performance)",
         "intervention_frequency": "interventions per minute (workload)",
         "rating": "collaborative-effort rating", "feedback": "trust feedback"}
PANEL = {"coverage": "6-7a", "intervention_frequency": "6-7b", "rating": "6-7c",
         "feedback": "6-7d"}
#: signs of (agent - C) in Figure 6-7 and §6.2.4: +1 the agent scored higher than C
THESIS_SIGN = {("coverage", "A"): 1, ("coverage", "B"): 1,
               ("intervention_frequency", "A"): -1, ("intervention_frequency", "B"): -1,
               ("rating", "A"): 1, ("rating", "B"): 1,
               ("feedback", "A"): -1, ("feedback", "B"): 1}
#: Table 6-1: (mean, sd) per phase and score
TABLE_6_1 = {("training", "rmse_f"): (0.08, 0.04), ("training", "acc_i"): (0.78, 0.09),
             ("training", "acc_c"): (0.63, 0.11), ("evaluation", "rmse_f"): (0.14, 0.07),
             ("evaluation", "acc_i"): (0.73, 0.14), ("evaluation", "acc_c"): (0.58, 0.14)}
#: §6.2.4: Friedman chi-square (df 2) and the level it reached, per facet
THESIS_FRIEDMAN = {"objective": (5.609, 0.10), "subjective": (11.783, 0.01)}


# ----------------------------------------------------------------------------------------------
# tables from the logs
# ----------------------------------------------------------------------------------------------


def per_agent_table(logs: TacticLogs) -> pd.DataFrame:
    """One row per (person, agent): the block's means of the session metrics and its rating.

    Columns ``user, agent, coverage, intervention_frequency, intervention_ratio, feedback,
    conservative_fraction`` (means over the agent's sessions) and ``rating`` (the block's
    rating, :attr:`TacticLogs.ratings`).
    """
    ev = logs.sessions[logs.sessions["phase"] == "evaluation"]
    cols = ["coverage", "intervention_frequency", "intervention_ratio", "feedback",
            "conservative_fraction"]
    table = ev.groupby(["user", "agent"], sort=False)[cols].mean().reset_index()
    table = table.merge(logs.ratings[["user", "agent", "rating"]], on=["user", "agent"],
                        how="left", validate="one_to_one")
    if table["rating"].isna().any():
        raise ValueError("a (person, agent) block has no rating in logs.ratings")
    return table


def _wide(table: pd.DataFrame, metric: str, agents) -> pd.DataFrame:
    return table.pivot(index="user", columns="agent", values=metric)[list(agents)]


def _training_scores(model, ev) -> dict:
    """RMSE_f, acc_i and acc_c of predictions on the training windows from the uniform prior
    (the definitions of :mod:`optimo.evaluation`)."""
    out: dict[str, float | None] = {}
    for target, key in (("i", "acc_i"), ("c", "acc_c"), ("f", "rmse_f")):
        obs = getattr(ev, target)
        seen = ~np.isnan(obs)
        if not seen.any():
            out[key] = None
            continue
        mle = model.predict(ev, target).mle[seen]
        out[key] = (float(np.sqrt(np.mean((mle - obs[seen]) ** 2))) if target == "f"
                    else float(np.mean(mle == obs[seen])))
    return out


def model_scores(logs: TacticLogs) -> pd.DataFrame:
    """Table 6-1 per person: ``user, phase`` (``"training"``, ``"evaluation"``), ``rmse_f,
    acc_i, acc_c``."""
    import optimo

    w = logs.protocol.window_s
    rows = []
    for user in logs.users:
        model = logs.model(user)
        train = optimo.windows(logs.phase_frames("modelling", user), w)
        test = optimo.windows(logs.phase_frames("evaluation", user), w)
        rows.append({"user": user, "phase": "training", **_training_scores(model, train)})
        e = optimo.evaluate(model, train, test)
        rows.append({"user": user, "phase": "evaluation", "rmse_f": e.rmse_f, "acc_i": e.acc_i,
                     "acc_c": e.acc_c})
    return pd.DataFrame(rows).astype({"rmse_f": float, "acc_i": float, "acc_c": float})


def trace_user(logs: TacticLogs, agent: str = "B") -> str:
    """The person shown in Figure 6-6: the one whose block with ``agent`` switched the
    conservative state on most often (the first such person in cohort order)."""
    tr = logs.trajectory.merge(
        logs.sessions[["user", "session", "agent"]], on=["user", "session"])
    tr = tr[tr["agent"] == agent]
    best, most = logs.users[0], -1
    for user in logs.users:
        on = tr.loc[tr["user"] == user, "conservative"].to_numpy(dtype=int)
        n = int(np.sum(np.diff(np.concatenate([[0], on])) == 1))
        if n > most:
            best, most = user, n
    return best


# ----------------------------------------------------------------------------------------------
# statistics
# ----------------------------------------------------------------------------------------------


def _friedman_or_none(data, **kw):
    try:
        return stats.friedman(data, **kw)
    except ValueError as err:            # every block ties every agent
        log.info("Friedman undefined: %s", err)
        return None


def _facet(table: pd.DataFrame, metrics: dict[str, str]) -> dict:
    rt = stats.rank_table(table, "user", "agent", metrics)
    fr = _friedman_or_none(rt)
    nem = stats.nemenyi(rt, alpha=ALPHA)
    ky = stats.kemeny_young(rt)
    order = tuple(nem.mean_ranks.sort_values(kind="stable").index)
    return {"ranks": rt, "friedman": fr, "nemenyi": nem, "kemeny": ky, "order": order}


def _separated(nem, agent: str) -> bool:
    """Nemenyi tells ``agent`` apart from every other agent."""
    others = [a for a in nem.significant.columns if a != agent]
    return bool(all(nem.significant.loc[agent, o] for o in others))


# ----------------------------------------------------------------------------------------------
# figures
# ----------------------------------------------------------------------------------------------


def _figure_6_7(table: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 5.2))
    for ax, metric in zip(axes.ravel(), METRICS):
        wide = _wide(table, metric, ("A", "B", "C"))
        diffs = [(wide["B"] - wide["C"]).to_numpy(), (wide["A"] - wide["C"]).to_numpy()]
        try:
            ax.boxplot(diffs, orientation="horizontal", widths=0.5)
        except TypeError:                        # matplotlib < 3.10
            ax.boxplot(diffs, vert=False, widths=0.5)
        ax.set_yticks([1, 2], ["B - C", "A - C"])
        rng = np.random.default_rng(0)           # jitter of the points only
        for k, d in enumerate(diffs, start=1):
            ax.plot(d, k + rng.uniform(-0.12, 0.12, d.size), ".", color="tab:blue", ms=4,
                    alpha=0.6)
        ax.axvline(0.0, color="grey", ls="--", lw=1)
        ax.set_title(f"({PANEL[metric][-1]}) {LABEL[metric]}", fontsize=10)
    fig.suptitle("Per-person differences from the baseline agent C (simulated cohort)",
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _figure_6_6(logs: TacticLogs, user: str, path: Path, agent: str = "B") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sess = logs.sessions[(logs.sessions["user"] == user) & (logs.sessions["agent"] == agent)]
    ids = sess["session"].tolist()
    fr = logs.frames[(logs.frames["user"] == user) & logs.frames["session"].isin(ids)]
    tr = logs.trajectory[(logs.trajectory["user"] == user)
                         & logs.trajectory["session"].isin(ids)]
    # sessions laid end to end on one time axis
    offset, starts = 0.0, {}
    for s in ids:
        starts[s] = offset
        offset += float(sess.loc[sess["session"] == s, "seconds"].iloc[0])
    t = fr["time"].to_numpy() + fr["session"].map(starts).to_numpy()
    th = logs.thresholds.set_index("user").loc[user]
    fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True,
                             gridspec_kw={"height_ratios": [1, 2, 1.4, 1]})
    ax0, ax1, ax2, ax3 = axes
    inter = fr["intervening"].to_numpy() > 0
    cons = tr["conservative"].to_numpy(dtype=bool)
    for ax in axes:
        ax.fill_between(t, 0, 1, where=inter, color="tab:green", alpha=0.15, lw=0,
                        transform=ax.get_xaxis_transform())
        for s in ids[1:]:
            ax.axvline(starts[s], color="black", lw=0.8, ls=":")
    ax0.step(t, inter.astype(float), where="post", color="tab:green", lw=1,
             label="intervention $i_k$")
    crit = fr["critique"].to_numpy()
    seen = ~np.isnan(crit)
    for value, colour, label in ((1.0, "tab:blue", "critique $c_k = +1$ (top)"),
                                 (0.0, "grey", "critique $c_k = 0$ (middle)"),
                                 (-1.0, "tab:red", "critique $c_k = -1$ (bottom)")):
        at = seen & (crit == value)
        ax0.scatter(t[at], np.full(int(at.sum()), 0.5 + 0.4 * value), color=colour,
                    marker="D", s=22, zorder=3, label=label)
    ax0.set_yticks([])
    ax0.set_ylim(-0.05, 1.05)
    ax0.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    mean, sd = tr["trust_mean"].to_numpy(), tr["trust_sd"].to_numpy()
    ax1.step(t, mean, where="post", color="tab:blue", label="$E[bel_f(t_k)]$ (live OPTIMo)")
    ax1.fill_between(t, mean - sd, mean + sd, step="post", color="tab:blue", alpha=0.2, lw=0,
                     label="± 1 s.d.")
    ax1.plot(t, tr["human_trust"].to_numpy(), color="black", lw=0.8,
             label="simulated person's own trust")
    fb = fr["feedback"].to_numpy()
    ax1.plot(t[~np.isnan(fb)], fb[~np.isnan(fb)], "k*", ms=9, label="trust feedback $f$")
    ax1.set_ylim(0, 1)
    ax1.set_ylabel("trust")
    ax1.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax2.step(t, tr["trust_shift"].to_numpy(), where="post", color="tab:purple",
             label=r"trust shift $\delta t_k$")
    ax2.axhline(th["lower"], color="purple", ls="--", lw=1,
                label=rf"$\Delta t^-$ = {th['lower']:.3f}")
    ax2.axhline(th["upper"], color="purple", ls="-.", lw=1,
                label=rf"$\Delta t^+$ = {th['upper']:.3f}")
    ax2.axhline(0.0, color="grey", lw=0.5)
    ax2.set_ylabel("shift")
    ax2.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax3.fill_between(t, 0, cons.astype(float), step="post", color="tab:orange", alpha=0.5,
                     lw=0, label="conservative state on")
    ax3.step(t, tr["speed_command"].to_numpy() / logs.protocol.speed, where="post",
             color="black", lw=1, label="speed / nominal")
    ax3.set_ylim(0, 1.1)
    ax3.set_xlabel(f"time (s), agent {agent}'s {len(ids)} session(s) end to end")
    ax3.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    arche = logs.people.set_index("user").loc[user, "archetype"]
    ax0.set_title(f"Person {user} ({arche}) with agent {agent} (simulated; cf. Figure 6-6)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _cd(result, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    fig = stats.cd_diagram(result, path=path, title=title)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------
# report pieces
# ----------------------------------------------------------------------------------------------


def _ms(x: pd.Series) -> str:
    return f"{x.mean():.3g} ({x.std(ddof=1):.2g})" if x.size > 1 else f"{x.mean():.3g}"


def _per_metric_frame(table: pd.DataFrame, tests: dict) -> pd.DataFrame:
    rows = []
    for metric in METRICS:
        wide = _wide(table, metric, ("A", "B", "C"))
        fr = tests[metric]
        rows.append({"metric": LABEL[metric], "panel": f"Figure {PANEL[metric]}",
                     **{f"{a} mean (s.d.)": _ms(wide[a]) for a in ("A", "B", "C")},
                     "A - C": float((wide["A"] - wide["C"]).mean()),
                     "B - C": float((wide["B"] - wide["C"]).mean()),
                     "Friedman chi2": None if fr is None else fr.statistic,
                     "p": None if fr is None else fr.pvalue, "N": int(len(wide))})
    return pd.DataFrame(rows)


def _facet_frame(facets: dict) -> pd.DataFrame:
    rows = []
    for name, f in facets.items():
        fr, nem = f["friedman"], f["nemenyi"]
        rows.append({"facet": name, **{f"mean rank {a}": float(nem.mean_ranks[a])
                                       for a in ("A", "B", "C")},
                     "N blocks": nem.n_blocks,
                     "Friedman chi2(2)": None if fr is None else fr.statistic,
                     "p": None if fr is None else fr.pvalue,
                     "Iman-Davenport F": None if fr is None else fr.iman_davenport,
                     "Nemenyi CD": nem.cd,
                     "Nemenyi groups": "; ".join(" ".join(c) for c in nem.cliques),
                     "Kemeny-Young": _kemeny_text(f["kemeny"]),
                     "mean-rank order": " > ".join(f["order"])})
    return pd.DataFrame(rows)


def _table_6_1_frame(scores: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for phase, name in (("training", "Model training phase"),
                        ("evaluation", "Agent evaluation phase")):
        sub = scores[scores["phase"] == phase]
        row = {"phase": name}
        for key, label in (("rmse_f", "RMSE_f"), ("acc_i", "acc_i"), ("acc_c", "acc_c")):
            v = sub[key].dropna()
            tm, ts = TABLE_6_1[(phase, key)]
            row[f"{label} ours"] = f"{v.mean():.2f} (s.d. {v.std(ddof=1):.2f})" if v.size > 1 \
                else (f"{v.mean():.2f}" if v.size else "—")
            row[f"{label} thesis"] = f"{tm:.2f} (s.d. {ts:.2f})"
        rows.append(row)
    return pd.DataFrame(rows)


def _engagement_frame(table: pd.DataFrame, logs: TacticLogs) -> pd.DataFrame:
    th = logs.thresholds
    rows = [{"agent": a, "conservative share of frames (mean over people)":
             float(table.loc[table["agent"] == a, "conservative_fraction"].mean()),
             "intervention ratio (mean)":
             float(table.loc[table["agent"] == a, "intervention_ratio"].mean())}
            for a in ("A", "B", "C")]
    df = pd.DataFrame(rows)
    df["Δt- median over people"] = float(th["lower"].median())
    df["Δt+ median over people"] = float(th["upper"].median())
    df["thresholds from the fallback (Δt- / Δt+)"] = (
        f"{int(th['lower_fallback'].sum())} / {int(th['upper_fallback'].sum())} of {len(th)}")
    return df


def _best(nem) -> set:
    """The agents sharing the lowest mean rank."""
    r = nem.mean_ranks
    return set(r.index[np.isclose(r.to_numpy(), r.min(), rtol=0.0, atol=1e-12)])


def _kemeny_text(ky) -> str:
    text = " | ".join(" > ".join(o) for o in ky.orderings)
    return text + (" ..." if ky.truncated else "")


def _order_text(nem) -> str:
    r = nem.mean_ranks.sort_values(kind="stable")
    return ", ".join(f"{a} ({v:.2f})" for a, v in r.items())


def _comparisons(table, tests, facets, scores) -> list[Comparison]:
    comps = []
    for phase in ("training", "evaluation"):
        sub = scores[scores["phase"] == phase]
        for key, label in (("rmse_f", "RMSE_f"), ("acc_i", "acc_i"), ("acc_c", "acc_c")):
            v = sub[key].dropna()
            comps.append(Comparison(
                f"Table 6-1 {phase} phase: {label} (mean over people)",
                float(v.mean()) if v.size else None, TABLE_6_1[(phase, key)][0], "Table 6-1"))
    for (metric, agent), sign in THESIS_SIGN.items():
        wide = _wide(table, metric, ("A", "B", "C"))
        d = float((wide[agent] - wide["C"]).mean())
        comps.append(Comparison(
            f"{LABEL[metric]}: mean of {agent} - C", d, "> 0" if sign > 0 else "< 0",
            f"Figure {PANEL[metric]}", agrees=bool(np.sign(d) == sign)))
    for name, (chi2, level) in THESIS_FRIEDMAN.items():
        f = facets[name]
        nem, fr = f["nemenyi"], f["friedman"]
        hyp = 1 if name == "objective" else 2
        best = _best(nem)
        comps.append(Comparison(
            f"{name} ranking: best agent by mean rank (Hypothesis {hyp})",
            _order_text(nem), "B first", "Figure 6-8", agrees=best == {"B"},
            note="" if len(best) == 1 else "tied first: " + ", ".join(sorted(best))))
        comps.append(Comparison(
            f"{name} ranking: Friedman chi2(2), p <= {level:g} in the thesis",
            None if fr is None else fr.statistic, chi2, "§6.2.4, Figure 6-8",
            agrees=None if fr is None else bool(fr.pvalue <= level),
            note="" if fr is None else f"ours p = {fr.pvalue:.3g}, N = {fr.n_blocks} blocks"))
        ky = f["kemeny"]
        comps.append(Comparison(
            f"{name} ranking: Kemeny-Young consensus", _kemeny_text(ky),
            "B first, identical to the mean-rank order", "§6.2.4, Figure 6-8",
            agrees=bool(ky.n_optimal == 1 and ky.ordering[0] == "B" and _best(nem) == {"B"}
                        and tuple(ky.ordering) == f["order"]),
            note=f"{ky.n_optimal} optimal orderings" if ky.n_optimal > 1 else ""))
    nem = facets["subjective"]["nemenyi"]
    comps.append(Comparison(
        "subjective ranking: Nemenyi (alpha 0.05) separates B from A and C",
        _separated(nem, "B"), True, "Figure 6-8b", agrees=_separated(nem, "B"),
        note=f"CD = {nem.cd:.3f}"))
    return comps


_WHY = {
    "coverage": (
        "Coverage: sessions here are time-limited and the conservative state multiplies the "
        "vehicle's speed by Γ (0.6 for A, 0.8 for B), so every second spent conservative is "
        "course not flown; the steering filter of eq 6.1 helps little against that on the "
        "simulator's terrains. The thesis's users covered more with A and B, which it credits "
        "to smoother tracking of the coastline (§6.2.4)."),
    "intervention_frequency": (
        "Workload: the simulated person takes over when the vehicle is far from the boundary "
        "(a distance that shrinks as their trust falls); slowing down and smoothing do not "
        "prompt them to step in earlier, which is the mechanism the thesis proposes for fewer "
        "take-overs (§6.2.4)."),
    "rating": (
        "Rating: the simulated person rates an agent's collaborative effort from their mean "
        "trust and the share of time the robot drove itself (hardware.sim.human); they do not "
        "perceive hesitation as a bid for teamwork, which is what the thesis's users credited "
        "A and B with."),
    "feedback": (
        "Trust feedback: the simulated person's trust moves with how far the vehicle is from "
        "the boundary, not with its speed or how predictable it looks, so a conservative agent "
        "earns trust only where slowing keeps it on the boundary."),
}


def _engagement_by_position(logs: TacticLogs) -> dict[str, list[float]]:
    """Mean conservative share of frames per agent in the 1st, 2nd, ... session of a block."""
    ev = logs.sessions[logs.sessions["phase"] == "evaluation"].copy()
    ev["position"] = ev.groupby(["user", "agent"])["session"].rank(method="first") - 1
    g = ev.groupby(["agent", "position"])["conservative_fraction"].mean()
    return {a: [float(v) for v in g.loc[a].to_numpy()] for a in g.index.get_level_values(0)
            .unique()}


def _notes(comps: list[Comparison], facets, table, logs: TacticLogs) -> list[str]:
    notes = []
    bad_metrics = []
    for c in comps:
        if c.agrees is False and c.source.startswith("Figure 6-7"):
            m = next(k for k, v in PANEL.items() if c.source == f"Figure {v}")
            if m not in bad_metrics:
                bad_metrics.append(m)
    for m in bad_metrics:
        notes.append(f"The simulated cohort disagrees with Figure {PANEL[m]} on "
                     f"{LABEL[m]}. {_WHY[m]}")
    for name in ("objective", "subjective"):
        best = _best(facets[name]["nemenyi"])
        if best != {"B"}:
            hyp = 1 if name == "objective" else 2
            notes.append(
                f"Hypothesis {hyp} is not borne out by the simulated cohort: "
                f"{' and '.join(sorted(best))} rank(s) first on the {name} facet "
                f"({_order_text(facets[name]['nemenyi'])}), where "
                f"the thesis ranked B first (Figure 6-8). This follows from the per-metric "
                f"differences above; the simulated people only respond to the distance to the "
                f"boundary and to taking over, not to the behavioural cues TACtiC is for.")
    share = table.groupby("agent")["conservative_fraction"].mean()
    by_pos = _engagement_by_position(logs)
    pos = "; ".join(f"{a}: " + " / ".join(f"{100 * v:.0f}%" for v in by_pos[a])
                    for a in ("A", "B") if a in by_pos)
    start = ("from the uniform prior at the start of its block"
             if logs.protocol.engine_start == "block"
             else "from the belief at the end of the modelling phase")
    notes.append(
        f"TACtiC's conservative state was on for {100 * share.get('A', np.nan):.0f}% (A) and "
        f"{100 * share.get('B', np.nan):.0f}% (B) of the evaluation frames; by session of the "
        f"block, {pos}. Each agent's live engine starts {start} "
        f"(engine_start = {logs.protocol.engine_start!r})."
        + (" Engagement falls over a block: under the thesis's sigma_t = 0.005 per window "
           "OPTIMo's belief narrows as evidence accumulates, and its trust shifts with it."
           if all(len(by_pos.get(a, [])) > 1 and by_pos[a][-1] < by_pos[a][0]
                  for a in ("A", "B")) else ""))
    if logs.protocol.supervisors < 12:
        notes.append(f"Only {logs.protocol.supervisors} simulated people (quick protocol): the "
                     f"tests have little power and the orders can change with the seed.")
    return notes


def _numbers(table, tests, facets, scores, logs, trace) -> dict:
    out: dict = {"per_metric": {}, "facets": {}, "table_6_1": {}, "trace_user": trace}
    for metric in METRICS:
        wide = _wide(table, metric, ("A", "B", "C"))
        fr = tests[metric]
        out["per_metric"][metric] = {
            "mean": {a: float(wide[a].mean()) for a in wide},
            "sd": {a: float(wide[a].std(ddof=1)) if len(wide) > 1 else math.nan
                   for a in wide},
            "friedman": None if fr is None else {"statistic": fr.statistic,
                                                  "pvalue": fr.pvalue, "df": fr.df}}
    for name, f in facets.items():
        fr, nem, ky = f["friedman"], f["nemenyi"], f["kemeny"]
        out["facets"][name] = {
            "metrics": dict(OBJECTIVE if name == "objective" else SUBJECTIVE),
            "mean_ranks": {a: float(v) for a, v in nem.mean_ranks.items()},
            "n_blocks": nem.n_blocks,
            "friedman": None if fr is None else {
                "statistic": fr.statistic, "pvalue": fr.pvalue, "df": fr.df,
                "iman_davenport": fr.iman_davenport, "f_pvalue": fr.f_pvalue},
            "nemenyi": {"cd": nem.cd, "cliques": [list(c) for c in nem.cliques],
                        "pvalue": nem.pvalue.to_dict()},
            "kemeny_young": {"ordering": list(ky.ordering),
                             "orderings": [list(o) for o in ky.orderings], "score": ky.score,
                             "n_optimal": ky.n_optimal},
            "mean_rank_order": list(f["order"])}
    for phase in ("training", "evaluation"):
        sub = scores[scores["phase"] == phase]
        out["table_6_1"][phase] = {k: {"mean": float(sub[k].mean()),
                                       "sd": float(sub[k].std(ddof=1))}
                                   for k in ("rmse_f", "acc_i", "acc_c")}
    out["conservative_fraction"] = {
        a: float(v) for a, v in table.groupby("agent")["conservative_fraction"].mean().items()}
    out["conservative_fraction_by_position"] = _engagement_by_position(logs)
    out["thresholds"] = {"lower_median": float(logs.thresholds["lower"].median()),
                         "upper_median": float(logs.thresholds["upper"].median())}
    return out


def analyse(logs: TacticLogs, out: Path) -> Section:
    """Read the simulated TACtiC study as §6.2.4 reads the real one.

    Parameters
    ----------
    logs : TacticLogs
        From :func:`datasets.studies.tactic_study.run`.
    out : pathlib.Path
        The report's folder; figures go to ``out/figures/``: ``tactic_fig6_6.png`` (one
        person's block with B), ``tactic_fig6_7.png`` (per-metric box plots),
        ``tactic_cd_objective.png`` and ``tactic_cd_subjective.png`` (Figure 6-8).

    Returns
    -------
    Section
        Key ``"tactic"``: tables of the per-metric comparison with Friedman tests, of the
        objective and subjective rankings (mean ranks, Friedman, Nemenyi, Kemeny-Young), Table
        6-1 beside the thesis's and TACtiC's engagement; the four figures; comparisons with
        Figures 6-7 and 6-8 and Table 6-1; ``numbers`` with every statistic.
    """
    if not isinstance(logs, TacticLogs):
        raise ValueError(f"logs must be TacticLogs, got {type(logs).__name__}")
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    table = per_agent_table(logs)
    tests = {m: _friedman_or_none(_wide(table, m, ("A", "B", "C")), better=d)
             for m, d in METRICS.items()}
    facets = {"objective": _facet(table, OBJECTIVE), "subjective": _facet(table, SUBJECTIVE)}
    scores = model_scores(logs)
    trace = trace_user(logs, "B")

    figures = []
    rel = "figures/tactic_fig6_6.png"
    _figure_6_6(logs, trace, out / rel)
    figures.append((f"Figure 6-6 (simulated): person {trace}'s block with the mildly "
                    "conservative agent B -- interventions and critiques, the live trust "
                    "belief, the trust shift against Δt- and Δt+, the conservative state", rel))
    rel = "figures/tactic_fig6_7.png"
    _figure_6_7(table, out / rel)
    figures.append(("Figure 6-7 (simulated cohort): per-person differences of A and B from the "
                    "baseline C on coverage, workload, collaboration rating and trust feedback",
                    rel))
    for name, panel in (("objective", "6-8a"), ("subjective", "6-8b")):
        f = facets[name]
        fr = f["friedman"]
        rel = f"figures/tactic_cd_{name}.png"
        ptxt = "undefined" if fr is None else f"{fr.pvalue:.2g}"
        _cd(f["nemenyi"], out / rel, f"{name.capitalize()}: N = {f['nemenyi'].n_blocks}, "
            f"Friedman p = {ptxt}")
        figures.append((f"Figure {panel} (simulated cohort): critical-difference diagram of the "
                        f"agents' mean {name} ranks", rel))

    comps = _comparisons(table, tests, facets, scores)
    p = logs.protocol
    intro = (f"The TACtiC study of §6.2 re-run on a simulated cohort: {p.supervisors} simulated "
             f"supervisors (archetypes {', '.join(p.archetypes)}, in turn) each flew "
             f"{p.modelling_sessions} modelling sessions with the {p.base_agent} agent, which "
             f"trained their OPTIMo instance and saliency thresholds, then {p.sessions_per_agent}"
             f" session(s) with each of the agents A (Γ = 0.6, τ = 1 s), B (Γ = 0.8, τ = 0.5 s)"
             f" and C (no TACtiC) in counterbalanced order, {p.seconds:g} s per session over "
             f"the {', '.join(p.terrains)} course, rating each agent after its block. Agents "
             f"are compared per metric (Figure 6-7) and ranked on objective (coverage, "
             f"interventions per minute) and subjective (rating, trust feedback) facets with "
             f"Friedman, Nemenyi (alpha = {ALPHA:g}) and Kemeny-Young (Figure 6-8).")
    return Section(
        key="tactic", title="TACtiC user study (§6.2, Figures 6-6 to 6-8, Table 6-1)",
        intro=intro,
        tables=[
            ("Per-metric comparison: mean (s.d.) over people of each agent's block, mean "
             "differences from C, Friedman test per metric (simulated cohort; Figure 6-7)",
             _per_metric_frame(table, tests)),
            ("Aggregate rankings: mean ranks (1 = best), Friedman, Nemenyi and Kemeny-Young "
             "(simulated cohort; Figure 6-8)", _facet_frame(facets)),
            ("Table 6-1: prediction performance of the personalised OPTIMo instances, mean "
             "(s.d.) across people (simulated cohort beside the thesis)",
             _table_6_1_frame(scores)),
            ("TACtiC engagement and saliency thresholds (simulated cohort)",
             _engagement_frame(table, logs)),
        ],
        figures=figures, comparisons=comps,
        numbers=_numbers(table, tests, facets, scores, logs, trace),
        notes=_notes(comps, facets, table, logs))
