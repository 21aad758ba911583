"""Personalisation that generalises: held-out scores against the true parameters (§5.3.1).

Three cohorts of five users, each user trained on sessions 1-5 and predicting 6-10: one from the
project's sampler (datasets.sample_cohort), one from the independently written sampler of
independent_sampler.py, and one whose trust is not OPTIMo's at all (Beta reputation,
datasets.sample_reputation_cohort). The bounds are looser than the averages measured on larger
cohorts (README), so that they hold on these few users; maximum likelihood without a population
misses them (its rmse_f gap on the same kind of cohorts was 0.04-0.07 and it gave observed
outcomes probability 0).
"""

import numpy as np
import pytest

import datasets
import optimo

import independent_sampler

USERS = 5


def _split(ev):
    return ev.sessions(0, 5), ev.sessions(5, 10)


def _cohort(source):
    if source == "model":
        users = datasets.sample_cohort(USERS, seed=41)
        return {u.user: (*_split(u.evidence), u.params) for u in users}
    if source == "independent":
        users = independent_sampler.sample_cohort(USERS, seed=42)
        return {f"i{j}": (*_split(ev), params) for j, (params, ev, _) in enumerate(users)}
    users = datasets.sample_reputation_cohort(USERS, seed=43)
    return {u.user: (*_split(u.evidence), None) for u in users}


ALL = ["model", "independent", "reputation"]
IN_MODEL = ["model", "independent"]


@pytest.fixture(scope="module")
def fitted(request):
    users = _cohort(request.param)
    # in this process: the suite's two workers already keep both cores busy
    fit = optimo.fit_cohort({u: v[0] for u, v in users.items()}, restarts=4)
    scores = {}
    for user, (train, test, truth) in users.items():
        models = {"cohort": fit.models[user], "alone": fit.alone[user], "pooled": fit.pooled}
        if truth is not None:
            models["truth"] = optimo.OPTIMo(truth)
        scores[user] = {name: optimo.evaluate(m, train, test) for name, m in models.items()}
        last = train.f[~np.isnan(train.f)][-1]
        scores[user]["persistence"] = float(np.sqrt(np.nanmean((test.f - last) ** 2)))
    return request.param, users, fit, scores


def _mean(scores, model, name):
    return float(np.mean([getattr(s[model], name) for s in scores.values()]))


@pytest.mark.parametrize("fitted", ALL, indirect=True)
def test_no_fit_or_evaluation_fails_and_no_outcome_is_impossible(fitted):
    _, _, fit, scores = fitted
    for per_user in scores.values():
        for name, ev in per_user.items():
            if name == "persistence":
                continue
            assert not ev.impossible, name
            for value in (ev.logloss_i, ev.logloss_c, ev.crps_f, ev.rmse_f):
                assert np.isfinite(value)
    assert fit.summary["converged"] and fit.population.users == USERS


@pytest.mark.parametrize("fitted", IN_MODEL, indirect=True)
def test_in_model_cohorts_predict_almost_as_well_as_the_truth(fitted):
    _, _, _, scores = fitted
    truth_i, truth_f = _mean(scores, "truth", "acc_i"), _mean(scores, "truth", "rmse_f")
    assert truth_i - _mean(scores, "cohort", "acc_i") < 0.05
    assert _mean(scores, "cohort", "rmse_f") - truth_f < 0.05
    assert _mean(scores, "alone", "rmse_f") - truth_f < 0.07
    assert _mean(scores, "cohort", "logloss_i") < _mean(scores, "truth", "logloss_i") + 0.1


@pytest.mark.parametrize("fitted", ["reputation"], indirect=True)
def test_out_of_model_beats_persistence(fitted):
    _, _, _, scores = fitted
    persistence = np.mean([s["persistence"] for s in scores.values()])
    assert _mean(scores, "cohort", "rmse_f") < persistence
    assert _mean(scores, "alone", "rmse_f") < persistence


@pytest.mark.parametrize("fitted", IN_MODEL, indirect=True)
def test_population_centre_lies_among_the_users(fitted):
    _, users, fit, _ = fitted
    true_u = np.stack([optimo.population.to_natural(v[2].vector()) for v in users.values()])
    se = np.array(fit.population.summary["mean_se"])
    # the drift and intervention weights, which every user's data inform
    for j in range(7):
        gap = abs(fit.population.mean[j] - true_u[:, j].mean())
        assert gap < 4 * se[j] + 0.5 * true_u[:, j].std(), optimo.PERSONAL[j]


@pytest.mark.parametrize("fitted", ["model"], indirect=True)
def test_a_new_user_starts_better_from_a_population(fitted):
    # two sessions of a new supervisor, personalised against the cohort's population or
    # without one, predicting the eight sessions that follow
    _, _, fit, _ = fitted
    new = datasets.sample_cohort(USERS + 6, seed=41)[USERS:]
    with_pop, without = [], []
    for user in new:
        train, test = user.evidence.sessions(0, 2), user.evidence.sessions(2, 10)
        with_pop.append(optimo.evaluate(optimo.fit(train, population=fit.population,
                                                   restarts=4), train, test))
        without.append(optimo.evaluate(optimo.fit(train, population=None, restarts=4),
                                       train, test))
    for name in ("rmse_f", "crps_f", "logloss_i"):
        a = np.mean([getattr(e, name) for e in with_pop])
        b = np.mean([getattr(e, name) for e in without])
        assert a < b, name
