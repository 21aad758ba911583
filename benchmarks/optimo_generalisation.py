"""Does personalisation generalise? Held-out scores of OPTIMo fits against the true parameters.

For each cohort (source x seed), every user is trained on sessions 1-5 and predicts sessions 6-10
from the last training belief (§5.3.1). The models compared:

* ``truth`` -- the generating parameters (in-model cohorts only);
* ``ml`` -- plain maximum likelihood (``fit(population=None)``), the previous default;
* ``hard`` -- the thesis's hard EM (``--hard``);
* ``default`` -- ``fit`` under the default population (a user alone);
* ``average`` -- the Laplace model average around ``default`` (``--average``);
* ``cohort`` -- ``fit_cohort``: each user under the population learned from the cohort;
* ``pooled`` -- one Θ for the whole cohort (``CohortFit.pooled``);
* ``persistence`` -- feedback stays at the last training report (rmse_f only).

Sources: ``model`` (``datasets.sample_cohort``, the project's sampler), ``independent`` (the
independently written sampler of tests/optimo/independent_sampler.py), ``reputation``
(``datasets.sample_reputation_cohort``: trust that is not OPTIMo's). ``--recovery N`` also fits
one cohort of N users of the project's sampler and compares the population mean with the
cohort's true parameters, in units of the population mean's standard error.

    python benchmarks/optimo_generalisation.py [--users 6] [--seeds 1 2] [--jobs 2]
        [--sources model,independent,reputation] [--hard] [--average] [--recovery 40]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

import datasets
import optimo
from optimo import population as natural

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "optimo"))
import independent_sampler  # noqa: E402  (a test helper, on purpose independent of optimo.cpds)


def cohort(source: str, n: int, seed: int) -> dict:
    """user -> (train, test, true params or None)."""
    if source == "model":
        users = datasets.sample_cohort(n, seed=seed, window_s=3.0)
        return {u.user: (u.evidence.sessions(0, 5), u.evidence.sessions(5, 10), u.params)
                for u in users}
    if source == "independent":
        users = independent_sampler.sample_cohort(n, seed=seed)
        return {f"i{j:02d}": (ev.sessions(0, 5), ev.sessions(5, 10), params)
                for j, (params, ev, _) in enumerate(users)}
    if source == "reputation":
        users = datasets.sample_reputation_cohort(n, seed=seed, window_s=3.0)
        return {u.user: (u.evidence.sessions(0, 5), u.evidence.sessions(5, 10), None)
                for u in users}
    raise ValueError(f"unknown source {source!r}")


def personal(train, variants: list[str], seed: int) -> dict:
    out = {}
    if "ml" in variants:
        out["ml"] = optimo.fit(train, seed=seed, population=None)
    if "hard" in variants:
        out["hard"] = optimo.fit(train, seed=seed, method="hard", population=None)
    if "default" in variants or "average" in variants:
        out["default"] = optimo.fit(train, seed=seed)
        if "average" in variants:
            out["average"] = optimo.ModelAverage.laplace(out["default"], train)
    return out


def scores(model, train, test) -> dict:
    return optimo.evaluate(model, train, test).as_dict()


def persistence(train, test) -> dict:
    last = train.f[~np.isnan(train.f)][-1]
    f = test.f[~np.isnan(test.f)]
    return {"rmse_f": float(np.sqrt(np.mean((f - last) ** 2)))}


def run_cohort(source, n, seed, variants, jobs) -> pd.DataFrame:
    users = cohort(source, n, seed)
    began = time.perf_counter()
    fits = Parallel(n_jobs=jobs)(delayed(personal)(tr, variants, 0) for tr, _, _ in
                                 users.values()) if variants else [{} for _ in users]
    t_personal = time.perf_counter() - began
    began = time.perf_counter()
    cf = optimo.fit_cohort({u: v[0] for u, v in users.items()}, jobs=jobs)
    t_cohort = time.perf_counter() - began
    rows = []
    for (user, (train, test, truth)), own in zip(users.items(), fits):
        models = dict(own)
        models["cohort"], models["pooled"] = cf.models[user], cf.pooled
        if truth is not None:
            models["truth"] = optimo.OPTIMo(truth)
        for name, model in models.items():
            rows.append({"source": source, "seed": seed, "user": user, "model": name,
                         **scores(model, train, test)})
        rows.append({"source": source, "seed": seed, "user": user, "model": "persistence",
                     **persistence(train, test)})
    print(f"{source} seed {seed}: {n} users, personal fits {t_personal:.0f} s, cohort fit "
          f"{t_cohort:.0f} s ({cf.summary['rounds']} rounds)", flush=True)
    return pd.DataFrame(rows)


def recovery(n: int, seed: int, jobs: int) -> None:
    users = datasets.sample_cohort(n, seed=seed, window_s=3.0)
    began = time.perf_counter()
    cf = optimo.fit_cohort({u.user: u.evidence.sessions(0, 5) for u in users}, jobs=jobs,
                           pooled=False)
    true_u = np.stack([natural.to_natural(u.params.vector()) for u in users])
    pop = cf.population
    se = np.array(pop.summary["mean_se"])
    table = pd.DataFrame({
        "true mean": true_u.mean(axis=0), "true sd": true_u.std(axis=0, ddof=1),
        "estimate": pop.mean[:10], "se": se, "est. sd": pop.sd[:10],
        "(est - true) / se": (pop.mean[:10] - true_u.mean(axis=0)) / se,
    }, index=optimo.PERSONAL)
    print(f"\npopulation recovery, {n} users (seed {seed}), natural scale, "
          f"{time.perf_counter() - began:.0f} s:")
    print(table.to_string(float_format=lambda v: f"{v:9.3f}"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--users", type=int, default=6)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--sources", default="model,independent,reputation")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--personal", default="ml,default",
                    help="the per-user fits to run besides the cohort (comma-separated; '' none)")
    ap.add_argument("--hard", action="store_true")
    ap.add_argument("--average", action="store_true")
    ap.add_argument("--recovery", type=int, default=0)
    ap.add_argument("--csv", help="also write every row to this CSV file")
    args = ap.parse_args()
    variants = [v for v in args.personal.split(",") if v] + (["hard"] if args.hard else []) + (
        ["average"] if args.average else [])
    frames = [run_cohort(src, args.users, seed, variants, args.jobs)
              for src in args.sources.split(",") for seed in args.seeds]
    table = pd.concat(frames, ignore_index=True)
    if args.csv:
        table.to_csv(args.csv, index=False)
    cols = ["acc_i", "acc_c", "rmse_f", "rmse_f_mean", "crps_f", "logloss_i", "impossible"]
    for src, part in table.groupby("source", sort=False):
        print(f"\n{src}: mean over {int((part.model == 'pooled').sum())} users")
        means = part.groupby("model", sort=False)[cols].mean()
        print(means.to_string(float_format=lambda v: f"{v:8.3f}"))
        if "truth" in means.index:
            print("gap to truth (acc_i: truth - model; rmse_f: model - truth):")
            gap = pd.DataFrame({"acc_i": means.loc["truth", "acc_i"] - means["acc_i"],
                                "rmse_f": means["rmse_f"] - means.loc["truth", "rmse_f"]})
            print(gap.drop(index=["truth", "persistence"], errors="ignore")
                  .to_string(float_format=lambda v: f"{v:8.3f}"))
    if args.recovery:
        recovery(args.recovery, 11, args.jobs)


if __name__ == "__main__":
    main()
