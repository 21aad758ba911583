"""``trustseek demo``: OPTIMo on a built-in synthetic cohort.

Samples users from the OPTIMo DBN itself (10 sessions of 60 s, W = 3 s), personalises one model per
user on the first five sessions, predicts the last five from the last training belief, and writes
``metrics.csv`` (fitted and true parameters side by side), ``beliefs_<user>.png`` and the fitted
models as JSON.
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
    p.add_argument("--restarts", type=integer(1), default=6,
                   help="random restarts per fit")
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
    print(f"\nwrote {args.out / 'metrics.csv'}, beliefs_*.png and model_*.json to {args.out}")
    return 0


def _demo(args: argparse.Namespace, out: Path) -> None:
    from tqdm import tqdm

    import datasets
    import optimo

    from ..plots import plot_beliefs

    cohort = datasets.sample_cohort(args.users, seed=args.seed, window_s=args.window,
                                    session_s=SESSION_S, fps=FPS)
    rows = []
    for n, user in enumerate(tqdm(cohort, desc="personalising", unit="user")):
        ev = user.evidence
        n_sess = len(ev.session_ids)
        train, test = ev.sessions(0, n_sess // 2), ev.sessions(n_sess // 2)
        fitted = optimo.fit(train, restarts=args.restarts, seed=args.seed + n,
                            window_s=args.window)
        fitted.save(out / f"model_{user.user}.json")
        truth = optimo.OPTIMo(user.params, window_s=args.window)
        for label, model in (("fitted", fitted), ("true params", truth)):
            scores = optimo.evaluate(model, train, test)
            rows.append({"user": user.user, "model": label,
                         "train_loglik": model.filter(train).loglik, **scores.as_dict()})
            if model is fitted:
                predicted_f = np.concatenate([np.full(len(train), np.nan), scores.pred_f.mle])
        smooth = fitted.smooth(train)
        filt = fitted.filter(test, prior=smooth.last)
        probs = np.vstack([smooth.probs, filt.probs])
        plot_beliefs(ev, probs, out / f"beliefs_{user.user}.png", split=len(train),
                     true_trust=user.trust[1:], predicted_f=predicted_f,
                     title=f"OPTIMo, user {user.user}: smoothed on training sessions, "
                           "filtered on test sessions")
    table = pd.DataFrame(rows)
    table.to_csv(out / "metrics.csv", index=False)
    cols = ["user", "model", "train_loglik", "acc_i", "acc_c", "rmse_f", "logloss_i",
            "logloss_c", "crps_f"]
    print(table[cols].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
