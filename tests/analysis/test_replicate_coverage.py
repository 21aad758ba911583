"""The aerial coverage study (§3.3) on a tiny simulated cohort: the runner's logs, their
determinism across jobs, and the report section's statistics recomputed from the logged
per-session table with direct calls of analysis.stats."""

import math

import numpy as np
import pandas as pd
import pytest

import datasets
from analysis import stats
from analysis.replicate import write_report
from analysis.replicate.coverage import analyse
from datasets.studies.coverage import CoverageLogs, CoverageProtocol, run

pytest.importorskip("matplotlib")

AGENTS = ("const", "apex_bb", "apex_wb", "manual")
LABEL = {"const": "CONST", "apex_bb": "APEX_BB", "apex_wb": "APEX_WB", "manual": "MANUAL"}
# the directions of §3.3.3, written out here rather than imported from the code under test
SESSION_METRICS = {"coverage": "max", "mean_distance": "min", "failure_ratio": "min",
                   "intervention_ratio": "min", "preference": "max"}
SEGMENT_METRICS = {m: d for m, d in SESSION_METRICS.items() if m != "preference"}
SCOPES = ("session", "highway", "forest_path", "coastline")
TINY = CoverageProtocol(supervisors=3, seconds=12.0)


@pytest.fixture(scope="module")
def logs():
    return run(TINY, seed=3, jobs=1, progress=None)


@pytest.fixture(scope="module")
def section(logs, tmp_path_factory):
    out = tmp_path_factory.mktemp("coverage_report")
    return out, analyse(logs, out)


# -- protocol -------------------------------------------------------------------------------------
def test_protocol_presets_and_validation():
    full = CoverageProtocol.full()
    assert (full.supervisors, full.seconds, full.agents) == (15, 180.0, AGENTS)
    assert math.isclose(full.course_length, 1.05 * 5.0 * 180.0)
    quick = CoverageProtocol.quick()
    assert quick.supervisors < full.supervisors and quick.seconds < full.seconds
    d = quick.to_dict()
    assert d["supervisors"] == quick.supervisors and d["agents"] == list(AGENTS)
    with pytest.raises(ValueError, match="seconds"):
        CoverageProtocol(seconds=5.0)           # a 26 m course cannot hold three segments
    with pytest.raises(ValueError, match="unknown"):
        CoverageProtocol(agents=("const", "nobody"))
    with pytest.raises(ValueError, match="supervisors"):
        CoverageProtocol(supervisors=1)


# -- runner ---------------------------------------------------------------------------------------
def test_logs_shape_and_content(logs, tmp_path):
    assert isinstance(logs, CoverageLogs)
    s = logs.sessions
    assert len(s) == TINY.supervisors * len(AGENTS)
    users = sorted(s["user"].unique())
    assert users == ["p01", "p02", "p03"]
    archetypes = s.groupby("user")["archetype"].first().tolist()
    assert archetypes == list(TINY.archetypes[:3])          # archetypes taken in turn
    for _, g in s.groupby("user"):
        assert sorted(g["agent"]) == sorted(AGENTS)          # every agent once
        assert sorted(g["order"]) == [1, 2, 3, 4]
    # random order per person: not everyone flies the agents in the same order
    orders = {tuple(g.sort_values("order")["agent"]) for _, g in s.groupby("user")}
    assert len(orders) > 1
    for col in ("coverage", "failure_ratio", "intervention_ratio", "rating"):
        assert s[col].between(0.0, 1.0).all(), col
    assert (s["mean_distance"] >= 0).all()
    assert set(s["preference"]) <= {1.0, 2.0, 3.0, 4.0, 5.0}
    np.testing.assert_array_equal(s["preference"], 1 + np.round(4 * s["rating"]))
    assert (s.loc[s["agent"] == "manual", "intervention_ratio"] == 1.0).all()
    for seg in ("highway", "forest_path", "coastline"):
        for m in SEGMENT_METRICS:
            assert f"{seg}_{m}" in s.columns
        assert (s[f"{seg}_n_frames"] > 0).all()

    f = logs.frames
    assert list(f.columns[:8]) == ["user", "session", "time", "agent_ok", "intervening",
                                   "external", "critique", "feedback"]
    assert {"agent", "order"} <= set(f.columns)
    assert (f["session"] == f["order"]).all()
    # frames and session rows describe the same sessions: the intervention ratio and the
    # failure ratio are the frame log's means, the feedback is the last frame's report
    by = f.groupby(["user", "agent"])
    merged = s.set_index(["user", "agent"])
    np.testing.assert_allclose(by["intervening"].mean().reindex(merged.index),
                               merged["intervention_ratio"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(1 - by["agent_ok"].mean().reindex(merged.index),
                               merged["failure_ratio"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(by["feedback"].last().reindex(merged.index), merged["feedback"])
    assert (by["time"].max() < TINY.seconds).all()

    path = tmp_path / "frames.csv"
    datasets.write_frames(f, path)
    back = datasets.read_frames(path)
    assert len(back) == len(f)
    pd.testing.assert_frame_equal(back[["agent", "order"]], f[["agent", "order"]],
                                  check_dtype=False)
    np.testing.assert_allclose(back["time"], f["time"])
    np.testing.assert_array_equal(back["intervening"], f["intervening"])


def test_same_seed_same_logs_any_jobs():
    small = CoverageProtocol(supervisors=2, seconds=12.0, agents=("const", "apex_bb"))
    one = run(small, seed=5, jobs=1, progress=None)
    two = run(small, seed=5, jobs=2, progress=None)
    pd.testing.assert_frame_equal(one.sessions, two.sessions)
    pd.testing.assert_frame_equal(one.frames, two.frames)
    other = run(small, seed=6, jobs=1, progress=None)
    assert not one.sessions["intervention_ratio"].equals(other.sessions["intervention_ratio"])


# -- analysis against direct calls ------------------------------------------------------------
def _long_table(sessions, scope):
    metrics = SESSION_METRICS if scope == "session" else SEGMENT_METRICS
    cols = {m: (m if scope == "session" else f"{scope}_{m}") for m in metrics}
    t = pd.DataFrame({"user": sessions["user"], "agent": sessions["agent"].map(LABEL)})
    for m, c in cols.items():
        t[m] = sessions[c].astype(np.float64)
    bad = t.loc[t[list(metrics)].isna().any(axis=1), "user"].unique()
    return t[~t["user"].isin(bad)], metrics


@pytest.mark.parametrize("part", ["scopes", "trackers_only"])
def test_statistics_equal_direct_calls(logs, section, part):
    _, sec = section
    for scope in SCOPES:
        got = sec.numbers[part][scope]
        table, metrics = _long_table(logs.sessions, scope)
        if part == "trackers_only":
            table = table[table["agent"] != "MANUAL"]
        rt = stats.rank_table(table, "user", "agent", metrics)
        fr = stats.friedman(rt)
        nm = stats.nemenyi(rt, 0.05)
        ky = stats.kemeny_young(rt)
        assert got["n_people"] == table["user"].nunique()
        for a, v in fr.mean_ranks.items():
            assert got["mean_ranks"][a] == pytest.approx(v, abs=1e-12), (scope, a)
        for m in metrics:
            for a, v in rt.mean_ranks_by_metric.loc[m].items():
                assert got["mean_ranks_by_metric"][m][a] == pytest.approx(v, abs=1e-12)
            try:
                f_m = stats.friedman(rt.for_metric(m))
                assert got["friedman_by_metric"][m]["pvalue"] == pytest.approx(f_m.pvalue)
            except ValueError:
                assert math.isnan(got["friedman_by_metric"][m]["pvalue"])
        assert got["friedman"]["statistic"] == pytest.approx(fr.statistic, rel=1e-12)
        assert got["friedman"]["pvalue"] == pytest.approx(fr.pvalue, rel=1e-12)
        assert got["friedman"]["n_blocks"] == len(table["user"].unique()) * len(metrics)
        assert got["nemenyi"]["cd"] == pytest.approx(nm.cd, rel=1e-12)
        assert got["nemenyi"]["cliques"] == [list(c) for c in nm.cliques]
        assert got["kemeny_young"]["orderings"] == [list(o) for o in ky.orderings]
        assert got["order"] == list(fr.mean_ranks.sort_values(kind="stable").index)
    # the mean-rank table shows the same numbers
    ranks = dict(sec.tables)[next(c for c, _ in sec.tables if c.startswith("Mean ranks"))]
    row = ranks[(ranks["scope"] == "session-wide") & (ranks["metric"] == "all (pooled)")]
    for a in LABEL.values():
        assert float(row[a].iloc[0]) == pytest.approx(sec.numbers["scopes"]["session"]
                                                      ["mean_ranks"][a])


def test_comparisons_follow_the_numbers(section):
    _, sec = section
    by = {c.quantity: c for c in sec.comparisons}
    mr = {s: sec.numbers["scopes"][s]["mean_ranks"] for s in SCOPES}
    c = by["coastline: APEX_WB and APEX_BB both ahead of CONST"]
    assert c.agrees == (mr["coastline"]["APEX_WB"] < mr["coastline"]["CONST"] and
                        mr["coastline"]["APEX_BB"] < mr["coastline"]["CONST"])
    c = by["session-wide: MANUAL ranks last"]
    assert c.agrees == (max(mr["session"], key=mr["session"].get) == "MANUAL")
    c = by["session-wide: Friedman p (pooled metric blocks)"]
    assert c.ours == pytest.approx(sec.numbers["scopes"]["session"]["friedman"]["pvalue"])
    assert c.agrees == (c.ours < 0.05)
    c = by["session-wide mean-rank order, best first"]
    assert c.thesis == "APEX_WB > CONST > APEX_BB > MANUAL"
    assert c.agrees == (sec.numbers["scopes"]["session"]["order"]
                        == ["APEX_WB", "CONST", "APEX_BB", "MANUAL"])


def test_section_has_every_piece(section):
    out, sec = section
    assert sec.key == "apex_coverage"
    assert len(sec.tables) >= 3
    for caption, df in sec.tables:
        assert isinstance(df, pd.DataFrame) and len(df) > 0, caption
    assert len(sec.figures) == 4
    for _, rel in sec.figures:
        png = out / rel
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(sec.comparisons) >= 10
    for c in sec.comparisons:
        assert c.source.startswith("Figure 3-5"), c
        assert c.thesis is not None and isinstance(c.agrees, bool), c
    off = [c.quantity for c in sec.comparisons if c.agrees is False]
    joined = " ".join(sec.notes)
    for q in off:
        assert q in joined                               # every disagreement is named
    assert all(c.note for c in sec.comparisons if c.agrees is False)
    files = write_report(out, [sec], {"mode": "tiny", "seed": 3, "seconds": 1.0, "jobs": 1})
    assert "apex_coverage" in files["results"].read_text()
    assert "Figure 3-5d" in files["report"].read_text()
