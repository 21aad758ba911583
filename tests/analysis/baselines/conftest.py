"""Hand-built frame logs and the cohorts the baseline tests run on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import datasets
from analysis.baselines.base import UserSplit

VR_DIR = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "hybrid-trust-vr"
FPS = 10.0


def build_log(sessions: list[dict], user: object = "u") -> pd.DataFrame:
    """A frame log with one session per dict of ``sessions``.

    Each dict holds ``ok`` (agent_ok per frame) and optionally ``intervening``, ``external``
    (per frame, default 0), ``critique`` ({frame: value}), ``feedback`` (reported on the last
    frame; None for no report) and extra per-frame columns under ``extra`` ({name: values}).
    Frame n of a session is at n / FPS seconds.
    """
    parts = []
    for s, spec in enumerate(sessions):
        ok = np.asarray(spec["ok"], dtype=float)
        n = ok.size
        crit = np.full(n, np.nan)
        for i, v in spec.get("critique", {}).items():
            crit[i] = v
        fb = np.full(n, np.nan)
        if spec.get("feedback") is not None:
            fb[-1] = spec["feedback"]
        part = pd.DataFrame({
            "user": user, "session": s, "time": np.arange(n) / FPS, "agent_ok": ok,
            "intervening": np.asarray(spec.get("intervening", np.zeros(n)), dtype=float),
            "external": np.asarray(spec.get("external", np.zeros(n)), dtype=float),
            "critique": crit, "feedback": fb})
        for name, values in spec.get("extra", {}).items():
            part[name] = np.asarray(values, dtype=float)
        parts.append(part)
    return datasets.validate_frames(pd.concat(parts, ignore_index=True))


def split_log(frames: pd.DataFrame, n_train: int, initial_f: float | None = None) -> UserSplit:
    """The first ``n_train`` sessions (in log order) train, the rest test."""
    order = list(pd.unique(frames["session"]))
    train = frames["session"].isin(order[:n_train])
    return UserSplit(user=frames["user"].iloc[0], train=frames[train], test=frames[~train],
                     initial_f=initial_f)


@pytest.fixture
def make_log():
    return build_log


@pytest.fixture
def make_split():
    return split_log


@pytest.fixture(scope="session")
def cohort_splits() -> list[UserSplit]:
    """``datasets.sample_cohort(6, seed=3)`` split at session 5."""
    return [split_log(u.frames, 5) for u in datasets.sample_cohort(6, seed=3)]


@pytest.fixture(scope="session")
def reputation_splits() -> list[UserSplit]:
    """Four Beta-reputation supervisors split at session 5."""
    return [split_log(u.frames, 5) for u in datasets.sample_reputation_cohort(4, seed=2)]


@pytest.fixture(scope="session")
def vr_splits() -> list[UserSplit]:
    """The hybrid VR data: trials 1-5 train, 6-10 test, the pre-trial report as initial_f."""
    if not VR_DIR.exists():
        pytest.skip("hybrid-trust-vr data set not present")
    data = datasets.read_hybrid_trust(VR_DIR)
    out = []
    for user, g in data.frames.groupby("user", sort=False):
        out.append(UserSplit(user=user, train=g[g["session"] <= 5], test=g[g["session"] > 5],
                             initial_f=float(data.initial_trust[user])))
    return out


def mean_rmse(model, splits: list[UserSplit]) -> float:
    """Mean over users of the RMSE of the point forecasts."""
    errs = []
    for s in splits:
        fc = model.predict(s)
        errs.append(np.sqrt(np.mean((fc.point - s.targets["feedback"].to_numpy()) ** 2)))
    return float(np.mean(errs))


@pytest.fixture
def rmse_of():
    return mean_rmse


def fit_and_check(model, splits: list[UserSplit]) -> list:
    """Fit ``model`` on ``splits`` and forecast each; every forecast has one finite point per
    target (in [0, 1] when scaled) and, when probabilistic, rows that are distributions."""
    model.fit(splits)
    out = []
    for s in splits:
        fc = model.predict(s)
        n = len(s.targets)
        assert fc.point.shape == (n,)
        assert np.all(np.isfinite(fc.point))
        if fc.scaled:
            assert np.all((fc.point >= 0) & (fc.point <= 1))
        if fc.probs is not None:
            assert fc.probs.shape == (n, 100)
            assert np.all(np.isfinite(fc.probs)) and np.allclose(fc.probs.sum(axis=1), 1)
        out.append(fc)
    return out


@pytest.fixture
def check_forecasts():
    return fit_and_check
