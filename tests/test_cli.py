"""The trustseek command line: every bad input ends with exit code 2, a message naming what is
wrong, no traceback and no half-written output; the parser's shared behaviour (-v, --version,
defaults in --help)."""

import argparse
import csv
import math
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import datasets
from analysis.cli import build_parser, main

HEAD = ["user", "session", "time", "agent_ok", "intervening", "external", "critique", "feedback"]


def write_log(path, sessions, edits=None):
    """A frame log at 10 frames/s; sessions maps (user, session) to its number of frames and
    edits maps a data row to the fields written differently."""
    lines = [HEAD]
    for (user, session), n in sessions.items():
        for k in range(n):
            lines.append([user, str(session), f"{k / 10:g}", "1", "0", "0",
                          "1" if k % 7 == 3 else "", "0.5" if k == n - 1 else ""])
    for row, fields in (edits or {}).items():
        for column, text in fields.items():
            lines[row + 1][HEAD.index(column)] = text
    with open(path, "w", newline="") as fh:
        csv.writer(fh).writerows(lines)
    return path


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_bad_input(code, err, *words):
    assert code == 2
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)


def leftovers(folder):
    """Staging folders a command left behind."""
    return sorted(p.name for p in folder.glob(".trustseek-partial-*"))


# ---------------------------------------------------------------------------------------------
# the parser


def test_parser_lists_subcommands():
    help_text = build_parser().format_help()
    for name in ("demo", "simulate", "validate"):
        assert name in help_text


def test_verbose_is_accepted_before_and_after_the_subcommand(tmp_path):
    log = str(write_log(tmp_path / "log.csv", {("a", 0): 5}))
    parser = build_parser()
    assert parser.parse_args(["-v", "validate", log]).verbose is True
    assert parser.parse_args(["validate", log, "-v"]).verbose is True
    assert parser.parse_args(["validate", "--verbose", log]).verbose is True
    assert parser.parse_args(["validate", log]).verbose is False


def test_version(capsys):
    code, out, _ = run(["--version"], capsys)
    assert code == 0
    assert out.strip() == f"trustseek {metadata.version('trust-seeking-robots')}"


def _subparsers(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


@pytest.mark.parametrize("name", ["demo", "simulate", "validate"])
def test_every_help_shows_the_defaults(name):
    sub = _subparsers(build_parser())[name]
    text = " ".join(sub.format_help().split())  # argparse wraps lines
    options = [a for a in sub._actions
               if a.option_strings and a.default not in (None, argparse.SUPPRESS)
               and a.help != argparse.SUPPRESS and not isinstance(a, argparse._HelpAction)]
    assert options
    for action in options:
        assert f"(default: {action.default})" in text, action.dest


def test_help_exits_zero(capsys):
    code, out, _ = run(["simulate", "--help"], capsys)
    assert code == 0 and "--seconds" in out and "(default: 60.0)" in out


# ---------------------------------------------------------------------------------------------
# validate


def test_validate_reports_what_a_valid_log_holds(tmp_path, capsys):
    sessions = {("p01", 0): 600, ("p01", 1): 451, ("p02", 0): 95}
    path = write_log(tmp_path / "study.csv", sessions)
    code, out, err = run(["validate", path, "--window", "3"], capsys)
    assert code == 0, err
    assert "a valid frame log" in out
    # the expected counts, worked out from the session lengths alone: frame k at k/10 s, a
    # session of n frames spans (n-1)/10 s and holds floor(span / W) + 1 windows
    rows = {line.split()[0]: line.split() for line in out.splitlines()
            if line.split()[:1] in (["p01"], ["p02"])}
    assert rows["p01"][1:] == ["2", "1051", f"{(599 + 450) / 10:.1f}", str(20 + 16), "0",
                               str(86 + 64), "2"]
    assert rows["p02"][1:] == ["1", "95", "9.4", "4", "0", "14", "1"]
    assert "2 user(s), 3 session(s), 1146 frames" in out and "40 windows at W = 3 s" in out
    assert "164 critiques, 3 trust reports" in out


VR_FILE = Path(__file__).resolve().parents[2] / "shared" / "data" / "hybrid-trust-vr" / \
    "VR_Based_data.json"


def test_validate_reads_the_hybrid_json_as_the_comparison_does(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('[{"bad": 1}]')
    code = main(["validate", str(bad)])
    out = capsys.readouterr().out
    assert code == 2 and "not a valid hybrid trust file" in out and "human_id" in out
    assert "line r + 2" not in out
    if VR_FILE.exists():
        code = main(["validate", str(VR_FILE)])
        out = capsys.readouterr().out
        assert code == 0 and "a valid hybrid trust file" in out and "100 user(s)" in out


def test_validate_counts_windows_at_the_window_given(tmp_path, capsys):
    path = write_log(tmp_path / "study.csv", {("a", 0): 600})
    code, out, _ = run(["validate", path, "--window", "0.5"], capsys)
    assert code == 0 and "120 windows at W = 0.5 s" in out


def test_validate_lists_every_problem(tmp_path, capsys):
    path = write_log(tmp_path / "study.csv", {("p01", 0): 50, ("p01", 1): 50},
                     {7: {"agent_ok": "yes"}, 12: {"feedback": "1.5"}, 50: {"time": "-0.1"},
                      60: {"critique": "2"}, 61: {"critique": "up"}})
    code, out, err = run(["validate", path], capsys)
    assert code == 2 and "Traceback" not in err
    assert "not a valid frame log; 4 problem(s)" in out
    assert "column 'agent_ok' must be numeric; rows [7] hold ['yes']" in out
    assert "column 'critique' must be numeric; rows [61] hold ['up']" in out
    assert "column 'feedback' must be empty (NaN) or in [0, 1]; rows [12] hold [1.5]" in out
    assert "column 'time' must be non-negative seconds; rows [50] hold [-0.1]" in out
    assert "row r is line r + 2 of the file" in out


@pytest.mark.parametrize("text,expected", [
    ("", "not a readable CSV frame log"),
    (",".join(HEAD[:-1]) + "\na,0,0.0,1,0,0,\n", "missing column(s) ['feedback']"),
    (",".join(HEAD) + "\n", "holds a header but no frames"),
])
def test_validate_problems_without_rows_say_nothing_of_lines(tmp_path, capsys, text, expected):
    path = tmp_path / "study.csv"
    path.write_text(text)
    code, out, err = run(["validate", path], capsys)
    assert code == 2 and expected in out and "Traceback" not in err
    assert "row r is" not in out


@pytest.mark.parametrize("make,words", [
    (lambda d: d / "nope.csv", ["argument file", "nope.csv", "does not exist"]),
    (lambda d: d, ["argument file", "is a folder"]),
])
def test_validate_needs_a_file(tmp_path, capsys, make, words):
    code, _, err = run(["validate", make(tmp_path)], capsys)
    assert_bad_input(code, err, *words)


@pytest.mark.parametrize("window", ["0", "-3", "inf", "nan", "three"])
def test_validate_window_must_be_positive(tmp_path, capsys, window):
    path = write_log(tmp_path / "study.csv", {("a", 0): 5})
    code, _, err = run(["validate", path, "--window", window], capsys)
    assert_bad_input(code, err, "argument --window", window)


# ---------------------------------------------------------------------------------------------
# demo


def test_demo_writes_metrics_plots_and_models(tmp_path, capsys):
    import optimo

    out_dir = tmp_path / "demo"
    assert main(["demo", "--out", str(out_dir), "--users", "2", "--restarts", "1"]) == 0
    table = pd.read_csv(out_dir / "metrics.csv")
    assert list(table["model"]) == ["cohort"] * 2 + ["pooled"] * 2 + ["true params"] * 2
    assert {"acc_i", "acc_c", "rmse_f", "logloss_i", "crps_f", "train_loglik"} <= set(table)
    theta = pd.read_csv(out_dir / "parameters.csv")
    assert list(theta.columns) == ["user", "parameter", "true", "fitted"] and len(theta) == 20
    model = optimo.OPTIMo.load(out_dir / "model_u00.json")
    assert model.window_s == 3.0 and model.population.source == "cohort"
    assert theta.loc[theta["parameter"] == "w_tp", "fitted"].iloc[0] == model.params.w_tp
    assert optimo.Population.load(out_dir / "population.json").users == 2
    for name in ("beliefs_u00.png", "beliefs_u01.png", "recovery.png"):
        assert (out_dir / name).stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "cohort" in out and "time: sampling" in out and f"to {out_dir}" in out
    assert leftovers(tmp_path) == [] and leftovers(out_dir) == []


@pytest.mark.parametrize("argv,words", [
    (["--users", "0"], ["argument --users", ">= 1", "0"]),
    (["--restarts", "2.5"], ["argument --restarts", "whole number", "2.5"]),
    (["--seed", "-1"], ["argument --seed", ">= 0", "-1"]),
    (["--window", "1000"], ["argument --window", "<= 20", "60 s session", "1000"]),
    (["--window", "0.2"], ["argument --window", ">= 0.5", "5 frames"]),
])
def test_demo_bad_options_name_the_option(tmp_path, capsys, argv, words):
    out_dir = tmp_path / "demo"
    code, out, err = run(["demo", "--out", out_dir, *argv], capsys)
    assert_bad_input(code, err, *words)
    assert not out_dir.exists() and list(tmp_path.iterdir()) == []


def test_demo_out_an_existing_file(tmp_path, capsys):
    target = tmp_path / "results.csv"
    target.write_text("mine\n")
    code, _, err = run(["demo", "--out", target, "--users", "1", "--restarts", "1"], capsys)
    assert_bad_input(code, err, "argument --out", "results.csv'", "is an existing file; give a")
    assert target.read_text() == "mine\n" and sorted(tmp_path.iterdir()) == [target]


def test_demo_out_below_a_file(tmp_path, capsys):
    (tmp_path / "a").write_text("")
    code, _, err = run(["demo", "--out", tmp_path / "a" / "b"], capsys)
    assert_bad_input(code, err, "argument --out", "is a file, so")


@pytest.mark.parametrize("failure", [ValueError("plot failed"), KeyboardInterrupt()])
def test_demo_that_fails_midway_writes_nothing(tmp_path, capsys, monkeypatch, failure):
    import optimo
    from analysis import plots
    from datasets.synthetic import cohort_base
    from optimo.cohort import CohortFit

    calls, staged = [], []
    out_dir = tmp_path / "demo"
    draw = plots.plot_beliefs

    def quick_cohort(train, **kwargs):     # fast and not fitted: the failure is what is tested
        model = optimo.OPTIMo(cohort_base(), window_s=kwargs["window_s"])
        pop = optimo.default_population()
        return CohortFit(pop, {u: model for u in train}, model,
                         {"rounds": 1, "history": [{"seconds": 0.0}], "pooled_seconds": 0.0})

    def plot_then_fail(*args, **kwargs):   # the first user's files are staged, the second fails
        calls.append(1)
        if len(calls) == 2:
            staged.extend(p.name for p in out_dir.glob(".trustseek-partial-*/*"))
            raise failure
        return draw(*args, **kwargs)

    monkeypatch.setattr(optimo, "fit_cohort", quick_cohort)
    monkeypatch.setattr(plots, "plot_beliefs", plot_then_fail)
    out_dir.mkdir()
    (out_dir / "metrics.csv").write_text("earlier run\n")
    code, _, err = run(["demo", "--out", out_dir, "--users", "2", "--restarts", "1"], capsys)
    assert len(calls) == 2 and "model_u00.json" in staged and "beliefs_u00.png" in staged
    if isinstance(failure, KeyboardInterrupt):
        assert code == 130 and "interrupted" in err
    else:
        assert_bad_input(code, err, "plot failed")
    assert sorted(p.name for p in out_dir.iterdir()) == ["metrics.csv"]
    assert (out_dir / "metrics.csv").read_text() == "earlier run\n"
    assert leftovers(tmp_path) == []


# ---------------------------------------------------------------------------------------------
# simulate


def test_simulate_seconds_beyond_memory_say_how_many_fit(tmp_path, capsys):
    from analysis.commands import simulate

    out_dir = tmp_path / "sim"
    code, _, err = run(["simulate", "--seconds", "1e9", "--out", out_dir], capsys)
    assert_bad_input(code, err, "--seconds 1e+09 needs about", "PiB", "at most")
    most = int(err.split("at most ")[1].split(" s")[0])
    assert not out_dir.exists() and list(tmp_path.iterdir()) == []
    # the limit stated is the largest whole number of seconds that passes the same check
    avail = simulate.available_memory()
    simulate.check_fits(most, "downward", (160, 120), True, avail)
    with pytest.raises(ValueError, match="at most"):
        simulate.check_fits(most + 1, "downward", (160, 120), True, avail)


def test_simulate_memory_check_in_user_terms():
    from analysis.commands import simulate

    gib = 2.0**30
    with pytest.raises(ValueError) as info:
        simulate.check_fits(3600.0, "downward", (160, 120), True, available=1.0 * gib)
    msg = str(info.value)
    assert "--seconds 3600" in msg and "1 GiB is available" in msg
    most = int(msg.split("at most ")[1].split(" s")[0])  # the most whole seconds that fit
    assert simulate.memory_needed(most, "downward", (160, 120)) <= gib
    assert simulate.memory_needed(most + 1, "downward", (160, 120)) > gib
    # the frontal robot is slower, so the same memory holds more seconds of its route
    with pytest.raises(ValueError) as info:
        simulate.check_fits(36000.0, "frontal", (160, 120), True, available=1.0 * gib)
    assert int(str(info.value).split("at most ")[1].split(" s")[0]) > 2 * most
    simulate.check_fits(3600.0, "downward", (160, 120), True, available=None)  # unknown: run
    # a frame that alone does not fit is the resolution's fault, not the duration's
    with pytest.raises(ValueError, match=r"--resolution 4096x4096 needs about 9.38 GiB"):
        simulate.check_fits(1.0, "downward", (4096, 4096), True, available=1.0 * gib)


@pytest.mark.parametrize("name,seed", [("coastline", 0), ("coastline", 3), ("course", 1)])
def test_memory_estimate_bounds_what_map_generation_takes(name, seed):
    """The estimate's map term against the peak that tracemalloc sees while generating the
    route flown in 60 s (numpy reports its buffers to tracemalloc)."""
    import tracemalloc

    from analysis.commands import simulate
    from hardware.sim import maps

    seconds = 60.0
    speed, _ = simulate._vehicle("downward")
    tracemalloc.start()
    try:
        maps.generate(name, seed=seed, length=1.05 * speed * seconds)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    estimate = simulate._map_bytes(seconds, "downward")
    assert 0.4 * estimate < peak < estimate


@pytest.mark.parametrize("argv,words", [
    (["--seconds", "inf"], ["argument --seconds", "finite", "'inf'"]),
    (["--seconds", "0"], ["argument --seconds", "> 0"]),
    (["--seconds", "nan"], ["argument --seconds", "'nan'"]),
    (["--seed", "-1"], ["argument --seed", ">= 0", "-1"]),
    (["--resolution", "160x"], ["argument --resolution", "WxH"]),
    (["--resolution", "8x6"], ["argument --resolution", "at least 8 pixels", "'8x6'"]),
    (["--resolution", "100000x100000"], ["--resolution 100000x100000 needs about 5.46 TiB",
                                         "images of one frame"]),
    (["--image", "nope.png", "--polylines", "nope.json"], ["argument --image", "nope.png"]),
    (["--map", "moon"], ["argument --map", "moon"]),
])
def test_simulate_bad_options_name_the_option(tmp_path, capsys, argv, words):
    out_dir = tmp_path / "sim"
    code, _, err = run(["simulate", "--out", out_dir, *argv], capsys)
    assert_bad_input(code, err, *words)
    assert not out_dir.exists()


def test_simulate_course_too_short(tmp_path, capsys):
    # the minimum is hardware.sim's to state; the command must pass it on as bad input
    code, _, err = run(["simulate", "--map", "course", "--seconds", "5", "--out",
                        tmp_path / "sim"], capsys)
    assert_bad_input(code, err, "course", "seconds")
    assert list(tmp_path.iterdir()) == []


def test_simulate_image_needs_polylines(tmp_path, capsys):
    image = tmp_path / "map.png"
    image.write_bytes(b"not really")
    code, _, err = run(["simulate", "--image", image, "--out", tmp_path / "sim"], capsys)
    assert_bad_input(code, err, "--image and --polylines go together")


def test_simulate_progress_bar_has_its_total_and_files_land_in_out(tmp_path, capsys):
    out_dir = tmp_path / "sim"
    code, out, err = run(["simulate", "--seconds", "2", "--no-video", "--out", out_dir], capsys)
    assert code == 0, err
    # 2 s at 10 frames per second; a bar without its total would print "20frame [..."
    assert "/20 " in err and re.search(r"\d+frame \[", err) is None
    assert sorted(p.name for p in out_dir.iterdir()) == ["frames.csv", "map.png",
                                                         "metrics.json", "trajectory.csv"]
    assert f"frames     {out_dir / 'frames.csv'}" in out
    frames = datasets.read_frames(out_dir / "frames.csv")
    assert len(frames) == 20 and np.allclose(frames["time"], np.arange(20) / 10)
    assert leftovers(tmp_path) == []


def test_simulate_that_fails_after_writing_leaves_nothing(tmp_path, capsys, monkeypatch):
    from hardware.sim import run as sim_run

    staged = []

    def broken_plot(result, path, title=None):
        staged.extend(sorted(p.name for p in path.parent.iterdir()))
        raise ValueError("plotting failed")

    monkeypatch.setattr(sim_run, "plot_map", broken_plot)
    out_dir = tmp_path / "sim"
    code, _, err = run(["simulate", "--seconds", "1", "--out", out_dir], capsys)
    assert_bad_input(code, err, "plotting failed")
    assert staged == ["session.mp4"]  # the video had been written when the run failed
    assert not out_dir.exists() and list(tmp_path.iterdir()) == []


def test_a_real_process_prints_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "analysis", "simulate", "--seconds", "inf",
                           "--out", str(tmp_path / "sim")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "argument --seconds" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "sim").exists()


def test_windows_counted_by_validate_match_optimo(tmp_path, capsys):
    """The independent count of the first validate test, checked once against optimo.windows on
    a log with gaps, so that the summary's window count is the one a fit would see."""
    import optimo

    path = write_log(tmp_path / "study.csv", {("a", 0): 100, ("a", 1): 31})
    frames = datasets.read_frames(path)
    t = frames["time"]
    frames = frames[(frames["session"] == 1) | (t < 2.0) | (t > 6.95)]  # a 5 s gap in session 0
    frames.to_csv(path, index=False)
    code, out, _ = run(["validate", path], capsys)
    assert code == 0
    ev = optimo.windows(datasets.read_frames(path), 3.0)
    assert f"{len(ev)} windows at W = 3 s" in out
    assert len(ev) == math.floor(9.9 / 3) + 1 + math.floor(3.0 / 3) + 1
    assert "1 window(s) hold no frames" in out
