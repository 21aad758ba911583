"""Does mean reversion help OPTIMo predict trust? Held-out scores with and without ``w_tr``.

The thesis's transition (eq 5.1) is a random walk with a performance-dependent drift; the
reverting one (``optimo.cpds.RevertingPropagation``, ``optimo.fit(..., w_tr="fit")``) pulls trust
a fraction w_tr of the way back toward a performance-dependent level every window. Both are fitted
by the same machinery and scored on held-out sessions (``optimo.evaluate``: filter the training
sessions, predict the test sessions' feedback from p and i only), against persistence (the last
training report carried forward).

Sections:

* ``--vr`` -- the public hybrid VR data (``datasets.read_hybrid_trust``): 100 users x 10 one-window
  trials, trained on trials 1-5 and tested on 6-10. Pooled fits (one Θ for all users) for
  sigma_t in {0.1, "fit"} x sigma_f in {0.1, "fit"}, each without and with reversion, under the
  default population of 3-s windows (the project's convention for these data) and, with
  ``--trial-window 30``, of windows that long too (the default population scales the drift and
  reversion priors with W: a trial holds far more than 3 s of trust change); per-user fits under
  the default population (``--per-user``); a cohort fit (``--cohort``). Also printed: a pooled
  linear regression of the change in reported trust, rolled forward from the last training report
  (the issue's reference), and what the intervention CPD (eq 5.2) says about advice not adopted.
* ``--synthetic`` -- six users per cohort, ``datasets.sample_cohort(6, seed=s)`` (trust from
  OPTIMo's own model, w_tr = 0) and ``datasets.sample_reputation_cohort(6, seed=s)`` (trust from a
  Beta-reputation process), s in ``--seeds`` (3 4 5): per-user fits under the default population
  with and without reversion, trained on sessions 1-5 and tested on 6-10, with the true
  parameters for the first.

    python benchmarks/optimo_reversion.py --vr [--per-user] [--cohort] [--trial-window 30]
        [--no-pooled] [--synthetic] [--seeds 3 4 5] [--jobs 2] [--restarts 10] [--csv rows.csv]

Measured (10 restarts, 300 bins; mean over users; "vs pers." is rmse_f against persistence):

=============================================  ======  ===========  ======  =====  ==========
VR data, 100 users, trials 1-5 -> 6-10         rmse_f  rmse_f_mean  crps_f  acc_i  vs pers.
=============================================  ======  ===========  ======  =====  ==========
persistence                                    0.0925               0.0805         0
regression of Δf (the issue's, clipped)        0.0650               0.0581         -30 %
pooled, sigma_t 0.1, sigma_f 0.1               0.0818  0.0947       0.0564  0.974  -12 %
  + reversion (w_tr = 0, on its bound)         0.0818  0.0947       0.0564  0.974  -12 %
pooled, sigma_t 0.1, sigma_f fit               0.0867  0.0813       0.0492  0.972  -6 %
  + reversion (w_tr = 0.014)                   0.0830  0.0822       0.0494  0.972  -10 %
pooled, sigma_t fit, sigma_f 0.1               0.0967  0.0819       0.0516  0.972  +5 %
  + reversion (w_tr = 0.037)                   0.0885  0.0811       0.0511  0.972  -4 %
pooled, sigma_t fit, sigma_f fit               0.0875  0.0719       0.0459  0.974  -5 %
  + reversion (w_tr = 0.053)                   0.0749  0.0709       0.0446  0.974  -19 %
same, default population of 30-s windows      0.0916  0.0700       0.0462  0.974  -1 %
  + reversion (w_tr = 0.103)                   0.0758  0.0675       0.0443  0.974  -18 %
per user, default population, noise fitted     0.0937  0.0902       0.0597  0.952  +1 %
  + reversion (median w_tr 0.016)              0.1038  0.1007       0.0709  0.956  +12 %
=============================================  ======  ===========  ======  =====  ==========

Reversion helps the pooled fits wherever sigma_t is fitted, most with both noise scales fitted
(the best OPTIMo on these data: 19 % below persistence), and changes nothing at sigma_t = 0.1,
where the fit puts w_tr on 0. It does not reach the regression (30 %): fitted alone by maximum
likelihood from the pooled optimum, w_tr is 0.10 (rmse_f 0.0756), and the regression without
its advice terms (Δf on 1, ok, f_prev: coefficient -0.14 on f_prev, close to OPTIMo's) scores
0.0757, the same as OPTIMo with reversion. What the regression has and OPTIMo lacks is the
advice in the dynamics: not adopting the advice lowers the next report (-0.10 with f_prev held,
0.0661 with that term alone). Eq 5.2 does capture the link between non-adoption and low trust
(P(i = 1) = 0.999 at trust 0.15, 0.003 at 0.76; smoothed trust 0.16 on trials with i = 1 and
0.74 with i = 0, the reports 0.16 and 0.74), and it keys on the trust before the trial (logit
9.9 - 2.1 t_k - 18.4 t_k-1), but as evidence about trust, not as a cause of its change. Per-user
fits (five reports each) are worse than persistence with or without reversion.

=========================================  ======  ===========  ======  =====  =========  ==========
synthetic, 3 cohorts x 6 users (seeds      rmse_f  rmse_f_mean  crps_f  acc_i  logloss_i  vs pers.
3-5), sessions 1-5 -> 6-10, per-user fits
=========================================  ======  ===========  ======  =====  =========  ==========
OPTIMo's sampler (w_tr = 0): persistence   0.1710               0.1479                    0
  true parameters                          0.0818  0.0800       0.0469  0.904  0.243      -52 %
  default population                       0.1050  0.0917       0.0556  0.864  0.333      -39 %
  + reversion (w_tr 0.000-0.020)           0.1058  0.0993       0.0584  0.858  0.344      -38 %
Beta reputation: persistence               0.1922               0.1589                    0
  default population                       0.1539  0.1457       0.0979  0.729  0.695      -20 %
  + reversion (w_tr 0.011-0.065)           0.1090  0.1088       0.0687  0.733  0.533      -43 %
=========================================  ======  ===========  ======  =====  =========  ==========

On OPTIMo's own data the fitted rates stay near 0 and the scores move little (rmse_f +1 %, CRPS
+5 %; one cohort of three lost, 0.059 -> 0.075, one gained, 0.149 -> 0.135). On the reputation
supervisors, whose trust forgets, reversion takes a third off the error. A reverting fit of one
user's 100 windows takes about 20 s (one exact histogram pass per point) against 2 s.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

import datasets
import optimo

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "hybrid-trust-vr"
SCORES = ["rmse_f", "rmse_f_mean", "crps_f", "acc_i", "logloss_i"]


class Rows(list):
    """Per-user tables, written to ``csv`` (if given) each time one is added, so that a run
    stopped part-way keeps what it measured."""

    def __init__(self, csv: str | None) -> None:
        super().__init__()
        self.csv = csv

    def append(self, table: pd.DataFrame) -> None:
        super().append(table)
        if self.csv:
            pd.concat(self, ignore_index=True).to_csv(self.csv, index=False)


def persistence(train: optimo.Evidence, test: optimo.Evidence) -> dict:
    """The last training report carried forward: its rmse, and its CRPS (a point forecast's
    CRPS is its absolute error)."""
    last = train.f[~np.isnan(train.f)][-1]
    f = test.f[~np.isnan(test.f)]
    err = f - last
    return {"rmse_f": float(np.sqrt(np.mean(err ** 2))), "rmse_f_mean":
            float(np.sqrt(np.mean(err ** 2))), "crps_f": float(np.mean(np.abs(err)))}


def scores(model, train, test) -> dict:
    ev = optimo.evaluate(model, train, test)
    return {n: getattr(ev, n) for n in SCORES}


def summary_row(label: str, table: pd.DataFrame, base: float, params=None) -> dict:
    means = table.reindex(columns=SCORES).apply(pd.to_numeric, errors="coerce").mean()
    row = {"model": label, **means.to_dict(),
           "vs persistence": means["rmse_f"] / base - 1.0}
    if params is not None:
        row.update(w_tr=params.w_tr, sigma_t=params.sigma_t, sigma_f=params.sigma_f)
    return row


def show(rows: list[dict], title: str) -> None:
    table = pd.DataFrame(rows).set_index("model")
    print(f"\n{title}")
    print(table.to_string(float_format=lambda v: f"{v:8.4f}", na_rep="     -"))


# ------------------------------------------------------------------------------------ VR data

def vr_split():
    data = datasets.read_hybrid_trust(DATA)
    users = data.users
    evs = {u: optimo.windows(data.frames, 3.0, user=u) for u in users}
    return data, {u: e.sessions(0, 5) for u, e in evs.items()}, \
        {u: e.sessions(5, 10) for u, e in evs.items()}


def regression_baseline(data, train, test) -> pd.DataFrame:
    """The issue's reference: pooled least squares of the change in reported trust on
    (1, ok, i, ok * i, f_prev) over the training trials (trial 1 from the report before it),
    rolled forward from the last training report over the test trials, clipped to [0, 1]
    (unclipped, as in the issue, its rmse_f is 0.0654 instead of 0.0650)."""
    X, y = [], []
    for u, ev in train.items():
        prev = np.concatenate([[data.initial_trust[u]], ev.f[:-1]])
        for ok, i, f0, f1 in zip(ev.p, ev.i, prev, ev.f):
            X.append([1.0, ok, i, ok * i, f0])
            y.append(f1 - f0)
    coef = np.linalg.lstsq(np.array(X), np.array(y), rcond=None)[0]
    rows = []
    for u, ev in test.items():
        f = train[u].f[-1]
        pred = []
        for ok, i in zip(ev.p, ev.i):
            f = float(np.clip(f + coef @ [1.0, ok, i, ok * i, f], 0.0, 1.0))
            pred.append(f)
        err = np.array(pred) - ev.f
        rows.append({"user": u, "rmse_f": float(np.sqrt(np.mean(err ** 2))),
                     "crps_f": float(np.mean(np.abs(err)))})
    print("\nlinear regression of the change in reported trust (pooled, training trials): "
          + ", ".join(f"{n} {c:+.3f}" for n, c in zip(("1", "ok", "i", "ok*i", "f_prev"), coef)))
    return pd.DataFrame(rows)


def intervention_check(model: optimo.OPTIMo, data, train) -> None:
    """What eq 5.2 makes of advice not adopted (i = 1): the fitted logit, and the smoothed
    trust of the training trials with i = 1 and i = 0 next to the reports there."""
    p = model.params
    rows = []
    for u, ev in train.items():
        sm = model.smooth(ev)
        prev = np.concatenate([[sm.initial.mean], sm.mean[:-1]])
        for k in range(len(ev)):
            rows.append({"i": ev.i[k], "f": ev.f[k], "t": sm.mean[k], "t_prev": prev[k],
                         "f_prev": data.initial_trust[u] if k == 0 else ev.f[k - 1]})
    table = pd.DataFrame(rows).groupby("i").mean()
    print(f"\nintervention CPD of the pooled fit: logit = {p.w_ib:.2f} {p.w_it:+.2f} t_k "
          f"{p.w_id:+.2f} (t_k - t_k-1) = {p.w_ib:.2f} {p.w_it + p.w_id:+.2f} t_k "
          f"{-p.w_id:+.2f} t_k-1; P(i = 1) is one half where "
          f"(w_it + w_id) t_k - w_id t_k-1 = {-p.w_ib:.2f}")
    for t in (0.15, 0.5, 0.76):
        z = p.w_ib + p.w_it * t
        print(f"  P(i = 1 | t_k = t_k-1 = {t:.2f}) = {1 / (1 + np.exp(-z)):.3f}")
    print("  training trials by i (means): reported f, smoothed t, report before, smoothed "
          "t before")
    print(table[["f", "t", "f_prev", "t_prev"]].to_string(float_format=lambda v: f"{v:7.3f}"))


def _vr_user(ev, test, kw, seed):
    model = optimo.fit(ev, seed=seed, **kw)
    return scores(model, ev, test), model.params


def run_vr(args, out: Rows) -> None:
    data, train, test = vr_split()
    users = list(train)
    base = pd.DataFrame([{"user": u, **persistence(train[u], test[u])} for u in users])
    b = float(base["rmse_f"].mean())
    out.append(base.assign(model="persistence"))
    rows = [summary_row("persistence", base, b)]
    reg = regression_baseline(data, train, test)
    out.append(reg.assign(model="regression"))
    rows.append(summary_row("linear regression (issue)", reg, b))
    seqs = [train[u] for u in users]
    best = None
    windows = [3.0] + ([args.trial_window] if args.trial_window else [])
    for window in windows if args.pooled else ():
        for st in (0.1, "fit"):
            for sf in (0.1, "fit"):
                for rev in (None, "fit"):
                    label = (f"pooled W={window:g} sigma_t={st} sigma_f={sf}"
                             + (" +reversion" if rev else ""))
                    began = time.perf_counter()
                    model = optimo.fit(seqs, restarts=args.restarts, seed=0, window_s=window,
                                       sigma_t=st, sigma_f=sf, w_tr=rev)
                    took = time.perf_counter() - began
                    table = pd.DataFrame([{"user": u, **scores(model, train[u], test[u])}
                                          for u in users])
                    out.append(table.assign(model=label))
                    rows.append(summary_row(label, table, b, model.params) | {"s": took})
                    print(f"{label}: rmse_f {table['rmse_f'].mean():.4f} "
                          f"({took:.0f} s, w_tr {model.params.w_tr:.3f})", flush=True)
                    if window == 3.0 and st == "fit" and sf == "fit" and rev:
                        best = model
    show(rows, f"VR data: {len(users)} users, trials 1-5 -> 6-10, mean over users "
               f"(persistence rmse_f {b:.4f}; 30 % below is {0.7 * b:.4f})")
    if best is not None:
        intervention_check(best, data, train)
    if args.per_user or args.cohort:
        rows = [summary_row("persistence", base, b)]
        kw = dict(sigma_t="fit", sigma_f="fit", restarts=args.restarts)
        for rev in ((None, "fit") if args.per_user else ()):
            label = "per user, default population" + (" +reversion" if rev else "")
            began = time.perf_counter()
            res = Parallel(n_jobs=args.jobs)(delayed(_vr_user)(train[u], test[u],
                                                                {**kw, "w_tr": rev}, n)
                                             for n, u in enumerate(users))
            table = pd.DataFrame([{"user": u, **s} for u, (s, _) in zip(users, res)])
            out.append(table.assign(model=label))
            rates = np.array([p.w_tr for _, p in res])
            rows.append(summary_row(label, table, b) | {
                "w_tr": float(np.median(rates)), "s": time.perf_counter() - began})
            print(f"{label}: rmse_f {table['rmse_f'].mean():.4f}", flush=True)
        for rev in ((None, "fit") if args.cohort else ()):
            label = "fit_cohort" + (" +reversion" if rev else "")
            began = time.perf_counter()
            cf = optimo.fit_cohort(train, restarts=args.restarts, jobs=args.jobs,
                                   sigma_t="fit", sigma_f="fit", w_tr=rev)
            took = time.perf_counter() - began
            for name, models in ((label, cf.models), (label + " (pooled)", cf.pooled)):
                table = pd.DataFrame([{"user": u, **scores(
                    models[u] if isinstance(models, dict) else models, train[u], test[u])}
                    for u in users])
                out.append(table.assign(model=name))
                rates = ([m.params.w_tr for m in models.values()]
                         if isinstance(models, dict) else [models.params.w_tr])
                rows.append(summary_row(name, table, b) | {"w_tr": float(np.median(rates)),
                                                          "s": took})
            print(f"{label}: {took:.0f} s, {cf.summary['rounds']} rounds, population w_tr "
                  f"{cf.population.w_tr:.3f}", flush=True)
        show(rows, "VR data, personalised (sigma_t and sigma_f fitted; w_tr: median over "
                   "users)")


# ------------------------------------------------------------------------- synthetic cohorts

def synthetic_users(source: str, seed: int, n: int) -> dict:
    if source == "model":
        users = datasets.sample_cohort(n, seed=seed, window_s=3.0)
        return {u.user: (u.evidence.sessions(0, 5), u.evidence.sessions(5, 10), u.params)
                for u in users}
    users = datasets.sample_reputation_cohort(n, seed=seed, window_s=3.0)
    return {u.user: (u.evidence.sessions(0, 5), u.evidence.sessions(5, 10), None)
            for u in users}


def _synthetic_user(train, test, truth, restarts):
    out, rates = {}, {}
    for label, rev in (("default", None), ("default +reversion", "fit")):
        began = time.perf_counter()
        model = optimo.fit(train, restarts=restarts, seed=0, w_tr=rev)
        out[label] = scores(model, train, test) | {"s": time.perf_counter() - began}
        rates[label] = model.params.w_tr
    if truth is not None:
        out["truth"] = scores(optimo.OPTIMo(truth), train, test)
    out["persistence"] = persistence(train, test)
    return out, rates


def run_synthetic(args, out: Rows) -> None:
    frames = []
    for source in ("model", "reputation"):
        for seed in args.seeds:
            users = synthetic_users(source, seed, args.users)
            began = time.perf_counter()
            res = Parallel(n_jobs=args.jobs)(delayed(_synthetic_user)(tr, te, truth,
                                                                       args.restarts)
                                             for tr, te, truth in users.values())
            print(f"{source} seed {seed}: {len(users)} users in "
                  f"{time.perf_counter() - began:.0f} s; fitted w_tr "
                  + ", ".join(f"{r['default +reversion']:.3f}" for _, r in res), flush=True)
            for user, (out, _) in zip(users, res):
                for model, sc in out.items():
                    frames.append(pd.DataFrame([{"source": source, "seed": seed,
                                                 "user": user, "model": model, **sc}]))
    table = pd.concat(frames, ignore_index=True)
    out.append(table)
    for source in ("model", "reputation"):
        part = table[table["source"] == source]
        base = part[part["model"] == "persistence"]
        b = float(base["rmse_f"].mean())
        rows = []
        for model in ("persistence", "truth", "default", "default +reversion"):
            sel = part[part["model"] == model]
            if len(sel):
                rows.append(summary_row(model, sel, b) | (
                    {"s": float(sel["s"].mean())} if "s" in sel and sel["s"].notna().any()
                    else {}))
        per_seed = part.pivot_table(index="seed", columns="model", values="rmse_f")
        show(rows, f"{source} cohorts, seeds {args.seeds}, {args.users} users each, sessions "
                   f"1-5 -> 6-10, mean over {len(base)} users "
                   f"(s: seconds per fit)")
        print("rmse_f per seed:")
        print(per_seed.to_string(float_format=lambda v: f"{v:8.4f}"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vr", action="store_true")
    ap.add_argument("--no-pooled", dest="pooled", action="store_false",
                    help="skip the VR data's pooled fits")
    ap.add_argument("--per-user", action="store_true")
    ap.add_argument("--cohort", action="store_true")
    ap.add_argument("--trial-window", type=float, default=0.0,
                    help="also fit the VR data under the default population of windows this "
                         "long (seconds); 0: only the 3-s convention")
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    ap.add_argument("--users", type=int, default=6)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--restarts", type=int, default=10)
    ap.add_argument("--csv", help="also write every per-user row to this CSV file")
    args = ap.parse_args()
    if not (args.vr or args.synthetic):
        ap.error("choose --vr and/or --synthetic")
    rows = Rows(args.csv)
    began = time.perf_counter()
    if args.vr:
        if not DATA.exists():
            ap.error(f"the VR data is not at {DATA}")
        run_vr(args, rows)
    if args.synthetic:
        run_synthetic(args, rows)
    print(f"\ntotal {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
