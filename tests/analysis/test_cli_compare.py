"""``trustseek compare``: the outputs and their agreement with the Python API, bad input, and
an end-to-end run on the public hybrid VR data (skipped when it is absent)."""

import json
from pathlib import Path

import pandas as pd
import pytest

import datasets
from analysis import compare_models
from analysis.cli import main

VR = Path(__file__).resolve().parents[3] / "shared" / "data" / "hybrid-trust-vr"
OUTPUTS = ("table.md", "table.csv", "users.csv", "results.json", "cd_rmse.png",
           "predictions.png")


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    users = datasets.sample_cohort(4, seed=2, sessions=7, session_s=30.0)
    path = tmp_path_factory.mktemp("log") / "log.csv"
    datasets.write_frames(pd.concat([u.frames for u in users], ignore_index=True), path)
    return path


def test_compare_writes_what_the_api_computes(log_file, tmp_path, capsys):
    models = "persistence,ARMAV_aggr,OPTIMo_fine_pooled"
    code, out, err = run(["compare", log_file, "--out", tmp_path / "cmp", "--models", models,
                          "--restarts", "1", "--json", tmp_path / "r.json"], capsys)
    assert code == 0, err
    for name in OUTPUTS:
        assert (tmp_path / "cmp" / name).stat().st_size > 0, name
    written = json.loads((tmp_path / "r.json").read_text())
    assert written == json.loads((tmp_path / "cmp" / "results.json").read_text())
    api = compare_models(datasets.read_frames(log_file), models.split(","), restarts=1)
    table = api.table()
    for name in models.split(","):
        got = written["models"][name]
        assert got["rmse_mean"] == pytest.approx(table.loc[name, "rmse_mean"], rel=1e-12)
        assert len(got["per_user"]) == 4
    assert "| persistence |" in out and "Friedman" in out
    csv = pd.read_csv(tmp_path / "cmp" / "users.csv")
    assert set(csv["model"]) == set(models.split(","))


def test_models_may_be_separated_by_spaces_or_commas():
    from analysis.cli import build_parser

    parser = build_parser()
    for given in (["persistence,AUTC", "ARMAV_aggr"], ["persistence", "AUTC", "ARMAV_aggr"],
                  ["persistence, AUTC,ARMAV_aggr"]):
        args = parser.parse_args(["compare", "README.md", "--out", "x", "--models", *given])
        assert args.models == ["persistence", "AUTC", "ARMAV_aggr"]


def test_bad_model_names_and_data_end_with_a_message(log_file, tmp_path, capsys):
    code, _, err = run(["compare", log_file, "--out", tmp_path / "x", "--models", "ARMAV"],
                       capsys)
    assert code == 2 and "unknown model" in err and "ARMAV_online" in err
    assert not (tmp_path / "x").exists()
    bad = tmp_path / "bad.csv"
    bad.write_text(log_file.read_text().replace("\nu00,0,0.0,1,", "\nu00,0,0.0,yes,", 1))
    code, _, err = run(["compare", bad, "--out", tmp_path / "y", "--models", "persistence"],
                       capsys)
    assert code == 2 and "agent_ok" in err and "yes" in err and "Traceback" not in err
    assert not (tmp_path / "y").exists()
    code, _, err = run(["compare", tmp_path / "missing.csv", "--out", tmp_path / "z"], capsys)
    assert code == 2 and "does not exist" in err
    # the only model asked for cannot be fitted (no 'performance' column): a message
    code, _, err = run(["compare", log_file, "--out", tmp_path / "w", "--models", "ARMAV_perf"],
                       capsys)
    assert code == 2 and "no model could be fitted" in err and "performance" in err
    assert "Traceback" not in err and not (tmp_path / "w").exists()


def test_compare_says_what_it_wrote_and_help_names_the_defaults(log_file, tmp_path, capsys):
    from analysis.compare import DEFAULT_NAMES

    # one user scored: no ranking, so no CD diagram, and the message does not claim one
    code, out, err = run(["compare", log_file, "--out", tmp_path / "one", "--users", "1",
                          "--models", "persistence"], capsys)
    assert code == 0, err
    assert not (tmp_path / "one" / "cd_rmse.png").exists() and "cd_rmse.png" not in out
    assert "predictions.png" in out and (tmp_path / "one" / "predictions.png").exists()
    code, out, _ = run(["compare", "--help"], capsys)
    text = " ".join(out.split())
    assert "OPTIMo_fine_pooled_adv" in text and "OPTIMo_auto" in text
    assert all(name in text for name in DEFAULT_NAMES)
    assert "(default: None)" not in text and text.count("default: OPTIMo_auto") == 1


def test_a_model_missing_a_column_names_how_many_users_lack_it():
    import pandas as pd

    from analysis.baselines.base import NotApplicable, UserSplit
    from analysis.baselines.registry import build

    frame = pd.DataFrame({"user": "u", "session": [0, 1], "time": 0.0, "agent_ok": 1,
                          "intervening": 0, "external": 0, "critique": float("nan"),
                          "feedback": 0.5})
    splits = [UserSplit(f"u{j}", frame.iloc[:1], frame.iloc[1:]) for j in range(7)]
    with pytest.raises(NotApplicable, match="7 user\\(s\\) lack .*u0, u1, u2, u3, u4 and 2 more"):
        build("ARMAV_perf").fit(splits)


@pytest.mark.skipif(not VR.exists(), reason="the hybrid VR data is not beside the checkout")
def test_compare_runs_on_the_vr_data(tmp_path, capsys):
    code, out, err = run(["compare", VR, "--out", tmp_path / "vr", "--users", "12",
                          "--models", "persistence,ARMAV_aggr,AUTC,OPTIMo_fine_pooled",
                          "--restarts", "2"], capsys)
    assert code == 0, err
    result = json.loads((tmp_path / "vr" / "results.json").read_text())
    assert len(result["users"]) == 12
    assert result["models"]["AUTC"]["rmse_mean"] is None       # unscaled
    assert 0 < result["models"]["persistence"]["rmse_mean"] < 0.5
