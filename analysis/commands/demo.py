"""``trustseek demo``: OPTIMo on a built-in synthetic cohort.

Samples users from the OPTIMo DBN itself (10 sessions of 60 s, W = 3 s), learns a population and
personalises one model per user on the first five sessions (:func:`optimo.fit_cohort`), predicts
the last five from the last training belief, and writes ``metrics.csv`` (held-out scores of every
user's model, the pooled model and the true parameters), ``parameters.csv`` (fitted and true Θ
side by side), ``recovery.png``, ``beliefs_<user>.png``, ``population.json`` and the models as
JSON. It prints where the time went.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from ..cli import command
from .options import integer, number, output_folder
from .output import staged_folder

#: Length of each synthetic session (s) and its frame rate (frames/s), as sampled below.
SESSION_S, FPS = 60.0, 10.0
#: Window lengths the demo accepts (s): a window holds at least 5 frames, and each 60 s
#: session at least 3 windows (15 training windows for 10 parameters).
WINDOW_RANGE = (0.5, 20.0)


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=output_folder, default="out/demo",
                   help="output folder (created if missing)")
    p.add_argument("--users", type=integer(1), default=3, help="synthetic users to sample")
    p.add_argument("--restarts", type=integer(1), default=10,
                   help="random restarts of each user's first fit")
    p.add_argument("--jobs", type=integer(1), default=1,
                   help="processes over which users are spread (same results for any value)")
    p.add_argument("--seed", type=integer(0), default=0,
                   help="seed of the cohort and the restarts")
    lo, hi = WINDOW_RANGE
    p.add_argument("--window", type=number(lo, hi, why=(
        f"a window must hold at least {lo * FPS:g} frames at {FPS:g} frames/s, and each "
        f"{SESSION_S:g} s session at least {SESSION_S / hi:g} windows")), default=3.0,
        help="window length W in seconds")


@command("demo", "fit OPTIMo to a synthetic cohort; write belief plots and metrics")(_args)
def run(args: argparse.Namespace) -> int:
    with staged_folder(args.out) as staging:  # all files or none
        _demo(args, staging)
    print(f"\nwrote metrics.csv, parameters.csv, recovery.png, beliefs_*.png, population.json "
          f"and model_*.json to {args.out}")
    return 0


def _demo(args: argparse.Namespace, out: Path) -> None:
    import time

    from tqdm import tqdm

    import datasets
    import optimo

    from ..plots import plot_beliefs, plot_parameter_recovery

    clock = {"sampling": time.perf_counter()}
    cohort = datasets.sample_cohort(args.users, seed=args.seed, window_s=args.window,
                                    session_s=SESSION_S, fps=FPS)
    split = {u.user: len(u.evidence.session_ids) // 2 for u in cohort}
    train = {u.user: u.evidence.sessions(0, split[u.user]) for u in cohort}
    test = {u.user: u.evidence.sessions(split[u.user]) for u in cohort}
    clock["personalising"] = time.perf_counter()
    fitted = optimo.fit_cohort(train, restarts=args.restarts, seed=args.seed, jobs=args.jobs,
                               window_s=args.window, progress=True)
    clock["evaluating"] = time.perf_counter()
    truth = {u.user: optimo.OPTIMo(u.params, window_s=args.window) for u in cohort}
    scores = optimo.evaluate_cohort({"cohort": fitted.models, "pooled": fitted.pooled,
                                     "true params": truth}, train, test)
    table = scores.to_frame()
    table.insert(2, "train_loglik", [
        (fitted.models[u] if m == "cohort" else fitted.pooled if m == "pooled" else truth[u])
        .filter(train[u]).loglik for m, u in zip(table["model"], table["user"])])
    clock["writing"] = time.perf_counter()
    table.to_csv(out / "metrics.csv", index=False)
    fitted.population.save(out / "population.json")
    theta_true = pd.DataFrame({u.user: u.params.as_dict() for u in cohort}).T[
        list(optimo.PERSONAL)]
    theta_fit = fitted.table()[list(optimo.PERSONAL)]
    side = pd.concat({"true": theta_true.stack(), "fitted": theta_fit.stack()}, axis=1)
    side.index.names = ["user", "parameter"]
    side.to_csv(out / "parameters.csv")
    plot_parameter_recovery(theta_true, theta_fit, out / "recovery.png",
                            title=f"Parameter recovery: {args.users} users, cohort fit")
    for user in tqdm(cohort, desc="plotting", unit="user", leave=False):
        model = fitted.models[user.user]
        model.save(out / f"model_{user.user}.json")
        ev, tr, te = user.evidence, train[user.user], test[user.user]
        smooth = model.smooth(tr)
        filt = model.filter(te, prior=smooth.last)
        pred = scores.results[("cohort", user.user)].pred_f.mle
        plot_beliefs(ev, np.vstack([smooth.probs, filt.probs]), out / f"beliefs_{user.user}.png",
                     split=len(tr), true_trust=user.trust[1:],
                     predicted_f=np.concatenate([np.full(len(tr), np.nan), pred]),
                     title=f"OPTIMo, user {user.user}: smoothed on training sessions, "
                           "filtered on test sessions")
    clock["end"] = time.perf_counter()
    cols = ["user", "model", "train_loglik", "acc_i", "acc_c", "rmse_f", "logloss_i",
            "logloss_c", "crps_f"]
    print(table[cols].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print("\nmean over users:")
    print(scores.mean()[["acc_i", "acc_c", "rmse_f", "crps_f", "logloss_i"]].to_string(
        float_format=lambda v: f"{v:.3f}"))
    stages = list(clock)
    spent = ", ".join(f"{a} {clock[b] - clock[a]:.1f} s" for a, b in zip(stages, stages[1:]))
    rounds = fitted.summary["rounds"]
    print(f"\ntime: {spent} (cohort fit: {rounds} rounds, "
          + ", ".join(f"{h['seconds']:.1f} s" for h in fitted.summary["history"])
          + f"; pooled {fitted.summary['pooled_seconds']:.1f} s)")
