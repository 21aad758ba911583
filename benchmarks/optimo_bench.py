"""Time OPTIMo's inference and personalisation against references measured in the same run.

Evidence is sampled from the DBN (``datasets.sample_user``, the cohort centre's parameters,
W = 3 s, B = 300 bins). Ratios are reference time over ours (> 1 = faster).

* online update: the median (and 90th percentile) time of ``OnlineEstimator.update`` over the
  windows, next to one step of the dense reference (``optimo.reference.dense_filter`` on the
  window, from the previous belief) and next to a batch ``model.filter`` of one window from
  the previous belief (what each update did before the estimator kept its tables);
* filter + smoother on the first 100 and on all K windows, next to ``optimo.reference``'s
  dense B x B transcription of eqs 5.1-5.7 (timed on ``--dense-steps`` windows; its cost per
  window is constant), for the compiled loops and the numpy path;
* the first call's cost of the compiled loops in a fresh process: with an empty numba cache
  (compiling) and with the cache that run left behind (loading);
* the particle backend on the same evidence (N = 2000, M = 200 smoother paths);
* the likelihood and gradient of 10 parameter vectors on one user's 100 steps: the batched
  engine (``optimo.batched``, all 10 in one pass) against the exact backend one by one;
* the time to personalise one user (five 60 s sessions at W = 3 s, 10 restarts) and its
  training log-likelihood next to that of the true parameters; with ``--users N``, also the
  spread of that time over N users of a sampled cohort;
* pooled fits of many short sequences (the public hybrid data's shape: 100 users x 5 one-window
  trials, the data itself when ``../shared/data/hybrid-trust-vr`` is beside the checkout, else
  sampled) at sigma_t = 0.005 and 0.1 and with both noise scales fitted, next to the cost of one
  evaluation on the banded engine that fitted them before (the whole fit there took 190-700 s);
* a cohort fit of ``--cohort-users`` users x 100 windows on ``--jobs`` processes, next to the
  same users personalised one after another without the cohort.

    python benchmarks/optimo_bench.py [--steps 1000] [--dense-steps 100] [--restarts 10]
                                      [--users 8] [--only online,inference,compile]
                                      [--cpu-time]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import datasets
import optimo
from optimo import compiled, em
from optimo.batched import BatchedLikelihood
from optimo.particle import ParticleBackend
from optimo.reference import dense_filter, dense_smooth

from optimo_particle_bench import best_of  # this folder is on sys.path when run as a script

SECTIONS = ("online", "inference", "compile", "particle", "batched", "fit", "pooled", "cohort")
#: The clock of the online and inference sections (--cpu-time: this process's CPU time, which
#: other processes on a busy machine disturb far less than the wall clock).
clock = time.perf_counter


def _steps(ev: optimo.Evidence):
    return list(zip(ev.p, ev.i, ev.e, ev.c, ev.f))


def online_section(params: optimo.Params, ev: optimo.Evidence) -> None:
    """Median update time of the online estimator against per-window references."""
    rows = []
    for label, path in (("online update (compiled)", True), ("online update (numpy)", False)):
        if path and not compiled.usable():
            continue
        model = optimo.OPTIMo(params, optimo.HistogramBackend(compiled=path), window_s=3.0)
        model.filter(ev[:2])                      # load the compiled loops outside the timing
        est = model.online()
        times = []
        for row in _steps(ev):
            t0 = clock()
            est.update(*row)
            times.append(clock() - t0)
        rows.append((label, np.array(times)))
    for label, backend in (("batch filter of each window", optimo.HistogramBackend()),
                           ("same, widest windows", optimo.HistogramBackend().widest())):
        model = optimo.OPTIMo(params, backend, window_s=3.0)
        last, times = None, []
        for k in range(len(ev)):
            t0 = clock()
            last = model.filter(ev[k:k + 1], prior=last).last
            times.append(clock() - t0)
        rows.append((label, np.array(times)))
        if last is not None and backend.tail > 1e-300:
            per_window = times
    alpha, dense = np.full(300, 1 / 300), []
    for k in range(min(len(ev), 100)):
        d = ev[k:k + 1]
        t0 = clock()
        probs, _, _ = dense_filter(params, d.p, d.i, d.e, d.c, d.f, prior=alpha)
        dense.append(clock() - t0)
        alpha = probs[-1]
    rows.append(("dense step (reference)", np.array(dense)))
    ref_batch, ref_dense = np.median(per_window), np.median(dense)
    print(f"\nonline update, B = 300, {len(ev)} windows (dense step on {len(dense)})")
    print(f"{'':32s}{'median ms':>10s}{'p90 ms':>9s}{'batch/ours':>12s}{'dense/ours':>12s}")
    for label, t in rows:
        med = np.median(t)
        print(f"{label:32s}{med * 1e3:10.3f}{np.percentile(t, 90) * 1e3:9.3f}"
              f"{ref_batch / med:12.1f}{ref_dense / med:12.1f}")


def inference_section(params: optimo.Params, ev: optimo.Evidence, dense_steps: int,
                      repeats: int) -> None:
    """Filter + smoother on 100 and on all windows against the dense reference."""
    d = ev[:dense_steps]
    arrays = (d.p, d.i, d.e, d.c, d.f)
    t_df, (ref, _, _) = best_of(lambda: dense_filter(params, *arrays), repeats, clock)
    t_ds, _ = best_of(lambda: dense_smooth(params, *arrays), repeats, clock)
    dense_f, dense_s = t_df / len(d), t_ds / len(d)
    print(f"\nfilter and filter+smoother, B = 300 (dense reference timed on {len(d)} windows: "
          f"{dense_f * 1e3:.2f} ms per window filtered, {dense_s * 1e3:.2f} filtered and "
          "smoothed)")
    print(f"{'':36s}{'windows':>8s}{'ms':>10s}{'dense/ours':>12s}{'max |diff|':>12s}")
    for path in (True, False):
        if path and not compiled.usable():
            continue
        model = optimo.OPTIMo(params, optimo.HistogramBackend(compiled=path))
        name = "compiled" if path else "numpy"
        err = np.abs(model.filter(d).probs - ref).max()
        for K in sorted({min(100, len(ev)), len(ev)}):
            part = ev[:K]
            t_f, _ = best_of(lambda p=part, m=model: m.filter(p), repeats, clock)
            t_s, _ = best_of(lambda p=part, m=model: m.smooth(p), repeats, clock)
            print(f"{f'histogram filter ({name})':36s}{K:8d}{t_f * 1e3:10.1f}"
                  f"{dense_f * K / t_f:12.1f}{err:12.1e}")
            print(f"{f'histogram filter+smoother ({name})':36s}{K:8d}{t_s * 1e3:10.1f}"
                  f"{dense_s * K / t_s:12.1f}")


_FIRST_CALL = """
import time
t0 = time.perf_counter()
import datasets, optimo
ev = datasets.sample_user(datasets.synthetic.cohort_base(), window_s=3.0, sessions=5,
                          session_s=60.0, seed=0).evidence
model = optimo.OPTIMo(datasets.synthetic.cohort_base())
t1 = time.perf_counter()
model.smooth(ev)
t2 = time.perf_counter()
model.smooth(ev)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def compile_section() -> None:
    """First-call cost of the compiled loops in fresh processes: cold cache, then warm."""
    if not compiled.usable():
        print("\nnumba is not installed: the histogram backend runs its numpy path")
        return
    print("\nfirst filter+smoother (100 windows) in a fresh process, compiled loops")
    print(f"{'':34s}{'import s':>9s}{'first s':>9s}{'second s':>9s}")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("empty numba cache (compiles)", "numba cache on disk (loads)"):
            out = subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, check=True,
                                 capture_output=True, text=True).stdout.split()
            t_import, t_first, t_second = map(float, out)
            print(f"{label:34s}{t_import:9.2f}{t_first:9.2f}{t_second:9.3f}")


def particle_section(params: optimo.Params, ev: optimo.Evidence, dense_steps: int) -> None:
    d = ev[:dense_steps]
    arrays = (d.p, d.i, d.e, d.c, d.f)
    t_df, _ = best_of(lambda: dense_filter(params, *arrays), 1)
    t_ds, _ = best_of(lambda: dense_smooth(params, *arrays), 1)
    part = optimo.OPTIMo(params, ParticleBackend(2000, seed=0, smoother_trajectories=200))
    t_pf, _ = best_of(lambda: part.filter(ev), 1)
    t_ps, _ = best_of(lambda: part.smooth(ev), 1)
    K = len(ev)
    print(f"\nparticle backend on {K} windows")
    print(f"{'':34s}{'ms/step':>10s}{'dense/ours':>12s}")
    for name, t, ref_t in (("particle filter (N=2000)", t_pf, t_df / len(d)),
                           ("particle filter+smoother (M=200)", t_ps, t_ds / len(d))):
        print(f"{name:34s}{t / K * 1e3:10.3f}{ref_t / (t / K):12.1f}")


def batched_section(train: optimo.Evidence, repeats: int) -> None:
    rng = np.random.default_rng(1)
    points = [em.random_params(rng, window_s=3.0) for _ in range(10)]
    print(f"\nlikelihood + gradient of {len(points)} parameter vectors on {len(train)} steps")
    print(f"{'':34s}{'ms/vector':>10s}{'exact/ours':>12s}")
    for bins in (60, 300):
        exact = optimo.HistogramBackend(bins)
        t_ex, ref = best_of(lambda b=exact: [em.loglik_gradient([train], p, b) for p in points],
                            repeats)
        lik = BatchedLikelihood([train], bins)
        t_b, (ll, _, ok) = best_of(lambda f=lik: f(np.stack([p.vector() for p in points])),
                                   repeats)
        err = max(abs(a - r[0]) for a, r in zip(ll, ref))
        print(f"{f'exact backend, B={bins}':34s}{t_ex / len(points) * 1e3:10.2f}{1.0:12.1f}")
        print(f"{f'batched, B={bins} ({ok.sum()} certified)':34s}"
              f"{t_b / len(points) * 1e3:10.2f}{t_ex / t_b:12.1f}   max |loglik diff| {err:.1e}")


def fit_section(params: optimo.Params, user, restarts: int, users: int) -> None:
    train, test = user.evidence.sessions(0, 5), user.evidence.sessions(5, 10)
    t0 = time.perf_counter()
    fitted = optimo.fit(train, restarts=restarts, seed=0, window_s=3.0)
    t_fit = time.perf_counter() - t0
    true_model = optimo.OPTIMo(params)
    truth = true_model.filter(train).loglik
    print(f"\npersonalising one user ({len(train)} steps, {restarts} restarts): "
          f"{t_fit:.1f} s; training loglik {fitted.summary['loglik']:.2f} "
          f"(true parameters {truth:.2f})")
    print("held-out sessions 6-10, predicted from the last training belief (§5.3.1):")
    names = ("acc_i", "acc_c", "rmse_f", "logloss_i", "logloss_c", "crps_f")
    print(f"{'':18s}" + "".join(f"{n:>11s}" for n in names))
    for label, model in (("fitted", fitted), ("true parameters", true_model)):
        scores = optimo.evaluate(model, train, test).as_dict()
        print(f"{label:18s}" + "".join(f"{scores[n]:11.3f}" for n in names))
    if users:
        cohort = datasets.sample_cohort(users, seed=7, window_s=3.0, sessions=10,
                                        session_s=60.0)
        times, below = [], 0
        for u in cohort:
            part = u.evidence.sessions(0, 5)
            t0 = time.perf_counter()
            model = optimo.fit(part, restarts=restarts, seed=0, window_s=3.0)
            times.append(time.perf_counter() - t0)
            below += model.summary["loglik"] < optimo.OPTIMo(u.params).filter(part).loglik
        print(f"\npersonalising {len(cohort)} cohort users ({restarts} restarts each): "
              f"min {min(times):.1f} s, median {np.median(times):.1f} s, max {max(times):.1f} s;"
              f" {below} of {len(cohort)} below the true parameters' training likelihood")


def _short_sequences():
    """100 users x 5 one-window trials: the hybrid data's training trials, or sampled."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "shared" / "data" / "hybrid-trust-vr"
    if path.exists():
        frames = datasets.read_hybrid_trust(path).frames
        users = list(dict.fromkeys(frames["user"]))
        return "hybrid VR data", [optimo.windows(frames, 3.0, user=u).sessions(0, 5)
                                  for u in users]
    users = datasets.sample_cohort(100, seed=3, sessions=5, session_s=3.0)
    return "sampled", [u.evidence for u in users]


def pooled_section(restarts: int) -> None:
    source, seqs = _short_sequences()
    print(f"\npooled fit of {len(seqs)} sequences x {len(seqs[0])} steps ({source}), "
          f"{restarts} restarts, one process")
    print(f"{'':40s}{'fit s':>8s}{'ms/eval':>10s}{'banded ms/eval':>16s}{'ratio':>8s}")
    rng = np.random.default_rng(0)
    for label, kw in (("sigma_t = 0.005", {"sigma_t": 0.005}), ("sigma_t = 0.1",
                                                                {"sigma_t": 0.1}),
                      ("sigma_t, sigma_f fitted", {"sigma_t": "fit", "sigma_f": "fit"})):
        t0 = time.perf_counter()
        model = optimo.fit(seqs, restarts=restarts, seed=0, **kw)
        t_fit = time.perf_counter() - t0
        sigma_t = model.params.sigma_t
        points = np.stack([em.random_params(rng, sigma_t=sigma_t).vector() for _ in range(10)])
        from optimo.dense import DenseLikelihood

        dense = DenseLikelihood(seqs, 60)
        rows = np.hstack([points, np.tile([sigma_t, model.params.sigma_f], (10, 1))])
        t_dense, _ = best_of(lambda f=dense, x=rows: f(x), 2)
        banded = BatchedLikelihood(seqs, 60, sigma_t, model.params.sigma_f)
        t_band, _ = best_of(lambda f=banded, x=points: f(x), 1)
        print(f"{label:40s}{t_fit:8.1f}{t_dense * 1e3:10.1f}{t_band * 1e3:16.1f}"
              f"{t_band / t_dense:8.1f}   (10 vectors, 60 bins; fitted sigma_t "
              f"{sigma_t:.3g}, sigma_f {model.params.sigma_f:.3g})")


def cohort_section(users: int, jobs: int, restarts: int) -> None:
    cohort = datasets.sample_cohort(users, seed=7, window_s=3.0)
    train = {u.user: u.evidence.sessions(0, 5) for u in cohort}
    t0 = time.perf_counter()
    fitted = optimo.fit_cohort(train, restarts=restarts, jobs=jobs)
    t_cohort = time.perf_counter() - t0
    t0 = time.perf_counter()
    for ev in train.values():
        optimo.fit(ev, restarts=restarts)
    t_alone = time.perf_counter() - t0
    rounds = ", ".join(f"{h['seconds']:.1f}" for h in fitted.summary["history"])
    print(f"\ncohort fit, {users} users x {len(next(iter(train.values())))} windows, "
          f"{restarts} restarts, {jobs} processes: {t_cohort:.1f} s (rounds {rounds} s; pooled "
          f"{fitted.summary['pooled_seconds']:.1f} s); the same users fitted alone one after "
          f"another: {t_alone:.1f} s (ratio {t_alone / t_cohort:.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--dense-steps", type=int, default=100,
                    help="windows given to the dense reference (its cost per window is constant)")
    ap.add_argument("--restarts", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--users", type=int, default=0,
                    help="also personalise this many users of a sampled cohort")
    ap.add_argument("--cohort-users", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2, help="processes of the cohort section")
    ap.add_argument("--cpu-time", action="store_true",
                    help="time the online and inference sections by this process's CPU time")
    ap.add_argument("--only", default=",".join(SECTIONS),
                    help=f"comma-separated sections to run, of {','.join(SECTIONS)}")
    args = ap.parse_args()
    global clock
    if args.cpu_time:
        clock = time.process_time
    only = set(args.only.split(","))
    if only - set(SECTIONS):
        ap.error(f"--only: unknown sections {sorted(only - set(SECTIONS))}")
    print(f"one process, {os.cpu_count()} cores visible; times are best of {args.repeats} "
          f"unless a median is shown, {'CPU' if args.cpu_time else 'wall'} time for the online "
          "and inference sections; load average "
          + " ".join(f"{x:.1f}" for x in os.getloadavg()))

    params = datasets.synthetic.cohort_base()
    sessions = int(np.ceil(args.steps * 3.0 / 60.0))
    user = datasets.sample_user(params, window_s=3.0, sessions=sessions, session_s=60.0, seed=0)
    ev = user.evidence[: args.steps]
    if "online" in only:
        online_section(params, ev)
    if "inference" in only:
        inference_section(params, ev, args.dense_steps, args.repeats)
    if "compile" in only:
        compile_section()
    if "particle" in only:
        particle_section(params, ev, args.dense_steps)
    if "batched" in only:
        batched_section(user.evidence.sessions(0, 5), args.repeats)
    if "fit" in only:
        fit_section(params, user, args.restarts, args.users)
    if "pooled" in only:
        pooled_section(args.restarts)
    if "cohort" in only:
        cohort_section(args.cohort_users, args.jobs, args.restarts)


if __name__ == "__main__":
    main()
