"""``trustseek compare`` now against the implementation of an earlier commit, on the same data in
one run: wall time of each, their ratio, and every model's mean RMSE_f side by side.

The earlier tree is exported with ``git archive`` into a temporary folder and run from there (its
packages first on ``PYTHONPATH``, so that it imports its own code, not this checkout's); both
runs use the same data, models by default their own defaults, and the same ``--jobs``.

    python benchmarks/compare_bench.py [DATA] [--reference b5b16bd] [--users 100] [--jobs 2]
        [--models ...] [--large 1000]

``--large N`` instead times this checkout alone on N users made by repeating the data's users
(new names, the same trials), with the models given (default: the best OPTIMo of the defaults
and every baseline), and reports the peak memory of the largest process.

Measured (two-core machine, ``--jobs 2``): the VR data's 100 users with each tree's default models,
257.9 s wall and 464 s CPU for b5b16bd against 99.5 s and 163 s at a45dbbb (2.59x wall, 2.84x
CPU); 211.4 s and 378 s against 108.0 s and 174 s at 106b178 (1.96x wall, 2.18x CPU; the
models both trees run scored the same to 0.001 except the thesis family's fine pooled and
coarse cohort, now 0.085 and 0.084 against 0.094 and 0.094); ``--large 1000``: 540 s wall,
797 s CPU, 521 MB in the largest process.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VR = ROOT.parent / "shared" / "data" / "hybrid-trust-vr" / "VR_Based_data.json"
#: The commit before the grouped engine, the batched fits and the automatic choice.
REFERENCE = "b5b16bd"


def run(tree: Path, data: Path, out: Path, users: int | None, jobs: int,
        models: list[str] | None) -> tuple[float, float, dict]:
    """Wall and CPU seconds (of the process tree) of one ``trustseek compare``, and its
    results.json."""
    cmd = [sys.executable, "-c", "import sys; from analysis.cli import main; "
                                 "sys.exit(main(sys.argv[1:]))",
           "compare", str(data), "--out", str(out), "--jobs", str(jobs)]
    if users:
        cmd += ["--users", str(users)]
    if models:
        cmd += ["--models", *models]
    env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    began = time.perf_counter()
    done = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - began
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    if done.returncode != 0:
        raise SystemExit(f"compare failed in {tree}:\n{done.stderr[-2000:]}")
    result = json.loads((out / "results.json").read_text())
    return wall, cpu, result


def export(commit: str, into: Path) -> Path:
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], capture_output=True,
                             check=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into


def repeated(data: Path, n: int, into: Path) -> Path:
    """A hybrid JSON of ``n`` users: the data's users again and again, renamed."""
    people = json.loads(data.read_text())
    out = []
    for j in range(n):
        person = dict(people[j % len(people)])
        person["human_id"] = f"person_{j:04d}"
        out.append(person)
    path = into / f"repeated_{n}.json"
    path.write_text(json.dumps(out))
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="?", type=Path, default=VR)
    ap.add_argument("--reference", default=REFERENCE)
    ap.add_argument("--users", type=int, default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--models", nargs="+", default=None)
    ap.add_argument("--large", type=int, default=0)
    args = ap.parse_args()
    if not args.data.exists():
        raise SystemExit(f"{args.data} does not exist")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.large:
            data = repeated(args.data, args.large, tmp)
            models = args.models or ["OPTIMo_fine_archetypes_adv", "OPTIMo_fine_pooled_adv",
                                     "persistence", "ARMAV_online", "ARMAV_aggr",
                                     "DeltaT_online", "DeltaT_aggr", "AUTC", "Beta_person",
                                     "Beta_population"]
            wall, cpu, result = run(ROOT, data, tmp / "large", None, args.jobs, models)
            peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
            print(f"{args.large} users, {len(models)} models, --jobs {args.jobs}: {wall:.0f} s "
                  f"wall, {cpu:.0f} s CPU, peak memory of a process {peak:.0f} MB")
            for name, m in result["models"].items():
                print(f"  {name:30s} rmse_f {m['rmse_mean']}")
            return
        ref = export(args.reference, tmp / "ref")
        t_ref, c_ref, r_ref = run(ref, args.data, tmp / "old", args.users, args.jobs, args.models)
        t_new, c_new, r_new = run(ROOT, args.data, tmp / "new", args.users, args.jobs, args.models)
    print(f"{args.data.name}, {len(r_new['users'])} users, --jobs {args.jobs}")
    print(f"  reference {args.reference}: {t_ref:6.1f} s wall {c_ref:7.1f} s CPU")
    print(f"  this checkout:     {t_new:6.1f} s wall {c_new:7.1f} s CPU   "
          f"ratio {t_ref / t_new:.2f}x wall, {c_ref / c_new:.2f}x CPU")
    names = list(dict.fromkeys(list(r_ref["models"]) + list(r_new["models"])))
    print(f"  {'model':30s} {'reference':>10s} {'now':>8s}")
    for name in names:
        a = r_ref["models"].get(name, {}).get("rmse_mean")
        b = r_new["models"].get(name, {}).get("rmse_mean")
        fa = "—" if a is None else f"{a:.4f}"
        fb = "—" if b is None else f"{b:.4f}"
        print(f"  {name:30s} {fa:>10s} {fb:>8s}")


if __name__ == "__main__":
    main()
