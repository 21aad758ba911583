"""validate_frames: one test per schema rule; every error must name the column and the rows."""

import numpy as np
import pandas as pd
import pytest

from datasets import SchemaError, validate_frames
from datasets.schema import frame_problems
from optimo.evidence import FRAME_COLUMNS


def good_frames(n=6):
    """Two users, interleaved rows, a non-default index (labels differ from positions)."""
    return pd.DataFrame(
        {
            "user": ["a", "b", "a", "b", "a", "b"][:n],
            "session": [0, 0, 0, 0, 1, 1][:n],
            "time": [0.0, 0.0, 0.1, 0.1, 0.0, 0.0][:n],
            "agent_ok": [1, 0, 1, 1, 0, 1][:n],
            "intervening": [0, 1, 0, 0, 0, 0][:n],
            "external": [0, 0, 1, 0, 0, 0][:n],
            "critique": [np.nan, -1.0, np.nan, 1.0, 0.0, np.nan][:n],
            "feedback": [np.nan, np.nan, 0.5, np.nan, np.nan, 1.0][:n],
            "note": list("uvwxyz")[:n],
        },
        index=[10 * (j + 1) for j in range(n)],
    )


def set_value(df, row, column, value):
    """Copy of df with one cell changed; the column becomes float64 (numbers) or object."""
    numeric = isinstance(value, (int, float)) and column not in ("user", "session")
    df = df.astype({column: np.float64 if numeric else object})
    df.loc[row, column] = value
    return df


def expect_error(df, column, rows):
    with pytest.raises(SchemaError) as info:
        validate_frames(df)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.column == column
    assert err.rows == rows
    msg = str(err)
    assert repr(column) in msg
    assert str(rows) in msg
    return msg


def test_good_frames_pass_with_float64_numerics_and_extras_kept():
    df = good_frames()
    original = df.copy()
    out = validate_frames(df)
    for c in FRAME_COLUMNS[2:]:
        assert out[c].dtype == np.float64, c
    assert list(out.columns) == list(df.columns)
    assert out.index.tolist() == df.index.tolist()
    assert out["note"].tolist() == list("uvwxyz")
    assert out["user"].tolist() == df["user"].tolist()
    assert out["session"].tolist() == [0, 0, 0, 0, 1, 1]
    np.testing.assert_array_equal(out["critique"], df["critique"])
    pd.testing.assert_frame_equal(df, original)  # input untouched


def test_bool_and_nullable_columns_are_numeric():
    df = good_frames()
    df["agent_ok"] = df["agent_ok"].astype(bool)
    df["critique"] = df["critique"].astype("Int64")
    out = validate_frames(df)
    np.testing.assert_array_equal(out["agent_ok"], [1, 0, 1, 1, 0, 1])
    assert np.isnan(out["critique"].iloc[0]) and out["critique"].iloc[1] == -1.0


@pytest.mark.parametrize("column", FRAME_COLUMNS)
def test_missing_column(column):
    df = good_frames().drop(columns=[column])
    with pytest.raises(SchemaError) as info:
        validate_frames(df)
    assert info.value.column == column
    assert column in str(info.value)


def test_missing_columns_all_listed():
    df = good_frames().drop(columns=["critique", "feedback"])
    with pytest.raises(SchemaError, match="critique.*feedback"):
        validate_frames(df)


def test_duplicate_column():
    df = pd.concat([good_frames(), good_frames()[["time"]]], axis=1)
    with pytest.raises(SchemaError, match="duplicate.*time"):
        validate_frames(df)


def test_not_a_dataframe():
    with pytest.raises(SchemaError, match="DataFrame"):
        validate_frames({"time": [0.0]})


@pytest.mark.parametrize("column", ["time", "agent_ok", "intervening", "external", "critique",
                                    "feedback"])
def test_wrong_type_string_in_numeric_column(column):
    df = set_value(good_frames(), 30, column, "1")  # a numeric-looking string is still a string
    df = set_value(df, 50, column, "high")
    msg = expect_error(df, column, [30, 50])
    assert "numeric" in msg and "['1', 'high']" in msg


def test_wrong_type_string_dtype_column():
    df = good_frames()
    df["feedback"] = pd.Series(["", "", "0.5", "", "", "1"], index=df.index, dtype="string")
    expect_error(df, "feedback", [10, 20, 30, 40, 50])


@pytest.mark.parametrize("column", ["user", "session"])
def test_missing_label(column):
    df = set_value(good_frames(), 40, column, None)
    expect_error(df, column, [40])
    df = set_value(good_frames(), 20, column, "  ")
    expect_error(df, column, [20])


@pytest.mark.parametrize("column", ["agent_ok", "intervening", "external"])
def test_binary_columns_only_zero_one(column):
    df = set_value(good_frames(), 20, column, 2)
    df = set_value(df, 40, column, 0.5)
    df = set_value(df, 60, column, np.nan)
    msg = expect_error(df, column, [20, 40, 60])
    assert "0 or 1" in msg


def test_critique_values():
    df = set_value(good_frames(), 10, "critique", 0.5)
    df = set_value(df, 60, "critique", 2.0)
    msg = expect_error(df, "critique", [10, 60])
    assert "-1, 0, +1" in msg


@pytest.mark.parametrize("bad", [-0.01, 1.01, np.inf])
def test_feedback_range(bad):
    df = set_value(good_frames(), 40, "feedback", bad)
    expect_error(df, "feedback", [40])


def test_feedback_bounds_are_inclusive():
    df = set_value(good_frames(), 40, "feedback", 0.0)
    validate_frames(df)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_time_finite(bad):
    df = set_value(good_frames(), 50, "time", bad)
    msg = expect_error(df, "time", [50])
    assert "finite" in msg


def test_time_backwards_inside_user_session():
    df = good_frames()
    df.loc[10, "time"] = 0.5  # user a, session 0: 0.5 then 0.1
    msg = expect_error(df, "time", [30])
    assert "backwards" in msg and "'a'" in msg


@pytest.mark.parametrize("row", [10, 30])  # the first row of a session, and a later one
def test_time_negative(row):
    df = good_frames()
    df.loc[row, "time"] = -0.1
    msg = expect_error(df, "time", [row])
    assert "non-negative" in msg and "-0.1" in msg


def test_time_may_restart_across_users_and_sessions():
    # b's first frame is at 0.0 after a's 0.1 (interleaved users); session 1 restarts at 0.0
    df = good_frames()
    df.loc[40, "time"] = 5.0  # b/0 goes 0.0 -> 5.0, fine
    validate_frames(df)


def test_time_backwards_reports_first_rows_only_and_counts_rest():
    n = 20
    df = pd.DataFrame({"user": 1, "session": 1, "time": np.arange(n, 0, -1.0), "agent_ok": 1,
                       "intervening": 0, "external": 0, "critique": np.nan, "feedback": np.nan})
    with pytest.raises(SchemaError) as info:
        validate_frames(df)
    assert info.value.rows == [1, 2, 3, 4, 5]
    assert "14 more" in str(info.value)


def test_equal_times_are_allowed():
    df = good_frames()
    df.loc[30, "time"] = 0.0
    validate_frames(df)


def test_empty_frame_with_columns_passes():
    df = good_frames().iloc[:0]
    out = validate_frames(df)
    assert len(out) == 0 and out["time"].dtype == np.float64


def test_frame_problems_empty_for_a_valid_log():
    assert frame_problems(good_frames()) == []


def test_frame_problems_lists_every_problem_and_validate_raises_the_first():
    df = set_value(good_frames(), 20, "session", None)
    df = set_value(df, 30, "agent_ok", "yes")
    df = set_value(df, 40, "feedback", 3.0)
    df = set_value(df, 60, "feedback", -1.0)
    df = set_value(df, 50, "critique", 0.5)
    found = [(p.column, p.rows) for p in frame_problems(df)]
    assert found == [("session", [20]), ("agent_ok", [30]), ("critique", [50]),
                     ("feedback", [40, 60])]
    with pytest.raises(SchemaError) as info:
        validate_frames(df)
    assert (info.value.column, info.value.rows) == found[0]


def test_frame_problems_judge_time_order_only_on_valid_times():
    df = good_frames()
    df.loc[10, "time"] = 0.5   # row 30 goes backwards ...
    df.loc[50, "time"] = -1.0  # ... but a negative time is reported instead
    assert [(p.column, p.rows) for p in frame_problems(df)] == [("time", [50])]
    df.loc[50, "time"] = 0.0
    assert [(p.column, p.rows) for p in frame_problems(df)] == [("time", [30])]


def test_frame_problems_stop_at_missing_columns():
    df = set_value(good_frames(), 30, "agent_ok", 7).drop(columns=["feedback"])
    assert [p.column for p in frame_problems(df)] == ["feedback"]
