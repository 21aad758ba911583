"""Time the dense many-sequence likelihood (``optimo.dense``) against the engines it can replace.

One evaluation = log-likelihood and gradient of R parameter vectors (default 10). Timed in the
same run, on one core (BLAS is limited to one thread before numpy loads):

* ``DenseLikelihood`` (gradient in Θ, sigma_t and sigma_f; all R rows in one call), with its
  numba loops and, as ``numpy``, on its numpy reference path;
* ``optimo.batched.BatchedLikelihood`` (gradient in Θ only, at fixed noise scales);
* ``optimo.em.loglik_gradient`` on the exact histogram backend, one vector at a time.

With ``--fit``, also (c): a pooled fit of Θ, sigma_t and sigma_f to workload (a) with this
engine alone, as personalisation would run it: 10 random restarts climbing side by side with
L-BFGS-B (``optimo.lockstep``), 60 bins, then the two best again at 300 bins; it prints the
wall time of each stage and the number of evaluations. (The refused rows, none so far, would go
to the exact backend; here they count as -inf.)

Workloads: (a) 100 sequences of 5 steps, the shape of the public hybrid trust data (its first
five trials per participant, read with ``datasets.read_hybrid_trust`` when the file is found,
else sampled in that shape), at sigma_t = 0.005, 0.05 and 0.1; (b) one sequence of 100 three-
second windows sampled from the DBN at sigma_t = 0.005; each at B = 60 and 300 bins. Times are
the best of ``--repeats`` (the exact reference: one pass), and the ratios are reference time
over dense time (> 1: the dense engine is faster). The last columns give the largest
difference of the dense log-likelihoods from the exact ones and how many rows it certified.
The first call of a new process compiles the numba loops, or loads them from numba's disk
cache; both costs are measured in fresh processes at the end.

    python benchmarks/optimo_dense_bench.py [--rows 10] [--repeats 3] [--data PATH] [--quick]
                                            [--fit]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402  (the thread limits must be set before numpy is imported)
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy import optimize  # noqa: E402

import datasets  # noqa: E402
import optimo  # noqa: E402
from optimo import em  # noqa: E402
from optimo.batched import BatchedLikelihood  # noqa: E402
from optimo.dense import DenseLikelihood  # noqa: E402
from optimo.lockstep import lockstep  # noqa: E402

_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "hybrid-trust-vr"


def best_of(func, repeats: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = func()
        best = min(best, time.perf_counter() - t0)
    return best, out


def hybrid_sequences(path: Path, trials: int = 5, seed: int = 0) -> tuple[list, str]:
    """The first ``trials`` trials of every participant: p = the robot's advice was right,
    i = the advice was not adopted, f = the trust reported after the trial."""
    if path.exists():
        table = datasets.read_hybrid_trust(path).trials
        seqs = []
        for _, rows in table.groupby("user", sort=False):
            rows = rows.sort_values("trial").iloc[:trials]
            seqs.append(optimo.Evidence.from_arrays(
                rows["robot_correct"].to_numpy(), i=1.0 - rows["advice_adopted"].to_numpy(),
                f=rows["trust_after"].to_numpy()))
        return seqs, f"hybrid trust data ({path})"
    rng = np.random.default_rng(seed)
    seqs = [optimo.Evidence.from_arrays(rng.integers(0, 2, trials).astype(float),
                                        i=rng.integers(0, 2, trials).astype(float),
                                        f=np.round(rng.uniform(size=trials) * 20) / 20)
            for _ in range(100)]
    return seqs, "sampled in the hybrid data's shape (data file not found)"


def rows_at(points: list[optimo.Params], sigma_t: float, sigma_f: float) -> np.ndarray:
    return np.stack([np.concatenate([p.vector(), [sigma_t, sigma_f]]) for p in points])


def compare(label: str, seqs: list, points: list, sigma_t: float, sigma_f: float,
            bins_list, repeats: int) -> None:
    thetas = rows_at(points, sigma_t, sigma_f)
    for bins in bins_list:
        dense = DenseLikelihood(seqs, bins)
        batched = BatchedLikelihood(seqs, bins, sigma_t, sigma_f)
        exact = optimo.HistogramBackend(bins)
        reference = DenseLikelihood(seqs, bins, compiled=False)
        dense(thetas[:1])                          # first call: imports, allocations
        t_dense, (ll, _, ok) = best_of(lambda d=dense: d(thetas), repeats)
        t_numpy, _ = best_of(lambda d=reference: d(thetas), repeats)
        t_batch, _ = best_of(lambda b=batched: b(thetas[:, :10]), repeats)
        t0 = time.perf_counter()
        ref = [em.loglik_gradient(seqs, p.replace(sigma_t=sigma_t, sigma_f=sigma_f), exact)[0]
               for p in points]
        t_exact = time.perf_counter() - t0
        diff = np.max(np.abs(ll[ok] - np.array(ref)[ok])) if ok.any() else np.nan
        print(f"{label:22s}{sigma_t:7.3f}{bins:5d}{t_dense * 1e3:9.1f}{t_numpy * 1e3:9.1f}"
              f"{t_batch * 1e3:9.1f}{t_exact * 1e3:9.0f}{t_numpy / t_dense:8.1f}"
              f"{t_batch / t_dense:8.1f}{t_exact / t_dense:8.1f}{diff:10.1e}"
              f"{int(ok.sum()):4d}/{len(ok)}")


#: Search coordinates of the fit: each weight over a typical scale, k_c and the noise scales
#: on a log scale.
_SCALES = np.array([1e-3, 1e-3, 1e-3, 1.0, 1.0, 10.0, 1.0, 1e-3, 0.0, 1e-3, 0.0, 0.0])
_LOGGED = _SCALES == 0
_LO = np.array([optimo.BOUNDS[n][0] for n in optimo.PERSONAL] + [1e-3, 1e-2])
_HI = np.array([optimo.BOUNDS[n][1] for n in optimo.PERSONAL] + [0.5, 0.5])
_LO[8] = 1e-2                                     # k_c on a log scale


def _to_free(theta):
    scale = np.where(_LOGGED, 1.0, _SCALES)
    return np.where(_LOGGED, np.log(np.maximum(theta, 1e-300)), theta / scale)


def _from_free(z):
    return np.clip(np.where(_LOGGED, np.exp(np.where(_LOGGED, z, 0.0)), z * _SCALES), _LO, _HI)


def climb(seqs, starts: list[np.ndarray], bins: int, max_iter: int) -> tuple[list, int, int]:
    """L-BFGS-B ascents of the pooled log-likelihood from every start, evaluated together."""
    lik = DenseLikelihood(seqs, bins)
    calls = [0, 0]

    def evaluate(live, points):
        ll, grad, ok = lik(np.stack(points))
        calls[0] += 1
        calls[1] += int((~ok).sum())
        return list(zip(ll, grad))

    def search(start):
        def run(request):
            def objective(z):
                theta = _from_free(z)
                ll, g = request(theta)
                if not np.isfinite(ll):
                    return 1e300, np.zeros_like(z)
                return -ll, -g * np.where(_LOGGED, theta, _SCALES)
            z0 = _to_free(start)
            res = optimize.minimize(objective, z0, jac=True, method="L-BFGS-B",
                                    bounds=list(zip(_to_free(_LO), _to_free(_HI))),
                                    options={"maxiter": max_iter, "ftol": 1e-10, "gtol": 1e-5})
            return -res.fun, _from_free(res.x)
        return run

    return lockstep([search(s) for s in starts], evaluate), calls[0], calls[1]


def fit_section(seqs) -> None:
    rng = np.random.default_rng(0)
    starts = [np.concatenate([em.random_params(rng).vector(), [0.05, 0.1]]) for _ in range(10)]
    print("\n(c) pooled fit of the 12 coordinates to (a): 10 restarts at 60 bins, the best 2 "
          "at 300 (one core)")
    t0 = time.perf_counter()
    coarse, n_coarse, refused = climb(seqs, starts, 60, 400)
    t1 = time.perf_counter()
    best = sorted(coarse, key=lambda r: -r[0])[:2]
    fine, n_fine, refused_fine = climb(seqs, [theta for _, theta in best], 300, 400)
    t2 = time.perf_counter()
    top_ll, top = max(fine, key=lambda r: r[0])
    print(f"coarse: {t1 - t0:6.1f} s, {n_coarse} evaluations of up to 10 rows, {refused} "
          f"rows refused; log-likelihoods {sorted(round(float(r[0]), 1) for r in coarse)}")
    print(f"refine: {t2 - t1:6.1f} s, {n_fine} evaluations of up to 2 rows, {refused_fine} "
          f"rows refused; best log-likelihood {top_ll:.2f} at sigma_t = {top[10]:.4f}, "
          f"sigma_f = {top[11]:.4f}")
    print(f"total:  {t2 - t0:6.1f} s")


_FIRST_CALL = """
import time
t0 = time.perf_counter()
import numpy as np, optimo
from optimo.dense import DenseLikelihood
ev = [optimo.Evidence.from_arrays([1.0, 0.0, 1.0], i=[0.0, 1.0, 0.0], f=[0.5, 0.4, 0.6])]
row = np.concatenate([optimo.table_5_1().vector(), [0.05, 0.1]])[None]
lik = DenseLikelihood(ev, 60)
t1 = time.perf_counter()
lik(row)
t2 = time.perf_counter()
lik(row)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def first_call_section() -> None:
    """The first evaluation of a new process, with numba's cache empty and then warm."""
    print("\nfirst call in a new process (s): import, first evaluation, second evaluation")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("empty numba cache", "warm numba cache"):
            out = subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, check=True,
                                 capture_output=True, text=True).stdout.split()
            print(f"  {label:20s}" + "".join(f"{float(x):9.2f}" for x in out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=10, help="parameter vectors per evaluation")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--data", type=Path, default=_DATA, help="the hybrid trust data")
    ap.add_argument("--quick", action="store_true", help="60 bins only")
    ap.add_argument("--fit", action="store_true", help="also time a pooled fit (c)")
    args = ap.parse_args()
    bins_list = (60,) if args.quick else (60, 300)
    rng = np.random.default_rng(1)
    points = [em.random_params(rng, window_s=3.0) for _ in range(args.rows)]
    seqs, source = hybrid_sequences(args.data)
    print(f"one core; R = {args.rows} parameter vectors per evaluation; times in ms, "
          f"best of {args.repeats} (exact: one pass)")
    print(f"(a) {len(seqs)} sequences x {len(seqs[0])} steps, {source}")
    print("(b) 1 sequence x 100 windows sampled from datasets.synthetic.cohort_base()\n")
    print(f"{'workload':22s}{'sigma_t':>7s}{'bins':>5s}{'dense':>9s}{'numpy':>9s}"
          f"{'batched':>9s}{'exact':>9s}{'n/dense':>8s}{'b/dense':>8s}{'e/dense':>8s}"
          f"{'max |dll|':>10s}{'ok':>7s}")
    for sigma_t in (0.005, 0.05, 0.1):
        compare("(a) 100 x 5", seqs, points, sigma_t, 0.1, bins_list, args.repeats)
    user = datasets.sample_user(datasets.synthetic.cohort_base(), window_s=3.0, sessions=5,
                                session_s=60.0, seed=0)
    compare("(b) 1 x 100", [user.evidence[:100]], points, 0.005, 0.1, bins_list,
            args.repeats)
    first_call_section()
    if args.fit:
        fit_section(seqs)


if __name__ == "__main__":
    main()
