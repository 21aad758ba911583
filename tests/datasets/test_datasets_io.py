"""CSV round trip of frame logs, the label rule, and error reporting with the path."""

import csv

import numpy as np
import pandas as pd
import pytest

from datasets import SchemaError, read_frames, write_frames
from datasets.io import inspect_frames


def frames(user, session, n=8, seed=0):
    rng = np.random.default_rng(seed)
    crit = np.full(n, np.nan)
    crit[[1, 5]] = [-1.0, 1.0]
    fb = np.full(n, np.nan)
    fb[n - 1] = rng.random()  # an arbitrary float: must survive bit for bit
    return pd.DataFrame({
        "user": [user] * n,
        "session": [session] * (n // 2) + [session + 1 if isinstance(session, int)
                                           else session + "b"] * (n - n // 2),
        "time": np.cumsum(rng.random(n)) / 3.0,
        "agent_ok": rng.integers(0, 2, n),
        "intervening": rng.integers(0, 2, n),
        "external": np.zeros(n, dtype=int),
        "critique": crit,
        "feedback": fb,
        "speed": rng.normal(size=n),
    })


def assert_same(back, df):
    assert list(back.columns) == list(df.columns)
    for c in ("user", "session"):
        assert back[c].tolist() == df[c].tolist()
        assert [type(v) for v in back[c].tolist()] == [type(v) for v in df[c].tolist()]
    for c in ("time", "agent_ok", "intervening", "external", "critique", "feedback", "speed"):
        np.testing.assert_array_equal(back[c].to_numpy(dtype=float), df[c].to_numpy(dtype=float))
        assert back[c].dtype == np.float64


@pytest.mark.parametrize("user,session", [(7, 0), ("alice", "s1"), ("u01", 3), (-2, "0x")])
def test_round_trip_is_lossless(tmp_path, user, session):
    df = frames(user, session)
    path = tmp_path / "log.csv"
    write_frames(df, path)
    assert_same(read_frames(path), df)


def test_round_trip_through_gzip(tmp_path):
    df = frames(3, 1)
    path = tmp_path / "log.csv.gz"
    write_frames(df, str(path))
    assert_same(read_frames(str(path)), df)


def test_nan_is_an_empty_field(tmp_path):
    df = frames("a", 0)
    path = tmp_path / "log.csv"
    write_frames(df, path)
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["critique"] == "" and rows[0]["feedback"] == ""
    assert rows[1]["critique"] in ("-1.0", "-1")
    assert rows[0]["agent_ok"] in ("0", "1")  # 0/1 columns written as integers
    assert "nan" not in path.read_text().lower()


def test_label_rule_on_read(tmp_path):
    # Documented rule: a label column is int64 iff every field is a canonical integer.
    head = "user,session,time,agent_ok,intervening,external,critique,feedback\n"
    cases = {
        "3,-12": (3, -12),
        "03,+1": ("03", "+1"),
        "NA,nan": ("NA", "nan"),  # no missing-value guessing in label columns
    }
    for text, (user, session) in cases.items():
        path = tmp_path / "labels.csv"
        path.write_text(head + f"{text},0.0,1,0,0,,\n")
        back = read_frames(path)
        assert back["user"].tolist() == [user] and back["session"].tolist() == [session]
        assert type(back["user"].tolist()[0]) is type(user)


def test_mixed_labels_stay_text(tmp_path):
    path = tmp_path / "mixed.csv"
    path.write_text("user,session,time,agent_ok,intervening,external,critique,feedback\n"
                    "1,0,0.0,1,0,0,,\n"
                    "x,0,0.0,1,0,0,,\n")
    back = read_frames(path)
    assert back["user"].tolist() == ["1", "x"]
    assert back["session"].tolist() == [0, 0]


def test_text_labels_that_look_like_ints_warn_on_write(tmp_path, caplog):
    df = frames("12", 0)
    path = tmp_path / "log.csv"
    with caplog.at_level("WARNING", logger="datasets.io"):
        write_frames(df, path)
    assert "user" in caplog.text
    assert read_frames(path)["user"].tolist() == [12] * len(df)


def test_missing_file_names_path(tmp_path):
    path = tmp_path / "nope.csv"
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        read_frames(path)


@pytest.mark.parametrize("text", [
    "",  # no header at all
    ("user,session,time,agent_ok,intervening,external,critique,feedback\n"
     "a,0,0.0,1,0,0,,,,,,\n"),  # a ragged row
])
def test_malformed_csv_names_path(tmp_path, text):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(SchemaError, match="bad.csv"):
        read_frames(path)


def test_invalid_content_names_path_column_and_line(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("user,session,time,agent_ok,intervening,external,critique,feedback\n"
                    "a,0,0.0,1,0,0,,\n"
                    "a,0,0.1,1,0,0,3,\n")
    with pytest.raises(SchemaError) as info:
        read_frames(path)
    msg = str(info.value)
    assert "bad.csv" in msg and "'critique'" in msg and "[1]" in msg and "line r + 2" in msg
    assert info.value.column == "critique" and info.value.rows == [1]


def test_non_numeric_field_is_a_type_error(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("user,session,time,agent_ok,intervening,external,critique,feedback\n"
                    "a,0,zero,1,0,0,,\n")
    with pytest.raises(SchemaError, match="bad.csv.*'time'.*numeric"):
        read_frames(path)


def test_missing_column_in_file(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("user,session,time,agent_ok,intervening,external,critique\n"
                    "a,0,0.0,1,0,0,\n")
    with pytest.raises(SchemaError, match="bad.csv.*feedback") as info:
        read_frames(path)
    assert "line" not in str(info.value)  # no row is named, so no word on rows and lines


def test_empty_file_names_no_rows(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("")
    with pytest.raises(SchemaError, match="empty.csv") as info:
        read_frames(path)
    assert "line" not in str(info.value) and info.value.rows == []


HEAD = "user,session,time,agent_ok,intervening,external,critique,feedback\n"


def study_text(n=40, edits=None):
    """n frames of one session as CSV text; edits maps (row, column) to the field written."""
    names = HEAD.strip().split(",")
    lines = [HEAD.strip()]
    for r in range(n):
        row = {"user": "p07", "session": "1", "time": f"{r / 10:g}", "agent_ok": "1",
               "intervening": "0", "external": "0", "critique": "", "feedback": ""}
        for (er, col), text in (edits or {}).items():
            if er == r:
                row[col] = text
        lines.append(",".join(row[c] for c in names))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("column", ["agent_ok", "time", "feedback"])
def test_one_non_numeric_field_is_named_with_its_row(tmp_path, column):
    path = tmp_path / "study.csv"
    path.write_text(study_text(40, {(17, column): "yes"}))
    with pytest.raises(SchemaError) as info:
        read_frames(path)
    msg = str(info.value)
    assert info.value.column == column and info.value.rows == [17]
    assert "rows [17] hold ['yes']" in msg and "more" not in msg
    assert "line r + 2" in msg  # row 17 is line 19: the header is line 1, row 0 is line 2
    line_19 = path.read_text().splitlines()[18].split(",")
    assert line_19[HEAD.strip().split(",").index(column)] == "yes"


def test_every_non_numeric_field_is_named_as_written(tmp_path):
    path = tmp_path / "study.csv"
    path.write_text(study_text(30, {(3, "critique"): "+", (8, "critique"): "nan",
                                    (9, "critique"): "1", (20, "critique"): " -1 "}))
    with pytest.raises(SchemaError) as info:
        read_frames(path)
    assert info.value.rows == [3, 8]
    assert "['+', 'nan']" in str(info.value)  # missing is an empty field, not the text nan


def test_numbers_with_spaces_in_a_column_read_as_numbers(tmp_path):
    path = tmp_path / "study.csv"
    path.write_text(study_text(5, {(2, "critique"): " -1 ", (4, "feedback"): "0.25 "}))
    back = read_frames(path)
    assert back["critique"].iloc[2] == -1.0 and back["feedback"].iloc[4] == 0.25
    assert back["critique"].isna().sum() == 4


def test_negative_time_on_a_session_start_is_rejected(tmp_path):
    path = tmp_path / "study.csv"
    path.write_text(study_text(5, {(0, "time"): "-0.5"}))
    with pytest.raises(SchemaError, match=r"'time' must be non-negative.*\[0\] hold \[-0.5\]"):
        read_frames(path)


def test_a_folder_is_not_a_frame_log(tmp_path):
    with pytest.raises(IsADirectoryError, match="is a folder; give the path of one CSV") as info:
        read_frames(tmp_path)
    assert str(tmp_path) in str(info.value)
    with pytest.raises(IsADirectoryError):
        inspect_frames(tmp_path)


def test_inspect_lists_every_problem_in_file_terms(tmp_path):
    path = tmp_path / "study.csv"
    path.write_text(study_text(12, {(2, "agent_ok"): "yes", (5, "intervening"): "2",
                                    (7, "feedback"): "1.5", (11, "time"): "0.3"}))
    frames, problems = inspect_frames(path)
    assert frames is None
    assert [(p.column, p.rows) for p in problems] == [
        ("agent_ok", [2]), ("intervening", [5]), ("feedback", [7]), ("time", [11])]
    assert all(str(p).startswith(str(path)) and "line r + 2" in str(p) for p in problems)
    with pytest.raises(SchemaError) as info:
        read_frames(path)
    assert str(info.value) == str(problems[0])


def test_inspect_returns_the_frames_of_a_valid_file(tmp_path):
    path = tmp_path / "study.csv"
    path.write_text(study_text(12))
    frames, problems = inspect_frames(path)
    assert problems == []
    pd.testing.assert_frame_equal(frames, read_frames(path))
    np.testing.assert_array_equal(frames["time"], np.arange(12) / 10)


def test_write_validates_and_writes_nothing(tmp_path):
    df = frames("a", 0)
    df.loc[2, "feedback"] = 2.0
    path = tmp_path / "out.csv"
    with pytest.raises(SchemaError, match="feedback"):
        write_frames(df, path)
    assert not path.exists()


def test_header_only_file_is_an_empty_log(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("user,session,time,agent_ok,intervening,external,critique,feedback\n")
    assert len(read_frames(path)) == 0


def test_floats_survive_bit_for_bit(tmp_path):
    rng = np.random.default_rng(5)
    n = 2000
    df = frames(1, 1, n=n, seed=1)
    df["time"] = np.cumsum(rng.random(n) * 10.0 ** rng.integers(-12, 6, n))
    df["feedback"] = np.where(rng.random(n) < 0.5, np.nan, rng.random(n))
    df["speed"] = rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, n)
    path = tmp_path / "floats.csv"
    write_frames(df, path)
    assert_same(read_frames(path), df)
