"""The hybrid trust-dynamics (VR) reader, against the JSON read here with the json module.

The data lives beside the repository (``../shared/data/hybrid-trust-vr``) and is never copied into
it; the tests that need it skip when it is absent. The values of participants 0 and 1 below were
checked by hand against the file; the rest are computed here from the raw JSON with plain Python.
"""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from datasets import SchemaError, validate_frames
from datasets.hybrid_vr import HybridFormatError, read_hybrid_trust, read_hybrid_vr
from optimo.evidence import windows

DATA_DIR = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "hybrid-trust-vr"
DATA = DATA_DIR / "VR_Based_data.json"
needs_data = pytest.mark.skipif(not DATA.is_file(), reason=f"data set not found at {DATA}")

# Read off the file by eye: agent_ok = robot == state, intervening = human != robot.
HAND = {
    "participant_0": {
        "trust": [0.6, 0.55, 0.45, 0.25, 0.15, 0.08875124156475067, 0.2, 0.15, 0.25, 0.35,
                  0.25],
        "agent_ok": [0, 0, 0, 0, 0, 1, 0, 1, 1, 0],
        "intervening": [0, 0, 1, 1, 1, 1, 1, 1, 1, 1],
        "task_success": [0, 0, 1, 1, 1, 0, 1, 0, 0, 1],
    },
    "participant_1": {
        "trust": [0.55, 0.6852959990501404, 0.65, 0.8, 0.9, 0.8, 0.75, 0.8, 0.85, 0.85, 0.85],
        "agent_ok": [1, 1, 1, 1, 0, 0, 1, 1, 1, 1],
        "intervening": [0, 0, 0, 0, 0, 0, 1, 1, 1, 1],
        "task_success": [1, 1, 1, 1, 0, 0, 0, 0, 0, 0],
    },
}


@pytest.fixture(scope="module")
def raw():
    with open(DATA, encoding="utf-8") as fh:
        return json.load(fh)


@pytest.fixture(scope="module")
def data():
    return read_hybrid_trust(DATA)


@needs_data
@pytest.mark.parametrize("user", sorted(HAND))
def test_hand_checked_participants(data, user):
    want = HAND[user]
    rows = data.frames[data.frames["user"] == user]
    assert rows["session"].tolist() == list(range(1, 11))
    np.testing.assert_array_equal(rows["agent_ok"], want["agent_ok"])
    np.testing.assert_array_equal(rows["intervening"], want["intervening"])
    np.testing.assert_array_equal(rows["feedback"], want["trust"][1:])
    assert data.initial_trust[user] == want["trust"][0]
    trials = data.trials[data.trials["user"] == user]
    np.testing.assert_array_equal(trials["task_success"], want["task_success"])
    ev = windows(data.frames, 3.0, user=user)
    assert len(ev) == 10
    np.testing.assert_array_equal(ev.p, want["agent_ok"])
    np.testing.assert_array_equal(ev.i, want["intervening"])
    np.testing.assert_array_equal(ev.f, want["trust"][1:])
    assert np.all(ev.e == 0) and np.all(np.isnan(ev.c))


@needs_data
def test_every_participant_matches_the_raw_json(data, raw):
    assert len(raw) == 100 and data.users == [p["human_id"] for p in raw]
    assert len(data.frames) == len(data.trials) == 1000
    agent_ok, interv, feedback, success, before = [], [], [], [], []
    for p in raw:
        for t in range(10):
            agent_ok.append(float(p["robot_decision_making"][t] == p["state"][t]))
            interv.append(float(p["human_decision_making"][t] != p["robot_decision_making"][t]))
            feedback.append(p["trust"][t + 1])
            before.append(p["trust"][t])
            success.append(float(p["task_result"][t] > 0))
    np.testing.assert_array_equal(data.frames["agent_ok"], agent_ok)
    np.testing.assert_array_equal(data.frames["intervening"], interv)
    np.testing.assert_array_equal(data.frames["feedback"], feedback)
    np.testing.assert_array_equal(data.trials["trust_after"], feedback)
    np.testing.assert_array_equal(data.trials["trust_before"], before)
    np.testing.assert_array_equal(data.trials["task_success"], success)
    np.testing.assert_array_equal(data.initial_trust.to_numpy(), [p["trust"][0] for p in raw])
    for name in ("state", "robot_observation", "robot_decision_making",
                 "human_decision_making"):
        np.testing.assert_array_equal(data.trials[name], [v for p in raw for v in p[name]])
        assert data.trials[name].dtype == np.int64
    # the rates the module docstring quotes
    assert sum(agent_ok) == 537 and sum(interv) == 517
    assert sum(abs(v * 20 - round(v * 20)) > 1e-9 for p in raw for v in p["trust"]) == 16


@needs_data
def test_frames_follow_the_schema_and_give_one_window_per_trial(data):
    pd.testing.assert_frame_equal(validate_frames(data.frames), data.frames)
    assert (data.frames["time"] == 0.0).all() and (data.frames["external"] == 0.0).all()
    assert data.frames["critique"].isna().all()
    for w in (0.5, 3.0, 150.0):
        ev = windows(data.frames, w, user="participant_57")
        assert len(ev) == 10 and ev.session.tolist() == list(range(1, 11))
    assert data.initial_trust.name == "initial_trust" and data.initial_trust.dtype == float


@needs_data
def test_directory_and_the_brief_s_name_read_the_same(data):
    again = read_hybrid_vr(DATA_DIR)
    pd.testing.assert_frame_equal(again.frames, data.frames)
    pd.testing.assert_frame_equal(again.trials, data.trials)
    assert again.path.resolve() == DATA.resolve()


# ---------------------------------------------------------------- validation (no data needed)

def participant(**changes):
    p = {"human_id": "p0", "modality": "VR-Based", "trust": [0.5, 0.6, 0.4],
         "state": [1, 0], "robot_observation": [1, 1], "robot_decision_making": [1, 1],
         "human_decision_making": [1, 0], "task_result": [5, 5]}
    p.update(changes)
    return {k: v for k, v in p.items() if v is not None}


def write(tmp_path, data, text=None):
    path = tmp_path / "study.json"
    path.write_text(json.dumps(data) if text is None else text, encoding="utf-8")
    return path


def test_a_small_file_by_hand(tmp_path):
    path = write(tmp_path, [participant(), participant(human_id=7, trust=[0, 1, 1],
                                                       task_result=[-5, 5])])
    d = read_hybrid_trust(path)
    np.testing.assert_array_equal(d.frames["agent_ok"], [1, 0, 1, 0])
    np.testing.assert_array_equal(d.frames["intervening"], [0, 1, 0, 1])
    np.testing.assert_array_equal(d.frames["feedback"], [0.6, 0.4, 1.0, 1.0])
    np.testing.assert_array_equal(d.trials["task_success"], [1, 1, 0, 1])
    assert d.users == ["p0", 7] and d.initial_trust.tolist() == [0.5, 0.0]


@pytest.mark.parametrize("changes,field,words", [
    ({"trust": [0.5, 0.6]}, "trust", "expected 3"),
    ({"trust": [0.5, 1.2, 0.4]}, "trust", "1.2"),
    ({"trust": [0.5, None, 0.4]}, "trust", "None"),
    ({"state": [1, "0"]}, "state", "'0'"),
    ({"human_decision_making": [True, 0]}, "human_decision_making", "True"),
    ({"robot_decision_making": [1]}, "robot_decision_making", "has 1 values"),
    ({"task_result": [5, 0]}, "task_result", "(2, 0)"),
    ({"task_result": [5, math.nan]}, "task_result", "nan"),
    ({"state": None}, "state", "missing"),
    ({"state": []}, "state", "no trials"),
    ({"trust": "high"}, "trust", "must be a list"),
    ({"modality": 3}, "modality", "3"),
])
def test_bad_fields_name_file_participant_and_field(tmp_path, changes, field, words):
    path = write(tmp_path, [participant(human_id="ok"), participant(human_id="p9", **changes)])
    with pytest.raises(HybridFormatError) as err:
        read_hybrid_trust(path)
    msg = str(err.value)
    assert "study.json" in msg and "'p9'" in msg and field in msg and words in msg, msg
    assert err.value.participant == "p9" and err.value.field == field
    assert err.value.rows == [1]
    assert isinstance(err.value, SchemaError)


@pytest.mark.parametrize("data,text,words", [
    (None, "[{\"human_id\": ", "not valid JSON"),
    ({"human_id": "p0"}, None, "non-empty JSON list"),
    ([], None, "(empty)"),
    ([participant(), participant()], None, "repeats the human_id of entry 0"),
    ([participant(human_id="")], None, "human_id"),
    ([participant(), 3], None, "entry 1 must be a JSON object"),
])
def test_bad_files_are_named(tmp_path, data, text, words):
    path = write(tmp_path, data, text)
    with pytest.raises(HybridFormatError, match="study.json") as err:
        read_hybrid_trust(path)
    assert words in str(err.value)


def test_missing_file_and_ambiguous_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.json"):
        read_hybrid_trust(tmp_path / "nothing.json")
    with pytest.raises(HybridFormatError, match="exactly one .json"):
        read_hybrid_trust(tmp_path)
