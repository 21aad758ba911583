"""Reader for the public hybrid trust-dynamics data set (VR-based participants) as frame logs.

The data set (MIT licence; see the README beside the data, e.g. ``../shared/data/hybrid-trust-vr``
next to a checkout of this repository) is one JSON list with an object per participant:
``human_id``, ``modality``, ``trust`` (n + 1 values in [0, 1]: the report before trial 1, then
one after each trial), and per trial ``state``, ``robot_observation``, ``robot_decision_making``,
``human_decision_making`` (integers) and ``task_result`` (+5 success, -5 failure). The task is
turn based: in each trial the robot advises a decision and the human makes the final one.

:func:`read_hybrid_trust` maps it onto the frame-log schema of :mod:`datasets.schema` with one
session per trial holding a single frame at time 0.0, so ``optimo.windows(frames, W)`` gives
exactly one step per trial for any W:

============ ==============================================================================
user         ``human_id``
session      trial number 1 .. n
agent_ok     1 when the robot's advice matched the true state (``robot_decision_making ==
             state``, the data set authors' "robot-state agreement")
intervening  1 when the human did not adopt the advice (``human_decision_making !=
             robot_decision_making``)
external     0
critique     empty (the study asked for none)
feedback     the trust reported after the trial
============ ==============================================================================

The schema has no place for the report made before trial 1; it is returned beside the frames
(:attr:`HybridTrustData.initial_trust`) so a model can start from it, together with one row per
trial holding the raw decisions and the task outcome (:attr:`HybridTrustData.trials`).

Measured on the copy described above (100 participants, 10 trials each): the robot's advice
matched the state in 53.7 % of the 1000 trials and was not adopted in 51.7 %; the task
succeeded exactly when the human's decision matched the state, in all 1000 trials; 16 of the
1100 trust values are not multiples of 0.05 (the data set's README calls such values imputed).
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .schema import SchemaError, validate_frames

log = logging.getLogger(__name__)

#: Per-trial integer fields of a participant, as named in the JSON.
DECISION_FIELDS = ("state", "robot_observation", "robot_decision_making", "human_decision_making")
#: Fields every participant must have.
REQUIRED_FIELDS = ("human_id", "trust", *DECISION_FIELDS, "task_result")


class HybridFormatError(SchemaError):
    """The JSON file does not have the documented shape.

    Attributes
    ----------
    path : Path
        The file.
    participant : object or None
        The ``human_id`` at fault (its position in the list when it has none usable).
    field : str or None
        The JSON field at fault; also :attr:`SchemaError.column`.
    """

    def __init__(self, path: Path, message: str, participant: object = None,
                 field: str | None = None, position: int | None = None) -> None:
        where = "" if participant is None else f"participant {participant!r}: "
        super().__init__(f"{path}: {where}{message}", column=field,
                         rows=[] if position is None else [position])
        self.path = path
        self.participant = participant
        self.field = field


@dataclass(frozen=True, eq=False)
class HybridTrustData:
    """The data set as frame logs, initial reports and a trial table.

    Attributes
    ----------
    frames : DataFrame
        Frame log in the schema of :mod:`datasets.schema` (validated): one row per
        (participant, trial), participants in file order, ``session`` = trial 1 .. n,
        ``time`` 0.0; columns mapped as in the module docstring.
    initial_trust : Series
        Trust reported before trial 1, float64, indexed by user (name ``initial_trust``).
    trials : DataFrame
        One row per (participant, trial), in the order of ``frames``: ``user``, ``modality``
        (empty when absent), ``trial``, the four :data:`DECISION_FIELDS` (int64),
        ``task_result`` and, as float64, ``robot_correct`` (= ``agent_ok``), ``advice_adopted``
        (= 1 - ``intervening``), ``task_success`` (``task_result > 0``), ``trust_before`` (the
        report before the trial) and ``trust_after`` (= ``feedback``).
    path : Path
        The file read.
    """

    frames: pd.DataFrame
    initial_trust: pd.Series
    trials: pd.DataFrame
    path: Path

    @property
    def users(self) -> list:
        """Participant labels in file order."""
        return list(self.initial_trust.index)


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x: object) -> bool:
    return (isinstance(x, (int, float)) and not isinstance(x, bool)) and math.isfinite(x)


def _json_path(path: str | os.PathLike) -> Path:
    path = Path(path)
    if path.is_dir():
        found = sorted(path.glob("*.json"))
        if len(found) != 1:
            raise HybridFormatError(path, f"a directory must hold exactly one .json file, "
                                          f"found {[p.name for p in found]}")
        return found[0]
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return path


def _participant(path: Path, j: int, obj: object, seen: dict) -> dict:
    """One participant's fields, checked; raises HybridFormatError naming it and the field."""
    if not isinstance(obj, dict):
        raise HybridFormatError(path, f"entry {j} must be a JSON object, got "
                                      f"{type(obj).__name__}", position=j)
    label = obj.get("human_id")
    if not ((isinstance(label, str) and label.strip()) or _is_int(label)):
        raise HybridFormatError(path, f"entry {j}: field 'human_id' must be a non-empty string "
                                      f"or an integer, got {label!r}", field="human_id",
                                position=j)
    who = label
    if label in seen:
        raise HybridFormatError(path, f"entry {j} repeats the human_id of entry {seen[label]}",
                                who, "human_id", j)
    seen[label] = j
    missing = [f for f in REQUIRED_FIELDS if f not in obj]
    if missing:
        raise HybridFormatError(path, f"missing field(s) {missing}", who, missing[0], j)
    for name in (*DECISION_FIELDS, "task_result", "trust"):
        if not isinstance(obj[name], list):
            raise HybridFormatError(path, f"field {name!r} must be a list, got "
                                          f"{type(obj[name]).__name__}", who, name, j)
    n = len(obj["state"])
    if n < 1:
        raise HybridFormatError(path, "field 'state' is empty: no trials", who, "state", j)
    for name in (*DECISION_FIELDS, "task_result"):
        if len(obj[name]) != n:
            raise HybridFormatError(path, f"field {name!r} has {len(obj[name])} values but "
                                          f"'state' has {n} (one per trial)", who, name, j)
    if len(obj["trust"]) != n + 1:
        raise HybridFormatError(path, f"field 'trust' has {len(obj['trust'])} values; "
                                      f"expected {n + 1} (one before trial 1, then one per "
                                      f"trial)", who, "trust", j)
    for name in DECISION_FIELDS:
        bad = [(t + 1, v) for t, v in enumerate(obj[name]) if not _is_int(v)]
        if bad:
            raise HybridFormatError(path, f"field {name!r} must hold integers; (trial, value) "
                                          f"{bad[:5]}", who, name, j)
    bad = [(t + 1, v) for t, v in enumerate(obj["task_result"]) if not (_is_number(v) and v)]
    if bad:
        raise HybridFormatError(path, f"field 'task_result' must hold non-zero numbers "
                                      f"(> 0 success, < 0 failure); (trial, value) {bad[:5]}",
                                who, "task_result", j)
    bad = [(t, v) for t, v in enumerate(obj["trust"]) if not (_is_number(v) and 0 <= v <= 1)]
    if bad:
        raise HybridFormatError(path, f"field 'trust' must hold numbers in [0, 1]; (position, "
                                      f"value) {bad[:5]} (position 0 is before trial 1)",
                                who, "trust", j)
    modality = obj.get("modality", "")
    if not isinstance(modality, str):
        raise HybridFormatError(path, f"field 'modality' must be a string, got {modality!r}",
                                who, "modality", j)
    return obj


def read_hybrid_trust(path: str | os.PathLike) -> HybridTrustData:
    """Read the hybrid trust-dynamics JSON into frame logs (see the module docstring).

    Parameters
    ----------
    path : str or path-like
        The JSON file, or a directory holding exactly one ``.json`` file.

    Returns
    -------
    HybridTrustData

    Raises
    ------
    FileNotFoundError
        When ``path`` does not exist.
    HybridFormatError
        (a :class:`datasets.SchemaError`) naming the file, the participant and the field, when
        the file is not JSON, not a non-empty list of participant objects, or a participant's
        fields are missing, of the wrong type or length, or out of range (a human_id twice, a
        non-integer decision, a zero task result, a trust value outside [0, 1]).
    """
    path = _json_path(path)
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except json.JSONDecodeError as err:
        raise HybridFormatError(path, f"not valid JSON: {err.msg} at line {err.lineno} column "
                                      f"{err.colno}") from None
    except UnicodeDecodeError as err:
        raise HybridFormatError(path, f"not UTF-8 text ({err.reason})") from None
    if not isinstance(data, list) or not data:
        raise HybridFormatError(path, f"must hold a non-empty JSON list of participants, got "
                                      f"{type(data).__name__}"
                                      f"{' (empty)' if isinstance(data, list) else ''}")
    seen: dict = {}
    rows = []
    initial = {}
    for j, obj in enumerate(data):
        obj = _participant(path, j, obj, seen)
        user, trust = obj["human_id"], obj["trust"]
        initial[user] = float(trust[0])
        for t in range(len(obj["state"])):
            robot, human = obj["robot_decision_making"][t], obj["human_decision_making"][t]
            rows.append({
                "user": user, "modality": obj.get("modality", ""), "trial": t + 1,
                **{name: obj[name][t] for name in DECISION_FIELDS},
                "task_result": float(obj["task_result"][t]),
                "robot_correct": float(robot == obj["state"][t]),
                "advice_adopted": float(human == robot),
                "task_success": float(obj["task_result"][t] > 0),
                "trust_before": float(trust[t]), "trust_after": float(trust[t + 1]),
            })
    trials = pd.DataFrame(rows)
    trials = trials.astype({name: "int64" for name in ("trial", *DECISION_FIELDS)})
    frames = validate_frames(pd.DataFrame({
        "user": trials["user"], "session": trials["trial"], "time": 0.0,
        "agent_ok": trials["robot_correct"], "intervening": 1.0 - trials["advice_adopted"],
        "external": 0.0, "critique": float("nan"), "feedback": trials["trust_after"],
    }))
    initial_trust = pd.Series(initial, name="initial_trust", dtype=float)
    log.info("read %d participants, %d trials from %s", len(initial), len(trials), path)
    return HybridTrustData(frames=frames, initial_trust=initial_trust, trials=trials, path=path)


#: The same reader under the name of the task brief (``datasets.read_hybrid_vr``).
read_hybrid_vr = read_hybrid_trust
