"""Trust archetypes: the mixture EM on exact Gaussian pictures against a brute-force marginal,
recovery of sampled archetypes end to end, a new user's posterior, and the words."""

import numpy as np
import pytest
from scipy import stats

import datasets
import optimo
from datasets.synthetic import cohort_base, sample_params, sample_user
from optimo.archetypes import Mixture, _describe, _log_marginal, _mixture_em, _traits
from optimo.cohort import _Picture

N = len(optimo.PERSONAL)


def _two_kinds(seed: int, n: int = 60, gap: float = 4.0):
    # users whose log-likelihoods are exactly quadratic (precision c around y_j), their
    # parameters drawn from one of two centres that differ by ``gap`` in the first three
    # coordinates; the truth of each user is returned
    rng = np.random.default_rng(seed)
    hyper = optimo.Population(np.zeros(12), np.full(12, 3.0))
    centres = np.zeros((2, N))
    centres[1, :3] = gap
    kind = rng.integers(0, 2, n)
    tau, c = 0.4, 4.0
    u = centres[kind] + tau * rng.standard_normal((n, N))
    y = u + rng.standard_normal((n, N)) / np.sqrt(c)
    pictures = [_Picture(u=y[j], grad=np.zeros(N), curv=np.eye(N) * c, loglik=0.0)
                for j in range(n)]
    return pictures, kind, centres, hyper, tau, c


def test_log_marginal_is_the_gaussian_integral():
    # with a quadratic picture around y and precision c, the marginal under N(mu, tau^2) is
    # the density of y under N(mu, tau^2 + 1/c) (times the normaliser of the picture)
    rng = np.random.default_rng(0)
    y, c = rng.normal(size=N), rng.uniform(0.5, 3.0, N)
    pop = optimo.Population(rng.normal(size=12), rng.uniform(0.5, 2.0, 12))
    pic = _Picture(u=y, grad=np.zeros(N), curv=np.diag(c), loglik=0.0)
    want = np.sum(stats.norm.logpdf(y, pop.mean[:N], np.sqrt(pop.sd[:N] ** 2 + 1 / c))
                  + 0.5 * np.log(2 * np.pi / c))
    assert _log_marginal(pic, pop) == pytest.approx(want, rel=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mixture_em_recovers_two_kinds_and_bic_prefers_two(seed):
    pictures, kind, centres, hyper, tau, _ = _two_kinds(seed)
    free = np.ones(N, dtype=bool)
    rng = np.random.default_rng(seed)
    fits = {k: _mixture_em(pictures, k, hyper, free, rng) for k in (1, 2, 3)}
    n = len(pictures)
    bic = {k: -2 * ll + (k * 2 * N + k - 1) * np.log(n) for k, (_, ll) in fits.items()}
    assert min(bic, key=bic.get) == 2
    mixture = fits[2][0]
    # components recovered (in some order), memberships too
    means = np.stack([c.mean[:N] for c in mixture.components])
    order = np.argsort(means[:, 0])
    np.testing.assert_allclose(means[order], centres, atol=0.5)
    sd = np.stack([c.sd[:N] for c in mixture.components])
    assert np.all((sd > 0.5 * tau) & (sd < 2 * tau))
    resp = np.stack([mixture.responsibilities(p.u) for p in pictures])[:, order]
    assert np.mean(resp.argmax(axis=1) == kind) > 0.95
    assert abs(mixture.weights[order][1] - kind.mean()) < 0.1


def test_the_mixture_density_is_a_weighted_sum_with_its_gradient():
    rng = np.random.default_rng(3)
    comps = tuple(optimo.Population(rng.normal(size=12), rng.uniform(0.5, 2.0, 12))
                  for _ in range(3))
    mix = Mixture(comps, np.array([0.2, 0.5, 0.3]))
    u = rng.normal(size=(4, N))
    value, grad = mix.log_density(u)
    want = np.log(sum(w * np.exp(c.log_density(u)[0]) for w, c in zip(mix.weights, comps)))
    np.testing.assert_allclose(value, want, rtol=1e-12)
    h = 1e-6
    for j in range(N):
        e = np.zeros(N)
        e[j] = h
        fd = (mix.log_density(u + e)[0] - mix.log_density(u - e)[0]) / (2 * h)
        np.testing.assert_allclose(grad[:, j], fd, rtol=1e-6, atol=1e-8)
    with pytest.raises(ValueError, match="weights"):
        Mixture(comps, np.array([0.5, 0.5, 0.5]))


def test_words_are_computed_from_the_centres():
    quick = cohort_base().replace(w_tb=-0.03, w_tp=0.032)     # loses 0.03, gains 0.002
    slow = cohort_base().replace(w_tb=-0.002, w_tp=0.012)     # loses 0.002, gains 0.010
    traits = [_traits(p, 3.0) for p in (quick, slow)]
    assert traits[0]["loss_per_window"] == pytest.approx(0.03)
    assert traits[1]["gain_per_window"] == pytest.approx(0.010)
    words = _describe(traits, np.array([0.5, 0.5]))
    assert "quick to lose trust" in words[0] and "slow to gain trust" in words[0]
    assert "slow to lose trust" in words[1] and "quick to gain trust" in words[1]
    assert "+0.002" in words[0] and "-0.030" in words[0]
    one = _describe(traits[:1], np.array([1.0]))[0]
    assert one.startswith("the cohort's single archetype")


# ------------------------------------------------------------------------- end to end

#: Two kinds of supervisor: the cohort's centre, and one who loses trust five times as fast at
#: a failure and gains it slower, steps in at a higher trust and critiques less readily.
KINDS = {"steady": cohort_base(),
         "wary": cohort_base().replace(w_tb=-0.045, w_tp=0.05, w_ib=9.0, k_c=150.0)}


def _cohort(seed: int, per: int):
    users, truth = [], {}
    seeds = iter(np.random.SeedSequence(seed).spawn(2 * per + 2))
    for name, base in KINDS.items():
        for j in range(per):
            rng = np.random.default_rng(next(seeds))
            user = sample_user(sample_params(rng, base, 0.1), seed=rng, user=f"{name}{j}",
                               sessions=5, session_s=60.0)
            users.append(user)
            truth[user.user] = name
    return users, truth


def test_sampled_archetypes_are_recovered_and_a_new_user_is_placed():
    # Measured with these settings on seeds 11-14: 92, 83, 100 and 100 % of the users
    # assigned to their kind (with the default starting spread of 1, 58-92 %: the users'
    # fits under a narrower population blur the kinds on five reports a session).
    users, truth = _cohort(13, 6)
    train = {u.user: u.evidence for u in users}
    fit = optimo.fit_archetypes(train, k=2, restarts=3, seed=0, bins=100, coarse_bins=40,
                                rounds=3, spread=2.0)
    assert fit.summary["k"] == 2 and fit.membership.shape == (12, 2)
    best = fit.membership.to_numpy().argmax(axis=1)
    wary_users = np.array([truth[u] == "wary" for u in fit.membership.index])
    wary = int(np.bincount(best[wary_users], minlength=2).argmax())
    assert np.mean((best == wary) == wary_users) >= 0.9
    table = fit.archetypes()
    assert table.loc[wary, "loss_per_window"] > table.loc[1 - wary, "loss_per_window"]
    assert "quick to lose trust" in table.loc[wary, "description"]
    assert table.loc[wary, "members"] == [u for u, k in zip(fit.membership.index, best)
                                          if k == wary]
    # a new wary supervisor, two sessions: the posterior puts them with their kind
    rng = np.random.default_rng(113)
    new = sample_user(sample_params(rng, KINDS["wary"], 0.1), seed=rng, sessions=2,
                      session_s=60.0)
    post = fit.posterior(new.evidence)
    assert post.shape == (2,) and post.sum() == pytest.approx(1.0)
    assert post[wary] > 0.9
    model = fit.personalise(new.evidence)
    assert model.params.w_tb < table.loc[1 - wary, "w_tb"]


def test_bad_input_names_what_is_wrong():
    users = datasets.sample_cohort(2, seed=0, sessions=2, session_s=20.0)
    train = {u.user: u.evidence for u in users}
    with pytest.raises(ValueError, match="k must be"):
        optimo.fit_archetypes(train, k=0)
    with pytest.raises(ValueError, match="at least two users"):
        optimo.fit_archetypes({"a": users[0].evidence})
    with pytest.raises(ValueError, match="rounds"):
        optimo.fit_archetypes(train, rounds=0)
