"""Time OPTIMo's inference and personalisation against the plain dense recursions.

* histogram filter and filter+smoother per step at B = 300 on K = 1000 steps of frame-log
  evidence sampled from the DBN (``datasets.sample_user``), next to ``optimo.reference``'s dense
  B x B transcription of eqs 5.1-5.7 on the same evidence, printed as ratios (> 1 = faster);
* the particle backend on the same evidence (N = 2000, M = 200 smoother paths);
* the likelihood and gradient of 10 parameter vectors on one user's 100 steps: the batched
  engine (``optimo.batched``, all 10 in one pass) against the exact backend one by one;
* the time to personalise one user (five 60 s sessions at W = 3 s, 10 restarts) and its
  training log-likelihood next to that of the true parameters; with ``--users N``, also the
  spread of that time over N users of a sampled cohort.

    python benchmarks/optimo_bench.py [--steps 1000] [--dense-steps 200] [--restarts 10]
                                      [--users 8]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import datasets
import optimo
from optimo import em
from optimo.batched import BatchedLikelihood
from optimo.particle import ParticleBackend
from optimo.reference import dense_filter, dense_smooth

from optimo_particle_bench import best_of  # this folder is on sys.path when run as a script


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--dense-steps", type=int, default=200,
                    help="steps given to the dense reference (its cost per step is constant)")
    ap.add_argument("--restarts", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--users", type=int, default=0,
                    help="also personalise this many users of a sampled cohort")
    args = ap.parse_args()
    print(f"one process, {os.cpu_count()} cores visible; times are best of {args.repeats}")

    params = datasets.synthetic.cohort_base()
    sessions = int(np.ceil(args.steps * 3.0 / 60.0))
    user = datasets.sample_user(params, window_s=3.0, sessions=sessions, session_s=60.0, seed=0)
    ev = user.evidence[: args.steps]
    K = len(ev)
    hist = optimo.OPTIMo(params)
    part = optimo.OPTIMo(params, ParticleBackend(2000, seed=0, smoother_trajectories=200))

    d = ev[: args.dense_steps]
    arrays = (d.p, d.i, d.e, d.c, d.f)
    t_df, (ref, _, _) = best_of(lambda: dense_filter(params, *arrays), 1)
    t_ds, _ = best_of(lambda: dense_smooth(params, *arrays), 1)
    dense_f, dense_s = t_df / len(d), t_ds / len(d)
    err = np.abs(hist.filter(d).probs - ref).max()

    t_hf, _ = best_of(lambda: hist.filter(ev), args.repeats)
    t_hs, _ = best_of(lambda: hist.smooth(ev), args.repeats)
    t_pf, _ = best_of(lambda: part.filter(ev), 1)
    t_ps, _ = best_of(lambda: part.smooth(ev), 1)

    print(f"\nK = {K} steps, B = 300 bins (dense reference on {len(d)} steps; "
          f"max |histogram - dense| = {err:.1e})")
    print(f"{'':34s}{'ms/step':>10s}{'dense/ours':>12s}")
    print(f"{'dense filter':34s}{dense_f * 1e3:10.3f}{1.0:12.1f}")
    print(f"{'dense filter+smoother':34s}{dense_s * 1e3:10.3f}{1.0:12.1f}")
    for name, t, ref_t in (("histogram filter", t_hf, dense_f),
                           ("histogram filter+smoother", t_hs, dense_s),
                           ("particle filter (N=2000)", t_pf, dense_f),
                           ("particle filter+smoother (M=200)", t_ps, dense_s)):
        print(f"{name:34s}{t / K * 1e3:10.3f}{ref_t / (t / K):12.1f}")

    train, test = user.evidence.sessions(0, 5), user.evidence.sessions(5, 10)
    rng = np.random.default_rng(1)
    points = [em.random_params(rng, window_s=3.0) for _ in range(10)]
    print(f"\nlikelihood + gradient of {len(points)} parameter vectors on {len(train)} steps")
    print(f"{'':34s}{'ms/vector':>10s}{'exact/ours':>12s}")
    for bins in (60, 300):
        exact = optimo.HistogramBackend(bins)
        t_ex, ref = best_of(lambda b=exact: [em.loglik_gradient([train], p, b) for p in points],
                            args.repeats)
        lik = BatchedLikelihood([train], bins)
        t_b, (ll, _, ok) = best_of(lambda f=lik: f(np.stack([p.vector() for p in points])),
                                   args.repeats)
        err = max(abs(a - r[0]) for a, r in zip(ll, ref))
        print(f"{f'exact backend, B={bins}':34s}{t_ex / len(points) * 1e3:10.2f}{1.0:12.1f}")
        print(f"{f'batched, B={bins} ({ok.sum()} certified)':34s}"
              f"{t_b / len(points) * 1e3:10.2f}{t_ex / t_b:12.1f}   max |loglik diff| {err:.1e}")
    t0 = time.perf_counter()
    fitted = optimo.fit(train, restarts=args.restarts, seed=0, window_s=3.0)
    t_fit = time.perf_counter() - t0
    true_model = optimo.OPTIMo(params)
    truth = true_model.filter(train).loglik
    print(f"\npersonalising one user ({len(train)} steps, {args.restarts} restarts): "
          f"{t_fit:.1f} s; training loglik {fitted.summary['loglik']:.2f} "
          f"(true parameters {truth:.2f})")
    print("held-out sessions 6-10, predicted from the last training belief (§5.3.1):")
    names = ("acc_i", "acc_c", "rmse_f", "logloss_i", "logloss_c", "crps_f")
    print(f"{'':18s}" + "".join(f"{n:>11s}" for n in names))
    for label, model in (("fitted", fitted), ("true parameters", true_model)):
        scores = optimo.evaluate(model, train, test).as_dict()
        print(f"{label:18s}" + "".join(f"{scores[n]:11.3f}" for n in names))
    if args.users:
        cohort = datasets.sample_cohort(args.users, seed=7, window_s=3.0, sessions=10,
                                        session_s=60.0)
        times, below = [], 0
        for u in cohort:
            part = u.evidence.sessions(0, 5)
            t0 = time.perf_counter()
            model = optimo.fit(part, restarts=args.restarts, seed=0, window_s=3.0)
            times.append(time.perf_counter() - t0)
            below += model.summary["loglik"] < optimo.OPTIMo(u.params).filter(part).loglik
        print(f"\npersonalising {len(cohort)} cohort users ({args.restarts} restarts each): "
              f"min {min(times):.1f} s, median {np.median(times):.1f} s, max {max(times):.1f} s;"
              f" {below} of {len(cohort)} below the true parameters' training likelihood")


if __name__ == "__main__":
    main()
