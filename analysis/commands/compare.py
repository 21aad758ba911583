"""``trustseek compare DATA --out DIR``: trust models compared on a study log (Table 5-2).

DATA is a frame-log CSV or the hybrid trust-dynamics JSON (a file or its folder), told apart by
shape (:func:`datasets.read_log`) or named by ``--format``. Every user's first
``--train-sessions`` sessions train the models and the rest are forecast
(:func:`analysis.compare_models`). The folder gets:

==================== =====================================================================
``table.md``         the Table 5-2 summary (avg (std) RMSE_f, % of users with a significant
                     rho at alpha, their average rho, CRPS, log-loss), with the Friedman test
                     and Nemenyi's critical difference of the RMSE ranking
``table.csv``        the same numbers, one row per model
``users.csv``        one row per model and user: every score
``results.json``     all of it (also written to ``--json FILE`` when given)
``cd_rmse.png``      critical-difference diagram of the models' RMSE ranks over users
``predictions.png``  reported trust against the best models' forecasts for a few users
==================== =====================================================================
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..cli import command
from .options import integer, number, output_file, output_folder


def _data_path(text: str) -> Path:
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text!r} does not exist")
    return path


def _model_list(text: str) -> list[str]:
    from ..compare import model_names

    names = [n.strip() for n in text.split(",") if n.strip()]
    known = model_names()
    unknown = [n for n in names if n not in known]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown model(s) {unknown or [text]}; choose from {', '.join(known)}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"a model is named twice in {text!r}")
    return names


class _Models(argparse.Action):
    """``--models a,b c``: names separated by commas, spaces or both."""

    def __call__(self, parser, namespace, values, option_string=None):
        try:
            setattr(namespace, self.dest, _model_list(",".join(values)))
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentError(self, str(exc)) from None


def _args(p: argparse.ArgumentParser) -> None:
    from datasets.formats import FORMATS

    p.add_argument("data", type=_data_path,
                   help="frame-log CSV, or the hybrid trust JSON file or its folder")
    p.add_argument("--out", type=output_folder, required=True, help="output folder")
    p.add_argument("--json", type=output_file, default=None,
                   help="also write the results JSON here")
    from ..compare import DEFAULT_NAMES

    p.add_argument("--models", nargs="+", action=_Models, default=None, metavar="MODEL",
                   help="models, separated by commas or spaces; a wrong name lists them all "
                        "(default: " + ", ".join(DEFAULT_NAMES) + ")")
    p.add_argument("--format", choices=FORMATS, default="auto", help="format of DATA")
    p.add_argument("--train-sessions", type=integer(1), default=5,
                   help="training sessions per user; the rest are forecast")
    p.add_argument("--users", type=integer(1), default=None,
                   help="compare only the first N users of the log (a quick look; default: "
                        "all)")
    p.add_argument("--alpha", type=number(0.0, 1.0, low_open=True), default=0.10,
                   help="significance level of the correlation columns")
    p.add_argument("--restarts", type=integer(1), default=10,
                   help="random restarts of each OPTIMo fit")
    p.add_argument("--seed", type=integer(0), default=0, help="seed of the OPTIMo restarts")
    p.add_argument("--jobs", type=integer(1), default=1,
                   help="processes for OPTIMo's fits and forecasts (same results for any "
                        "value)")


@command("compare", "compare trust models (OPTIMo variants, ARMAV, ΔT, AUTC, persistence, Beta) "
                    "on a study log, as in Table 5-2")(_args)
def run(args: argparse.Namespace) -> int:
    import datasets

    from ..compare import compare_models, write_json
    from .output import staged_file, staged_folder

    began = time.perf_counter()
    data = datasets.read_log(args.data, args.format)
    if args.users is not None:
        data = _first_users(data, args.users)
    comparison = compare_models(data, args.models, args.train_sessions, args.jobs,
                                alpha=float(args.alpha), restarts=args.restarts,
                                seed=args.seed, progress=True)
    with staged_folder(args.out) as out:
        written = _write(comparison, out)
        if args.json is not None:
            with staged_file(args.json) as staged:
                write_json(comparison, staged)
    table = comparison.table()
    print()
    print(comparison.to_markdown())
    print(_ranking_text(comparison))
    if comparison.skipped_users:
        print(f"{len(comparison.skipped_users)} user(s) not scored: "
              + "; ".join(f"{u}: {why}" for u, why in list(comparison.skipped_users.items())[:5]))
    best = comparison.best()
    spent = ", ".join(f"{m} {s:.1f} s" for m, s in comparison.seconds.items())
    print(f"best RMSE_f: {best} ({table.loc[best, 'rmse_mean']:.3f})" if best else "")
    print(f"time: {time.perf_counter() - began:.1f} s ({spent})")
    for name, note in comparison.notes.items():
        print(f"{name} {note}")
    print(f"wrote {', '.join(written[:-1])} and {written[-1]} to {args.out}"
          + (f"; {args.json}" if args.json else ""))
    return 0


def _first_users(data, n: int):
    import pandas as pd

    from datasets.hybrid_vr import HybridTrustData

    frames = data.frames if isinstance(data, HybridTrustData) else data
    keep = list(pd.unique(frames["user"]))[:n]
    rows = frames[frames["user"].isin(keep)]
    if isinstance(data, HybridTrustData):
        return HybridTrustData(frames=rows, initial_trust=data.initial_trust.loc[keep],
                               trials=data.trials[data.trials["user"].isin(keep)],
                               path=data.path)
    return rows


def _ranking_text(comparison) -> str:
    ranked = comparison.ranking()
    if ranked is None:
        return "no ranking (fewer than two models or users with an RMSE_f)"
    fr, ne = ranked
    order = ", ".join(f"{m} {r:.2f}" for m, r in fr.mean_ranks.sort_values().items())
    return (f"Friedman over {ne.n_blocks} users on "
            f"RMSE_f: p = {fr.pvalue:.3g}; Nemenyi CD = {ne.cd:.2f} at alpha = {ne.alpha:g}; "
            f"mean ranks (lower is better): {order}")


def _write(comparison, out: Path) -> list[str]:
    """Write the comparison's files into ``out``; their names, in order."""
    from ..compare import write_json
    from ..plots import plot_forecasts
    from ..stats import cd_diagram

    table = comparison.table()
    (out / "table.md").write_text(comparison.to_markdown() + "\n" + _ranking_text(comparison)
                                  + "\n", encoding="utf-8")
    table.to_csv(out / "table.csv")
    comparison.scores.to_csv(out / "users.csv", index=False)
    write_json(comparison, out / "results.json")
    written = ["table.md", "table.csv", "users.csv", "results.json"]
    ranked = comparison.ranking()
    if ranked is not None:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        fig = cd_diagram(ranked[1], out / "cd_rmse.png",
                         title="RMSE_f ranks over users (Nemenyi, alpha = 0.05)")
        plt.close(fig)
        written.append("cd_rmse.png")
    if table["rmse_mean"].notna().any():
        plot_forecasts(comparison, out / "predictions.png")
        written.append("predictions.png")
    return written
