"""Do the simulator's defaults separate good tracker settings from bad ones?

Flies 60 s sessions with the default camera, vehicle and off-course monitor on each terrain and
seed, with three settings: the appearance and boundary types the terrain suits, a wrong
appearance type (``hardware.sim.run.WRONG_APPEARANCE``) and the wrong boundary type, and
prints coverage, mean distance to the ground truth, tracking accuracy, failure ratio and resets
per run, then the range of each metric per setting. This produced the table in the docstring
of :mod:`hardware.sim` (about 10 minutes on one core for six seeds).

Run: ``python benchmarks/sim_defaults.py [--seeds 0 1 2 3 4 5] [--seconds 60]``
"""

from __future__ import annotations

import argparse
import logging

import pandas as pd

import tracker
from hardware.sim import maps, run


def _wrong_boundary(seg: maps.Segment) -> tracker.TrackerParams:
    other = "strip" if seg.boundary_type == "edge" else "edge"
    return tracker.TrackerParams(
        perception=tracker.PerceptionParams(appearance=seg.appearance, boundary=other),
        control=run.default_tracker_params(seg).control)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    logging.getLogger("hardware").setLevel(logging.ERROR)
    rows = []
    for name in maps.TERRAINS:
        for seed in args.seeds:
            m = maps.generate(name, seed=seed, length=1.05 * 5.0 * args.seconds)
            for setting, kw in (("good", {}),
                                ("wrong appearance", {"appearance": run.WRONG_APPEARANCE[name]}),
                                ("wrong boundary", {"tracker_params": _wrong_boundary})):
                mt = run.run_session(m, args.seconds, **kw).metrics
                rows.append({"terrain": name, "seed": seed, "setting": setting,
                             "coverage": mt.coverage, "mean_distance": mt.mean_distance,
                             "tracking_accuracy": mt.tracking_accuracy,
                             "failure_ratio": mt.failure_ratio, "resets": mt.n_resets})
                print(" ".join(f"{v:.3f}" if isinstance(v, float) else str(v)
                               for v in rows[-1].values()), flush=True)
    df = pd.DataFrame(rows)
    cols = ["coverage", "mean_distance", "tracking_accuracy", "failure_ratio", "resets"]
    print("\nrange per setting (min, max):")
    print(df.groupby("setting")[cols].agg(["min", "max"]).round(2).to_string())


if __name__ == "__main__":
    main()
