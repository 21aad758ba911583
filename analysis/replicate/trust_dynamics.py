"""Study 2 analysed: OPTIMo on the trust dynamics study (thesis §5.3-5.4), beside the thesis.

From the frame logs of :mod:`datasets.studies.trust_dynamics`:

* per person, OPTIMo with the thesis's settings (W = 3 s, B = 300, σ_t = 0.005, σ_f = 0.1)
  trained on the first sessions and tested on the rest (acc_i, acc_c, RMSE_f, ρ;
  :func:`optimo.evaluate`), for every person and for the one shown in Figure 5-4;
* that person's Table 5-1 reading (§5.3.2): trust gained per window while the agent performs
  well (w_tb + w_tp), lost at a first failure (w_tb - w_td) and while it keeps failing (w_tb);
* the sweeps of Figures 5-5 to 5-8 (W, B, σ_t, σ_f around the thesis's values; mean and sd
  over people of RMSE_f, acc_i, acc_c);
* Table 5-2 with every baseline (:func:`analysis.compare_models`).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .report import Comparison, Section

__all__ = ["THESIS", "analyse", "sweep_settings"]

#: The thesis's settings (§5.3.2, §5.4.1).
THESIS_SETTINGS = {"window_s": 3.0, "bins": 300, "sigma_t": 0.005, "sigma_f": 0.1}

#: Published numbers used for comparison: §5.3.2 (one user, test set), Table 5-2.
THESIS = {
    "user": {"rmse_f": 0.09, "acc_i": 0.72, "acc_c": 0.70, "rho": 0.91},
    "table_5_1": {"gain": 0.0064, "first_failure": -0.0118, "failing": -0.0089},
    "table_5_2": {
        "OPTIMo_fine_alone": (0.16, 0.06, 0.3333, 0.88),
        "OPTIMo_coarse_alone": (0.12, 0.05, 0.3333, 0.90),
        "ARMAV_online": (0.32, 0.42, 0.0952, 0.86),
        "ARMAV_perf": (0.27, 0.21, 0.0952, 0.85),
        "ARMAV_aggr": (0.14, None, None, 0.64),
        "DeltaT_online": (0.76, 1.68, 0.0952, 0.92),
        "DeltaT_gt": (0.36, 0.32, 0.1429, 0.93),
        "DeltaT_aggr": (0.19, None, None, 0.73),
        "AUTC": (None, None, 0.3810, 0.90),
    },
}
_SWEEPS = (("window_s", "W (s)", "Figure 5-5"), ("bins", "B", "Figure 5-6"),
           ("sigma_t", "σ_t", "Figure 5-7"), ("sigma_f", "σ_f", "Figure 5-8"))


def sweep_settings(protocol) -> list[dict]:
    """The thesis's settings, then each sweep's values with the others at the thesis's."""
    out = [dict(THESIS_SETTINGS)]
    for name, _, _ in _SWEEPS:
        for v in getattr(protocol, name):
            s = {**THESIS_SETTINGS, name: v}
            if s not in out:
                out.append(s)
    return out


def _evaluate(user, frames: pd.DataFrame, settings: dict, train: int, restarts: int,
              seed: int) -> dict:
    """One person's held-out scores under one setting (and the fitted Θ)."""
    import optimo

    ev = optimo.windows(frames, settings["window_s"])
    ids = ev.session_ids
    train_ev, test_ev = ev.sessions(0, train), ev.sessions(train, len(ids))
    model = optimo.fit(train_ev, restarts=restarts, seed=seed, window_s=settings["window_s"],
                       sigma_t=settings["sigma_t"], sigma_f=settings["sigma_f"],
                       bins=int(settings["bins"]))
    scores = optimo.evaluate(model, train_ev, test_ev).as_dict()
    keep = ("acc_i", "acc_c", "rmse_f", "rho", "rho_pvalue")
    return {"user": user, **settings, **{k: scores.get(k) for k in keep},
            "params": model.params}


def _fig_sweep(table: pd.DataFrame, name: str, label: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    others = {k: v for k, v in THESIS_SETTINGS.items() if k != name}
    sel = table
    for k, v in others.items():
        sel = sel[np.isclose(sel[k].astype(float), v)]
    g = sel.groupby(name)
    fig, axes = plt.subplots(1, 3, figsize=(10, 3))
    for ax, metric in zip(axes, ("rmse_f", "acc_i", "acc_c")):
        m = g[metric].mean()
        s = g[metric].std(ddof=1)
        ax.errorbar(m.index.astype(float), m.values, yerr=s.values, marker="o", capsize=3)
        ax.set_xlabel(label)
        ax.set_title(metric)
        if name in ("window_s", "sigma_t"):
            ax.set_xscale("log")
            ax.minorticks_off()
        ax.set_xticks(m.index.astype(float))
        ax.set_xticklabels([f"{v:g}" for v in m.index.astype(float)])
    fig.suptitle(f"OPTIMo's held-out scores against {label} (simulated cohort; "
                 f"others at the thesis's settings)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _trend(table: pd.DataFrame, name: str, metric: str) -> float | None:
    """Spearman correlation of a sweep's value with the mean metric (None: one value)."""
    from scipy.stats import spearmanr

    others = {k: v for k, v in THESIS_SETTINGS.items() if k != name}
    sel = table
    for k, v in others.items():
        sel = sel[np.isclose(sel[k].astype(float), v)]
    m = pd.to_numeric(sel.groupby(name)[metric].mean(), errors="coerce").dropna()
    if len(m) < 2 or np.ptp(m.values) == 0:       # no trend to speak of
        return None
    return float(spearmanr(m.index.astype(float), m.values)[0])


def analyse(logs, out: Path, jobs: int = 1, scheduler: str | None = None,
            progress: bool = False) -> Section:
    """The study-2 section of the report (module docstring); figures go to ``out/figures``."""
    import optimo
    from datasets.studies.parallel import map_tasks, task_seeds

    from ..compare import compare_models
    from ..plots import plot_beliefs

    p = logs.protocol
    fig_dir = Path(out) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    frames = logs.frames
    users = list(dict.fromkeys(frames["user"]))
    settings = sweep_settings(p)
    seeds = task_seeds(logs.seed, len(users), salt=20)
    tasks = [(u, frames[frames["user"] == u], s, p.train_sessions, p.restarts,
              int(seeds[n].generate_state(1)[0]))
             for n, u in enumerate(users) for s in settings]
    began = time.perf_counter()
    rows = map_tasks(_evaluate, tasks, jobs=jobs, scheduler=scheduler,
                     progress="OPTIMo fits" if progress else None)
    fit_seconds = time.perf_counter() - began
    fits = pd.DataFrame([{k: v for k, v in r.items() if k != "params"} for r in rows])
    params = {(r["user"], tuple(r[k] for k in THESIS_SETTINGS)): r["params"] for r in rows}
    base = fits
    for k, v in THESIS_SETTINGS.items():
        base = base[np.isclose(base[k].astype(float), v)]
    base = base.set_index("user").loc[users]
    summary = base[["rmse_f", "acc_i", "acc_c", "rho"]].apply(pd.to_numeric, errors="coerce")

    # Figure 5-4 and the Table 5-1 reading for one person: the first
    shown = users[0]
    theta = params[(shown, tuple(THESIS_SETTINGS.values()))]
    reading = {"gain": theta.w_tb + theta.w_tp, "first_failure": theta.w_tb - theta.w_td,
               "failing": theta.w_tb}
    model = optimo.OPTIMo(theta, window_s=3.0)
    ev = optimo.windows(frames[frames["user"] == shown], 3.0)
    n_train = len(ev.sessions(0, p.train_sessions))
    train_ev = ev.sessions(0, p.train_sessions)
    smooth = model.smooth(train_ev)
    filt = model.filter(ev.sessions(p.train_sessions, len(ev.session_ids)),
                        prior=model.filter(train_ev).last)
    probs = np.vstack([smooth.probs, filt.probs])
    pred_f = model.predict(ev, "f").mle
    fig_54 = fig_dir / "fig5_4_beliefs.png"
    plot_beliefs(ev, probs, fig_54, split=n_train, predicted_f=pred_f, window_s=3.0,
                 title=f"{shown}: smoothed (training) and filtered (test) trust, W = 3 s "
                       "(simulated supervisor)")

    figures = [(f"Figure 5-4 analogue: person {shown}'s trust beliefs (smoothed over the "
                "training sessions, filtered over the test sessions)",
                f"figures/{fig_54.name}")]
    sweep_rows, comps = [], []
    for name, label, source in _SWEEPS:
        path = fig_dir / f"sweep_{name}.png"
        _fig_sweep(fits, name, label, path)
        figures.append((f"{source} analogue: held-out scores against {label}",
                        f"figures/{path.name}"))
        others = {k: v for k, v in THESIS_SETTINGS.items() if k != name}
        sel = fits
        for k, v in others.items():
            sel = sel[np.isclose(sel[k].astype(float), v)]
        for v, g in sel.groupby(name):
            row = {"sweep": label, "value": float(v)}
            for metric in ("rmse_f", "acc_i", "acc_c"):
                col = pd.to_numeric(g[metric], errors="coerce")
                row[f"{metric} mean"] = float(col.mean())
                row[f"{metric} sd"] = float(col.std(ddof=1))
            sweep_rows.append(row)
    w_trend = _trend(fits, "window_s", "rmse_f")
    st_trend = _trend(fits, "sigma_t", "rmse_f")
    comps += [
        Comparison("RMSE_f falls as W grows (Spearman of W with mean RMSE_f)", w_trend,
                   "negative", "Figure 5-5", None if w_trend is None else w_trend < 0),
        Comparison("RMSE_f rises with σ_t (Spearman of σ_t with mean RMSE_f)", st_trend,
                   "positive", "Figure 5-7", None if st_trend is None else st_trend > 0),
    ]
    for metric, label in (("rmse_f", "RMSE_f"), ("acc_i", "acc_i"), ("acc_c", "acc_c"),
                          ("rho", "ρ")):
        col = summary[metric]
        comps.append(Comparison(f"{label}, held out, mean over people (thesis: one user)",
                                float(col.mean()), THESIS["user"][metric], "§5.3.2"))
    for key, label in (("gain", "trust gain per window, agent performing well"),
                       ("first_failure", "trust change at a first failure"),
                       ("failing", "trust change while the agent keeps failing")):
        same = bool(np.sign(reading[key]) == np.sign(THESIS["table_5_1"][key]))
        comps.append(Comparison(f"{label} (person {shown})", reading[key],
                                THESIS["table_5_1"][key], "§5.3.2 (Table 5-1 reading)", same))

    # Table 5-2
    began = time.perf_counter()
    cmp = compare_models(frames, models=list(p.models), train_sessions=p.train_sessions,
                         jobs=jobs, restarts=p.restarts, seed=logs.seed, progress=progress)
    table_seconds = time.perf_counter() - began
    table = cmp.table()
    t52 = []
    for name in p.models:
        thesis = THESIS["table_5_2"].get(name)
        if name in cmp.not_applicable:
            t52.append({"model": name, "RMSE_f ours": "n/a", "RMSE_f thesis": "—",
                        "% sign. ρ ours": "n/a", "% sign. ρ thesis": "—"})
            continue
        r = table.loc[name]
        t52.append({
            "model": name,
            "RMSE_f ours": _mean_sd(r["rmse_mean"], r["rmse_std"]),
            "RMSE_f thesis": "—" if thesis is None else _mean_sd(thesis[0], thesis[1]),
            "% sign. ρ ours": _pct(r["rho_sig_fraction"]),
            "% sign. ρ thesis": "—" if thesis is None else _pct(thesis[2]),
            "avg sign. ρ ours": _num(r["rho_sig_mean"]),
            "avg sign. ρ thesis": "—" if thesis is None else _num(thesis[3]),
        })
    best = cmp.best()
    optimo_best = min((n for n in p.models if n.startswith("OPTIMo")
                       and n in table.index and table.loc[n]["rmse_mean"] is not None),
                      key=lambda n: table.loc[n]["rmse_mean"], default=None)
    regression = [n for n in ("ARMAV_online", "DeltaT_online") if n in table.index]
    beats = (optimo_best is not None and regression and all(
        table.loc[optimo_best]["rmse_mean"] < table.loc[n]["rmse_mean"] for n in regression))
    if optimo_best is not None and regression:
        ours = f"{optimo_best} {table.loc[optimo_best]['rmse_mean']:.3f} vs " + ", ".join(
            f"{n} {table.loc[n]['rmse_mean']:.3f}" for n in regression)
        comps.append(Comparison("OPTIMo beats the personalised regressions (ARMAV_online, "
                                "ΔT_online) on RMSE_f", ours,
                                "OPTIMo_coarse 0.12 vs ARMAV_online 0.32, ΔT_online 0.76",
                                "Table 5-2", bool(beats)))
    ranking = cmp.ranking()
    numbers = {
        "per_person": base.reset_index().to_dict("records"),
        "summary": {m: {"mean": float(summary[m].mean()), "sd": float(summary[m].std(ddof=1))}
                    for m in summary.columns},
        "table_5_1": {"person": shown, **reading},
        "sweeps": sweep_rows,
        "table_5_2": cmp.to_json(),
        "best_model": best,
        "seconds": {"fits": fit_seconds, "table_5_2": table_seconds,
                    "per_model": dict(cmp.seconds)},
    }
    notes = [f"{len(users)} simulated supervisors x {p.sessions} sessions of {p.seconds:g} s "
             f"(courses {', '.join(p.courses)}), agent {p.agent}; trained on sessions "
             f"1-{p.train_sessions}, tested on the rest.",
             "Table 5-2's point forecasts are the predictive means (analysis.baselines."
             "optimo_models); the thesis scored the most probable value."]
    if ranking is not None:
        fr, ne = ranking
        notes.append(f"Friedman over people on RMSE_f: p = {fr.pvalue:.3g}; Nemenyi CD "
                     f"{ne.cd:.2f}; best mean rank {pd.Series(dict(fr.mean_ranks)).idxmin()}.")
    full = type(p).full()
    short = p.seconds < full.seconds or p.supervisors < full.supervisors
    for c in comps:
        if c.agrees is False:
            notes.append(f"Disagrees with the thesis: {c.quantity} ({c.source}). "
                         + _disagreement(c.quantity, short))
    per_person = base.reset_index()[["user", "rmse_f", "acc_i", "acc_c", "rho"]]
    return Section(
        key="trust_dynamics",
        title="Study 2: trust dynamics and OPTIMo (§4.3, §5.3-5.4)",
        intro=("OPTIMo personalised per simulated supervisor on the first sessions and tested "
               "on the rest, its non-personalised settings swept as in Figures 5-5 to 5-8, and "
               "the comparison of Table 5-2 with every baseline."),
        tables=[("Held-out scores per person (thesis settings)", per_person),
                ("Sweeps (Figures 5-5 to 5-8): mean and sd over people", pd.DataFrame(sweep_rows)),
                ("Table 5-2: ours beside the thesis", pd.DataFrame(t52))],
        figures=figures, comparisons=comps, numbers=numbers, notes=notes)


def _mean_sd(m, s) -> str:
    if m is None or (isinstance(m, float) and math.isnan(m)):
        return "(unscaled)"
    return f"{m:.3f}" + ("" if s is None or (isinstance(s, float) and math.isnan(s))
                         else f" ({s:.3f})")


def _pct(v) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.1f}%"


def _num(v) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"


def _disagreement(quantity: str, short: bool) -> str:
    """Why the simulated cohort can disagree with the thesis on ``quantity``."""
    if quantity.startswith("OPTIMo beats"):
        why = ("The simulated supervisors' trust (hardware.sim.human) is a first-order lag of "
               "the tracking quality they see, with forgetting: the form ARMAV fits (trust on "
               "its last value and the current and previous performance), which the people of "
               "§4.3 did not follow.")
    else:
        why = ("The simulated supervisors' trust follows hardware.sim.human's dynamics, not "
               "people's; where the sweep is not monotone (the best value lies inside the range, "
               "table above), a rank correlation over the whole range takes the sign of its "
               "ends.")
    if short:
        why += " The protocol's cohort and sessions are smaller than the thesis's."
    return why
