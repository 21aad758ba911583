"""Time the particle backend against the dense reference recursions on the same evidence.

Per-step wall time of the particle filter and of filter + FFBSi smoother (K steps, N particles,
M backward trajectories) next to ``optimo.reference.dense_filter`` / ``dense_smooth`` at B = 300
bins, printed as ratios (> 1 means the particle backend is faster). The histogram backend is
timed too, for context. Evidence is sampled from the DBN with moderate parameters (the dense
reference is not meant for Table 5-1's extremes).

    python benchmarks/optimo_particle_bench.py [--steps 1000] [--particles 2000] [--paths 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import datasets
import optimo
from optimo.particle import ParticleBackend
from optimo.reference import dense_filter, dense_smooth

PARAMS = optimo.Params(w_tb=-0.004, w_tp=0.01, w_td=0.005, w_ib=3.0, w_it=-6.0, w_id=-60.0,
                       w_ie=1.5, o_c=0.002, k_c=300.0, b_c=0.02)


def sample(params: optimo.Params, steps: int, seed: int) -> optimo.Evidence:
    """The first ``steps`` windows (W = 3 s) of a user sampled from the DBN by
    ``datasets.sample_user`` (critiques every 5-10 s, feedback at session ends)."""
    user = datasets.sample_user(params, window_s=3.0, sessions=int(np.ceil(steps / 20)),
                                session_s=60.0, seed=seed)
    return user.evidence[:steps]


def best_of(func, repeats: int, clock=time.perf_counter) -> tuple[float, object]:
    """The shortest of ``repeats`` timings of ``func()`` by ``clock``, and its last result."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = clock()
        out = func()
        best = min(best, clock() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--paths", type=int, default=200, help="smoother trajectories M")
    ap.add_argument("--bins", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    K, B = args.steps, args.bins
    ev = sample(PARAMS, K, 0)
    arrays = (ev.p, ev.i, ev.e, ev.c, ev.f)

    part = optimo.OPTIMo(PARAMS, backend=ParticleBackend(args.particles, seed=0,
                                                         smoother_trajectories=args.paths))
    hist = optimo.OPTIMo(PARAMS, backend=optimo.HistogramBackend(bins=B))
    hist.filter(ev[:2])        # the first call loads the compiled loops; keep it out of the timing
    t_df, (dense_probs, _, _) = best_of(lambda: dense_filter(PARAMS, *arrays, bins=B), 1)
    t_ds, (dense_s, _) = best_of(lambda: dense_smooth(PARAMS, *arrays, bins=B), 1)
    t_pf, pf = best_of(lambda: part.filter(ev), args.repeats)
    t_ps, ps = best_of(lambda: part.smooth(ev), args.repeats)
    t_hf, _ = best_of(lambda: hist.filter(ev), args.repeats)
    t_hs, _ = best_of(lambda: hist.smooth(ev), args.repeats)

    centres = (np.arange(B) + 0.5) / B
    dense_mean_f = dense_probs @ centres
    dense_mean_s = dense_s[1:] @ centres
    ms = 1e3 / K
    print(f"K = {K} steps, N = {args.particles} particles, M = {args.paths} trajectories, "
          f"dense reference at B = {B}")
    print(f"{'':28s}{'ms/step':>10s}{'dense/ours':>12s}")
    print(f"{'dense filter':28s}{t_df * ms:10.3f}")
    print(f"{'dense filter+smoother':28s}{t_ds * ms:10.3f}")
    print(f"{'particle filter':28s}{t_pf * ms:10.3f}{t_df / t_pf:12.2f}")
    print(f"{'particle filter+smoother':28s}{t_ps * ms:10.3f}{t_ds / t_ps:12.2f}")
    print(f"{'histogram filter':28s}{t_hf * ms:10.3f}{t_df / t_hf:12.2f}")
    print(f"{'histogram filter+smoother':28s}{t_hs * ms:10.3f}{t_ds / t_hs:12.2f}")
    print(f"particle vs dense mean trust: filter max |diff| "
          f"{np.max(np.abs(pf.mean - dense_mean_f)):.4f}, smoother max |diff| "
          f"{np.max(np.abs(ps.mean - dense_mean_s)):.4f} (posterior std median "
          f"{np.median(pf.std):.4f})")


if __name__ == "__main__":
    main()
