"""Forward-chaining cross-validation of fit settings."""

import numpy as np
import pytest

import datasets
import optimo

FAST = dict(restarts=2, seed=0, bins=60, coarse_bins=None, max_ml_iter=60)


@pytest.fixture(scope="module")
def noisy_user():
    # trust that wanders far more than the thesis's sigma_t = 0.005 assumes
    params = datasets.synthetic.cohort_base().replace(sigma_t=0.04)
    user = datasets.sample_user(params, sessions=4, seed=8)
    return user.evidence


def test_held_out_likelihood_prefers_the_true_noise_scale(noisy_user):
    cv = optimo.cross_validate(noisy_user, {"thesis": {"sigma_t": 0.005},
                                            "true": {"sigma_t": 0.04}}, **FAST)
    assert cv.best == "true"
    table = cv.table()
    assert list(table.index) == ["true", "thesis"] and set(table["folds"]) == {3}


def test_each_fold_scores_the_next_session_from_the_past(noisy_user):
    cv = optimo.cross_validate(noisy_user, {"a": {"sigma_t": 0.04}}, first=2, **FAST)
    assert list(cv.scores["fold"]) == [2, 3]
    past, future = noisy_user.sessions(0, 3), noisy_user.sessions(3, 4)
    model = optimo.fit(past, sigma_t=0.04, **FAST)
    expected = model.filter(future, prior=model.filter(past).last).loglik
    assert cv.scores["loglik"].iloc[1] == pytest.approx(expected, rel=1e-9)
    assert cv.scores["steps"].iloc[1] == len(future)
    with pytest.raises(ValueError, match="first"):
        optimo.cross_validate(noisy_user, {"a": {}}, first=4)
    with pytest.raises(ValueError, match="candidates"):
        optimo.cross_validate(noisy_user, {})


def test_several_users_are_chained_alike():
    users = [u.evidence for u in datasets.sample_cohort(2, seed=4, sessions=3)]
    cv = optimo.cross_validate(users, {"pooled": {}}, first=2, **FAST)
    model = optimo.fit([u.sessions(0, 2) for u in users], **FAST)
    expected = sum(model.filter(u.sessions(2, 3), prior=model.filter(u.sessions(0, 2)).last)
                   .loglik for u in users)
    assert cv.scores["loglik"].iloc[0] == pytest.approx(expected, rel=1e-9)
    assert np.isfinite(cv.table()["per_step"].iloc[0])
