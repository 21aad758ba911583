"""``trustseek infer MODEL DATA --out DIR``: OPTIMo's trust beliefs for every user of a study log.

MODEL is a model file (``trustseek fit``, :meth:`optimo.OPTIMo.save`), a cohort file (``trustseek
fit --cohort``: each user of the cohort gets their own model, every other user the population's
centre, :meth:`optimo.OPTIMo.from_population`) or a population file (its centre for everyone).
DATA is read as ``trustseek fit`` reads it (a frame-log CSV or the hybrid-trust JSON; see
:mod:`analysis.commands.fit`) and cut into windows of the model's length W (``--window`` to
override). Each user's sessions run as one sequence from a uniform belief, as in the fit.

DIR receives (all of it, or nothing when the command fails):

* ``beliefs.csv``, one row per window of each user: ``user``, ``step`` (0.. per user),
  ``session``, ``start`` (s from the session's first frame), the evidence ``p, i, e, c, f``,
  ``model`` (``own``, ``population`` or ``given``: which model the user got), then
  ``filtered_mean, filtered_sd`` (eq 5.6: from the windows up to this one only, what a robot
  running the model online would have believed; held-out sessions are honest here),
  ``smoothed_mean, smoothed_sd`` (eq 5.7: from all of the user's windows), and the predictions
  of eq 5.8, each made with its own kind of observation removed from every window:
  ``pred_i`` (P(i_k = 1)), ``pred_c_minus, pred_c_zero, pred_c_plus`` (P(c_k = -1, 0, +1)),
  ``pred_f_mean, pred_f_sd, pred_f_mle`` (the predictive distribution of the trust report);
* ``beliefs_<user>.png`` per user (unless ``--no-plots``): the smoothed beliefs over time with
  the reports, critiques, performance and interventions, and the predicted reports
  (:func:`analysis.plots.plot_beliefs`); characters other than letters, digits, ``.``, ``-``
  and ``_`` in a label become ``_``.
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..cli import command
from .fit import FORMATS, HYBRID, find_user, listing, read_data, read_model_file
from .options import input_file, input_path, number, output_folder
from .output import staged_folder

#: Columns of ``beliefs.csv``, in order.
COLUMNS = ("user", "step", "session", "start", "p", "i", "e", "c", "f", "model",
           "filtered_mean", "filtered_sd", "smoothed_mean", "smoothed_sd", "pred_i",
           "pred_c_minus", "pred_c_zero", "pred_c_plus", "pred_f_mean", "pred_f_sd",
           "pred_f_mle")


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", metavar="MODEL.json", type=input_file,
                   help="model file (trustseek fit), cohort file (trustseek fit --cohort) or "
                        "population file")
    p.add_argument("data", metavar="DATA", type=input_path,
                   help="study data: a frame-log CSV, or the hybrid-trust JSON (file or folder)")
    p.epilog = (
        "beliefs.csv has one row per window of each user: user, step, session, start (s), the "
        "evidence p i e c f, model (own: the cohort file's model of the user; population: the "
        "population's centre, for users the cohort file lacks; given: the one model of a model "
        "file), filtered_mean/sd (evidence up to the window), smoothed_mean/sd (all of the "
        "user's evidence), pred_i = P(i = 1), pred_c_minus/zero/plus, pred_f_mean/sd/mle "
        "(each predicted without its own kind of observation). beliefs_<user>.png shows the "
        "smoothed beliefs.")
    p.add_argument("--out", metavar="DIR", type=output_folder, required=True,
                   default=argparse.SUPPRESS,
                   help="output folder for beliefs.csv and beliefs_<user>.png (created if "
                        "missing; files of the same names are replaced)")
    p.add_argument("--user", metavar="U", default=None,
                   help="only this user; None: every user in DATA")
    p.add_argument("--window", metavar="W", type=number(0.0, low_open=True), default=None,
                   help="window length W in seconds; None: the model's (3 if it has none)")
    p.add_argument("--format", choices=FORMATS, default="auto",
                   help="what DATA is; auto: a folder, .json file or JSON text is hybrid-trust, "
                        "anything else a frame log")
    p.add_argument("--no-plots", action="store_true", help="write beliefs.csv only")


def beliefs_table(model, ev) -> tuple[pd.DataFrame, object, object]:
    """The columns of ``beliefs.csv`` but ``user`` and ``model`` for one user's evidence ``ev``,
    and the smoothed and filtered :class:`~optimo.BeliefResult` they come from."""
    filt, smooth = model.filter(ev), model.smooth(ev)
    pred = {t: model.predict(ev, t).to_frame() for t in ("i", "c", "f")}
    table = ev.to_frame()
    table.insert(0, "step", np.arange(len(ev)))
    table["filtered_mean"], table["filtered_sd"] = filt.mean, filt.std
    table["smoothed_mean"], table["smoothed_sd"] = smooth.mean, smooth.std
    table["pred_i"] = pred["i"]["p_intervene"].to_numpy()
    for name in ("minus", "zero", "plus"):
        table[f"pred_c_{name}"] = pred["c"][f"p_{name}"].to_numpy()
    table["pred_f_mean"] = pred["f"]["mean"].to_numpy()
    table["pred_f_sd"] = pred["f"]["std"].to_numpy()
    table["pred_f_mle"] = pred["f"]["mle"].to_numpy()
    return table, smooth, filt


def file_label(user, taken: set) -> str:
    """``user`` as a file-name part (see the module docstring), distinct from those ``taken``."""
    base = re.sub(r"[^A-Za-z0-9._-]", "_", str(user)).lstrip(".") or "user"
    name, n = base, 1
    while name in taken:
        n += 1
        name = f"{base}_{n}"
    taken.add(name)
    return name


@command("infer", "OPTIMo's filtered and smoothed trust beliefs and predictions for every user "
                  "of a study log, from a fitted model or cohort file; write a table and "
                  "plots")(_args)
def run(args: argparse.Namespace) -> int:
    import optimo

    found = read_model_file(args.model)
    data = read_data(args.data, args.format)
    users = [find_user(data, args.user)] if args.user is not None else data.users
    own_window = found.default.window_s
    window = args.window if args.window is not None else own_window or 3.0
    kind = {"model": "a model file", "cohort": f"a cohort file of {len(found.models)} users",
            "population": "a population file"}[found.kind]
    print(f"model: {args.model} ({kind}, W = "
          f"{'unset' if own_window is None else f'{own_window:g} s'})")
    print(f"data: {data.describe()}, {len(users)} user(s) at W = {window:g} s")
    if own_window is not None and not math.isclose(window, own_window, rel_tol=1e-9):
        print(f"  note: the model was fitted to {own_window:g}-s windows; its drift weights "
              f"mean something else at {window:g} s")
    rows, summary = [], []
    with staged_folder(args.out) as staging:  # all files or none
        from tqdm import tqdm

        taken: set = set()
        for user in tqdm(users, desc="inferring", unit="user", leave=False):
            model, which = found.model_for(user)
            ev = optimo.windows(data.frames, window, user=user)
            try:
                table, smooth, filt = beliefs_table(model, ev)
            except optimo.ImpossibleEvidenceError as exc:
                raise ValueError(f"user {user}: {exc}") from None
            table.insert(0, "user", user)
            table.insert(table.columns.get_loc("f") + 1, "model", which)
            rows.append(table)
            summary.append({"user": user, "model": which, "sessions": len(ev.session_ids),
                            "windows": len(ev), "loglik": filt.loglik,
                            "mean_trust": float(np.mean(smooth.mean)),
                            "last_filtered": float(filt.mean[-1])})
            if not args.no_plots:
                _plot(ev, smooth, table["pred_f_mle"].to_numpy(),
                      staging / f"beliefs_{file_label(user, taken)}.png",
                      f"OPTIMo, user {user}: smoothed beliefs ({_WHICH[which]})", window,
                      data.kind == HYBRID)
        table = pd.concat(rows, ignore_index=True)[list(COLUMNS)]
        table.to_csv(staging / "beliefs.csv", index=False)
    print(pd.DataFrame(summary).head(40).to_string(index=False,
                                                   float_format=lambda v: f"{v:.3f}"))
    if len(summary) > 40:
        print(f"  ... and {len(summary) - 40} more users (all of them in beliefs.csv)")
    if found.kind == "cohort":
        fallback = [s["user"] for s in summary if s["model"] == "population"]
        if fallback:
            print(f"note: {len(fallback)} user(s) not in the cohort file got the population's "
                  f"model (OPTIMo.from_population): {listing(fallback)}")
    plots = "" if args.no_plots else f" and {len(users)} plot(s) beliefs_<user>.png"
    print(f"wrote beliefs.csv ({len(table)} windows){plots} to {args.out}")
    return 0


_WHICH = {"own": "the user's own model", "population": "the population's model",
          "given": "the model given"}


def _plot(ev, smooth, predicted_f, path: Path, title: str, window: float, trials: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plots import plot_beliefs

    # one window per trial: drawn one unit wide, so that the time axis counts trials
    fig = plot_beliefs(ev, smooth, None, predicted_f=predicted_f, title=title,
                       window_s=1.0 if trials else window)
    if trials:
        fig.axes[2].set_xlabel("trials")
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
