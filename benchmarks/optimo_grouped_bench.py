"""The grouped engine against the dense engine on the same rows, in one run: the ratio of times.

Two workloads, each on the public VR data (or a sampled cohort when it is absent), at 60 and 300
bins, for the "adv" family's rows (reversion, the intervention as a cause, both noise scales):

* **per user** -- one row per user, each over that user's own sequence (what fitting many
  users at once asks): :class:`optimo.grouped.GroupedLikelihood` in one call, against one
  :class:`optimo.dense.DenseLikelihood` call per user;
* **pooled** -- ten rows over every user's sequences (a pooled fit's restarts): one call of each.

Both give the same log-likelihoods (printed: the largest difference). ``--threads`` sets the
grouped engine's threads (the dense engine's BLAS runs on one, as the fits run it).

    python benchmarks/optimo_grouped_bench.py [--threads 1] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

import datasets
import optimo
from optimo.dense import DenseLikelihood
from optimo.grouped import GroupedLikelihood

VR = Path(__file__).resolve().parents[2] / "shared" / "data" / "hybrid-trust-vr"
#: The VR data's pooled "adv" fit, rounded: a realistic row.
ROW = np.array([0.11, 0.137, 0.002, 0.04, -7e-5, 7e-5, 1.0, 0.00084, 306.0, 0.0216, 0.0596,
                0.0101, 0.297, -0.126])


def sequences() -> tuple[list, str]:
    if VR.exists():
        data = datasets.read_log(VR)
        frames = data.frames
        users = list(dict.fromkeys(frames["user"]))
        return [optimo.windows(frames[frames["user"] == u], 3.0) for u in users], "VR data"
    users = datasets.sample_cohort(30, seed=0, sessions=5, session_s=30.0)
    return [u.evidence for u in users], "sampled cohort (no VR data beside the checkout)"


def best_of(repeat: int, call) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        began = time.perf_counter()
        out = call()
        times.append(time.perf_counter() - began)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    seqs, source = sequences()
    n = len(seqs)
    print(f"{source}: {n} users, {sum(len(s) for s in seqs)} windows; grouped engine on "
          f"{args.threads} thread(s)")
    print(f"{'workload':10s} {'bins':>5s} {'grouped s':>10s} {'dense s':>9s} {'ratio':>7s} "
          f"{'max |dll|':>10s}")
    with threadpool_limits(limits=1):
        for bins in (60, 300):
            grouped = GroupedLikelihood(seqs, np.arange(n), bins, terms=("trust", "i"),
                                        threads=args.threads)
            rows = np.tile(ROW, (n, 1))
            grouped(rows[:2], [0, 1])                   # compile / load from the disk cache
            tg, (ll_g, _, _) = best_of(args.repeat, lambda g=grouped, r=rows: g(r, np.arange(n)))
            dense = [DenseLikelihood([s], bins, advice=True) for s in seqs]
            td, ll_d = best_of(args.repeat, lambda ds=dense: np.array([d(ROW[None])[0][0]
                                                                  for d in ds]))
            print(f"{'per user':10s} {bins:5d} {tg:10.3f} {td:9.3f} {td / tg:6.1f}x "
                  f"{np.max(np.abs(ll_g - ll_d)):10.1e}")
            pooled = GroupedLikelihood(seqs, np.zeros(n, dtype=int), bins, terms=("trust", "i"),
                                       threads=args.threads)
            ten = np.tile(ROW, (10, 1))
            ten[:, 0] += np.linspace(-0.02, 0.02, 10)
            pooled(ten[:1], [0])
            tg, (ll_g, _, _) = best_of(args.repeat, lambda p=pooled, t=ten: p(t, np.zeros(10, int)))
            whole = DenseLikelihood(seqs, bins, advice=True)
            td, (ll_d, _, _) = best_of(args.repeat, lambda w=whole, t=ten: w(t))
            print(f"{'pooled':10s} {bins:5d} {tg:10.3f} {td:9.3f} {td / tg:6.1f}x "
                  f"{np.max(np.abs(ll_g - ll_d)):10.1e}")


if __name__ == "__main__":
    main()
