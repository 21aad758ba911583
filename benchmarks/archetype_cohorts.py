"""Does personalisation pay where users come in kinds? Pooled, cohort and archetype fits on
cohorts sampled from two separated parameter centres, scored on held-out sessions.

Each cohort has ``--per`` users of each of two kinds (tests/optimo/test_archetypes.py's KINDS:
the sampler's centre, and a supervisor who loses trust five times as fast at a failure, gains
it slower, steps in at a higher trust and critiques less readily), each perturbed with spread
0.1, ten 60-s sessions at W = 3 s. Sessions 1-5 train, 6-10 are forecast from the last training
belief (``optimo.evaluate_cohort``); the thesis's family throughout.

    python benchmarks/archetype_cohorts.py [--seeds 11 12 13] [--per 6] [--jobs 2]

Measured (12 users per cohort, default settings; mean test rmse_f over users):

====  ======  ======  ==========  ===  ======
seed  pooled  cohort  archetypes  K    spread
====  ======  ======  ==========  ===  ======
11    0.100   0.099   0.105       1    0.1
12    0.091   0.112   0.117       1    0.1
13    0.115   0.126   0.126       1    0.1
====  ======  ======  ==========  ===  ======

Personalisation did not pay on these cohorts: BIC kept one component, and the cohort fit was
worse than the pooled one on two of three although its inner fold had scored the pooled fit
best (seed 12: 0.111 against 0.114-0.137 for the spreads). With spread 0 (every user the
centre) admitted as the narrowest candidate of the spread rule, the cohort fit equalled the
pooled one on all three; but on the in-model cohorts of tests/optimo/test_generalisation.py it
then lost the personal intervention parameters (acc_i 0.746 against the truth's 0.816), which a
fold scored on reports alone cannot see -- so that rule is not the default.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

import optimo
from datasets.synthetic import sample_params, sample_user

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "optimo"))
from test_archetypes import KINDS  # noqa: E402  (the kinds the tests recover)


def cohort(seed: int, per: int) -> dict:
    users = {}
    seeds = iter(np.random.SeedSequence(seed).spawn(2 * per))
    for name, base in KINDS.items():
        for j in range(per):
            rng = np.random.default_rng(next(seeds))
            user = sample_user(sample_params(rng, base, 0.1), seed=rng, user=f"{name}{j}",
                               sessions=10, session_s=60.0)
            users[user.user] = user.evidence
    return users


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    ap.add_argument("--per", type=int, default=6)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    rows = []
    for seed in args.seeds:
        users = cohort(seed, args.per)
        train = {u: ev.sessions(0, 5) for u, ev in users.items()}
        test = {u: ev.sessions(5, 10) for u, ev in users.items()}
        began = time.perf_counter()
        cf = optimo.fit_cohort(train, jobs=args.jobs, alone=False)
        t_cohort = time.perf_counter() - began
        began = time.perf_counter()
        af = optimo.fit_archetypes(train, jobs=args.jobs, centre=cf.pooled)
        t_arch = time.perf_counter() - began
        table = optimo.evaluate_cohort({"pooled": cf.pooled, "cohort": cf.models,
                                        "archetypes": af.models}, train, test)
        means = table.mean()["rmse_f"]
        row = {"seed": seed, **{m: float(means[m]) for m in ("pooled", "cohort", "archetypes")},
               "k": af.summary["k"], "spread": cf.summary.get("spread"),
               "cohort_s": t_cohort, "archetypes_s": t_arch}
        for m in ("cohort", "archetypes"):
            row[f"{m}_gain"] = 1.0 - row[m] / row["pooled"]
        rows.append(row)
        print(pd.DataFrame([row]).to_string(index=False, float_format=lambda v: f"{v:.3f}"),
              flush=True)
    out = pd.DataFrame(rows)
    print()
    print(out.to_string(index=False, float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
