"""The out-of-model sampler: protocol, determinism, and each behaviour its docstring describes.

Trust is recomputed here frame by frame with a plain loop over the Beta-reputation recursion of
the module docstring (not the module's filter-based code), and every other check compares the
sampled behaviour with probabilities written out from that docstring. Each statistical check is
paired with an assertion that a plausible wrong model fails it, and runs on several seeds.
"""

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from datasets import read_frames, validate_frames, write_frames
from datasets.reputation import (
    ARCHETYPE_WEIGHTS,
    ARCHETYPES,
    GRIDS,
    ReputationParams,
    sample_reputation_cohort,
    sample_reputation_params,
    sample_reputation_user,
)
from datasets.synthetic import SyntheticUser
from optimo.evidence import windows
from optimo.params import Params


def assert_evidence_equal(a, b):
    pd.testing.assert_frame_equal(a.to_frame(), b.to_frame(), check_exact=True)


def brute_trust(frames, prm, fps, break_s):
    """τ on every frame and τ at each session's start, by a loop over the docstring's recursion."""
    dt = 1.0 / fps
    lam = 0.5 ** (dt / prm.half_life_s)
    m, pi = prm.prior_s, prm.propensity
    alpha = beta = 0.0
    tau, starts = [], []
    for j, (_, g) in enumerate(frames.groupby("session", sort=False)):
        if j > 0:
            alpha *= 0.5 ** (break_s / prm.half_life_s)
            beta *= 0.5 ** (break_s / prm.half_life_s)
        starts.append((alpha + m * pi) / (alpha + beta + m))
        for ok in g["agent_ok"]:
            alpha = lam * alpha + prm.success_gain * dt * ok
            beta = lam * beta + prm.failure_gain * dt * (1.0 - ok)
            tau.append((alpha + m * pi) / (alpha + beta + m))
    return np.array(tau), np.array(starts)


def per_session(frames, column):
    return [g[column].to_numpy() for _, g in frames.groupby("session", sort=False)]


@pytest.fixture(scope="module")
def typical():
    return sample_reputation_user(seed=3)


# ---------------------------------------------------------------- structure and determinism

def test_frames_follow_schema_and_shapes(typical):
    u = typical
    assert isinstance(u, SyntheticUser) and isinstance(u.params, ReputationParams)
    pd.testing.assert_frame_equal(validate_frames(u.frames), u.frames)
    assert set(u.frames["user"]) == {"r0"}
    assert u.frames["session"].unique().tolist() == list(range(10))
    assert len(u.frames) == 10 * 600
    np.testing.assert_array_equal(u.frames["time"], np.tile(np.arange(600) / 10.0, 10))
    assert_evidence_equal(u.evidence, windows(u.frames, 3.0))
    assert len(u.evidence) == 200 and u.trust.shape == (201,)
    assert np.all((u.trust > 0) & (u.trust < 1))
    has_f = u.frames["feedback"].notna().to_numpy()
    last = np.zeros(len(u.frames), dtype=bool)
    last[np.arange(1, 11) * 600 - 1] = True
    np.testing.assert_array_equal(has_f, last)
    for times in (g["time"].to_numpy()[g["critique"].notna().to_numpy()]
                  for _, g in u.frames.groupby("session")):
        assert 5.0 <= times[0] <= 10.1
        assert np.all((np.diff(times) >= 4.9) & (np.diff(times) <= 10.1))


def test_all_archetypes_sample_valid_logs_that_survive_csv(tmp_path):
    for j, prm in enumerate(ARCHETYPES.values()):
        u = sample_reputation_user(prm, seed=j, sessions=3, fps=7.0, session_s=10.0)
        validate_frames(u.frames)
        assert len(u.evidence) == 3 * 4  # 70 frames: windows [0,3) [3,6) [6,9) [9,10)
        path = tmp_path / f"{j}.csv"
        write_frames(u.frames, path)
        assert_evidence_equal(windows(read_frames(path), 3.0), u.evidence)


def test_same_seed_same_user_different_seed_differs():
    a = sample_reputation_user(seed=42, sessions=3)
    b = sample_reputation_user(seed=42, sessions=3)
    pd.testing.assert_frame_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.trust, b.trust)
    g = sample_reputation_user(seed=np.random.default_rng(42), sessions=3)
    pd.testing.assert_frame_equal(a.frames, g.frames)
    c = sample_reputation_user(seed=43, sessions=3)
    assert not a.frames["agent_ok"].equals(c.frames["agent_ok"])


def test_frames_do_not_depend_on_the_window_length():
    a = sample_reputation_user(seed=5, sessions=4, window_s=3.0)
    b = sample_reputation_user(seed=5, sessions=4, window_s=10.0)
    pd.testing.assert_frame_equal(a.frames, b.frames)
    assert len(b.evidence) == 4 * 6
    # the trust per window agrees where windows of both lengths end (30 s and 60 s)
    np.testing.assert_array_equal(a.trust[1:].reshape(4, 20)[:, [9, 19]],
                                  b.trust[1:].reshape(4, 6)[:, [2, 5]])


# ---------------------------------------------------------------- trust: Beta reputation

@pytest.mark.parametrize("seed,archetype,break_s", [(0, "typical", 30.0), (1, "cautious", 0.0),
                                                    (2, "lenient", 120.0),
                                                    (3, "micromanager", 30.0)])
def test_trust_is_beta_reputation_with_forgetting(seed, archetype, break_s):
    prm = ARCHETYPES[archetype]
    u = sample_reputation_user(prm, seed=seed, sessions=5, break_s=break_s)
    tau, _ = brute_trust(u.frames, prm, 10.0, break_s)
    assert u.trust[0] == prm.propensity
    np.testing.assert_allclose(u.trust[1:], tau[29::30], rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_trust_rises_over_flawless_windows_and_falls_over_failed_ones(seed):
    u = sample_reputation_user(seed=seed, fail_run_s=4.0)
    p, t = u.evidence.p, u.trust
    inside = np.ones(len(p), dtype=bool)
    inside[::20] = False  # a session's first window also holds the pause before it
    up, down = inside & (p == 1.0), inside & (p == 0.0)
    assert up.sum() >= 10 and down.sum() >= 5
    assert np.all(t[1:][up] > t[:-1][up])
    assert np.all(t[1:][down] < t[:-1][down])


def test_trust_of_a_flawless_robot_reaches_the_steady_state():
    prm = ReputationParams(propensity=0.3, half_life_s=20.0, prior_s=40.0)
    u = sample_reputation_user(prm, seed=0, sessions=1, session_s=600.0, session_fail=[0.0])
    dt = 0.1
    alpha = prm.success_gain * dt / (1.0 - 0.5 ** (dt / prm.half_life_s))  # geometric series
    expect = (alpha + prm.prior_s * prm.propensity) / (alpha + prm.prior_s)
    assert abs(u.trust[-1] - expect) < 1e-9
    assert expect < 0.95  # the prior still weighs: trust does not run to 1


def test_pause_between_sessions_relaxes_trust_toward_propensity():
    prm = ReputationParams(propensity=0.2)
    u = sample_reputation_user(prm, seed=1, sessions=2, session_fail=[0.0, 0.0], break_s=60.0)
    _, starts = brute_trust(u.frames, prm, 10.0, 60.0)
    end_first = u.trust[20]
    assert prm.propensity < starts[1] < end_first
    # after two half-lives the held evidence is a quarter of what it was
    m = prm.prior_s
    a_end = (end_first * m - m * prm.propensity) / (1.0 - end_first)  # β = 0 without failures
    assert abs(starts[1] - (a_end / 4 + m * prm.propensity) / (a_end / 4 + m)) < 1e-9


# ---------------------------------------------------------------- interventions

def start_events(u):
    """(frames eligible to start, did they start) over sessions, from the intervening column."""
    eligible, started = [], []
    for flag in per_session(u.frames, "intervening"):
        prev = np.concatenate([[0.0], flag[:-1]])
        eligible.append(prev == 0.0)
        started.append((prev == 0.0) & (flag == 1.0))
    return np.concatenate(eligible), np.concatenate(started)


def hazard(u, prm, delay):
    """P(take over on each frame | robot in control on the previous one), from the docstring."""
    tau, starts = brute_trust(u.frames, prm, 10.0, 30.0)
    out = []
    for s, ok in enumerate(per_session(u.frames, "agent_ok")):
        t = tau[s * ok.size:(s + 1) * ok.size]
        fail_seen = np.concatenate([np.zeros(delay), 1.0 - ok[:ok.size - delay]])
        t_seen = np.concatenate([np.full(delay, starts[s]), t[:t.size - delay]])
        rate = prm.base_rate * np.exp(prm.failure_boost * fail_seen
                                      + prm.distrust_boost * (1.0 - t_seen))
        out.append(1.0 - np.exp(-rate / 10.0))
    return np.concatenate(out)


def calibration_chi2(prob, hit, bins=10):
    edges = np.quantile(prob, np.linspace(0, 1, bins + 1))
    which = np.clip(np.searchsorted(edges, prob, side="right") - 1, 0, bins - 1)
    chi2, worst = 0.0, 0.0
    for b in range(bins):
        m = which == b
        obs, exp, var = hit[m].sum(), prob[m].sum(), (prob[m] * (1 - prob[m])).sum()
        chi2 += (obs - exp) ** 2 / max(var, 1e-12)
        worst = max(worst, abs(obs - exp) / (math.sqrt(var) + 1))
    return stats.chi2.sf(chi2, bins), worst


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_takeover_hazard_follows_failures_seen_after_the_delay_and_distrust(seed):
    prm = ReputationParams(reaction_s=1.0, base_rate=0.02, failure_boost=3.0,
                           distrust_boost=2.0)
    u = sample_reputation_user(prm, seed=seed, switch_rate=0.0, session_s=300.0)
    eligible, started = start_events(u)
    prob = hazard(u, prm, delay=10)[eligible]
    hit = started[eligible].astype(float)
    pvalue, worst = calibration_chi2(prob, hit)
    assert pvalue > 1e-3 and worst < 4
    # reacting without delay, or to trust alone, does not explain the starts
    assert calibration_chi2(hazard(u, prm, delay=0)[eligible], hit)[0] < 1e-6
    alone = hazard(u, prm.replace(failure_boost=0.0), delay=10)[eligible]
    assert calibration_chi2(alone, hit)[0] < 1e-6


def test_intervention_rate_is_higher_in_failing_windows_at_equal_trust():
    def excess(prm):
        """Pooled within-trust-bin difference of i between failing and flawless windows."""
        diffs, weights = [], []
        for seed in range(4):
            u = sample_reputation_user(prm, seed=seed, session_s=300.0, switch_rate=0.0)
            p, i, t = u.evidence.p, u.evidence.i, u.trust[1:]
            which = np.digitize(t, np.quantile(t, [0.2, 0.4, 0.6, 0.8]))
            for b in range(5):
                fail, good = (which == b) & (p <= 0.5), (which == b) & (p == 1.0)
                if fail.sum() >= 5 and good.sum() >= 5:
                    n = 1.0 / (1.0 / fail.sum() + 1.0 / good.sum())
                    diffs.append(i[fail].mean() - i[good].mean())
                    weights.append(n)
        w = np.array(weights)
        return np.average(diffs, weights=w), 0.5 / math.sqrt(w.sum())  # s.e. bound (var <= 1/4)

    diff, se = excess(ReputationParams())
    assert diff > 6 * se
    # with takeovers driven by trust only, failing windows are no more likely to see one
    diff0, se0 = excess(ReputationParams(failure_boost=0.0))
    assert diff0 < 2 * se0


def test_takeover_lengths_are_geometric_with_mean_hold():
    prm = ReputationParams(hold_s=1.5)
    p_end = 1.0 - math.exp(-1.0 / (prm.hold_s * 10.0))
    runs = []
    for seed in range(3):
        u = sample_reputation_user(prm, seed=seed, session_s=600.0)
        for flag in per_session(u.frames, "intervening"):
            edges = np.flatnonzero(np.diff(flag) != 0) + 1
            runs += [r.size for r in np.split(flag, edges)[1:-1] if r[0] == 1.0]
    se = math.sqrt(1 - p_end) / p_end / math.sqrt(len(runs))
    assert abs(np.mean(runs) - 1 / p_end) < 4 * se
    assert abs(np.mean(runs) - prm.hold_s * 10.0 * 2) > 10 * se  # not twice as long


@pytest.mark.parametrize("seed", [0, 1])
def test_task_switches_are_grabbed_after_the_reaction_delay(seed):
    prm = ReputationParams(base_rate=0.0, switch_grab=0.6, reaction_s=0.5, hold_s=0.5)
    u = sample_reputation_user(prm, seed=seed, session_s=600.0, switch_rate=0.2)
    grabbed = offered = 0
    for ext, flag in zip(per_session(u.frames, "external"), per_session(u.frames, "intervening")):
        prev = np.concatenate([[0.0], flag[:-1]])
        start = (prev == 0.0) & (flag == 1.0)
        seen = np.concatenate([np.zeros(5), ext[:-5]]) == 1.0
        assert not np.any(start & ~seen)  # with base_rate 0 only a seen switch starts one
        offered += np.sum(seen & (prev == 0.0))
        grabbed += np.sum(start)
    assert offered > 300
    assert abs(grabbed / offered - 0.6) < 4 * math.sqrt(0.24 / offered)


# ---------------------------------------------------------------- critiques

def critique_table(u, prm, dead_zone):
    """Counts of (intended, pressed) over answered prompts, intended from the docstring."""
    tau, starts = brute_trust(u.frames, prm, 10.0, 30.0)
    counts = np.zeros((3, 3))
    for s, crit in enumerate(per_session(u.frames, "critique")):
        t = tau[s * crit.size:(s + 1) * crit.size]
        at = np.flatnonzero(~np.isnan(crit))
        change = t[at] - np.concatenate([[starts[s]], t[at[:-1]]])
        meant = np.where(np.abs(change) > dead_zone, np.sign(change), 0.0)
        for a, b in zip(meant, crit[at]):
            counts[int(a) + 1, int(b) + 1] += 1
    return counts


def critique_probs(prm):
    """P(pressed | intended): rows intended -1, 0, +1; columns pressed -1, 0, +1."""
    probs = np.full((3, 3), (1 - prm.idle) * prm.misclick / 2)
    probs[np.diag_indices(3)] = (1 - prm.idle) * (1 - prm.misclick)
    probs[:, 1] += prm.idle
    return probs


def chi2_pvalue(counts, probs):
    """Goodness of fit of each intended row's pressed counts to its probabilities."""
    rows = counts.sum(axis=1) > 0
    expect = probs[rows] * counts[rows].sum(axis=1, keepdims=True)
    return stats.chi2.sf(((counts[rows] - expect) ** 2 / expect).sum(), 2 * rows.sum())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_critiques_are_the_sign_of_the_change_since_the_last_prompt(seed):
    prm = ReputationParams(dead_zone=0.015, misclick=0.1, idle=0.2)
    u = sample_reputation_user(prm, seed=seed, session_s=500.0)
    counts = critique_table(u, prm, prm.dead_zone)
    assert counts.sum() > 500 and np.all(counts.sum(axis=1) > 50)
    assert chi2_pvalue(counts, critique_probs(prm)) > 1e-3
    # ignoring the dead zone, or the idling bias, is rejected
    assert chi2_pvalue(critique_table(u, prm, 0.0), critique_probs(prm)) < 1e-6
    assert chi2_pvalue(counts, critique_probs(prm.replace(idle=0.0))) < 1e-6


def test_answer_rate_thins_prompts():
    full = sample_reputation_user(seed=9, session_s=300.0)
    half = sample_reputation_user(seed=9, session_s=300.0, answer_rate=0.5)
    n_full = full.frames["critique"].notna().sum()
    n_half = half.frames["critique"].notna().sum()
    assert abs(n_half / n_full - 0.5) < 4 * math.sqrt(0.25 / n_full)


# ---------------------------------------------------------------- feedback

@pytest.mark.parametrize("seed,grid", [(0, 0.1), (1, 0.25), (2, 0.05)])
def test_reports_lie_on_the_personal_grid(seed, grid):
    u = sample_reputation_user(ReputationParams(grid=grid), seed=seed, sessions=40,
                               session_s=20.0)
    f = u.frames["feedback"].dropna().to_numpy()
    assert f.size == 40 and np.all((f >= 0) & (f <= 1))
    np.testing.assert_allclose(f / grid, np.round(f / grid), rtol=0, atol=1e-9)
    assert np.unique(f).size >= 3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reports_are_anchored_and_remember_the_worst_moment(seed):
    prm = ReputationParams(grid=0.05, anchor=0.3, peak_end=0.5, report_sd=0.03)
    sessions = 400
    u = sample_reputation_user(prm, seed=seed, sessions=sessions, session_s=10.0, fps=5.0)
    tau, _ = brute_trust(u.frames, prm, 5.0, 30.0)
    tau = tau.reshape(sessions, 50)
    f = u.frames["feedback"].dropna().to_numpy()
    prev = np.concatenate([[prm.propensity], f[:-1]])
    x = np.column_stack([np.ones(sessions), tau[:, -1], tau.min(axis=1), prev])
    coef, *_ = np.linalg.lstsq(x, f, rcond=None)
    resid = f - x @ coef
    se = np.sqrt(np.diag(np.linalg.inv(x.T @ x)) * resid.var(ddof=4))
    a, pe = prm.anchor, prm.peak_end
    truth = np.array([0.0, (1 - a) * (1 - pe), (1 - a) * pe, a])
    assert np.all(np.abs(coef - truth) < 4 * se + 0.01), (coef, se)
    assert coef[3] > 6 * se[3] and coef[2] > 6 * se[2]  # anchoring and peak-end are there
    # noise of the report plus rounding to 0.05 (uniform error, variance 0.05^2 / 12)
    assert abs(resid.std() - math.hypot(0.03, 0.05 / math.sqrt(12))) < 0.005


# ---------------------------------------------------------------- cohorts and parameters

def test_cohort_is_deterministic_prefix_stable_and_valid():
    a = sample_reputation_cohort(4, seed=7, sessions=3)
    b = sample_reputation_cohort(2, seed=7, sessions=3)
    assert [u.user for u in a] == ["r00", "r01", "r02", "r03"]
    for x, y in zip(a[:2], b):
        assert x.params == y.params
        pd.testing.assert_frame_equal(x.frames, y.frames)
    assert len({u.params for u in a}) == 4
    frames = validate_frames(pd.concat([u.frames for u in a], ignore_index=True))
    assert_evidence_equal(windows(frames, 3.0, user="r02"), a[2].evidence)
    w10 = sample_reputation_cohort(2, seed=7, window_s=10.0, sessions=3)
    assert len(w10[0].evidence) == 3 * 6 and w10[0].window_s == 10.0


@pytest.mark.parametrize("seed", [1, 2])
def test_archetypes_differ_in_how_often_they_intervene(seed):
    rates = {}
    for name in ("micromanager", "lenient"):
        users = sample_reputation_cohort(4, seed=seed, weights={name: 1.0})
        assert {u.params.archetype for u in users} == {name}
        rates[name] = [np.mean(u.evidence.i) for u in users]
        assert all(0.0 < r < 1.0 for r in rates[name])
    assert min(rates["micromanager"]) > max(rates["lenient"])


def test_parameter_draws_follow_the_documented_distribution():
    rng = np.random.default_rng(0)
    n = 2000
    draws = [sample_reputation_params(rng, spread=0.3) for _ in range(n)]
    names = list(ARCHETYPE_WEIGHTS)
    obs = np.array([sum(d.archetype == a for d in draws) for a in names])
    exp = n * np.array([ARCHETYPE_WEIGHTS[a] for a in names])
    assert stats.chi2.sf(((obs - exp) ** 2 / exp).sum(), len(names) - 1) > 1e-3
    grids = np.array([sum(d.grid == g for d in draws) for g in GRIDS])
    assert stats.chi2.sf(((grids - n / 3) ** 2 / (n / 3)).sum(), 2) > 1e-3
    typ = [d for d in draws if d.archetype == "typical"]
    centre = ARCHETYPES["typical"]
    log_h = np.log([d.half_life_s / centre.half_life_s for d in typ])
    assert abs(log_h.mean()) < 4 * 0.3 / math.sqrt(len(typ))
    assert abs(log_h.std() - 0.3) < 0.03
    logit = np.log([d.propensity / (1 - d.propensity) for d in typ])
    assert abs(logit.std() - 0.3) < 0.03
    only = [sample_reputation_params(rng, weights={"lenient": 1.0}) for _ in range(5)]
    assert {d.archetype for d in only} == {"lenient"}
    kept = sample_reputation_params(rng, "cautious", spread=0.0)
    assert kept.replace(grid=ARCHETYPES["cautious"].grid) == ARCHETYPES["cautious"]


# ---------------------------------------------------------------- argument checks

@pytest.mark.parametrize("field,value", [("propensity", 1.0), ("propensity", 0.0),
                                         ("half_life_s", 0.0), ("failure_gain", -1.0),
                                         ("misclick", 1.5), ("grid", 0.3), ("grid", 0.0),
                                         ("anchor", 1.0), ("hold_s", math.inf),
                                         ("report_sd", math.nan), ("idle", "a lot")])
def test_bad_parameters_are_named(field, value):
    with pytest.raises(ValueError, match=field):
        ReputationParams(**{field: value})


@pytest.mark.parametrize("kwargs,name", [({"window_s": 0.05}, "window_s"),
                                         ({"sessions": 0}, "sessions"),
                                         ({"break_s": -1.0}, "break_s"),
                                         ({"answer_rate": 2.0}, "answer_rate"),
                                         ({"session_fail": [0.1]}, "session_fail"),
                                         ({"prompt_s": (0.0, 1.0)}, "prompt_s")])
def test_bad_arguments_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        sample_reputation_user(seed=0, **kwargs)


def test_wrong_parameter_types_and_cohort_arguments_are_rejected():
    with pytest.raises(TypeError, match="ReputationParams"):
        sample_reputation_user(Params())
    for key in ("user", "params"):
        with pytest.raises(ValueError, match=key):
            sample_reputation_cohort(2, **{key: 1})
    with pytest.raises(ValueError, match="unknown archetype"):
        sample_reputation_params(np.random.default_rng(0), "reckless")
    with pytest.raises(ValueError, match="weights"):
        sample_reputation_params(np.random.default_rng(0), weights={"typical": -1.0})
