"""``trustseek fit`` and ``trustseek infer`` against the Python API they wrap.

The command line must give exactly what ``optimo.fit`` / ``optimo.fit_cohort`` and the model's
``filter``, ``smooth`` and ``predict`` give for the same data, sessions and seed; every bad input
ends with exit code 2, a message naming what is wrong, and nothing written (a file that was there
stays as it was).
"""

import argparse
import json

import numpy as np
import pandas as pd
import pytest

import datasets
import optimo
from analysis.cli import build_parser, main
from analysis.commands.options import session_range

W = 3.0


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_bad_input(code, err, *words):
    assert code == 2, err
    assert "Traceback" not in err
    flat = " ".join(err.split())
    for w in words:
        assert w in flat, (w, err)


def leftovers(folder):
    """Staging files and folders a command left behind."""
    return sorted(p.name for p in folder.glob(".trustseek-partial-*"))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Three sampled users of four 30-s sessions; ``two`` holds the first two (the same users
    as ``sample_cohort(2)``), ``three`` all of them, ``one`` the first alone."""
    folder = tmp_path_factory.mktemp("logs")
    users = datasets.sample_cohort(3, seed=11, sessions=4, session_s=30.0, window_s=W)
    paths = {}
    for name, n in (("one", 1), ("two", 2), ("three", 3)):
        paths[name] = folder / f"{name}.csv"
        datasets.write_frames(pd.concat([u.frames for u in users[:n]], ignore_index=True),
                              paths[name])
    return paths


def api_evidence(path, user, sessions=slice(None)):
    ev = optimo.windows(datasets.read_frames(path), W, user=user)
    return ev.sessions(sessions.start, sessions.stop)


# pandas < 3 parses floats with a fast method that can miss the last bit unless told otherwise
ROUND_TRIP = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}


def read_beliefs(path):
    return pd.read_csv(path, **ROUND_TRIP)


def assert_beliefs_match(table, model, ev):
    """One user's rows of beliefs.csv against the model's own filter, smoother and predictions."""
    assert len(table) == len(ev)
    np.testing.assert_array_equal(table["step"], np.arange(len(ev)))
    np.testing.assert_array_equal(table["session"], ev.session)
    np.testing.assert_array_equal(table["start"], ev.start)
    for name in ("p", "i", "e", "c", "f"):
        np.testing.assert_array_equal(table[name], getattr(ev, name))
    filt, smooth = model.filter(ev), model.smooth(ev)
    tol = dict(rtol=0, atol=1e-9)
    np.testing.assert_allclose(table["filtered_mean"], filt.mean, **tol)
    np.testing.assert_allclose(table["filtered_sd"], filt.std, **tol)
    np.testing.assert_allclose(table["smoothed_mean"], smooth.mean, **tol)
    np.testing.assert_allclose(table["smoothed_sd"], smooth.std, **tol)
    np.testing.assert_allclose(table["pred_i"], model.predict(ev, "i").probs, **tol)
    pc = model.predict(ev, "c").probs
    for j, name in enumerate(("minus", "zero", "plus")):
        np.testing.assert_allclose(table[f"pred_c_{name}"], pc[:, j], **tol)
    pf = model.predict(ev, "f")
    np.testing.assert_allclose(table["pred_f_mean"], pf.probs @ pf.outcomes, **tol)
    np.testing.assert_allclose(table["pred_f_mle"], pf.mle, **tol)


def assert_same_params(a, b):
    np.testing.assert_allclose(a.vector(), b.vector(), rtol=1e-12, atol=0)
    assert (a.sigma_t, a.sigma_f) == (b.sigma_t, b.sigma_f)


# ---------------------------------------------------------------------------------------------
# one user


def test_fit_then_infer_gives_what_the_python_api_gives(logs, tmp_path, capsys):
    model_path, out_dir = tmp_path / "models" / "u01.json", tmp_path / "beliefs"
    code, out, err = run(["fit", logs["two"], "--user", "u01", "--sessions", "0:3",
                          "--restarts", "2", "--seed", "5", "--out", model_path], capsys)
    assert code == 0, err
    ev = api_evidence(logs["two"], "u01", slice(0, 3))
    assert ev.session_ids == [0, 1, 2] and len(ev) == 30
    want = optimo.fit(ev, restarts=2, seed=5, window_s=W)
    got = optimo.OPTIMo.load(model_path)
    assert_same_params(got.params, want.params)
    assert got.window_s == W and got.population.source == "default"
    assert got.summary["loglik"] == pytest.approx(want.summary["loglik"], abs=1e-9)
    assert got.summary["trustseek"] == {"data": str(logs["two"]), "format": "frames",
                                        "window_s": W, "sessions": "0:3", "user": "u01",
                                        "session_ids": [0, 1, 2]}
    assert "user u01: 3 session(s) (0, 1, 2), 30 windows" in out
    assert f"{want.params.w_tp:.6g}" in out and f"wrote {model_path}" in out

    code, out, err = run(["infer", model_path, logs["two"], "--out", out_dir], capsys)
    assert code == 0, err
    table = read_beliefs(out_dir / "beliefs.csv")
    assert list(table["user"].unique()) == ["u00", "u01"]   # every user of the data
    assert set(table["model"]) == {"given"}
    for user in ("u00", "u01"):
        assert_beliefs_match(table[table["user"] == user].reset_index(drop=True), want,
                             api_evidence(logs["two"], user))
    for user in ("u00", "u01"):
        assert (out_dir / f"beliefs_{user}.png").stat().st_size > 10_000
    assert sorted(p.name for p in out_dir.iterdir()) == ["beliefs.csv", "beliefs_u00.png",
                                                         "beliefs_u01.png"]
    assert "wrote beliefs.csv (80 windows) and 2 plot(s)" in out
    assert leftovers(tmp_path) == [] and leftovers(tmp_path / "models") == []


def test_a_log_of_one_user_needs_no_flag_and_infer_takes_one_user(logs, tmp_path, capsys):
    model_path = tmp_path / "m.json"
    code, _, err = run(["fit", logs["one"], "--restarts", "1", "--sessions=-2:",
                        "--out", model_path], capsys)
    assert code == 0, err
    ev = api_evidence(logs["one"], "u00", slice(-2, None))
    assert ev.session_ids == [2, 3]
    assert_same_params(optimo.OPTIMo.load(model_path).params,
                       optimo.fit(ev, restarts=1, seed=0, window_s=W).params)
    code, _, err = run(["infer", model_path, logs["three"], "--user", "u02", "--no-plots",
                        "--out", tmp_path / "b"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["beliefs.csv"]
    assert set(read_beliefs(tmp_path / "b" / "beliefs.csv")["user"]) == {"u02"}


def test_an_existing_model_file_is_replaced_only_by_a_finished_fit(logs, tmp_path, capsys,
                                                                  monkeypatch):
    target = tmp_path / "model.json"
    target.write_text("mine\n")
    real_save = optimo.OPTIMo.save

    def save_then_fail(self, path):    # a file half written when the failure comes
        real_save(self, path)
        raise OSError("disk full")

    monkeypatch.setattr(optimo.OPTIMo, "save", save_then_fail)
    code, _, err = run(["fit", logs["one"], "--restarts", "1", "--out", target], capsys)
    assert_bad_input(code, err, "disk full")
    assert target.read_text() == "mine\n" and leftovers(tmp_path) == []
    monkeypatch.setattr(optimo.OPTIMo, "save", real_save)
    code, _, err = run(["fit", logs["one"], "--restarts", "1", "--out", target], capsys)
    assert code == 0, err
    assert optimo.OPTIMo.load(target).summary["trustseek"]["user"] == "u00"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.json"]


# ---------------------------------------------------------------------------------------------
# cohort


def test_cohort_fit_and_infer_give_what_the_python_api_gives(logs, tmp_path, capsys):
    cohort_path, out_dir = tmp_path / "cohort.json", tmp_path / "beliefs"
    code, out, err = run(["fit", logs["two"], "--cohort", "--sessions", ":2", "--restarts", "1",
                          "--out", cohort_path], capsys)
    assert code == 0, err
    train = {u: api_evidence(logs["two"], u, slice(None, 2)) for u in ("u00", "u01")}
    want = optimo.fit_cohort(train, restarts=1, seed=0, window_s=W)
    # the file: the existing serialisers under a versioned format of its own
    data = json.loads(cohort_path.read_text())
    assert (data["format"], data["version"]) == ("trustseek-cohort", 1)
    assert [m["user"] for m in data["models"]] == ["u00", "u01"]
    pop = optimo.Population.from_dict(data["population"])
    np.testing.assert_allclose(pop.mean, want.population.mean, rtol=1e-12, atol=0)
    np.testing.assert_allclose(pop.sd, want.population.sd, rtol=1e-12, atol=0)
    for entry in data["models"]:
        model = optimo.OPTIMo.from_dict(entry["model"])
        assert_same_params(model.params, want.models[entry["user"]].params)
        assert model.summary["trustseek"]["session_ids"] == [0, 1]
    assert_same_params(optimo.OPTIMo.from_dict(data["pooled"]).params, want.pooled.params)
    assert data["summary"]["rounds"] == want.summary["rounds"]
    assert "population (centre" in out and f"wrote {cohort_path}" in out

    # each user of the cohort gets their own model; the newcomer u02 the population's
    code, out, err = run(["infer", cohort_path, logs["three"], "--out", out_dir], capsys)
    assert code == 0, err
    table = read_beliefs(out_dir / "beliefs.csv")
    newcomer = optimo.OPTIMo.from_population(want.population)
    for user, model, which in (("u00", want.models["u00"], "own"),
                               ("u01", want.models["u01"], "own"),
                               ("u02", newcomer, "population")):
        mine = table[table["user"] == user].reset_index(drop=True)
        assert set(mine["model"]) == {which}
        assert_beliefs_match(mine, model, api_evidence(logs["three"], user))
    assert "1 user(s) not in the cohort file got the population's model" in " ".join(out.split())
    assert "from_population): u02" in out

    # the cohort's population personalises a new user
    code, _, err = run(["fit", logs["three"], "--user", "u02", "--population", cohort_path,
                        "--restarts", "1", "--out", tmp_path / "u02.json"], capsys)
    assert code == 0, err
    got = optimo.OPTIMo.load(tmp_path / "u02.json")
    ref = optimo.fit(api_evidence(logs["three"], "u02"), restarts=1, seed=0,
                     population=want.population)
    assert_same_params(got.params, ref.params)
    assert got.population.source == "cohort"


# ---------------------------------------------------------------------------------------------
# the hybrid-trust JSON


def test_hybrid_trust_json_is_recognised_and_fitted_per_trial(tmp_path, capsys):
    rng = np.random.default_rng(4)
    people = []
    for label in ("p1", "p2"):
        n = 5
        people.append({"human_id": label, "modality": "vr",
                       "trust": np.round(rng.uniform(0, 1, n + 1), 2).tolist(),
                       "state": rng.integers(0, 2, n).tolist(),
                       "robot_observation": rng.integers(0, 2, n).tolist(),
                       "robot_decision_making": rng.integers(0, 2, n).tolist(),
                       "human_decision_making": rng.integers(0, 2, n).tolist(),
                       "task_result": rng.choice([-5, 5], n).tolist()})
    folder = tmp_path / "vr"
    folder.mkdir()
    (folder / "data.json").write_text(json.dumps(people))
    code, out, err = run(["fit", folder, "--user", "p2", "--sessions", "0:4", "--restarts", "1",
                          "--out", tmp_path / "p2.json"], capsys)
    assert code == 0, err
    assert "hybrid-trust JSON" in out
    frames = datasets.read_hybrid_trust(folder).frames
    ev = optimo.windows(frames, W, user="p2")
    assert ev.session_ids == [1, 2, 3, 4, 5] and len(ev) == 5   # one window per trial
    want = optimo.fit(ev.sessions(0, 4), restarts=1, seed=0, window_s=W)
    assert_same_params(optimo.OPTIMo.load(tmp_path / "p2.json").params, want.params)
    code, _, err = run(["infer", tmp_path / "p2.json", folder / "data.json", "--out",
                        tmp_path / "b"], capsys)
    assert code == 0, err
    table = read_beliefs(tmp_path / "b" / "beliefs.csv")
    assert_beliefs_match(table[table["user"] == "p2"].reset_index(drop=True), want, ev)
    assert (tmp_path / "b" / "beliefs_p1.png").exists()


# ---------------------------------------------------------------------------------------------
# options and bad input


@pytest.mark.parametrize("name", ["fit", "infer"])
def test_every_help_shows_the_defaults(name):
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    sub = action.choices[name]
    text = " ".join(sub.format_help().split())
    options = [a for a in sub._actions
               if a.option_strings and a.default not in (None, argparse.SUPPRESS)
               and not isinstance(a, argparse._HelpAction)]
    assert options
    for a in options:
        assert f"(default: {a.default})" in text, a.dest


@pytest.mark.parametrize("text,want", [
    ("0:5", slice(0, 5)), (":5", slice(None, 5)), ("5:", slice(5, None)),
    ("-2:", slice(-2, None)), (":", slice(None, None)), (" 1 : -1 ", slice(1, -1)),
])
def test_session_ranges_are_python_slices(text, want):
    assert session_range(text) == want


@pytest.mark.parametrize("argv,words", [
    ([], ["holds 2 users (u00, u01)", "choose one with --user U", "--cohort"]),
    (["--user", "u09"], ["--user u09:", "holds no such user", "its 2 user(s): u00, u01"]),
    (["--user", "u00", "--sessions", "a"], ["argument --sessions", "expected A:B", "'a'"]),
    (["--user", "u00", "--sessions", "1:2:3"], ["argument --sessions", "'1:2:3'"]),
    (["--user", "u00", "--sessions", "3:1"], ["argument --sessions", "selects no session"]),
    (["--user", "u00", "--sessions", "4:"], ["--sessions 4: selects none of user u00's 4 "
                                             "session(s) (0, 1, 2, 3)"]),
    (["--cohort", "--sessions", "9:12"], ["--sessions 9:12 selects no session of 2 user(s): "
                                          "u00, u01"]),
    (["--user", "u00", "--cohort"], ["not allowed with argument --user"]),
    (["--user", "u00", "--jobs", "2"], ["--jobs spreads the users of a --cohort fit"]),
    (["--user", "u00", "--restarts", "0"], ["argument --restarts", ">= 1"]),
    (["--user", "u00", "--window", "0"], ["argument --window", "> 0"]),
    (["--user", "u00", "--format", "csv"], ["argument --format", "'csv'"]),
])
def test_fit_bad_options_write_nothing(logs, tmp_path, capsys, argv, words):
    out = tmp_path / "m.json"
    code, _, err = run(["fit", logs["two"], "--out", out, *argv], capsys)
    assert_bad_input(code, err, *words)
    assert list(tmp_path.iterdir()) == []


def test_fit_names_the_column_rows_and_values_of_a_bad_log(logs, tmp_path, capsys):
    text = logs["two"].read_text().splitlines()
    fields = text[8].split(",")
    fields[3] = "yes"                                           # agent_ok of data row 7
    text[8] = ",".join(fields)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(text) + "\n")
    code, _, err = run(["fit", bad, "--user", "u00", "--out", tmp_path / "m.json"], capsys)
    assert_bad_input(code, err, "bad.csv", "column 'agent_ok' must be numeric; rows [7] hold "
                     "['yes']", "row r is line r + 2", f"trustseek validate {bad}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def test_fit_refuses_a_model_given_as_data_and_a_model_as_population(logs, tmp_path, capsys):
    model = tmp_path / "m.json"
    assert main(["fit", str(logs["one"]), "--restarts", "1", "--out", str(model)]) == 0
    capsys.readouterr()
    code, _, err = run(["fit", model, "--out", tmp_path / "x.json"], capsys)
    assert_bad_input(code, err, "m.json is an OPTIMo file (format 'optimo-model'), not study "
                                "data")
    code, _, err = run(["fit", logs["one"], "--population", model, "--out",
                        tmp_path / "x.json"], capsys)
    assert_bad_input(code, err, "m.json: not a usable OPTIMo population", "single model")
    pop = tmp_path / "pop.json"
    optimo.default_population(3.0).save(pop)
    code, _, err = run(["fit", logs["one"], "--population", pop, "--window", "5", "--out",
                        tmp_path / "x.json"], capsys)
    assert_bad_input(code, err, "--window 5 differs from the 3-s windows the population of")
    code, _, err = run(["fit", logs["one"], "--out", tmp_path], capsys)
    assert_bad_input(code, err, "argument --out", "is a folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json", "pop.json"]


@pytest.mark.parametrize("content,words", [
    ("user,session\n", ["not valid JSON"]),
    ('{"format": "optimo-model", "version": 7}', ["not a usable OPTIMo model file",
                                                  "version 7 is not supported"]),
    ('{"format": "something-else"}', ["format must be 'optimo-model', 'trustseek-cohort' or "
                                      "'optimo-population', got 'something-else'"]),
    ('[{"human_id": 1}]', ["holds a JSON list, not an object", "is it study data?"]),
    ('{"format": "trustseek-cohort", "version": 1, "population": {}}',
     ["not a usable OPTIMo model file", "format must be 'optimo-population'"]),
])
def test_infer_refuses_a_file_that_is_not_a_model(logs, tmp_path, capsys, content, words):
    model = tmp_path / "model.json"
    model.write_text(content)
    code, _, err = run(["infer", model, logs["two"], "--out", tmp_path / "b"], capsys)
    assert_bad_input(code, err, "model.json", *words)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.json"]


def test_infer_bad_user_and_failure_midway_write_nothing(logs, tmp_path, capsys, monkeypatch):
    from analysis.commands import infer

    model = tmp_path / "m.json"
    optimo.OPTIMo(datasets.synthetic.cohort_base(), window_s=W).save(model)
    out_dir = tmp_path / "b"
    code, _, err = run(["infer", model, logs["two"], "--user", "u7", "--out", out_dir], capsys)
    assert_bad_input(code, err, "--user u7", "no such user", "u00, u01")
    assert not out_dir.exists()

    out_dir.mkdir()
    (out_dir / "beliefs.csv").write_text("earlier run\n")
    calls, real = [], infer._plot

    def plot_then_fail(*args, **kwargs):   # the first user's plot is staged, the second fails
        calls.append(1)
        if len(calls) == 2:
            raise ValueError("plot failed")
        return real(*args, **kwargs)

    monkeypatch.setattr(infer, "_plot", plot_then_fail)
    code, _, err = run(["infer", model, logs["two"], "--out", out_dir], capsys)
    assert_bad_input(code, err, "plot failed")
    assert len(calls) == 2
    assert sorted(p.name for p in out_dir.iterdir()) == ["beliefs.csv"]
    assert (out_dir / "beliefs.csv").read_text() == "earlier run\n"
    assert leftovers(tmp_path) == []
