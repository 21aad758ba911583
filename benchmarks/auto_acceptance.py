"""Does the automatic choice ever lose to persistence? ``OPTIMo_auto`` on every kind of data set
the package can make, against persistence, in the comparison's own protocol and test.

Data sets (every user's sessions 1-5 train, 6-10 test):

* ``sampled:S`` -- ``datasets.sample_cohort(users, seed=S)``: OPTIMo's own model;
* ``reputation:S`` -- ``datasets.sample_reputation_cohort(users, seed=S)``: Beta-reputation
  supervisors whose interventions follow failures (not OPTIMo's model);
* ``humans:S`` -- simulated human supervisors (:mod:`hardware.sim.human`, every archetype)
  supervising the CONST agent over the course (``benchmarks/human_recovery.py``'s logs);
* ``vr`` -- the public hybrid VR data, when it is beside the checkout (``--vr``).

Sessions are ``--session-s`` long (30 s: ten 3-s windows). For each: mean test RMSE_f of the
models, what ``OPTIMo_auto`` chose, and the comparison's own test of auto against persistence
-- the Friedman / Nemenyi ranking of ``analysis.compare_models`` (auto significantly worse when
its mean rank is behind persistence's by more than the critical difference) -- with a one-sided
Wilcoxon signed-rank p of the per-user RMSE_f beside it.

    python benchmarks/auto_acceptance.py [--users 10] [--seeds 3 4] [--session-s 30] [--jobs 2]
        [--sets sampled,reputation,humans] [--vr]

Measured (``--users 8 --seeds 3 4``, 30-s sessions, two cores shared with another job; 33 min):

============  ======  ===========  ==================  =========  ==========================
data          auto    persistence  Wilcoxon p (worse)  rank gap   auto chose
============  ======  ===========  ==================  =========  ==========================
sampled:3     0.141   0.148        0.58                -0.38      adv pooled (best: thesis
                                                                  cohort 0.117)
sampled:4     0.123   0.120        0.68                -0.38      rev cohort (best: thesis
                                                                  cohort 0.106)
reputation:3  0.079   0.147        0.97                -2.88      rev archetypes (best)
reputation:4  0.074   0.127        0.99                -3.25      adv archetypes (best)
humans:3      0.094   0.058        0.055               +2.00      adv pooled (persistence best)
humans:4      0.057   0.057        0.47                +0.19      rev cohort (best: Beta
                                                                  population 0.037)
============  ======  ===========  ==================  =========  ==========================

The Nemenyi critical difference was 2.67 (six models, eight users): auto was never significantly
worse than persistence, but its mean was above persistence's on two of the six (sampled:4,
humans:3). Its inner fold holds two reports per user (16 in all), too few to tell the families
apart: on both sampled cohorts it passed over the thesis family's cohort fit, the best model.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import pandas as pd
from scipy.stats import wilcoxon

import datasets
from analysis import compare_models

sys.path.insert(0, str(Path(__file__).resolve().parent))
VR = Path(__file__).resolve().parents[2] / "shared" / "data" / "hybrid-trust-vr" / \
    "VR_Based_data.json"
MODELS = ["OPTIMo_auto", "OPTIMo_fine_pooled_adv", "OPTIMo_fine_cohort", "persistence",
          "ARMAV_aggr", "Beta_population"]


def humans(users: int, seed: int, session_s: float) -> pd.DataFrame:
    from human_recovery import person_log

    from hardware.sim.human import ARCHETYPES

    kinds = list(ARCHETYPES)
    logs = [person_log(kinds[j % len(kinds)], seed * 100 + j, 10, session_s)[0]
            for j in range(users)]
    return pd.concat(logs, ignore_index=True)


def data_set(name: str, users: int, session_s: float):
    kind, _, seed = name.partition(":")
    if kind == "vr":
        return datasets.read_hybrid_trust(VR)
    seed = int(seed)
    if kind == "sampled":
        cohort = datasets.sample_cohort(users, seed=seed, sessions=10, session_s=session_s)
    elif kind == "reputation":
        cohort = datasets.sample_reputation_cohort(users, seed=seed, sessions=10,
                                                   session_s=session_s)
    elif kind == "humans":
        return humans(users, seed, session_s)
    else:
        raise SystemExit(f"unknown data set {name!r}")
    return pd.concat([u.frames for u in cohort], ignore_index=True)


def verdict(comparison) -> dict:
    scores = comparison.scores
    wide = scores.pivot(index="user", columns="model", values="rmse_f").apply(pd.to_numeric)
    auto, keep = wide["OPTIMo_auto"], wide["persistence"]
    both = auto.notna() & keep.notna()
    diff = (auto - keep)[both]
    p = float(wilcoxon(diff, alternative="greater").pvalue) if (diff != 0).any() else 1.0
    out = {"auto": float(auto[both].mean()), "persistence": float(keep[both].mean()),
           "users": int(both.sum()), "wilcoxon_p_auto_worse": p}
    ranked = comparison.ranking()
    if ranked is not None:
        fr, ne = ranked
        gap = fr.mean_ranks["OPTIMo_auto"] - fr.mean_ranks["persistence"]
        out.update(rank_gap=float(gap), cd=float(ne.cd),
                   significantly_worse=bool(gap > ne.cd))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--users", type=int, default=10)
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 4])
    ap.add_argument("--sets", default="sampled,reputation,humans")
    ap.add_argument("--session-s", type=float, default=30.0)
    ap.add_argument("--vr", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    names = [f"{k}:{s}" for k in args.sets.split(",") if k for s in args.seeds]
    if args.vr:
        names.append("vr")
    rows = []
    for name in names:
        began = time.perf_counter()
        data = data_set(name, args.users, args.session_s)
        comparison = compare_models(data, MODELS, jobs=args.jobs)
        table = comparison.table()
        row = {"data": name, **verdict(comparison),
               "best": table["rmse_mean"].idxmin(),
               "best_rmse": float(table["rmse_mean"].min()),
               "seconds": time.perf_counter() - began}
        row["chose"] = comparison.notes.get("OPTIMo_auto", "")
        rows.append(row)
        print(pd.DataFrame([row]).drop(columns="chose").to_string(
            index=False, float_format=lambda v: f"{v:.4f}"), f"\n  auto {row['chose']}",
            flush=True)
    out = pd.DataFrame(rows)
    print()
    print(out.drop(columns="chose").to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    worse = out[out["auto"] >= out["persistence"]]
    print(f"\nauto below persistence on {len(out) - len(worse)} of {len(out)} data sets; "
          f"significantly worse (Nemenyi) on {int(out.get('significantly_worse', False).sum())}")


if __name__ == "__main__":
    main()
