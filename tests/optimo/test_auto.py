"""The automatic choice: it sees the training sessions only, chooses by the inner fold's errors,
says why in words computed from them; the spread rule; shared candidates."""

import numpy as np
import pandas as pd
import pytest

import datasets
import optimo
from optimo.auto import FAMILIES, choice_reason, choose
from optimo.cohort import inner_split, spread_by_rule

FAST = dict(restarts=2, bins=40, coarse_bins=20)


@pytest.fixture(scope="module")
def cohort():
    users = datasets.sample_cohort(5, seed=7, sessions=6, session_s=30.0)
    return {u.user: u.evidence for u in users}


def test_choose_takes_the_least_error_and_ties_go_to_the_simpler():
    errors = {("thesis", "pooled"): (np.array([1.0, 2.0]), 4),
              ("adv", "cohort"): (np.array([0.5, 1.0]), 4),
              ("rev", "pooled"): (np.array([0.5, 1.0]), 4)}
    (family, mode), table = choose(errors)
    assert (family, mode) == ("rev", "pooled")          # tie with adv/cohort: simpler wins
    assert table.loc[("adv", "cohort"), "rmse"] == pytest.approx(np.sqrt(1.5 / 4))
    assert table["chosen"].sum() == 1
    reason = choice_reason(table)
    assert reason.startswith("rev family, pooled: held-out rmse_f 0.6124")
    assert "0.6124 for the next best (adv, cohort)" in reason


def test_the_spread_rule_takes_a_narrower_spread_within_one_standard_error():
    base = np.array([1.0, 1.0, 1.0, 1.0])
    scores = {"reports": 8, "errors": {0.0: base + 0.5, 0.1: base + 1.0, 0.25: base,
                                       0.5: base - 0.02}}
    # 0.5 is best by 0.08 in total, but the per-user differences have no spread: the
    # standard error is 0, so the best stands
    assert spread_by_rule(scores)[0] == 0.5
    noisy = dict(scores, errors={**scores["errors"],
                                 0.5: base + np.array([-0.5, 0.4, -0.3, 0.3])})
    # now 0.5's lead over 0.25 (0.1 in total) is within its standard error (0.87), and 0.1's
    # deficit (4.1) is not: 0.25 it is
    chosen, info = spread_by_rule(noisy)
    assert chosen == 0.25 and info["best"] == 0.5 and info["rule"] == "one standard error"
    assert info["rmse"]["0.25"] == pytest.approx(np.sqrt(4.0 / 8))


def test_the_inner_fold_fits_the_first_half_and_forecasts_the_rest(cohort):
    users = list(cohort)
    inner, held, scored = inner_split(cohort, users)
    for n, u in enumerate(users):
        ids = list(cohort[u].session_ids)
        assert list(inner[n].session_ids) == ids[:3] and list(held[n].session_ids) == ids[3:]
    last = inner_split(cohort, users, fold="last")
    assert all(list(h.session_ids) == list(cohort[u].session_ids)[-1:]
               for u, h in zip(users, last[1]))
    assert scored == list(range(len(users)))


def test_fit_auto_chooses_from_its_table_and_fits_the_choice(cohort):
    fit = optimo.fit_auto(cohort, seed=0, families={"thesis": FAMILIES["thesis"],
                                                    "rev": FAMILIES["rev"]},
                          modes=("pooled", "cohort"), **FAST)
    table = fit.scores
    assert set(table.index) == {("thesis", "pooled"), ("thesis", "cohort"), ("rev", "pooled"),
                                ("rev", "cohort")}
    best = table["rmse"].idxmin()
    assert (fit.family, fit.mode) == best and table.loc[best, "chosen"]
    assert set(fit.models) == set(cohort)
    assert f"{table.loc[best, 'rmse']:.4f}" in fit.reason
    with pytest.raises(ValueError, match="modes"):
        optimo.fit_auto(cohort, modes=("everything",))


def test_the_comparisons_auto_never_reads_the_test_sessions():
    # the same training sessions with other test reports: the same choice, scores and models
    from analysis.baselines.optimo_models import FAMILIES as SUFFIXED
    from analysis.baselines.optimo_models import OPTIMoAuto, OPTIMoFits
    from analysis.compare import split_frames

    users = datasets.sample_cohort(4, seed=3, sessions=6, session_s=30.0)
    frames = pd.concat([u.frames for u in users], ignore_index=True)
    altered = frames.copy()
    test = altered["session"] >= 4
    seen = test & altered["feedback"].notna()
    altered.loc[seen, "feedback"] = np.random.default_rng(0).uniform(0, 1, int(seen.sum()))
    outcomes = []
    for data in (frames, altered):
        splits, _ = split_frames(data, 4)
        fits = {("thesis" if k == "" else k): OPTIMoFits("fine", seed=0, **FAST, **v)
                for k, v in SUFFIXED.items() if k in ("", "adv")}
        auto = OPTIMoAuto(fits, modes=("pooled", "cohort")).fit(splits)
        outcomes.append((auto.choice, auto.scores,
                         {s.user: auto.model(s.user).params for s in splits}))
    (c1, t1, m1), (c2, t2, m2) = outcomes
    assert c1 == c2 and m1 == m2
    pd.testing.assert_frame_equal(t1, t2)


def test_fit_with_a_family_by_name_is_fit_with_its_options(cohort):
    ev = cohort["u00"]
    named = optimo.fit(ev, family="rev", seed=0, **FAST)
    spelled = optimo.fit(ev, seed=0, **FAST, **FAMILIES["rev"])
    assert named.params == spelled.params
    assert named.summary["family"] == {"family": "rev", "reason": "given"}
    with pytest.raises(ValueError, match="sets w_tr"):
        optimo.fit(ev, family="rev", w_tr=0.1, **FAST)
    with pytest.raises(ValueError, match="family must be"):
        optimo.fit(ev, family="reverting", **FAST)


def test_fit_auto_for_one_user_chooses_by_forecasting_its_later_sessions(cohort):
    ev = cohort["u01"]
    model = optimo.fit(ev, family="auto", seed=0, **FAST)
    chosen = model.summary["family"]
    # the scores, recomputed through the public API: each family fitted to the first three
    # of the six sessions forecasts the reports of the last three from its last belief
    inner, held = ev.sessions(0, 3), ev.sessions(3)
    seen = np.isfinite(held.f)
    rmse = {}
    for name in FAMILIES:
        m = optimo.fit(inner, family=name, seed=0, **FAST)
        pred = m.predict(held, "f", prior=m.filter(inner).last)
        rmse[name] = float(np.sqrt(np.mean((pred.probs[seen] @ pred.outcomes
                                            - held.f[seen]) ** 2)))
    assert chosen["rmse"] == pytest.approx(rmse, rel=1e-9)
    assert chosen["family"] == min(rmse, key=rmse.get)
    assert f"{rmse[chosen['family']]:.4f}" in chosen["reason"]
    # and the chosen family is then fitted to all six sessions
    again = optimo.fit(ev, family=chosen["family"], seed=0, **FAST)
    assert model.params == again.params


def test_fit_auto_falls_back_to_the_thesis_family_without_a_fold(cohort):
    one = cohort["u02"].sessions(0, 1)
    model = optimo.fit(one, family="auto", seed=0, **FAST)
    assert model.summary["family"]["family"] == "thesis"
    assert "nothing to choose by" in model.summary["family"]["reason"]
    assert model.params == optimo.fit(one, seed=0, **FAST).params
