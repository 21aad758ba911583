"""The comparison protocol of Table 5-2: splits, scores against independent computations,
OPTIMo variants against direct calls of optimo, and the Table 5-2 summary and ranking."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

import datasets
import optimo
from analysis import compare_models
from analysis.baselines import GRID, Forecast, NotApplicable
from analysis.baselines.optimo_models import OPTIMoFits, OPTIMoModel, report_windows
from analysis.compare import evidence_frames, score, split_frames
from analysis.stats import friedman, nemenyi


@pytest.fixture(scope="module")
def cohort():
    users = datasets.sample_cohort(3, seed=5, sessions=7, session_s=30.0)
    return pd.concat([u.frames for u in users], ignore_index=True)


def test_split_takes_sessions_in_log_order_and_says_who_is_skipped(cohort):
    # a fourth user with too few sessions, and a fifth whose test sessions hold no report
    short = cohort[(cohort["user"] == "u00") & cohort["session"].isin([0, 1])].assign(user="s")
    silent = cohort[cohort["user"] == "u01"].assign(user="q")
    silent.loc[silent["session"] >= 5, "feedback"] = np.nan
    splits, skipped = split_frames(pd.concat([cohort, short, silent], ignore_index=True), 5)
    assert [s.user for s in splits] == ["u00", "u01", "u02"]
    assert set(skipped) == {"s", "q"} and "no trust report" in skipped["q"]
    s = splits[0]
    assert s.sessions("train") == [0, 1, 2, 3, 4] and s.sessions("test") == [5, 6]
    assert len(s.train) + len(s.test) == int((cohort["user"] == "u00").sum())
    assert s.targets["feedback"].notna().all() and len(s.targets) > 0
    with pytest.raises(ValueError, match="train_sessions"):
        split_frames(cohort, 0)


def _crps_by_integral(probs, f):
    # CRPS = integral over y of (F(y) - 1[y >= f])^2, F the step CDF of the grid distribution;
    # exact on the merged breakpoints, independent of the E|X - f| - E|X - X'|/2 form
    points = np.sort(np.concatenate([GRID, [f, 0.0, 1.0]]))
    total = 0.0
    for a, b in zip(points[:-1], points[1:]):
        mid = 0.5 * (a + b)
        cdf = probs[GRID <= mid].sum()
        total += (b - a) * (cdf - (mid >= f)) ** 2
    return total


def test_scores_against_independent_computations():
    rng = np.random.default_rng(0)
    f = rng.uniform(0, 1, 7)
    probs = rng.dirichlet(np.ones(GRID.size) * 0.3, size=7)
    point = rng.uniform(0, 1, 7)
    out = score(f, Forecast(point, probs))
    assert out["rmse_f"] == pytest.approx(np.sqrt(np.mean((point - f) ** 2)), rel=1e-12)
    assert out["rho"] == pytest.approx(np.corrcoef(point, f)[0, 1], rel=1e-12)
    t = out["rho"] * np.sqrt(5 / (1 - out["rho"] ** 2))
    assert out["rho_pvalue"] == pytest.approx(2 * stats.t.sf(abs(t), 5), rel=1e-9)
    want = np.mean([_crps_by_integral(probs[j], f[j]) for j in range(7)])
    assert out["crps_f"] == pytest.approx(want, rel=1e-9)
    dens = [probs[j, int(f[j] * 100)] * 100 for j in range(7)]
    assert out["logloss_f"] == pytest.approx(-np.mean(np.log(dens)), rel=1e-12)
    assert out["n_f"] == 7
    # an unscaled forecast gets a correlation only; a point forecast no proper scores
    unscaled = score(f, Forecast(point * 40 - 3, scaled=False))
    assert unscaled["rmse_f"] is None and unscaled["rho"] == pytest.approx(out["rho"])
    assert score(f, Forecast(point))["crps_f"] is None
    # a report the forecast calls impossible has infinite log-loss, not a NaN
    sure = np.zeros((1, GRID.size))
    sure[0, 0] = 1.0
    assert score(np.array([0.5]), Forecast([0.005], sure))["logloss_f"] == np.inf
    with pytest.raises(ValueError, match="forecasts for"):
        score(f[:3], Forecast(point))


def test_reports_map_to_the_windows_that_hold_them(cohort):
    frames = cohort[cohort["user"] == "u01"]
    for w in (3.0, 7.5, 31.0):
        ev = optimo.windows(frames, w)
        index = report_windows(frames, ev, w)
        reported = frames["feedback"].dropna().to_numpy()
        # windows keep the last report they hold; each window here holds at most one
        np.testing.assert_array_equal(ev.f[index], reported)
        assert np.isnan(np.delete(ev.f, index)).all()


def test_optimo_variants_forecast_what_optimo_predicts(cohort):
    splits, _ = split_frames(cohort, 5)
    # 60 bins: every comparison below is of one code path against another, not of accuracy
    fits = OPTIMoFits("fine", restarts=2, seed=1, bins=60)
    alone, pooled = OPTIMoModel("alone", fits=fits), OPTIMoModel("pooled", fits=fits)
    alone.fit(splits)
    pooled.fit(splits)
    train = {s.user: optimo.windows(s.train, 3.0) for s in splits}
    seqs = list(train.values())
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):          # as the comparison fits its pooled models
        direct_ml = optimo.fit_pooled(seqs, 2, 1, window_s=3.0, bins=60)
        direct_map = optimo.fit(seqs, restarts=2, seed=1, window_s=3.0, bins=60,
                                refine_bins=100)
    np.testing.assert_allclose(pooled.model("u00").params.vector(),
                               direct_ml.params.vector(), rtol=0, atol=0)
    assert direct_ml.summary["map"]["objective"] == direct_map.summary["objective"]
    # the climb can only raise the pooled likelihood it maximises
    def loglik(m):
        return sum(m.filter(e).loglik for e in seqs)

    assert loglik(direct_ml) >= loglik(direct_map) - 1e-9
    map_only = OPTIMoModel("pooled", fits=OPTIMoFits("fine", restarts=2, seed=1, bins=60,
                                                     pooled_ml=False)).fit(splits)
    np.testing.assert_allclose(map_only.model("u00").params.vector(),
                               direct_map.params.vector(), rtol=0, atol=0)
    for s in splits:
        test_ev = optimo.windows(s.test, 3.0)
        want = optimo.evaluate(alone.model(s.user), train[s.user], test_ev).pred_f
        got = alone.predict(s)
        seen = np.flatnonzero(~np.isnan(test_ev.f))
        np.testing.assert_allclose(got.probs, want.probs[seen], atol=0)
        # the predictive mean by default, summed here over the grid without the model's code
        mean = [sum(q * (j + 0.5) / 100 for j, q in enumerate(row)) for row in want.probs[seen]]
        np.testing.assert_allclose(got.point, mean, rtol=1e-12)
        f = test_ev.f[seen]
        assert got.scores["rmse_f_mle"] == pytest.approx(
            np.sqrt(np.mean((want.mle[seen] - f) ** 2)), rel=1e-12)
        mle = OPTIMoModel("alone", fits=fits, point="mle").fit(splits).predict(s)
        np.testing.assert_allclose(mle.point, want.mle[seen], atol=0)
        assert 0 <= got.scores["acc_i"] <= 1
    # the users alone are the batched fits a cohort fit makes of them, with its seeds
    cohort_fit = optimo.fit_cohort(train, restarts=2, seed=1, pooled=False, bins=60,
                                   spread=0.5)
    from optimo.many import fit_many

    again = fit_many(seqs, restarts=2, seed=1, window_s=3.0, bins=60, refine_bins=100)
    for n, s in enumerate(splits):
        np.testing.assert_array_equal(again.models[n].params.vector(),
                                      alone.model(s.user).params.vector())
        assert s.user in cohort_fit.alone


class _Constant:
    """A test model: a constant forecast, or NotApplicable."""

    def __init__(self, name, value=None):
        self.name, self.value = name, value

    def fit(self, splits):
        if self.value is None:
            raise NotApplicable("needs a column the data lacks")
        return self

    def predict(self, split):
        n = len(split.targets)
        return Forecast(np.full(n, self.value) + 0.01 * np.arange(n))


def test_table_and_ranking_follow_the_per_user_scores(cohort):
    models = [_Constant("half", 0.5), _Constant("high", 0.8), _Constant("never"), "persistence"]
    c = compare_models(cohort, models, train_sessions=5)
    assert c.models == ["half", "high", "persistence"]
    assert "never" in c.not_applicable
    table = c.table()
    for name in c.models:
        rows = c.scores[c.scores["model"] == name]
        rmse = rows["rmse_f"].astype(float)
        assert table.loc[name, "rmse_mean"] == pytest.approx(rmse.mean())
        assert table.loc[name, "rmse_std"] == pytest.approx(rmse.std(ddof=1))
        sig = (rows["rho_pvalue"].astype(float) < 0.10) & (rows["rho"].astype(float) > 0)
        assert table.loc[name, "rho_sig_fraction"] == pytest.approx(sig.mean())
    # the reports of every user, and persistence's forecast: the last training report
    splits, _ = split_frames(cohort, 5)
    for s in splits:
        observed, forecast = c.forecasts[("persistence", s.user)]
        np.testing.assert_array_equal(observed, s.targets["feedback"].to_numpy())
        assert np.all(forecast.point == s.train["feedback"].dropna().iloc[-1])
    # the ranking is the statistics module's on the users x models RMSE table
    wide = c.scores.pivot(index="user", columns="model", values="rmse_f").astype(float)
    fr, ne = c.ranking()
    want = friedman(wide[c.models], better="min")
    assert fr.pvalue == pytest.approx(want.pvalue)
    assert ne.cd == pytest.approx(nemenyi(want).cd)
    out = c.to_json()
    for key in ("rmse_mean", "rmse_std", "rho_sig_fraction", "rho_sig_mean", "per_user"):
        assert key in out["models"]["half"]
    assert "| never | not applicable" in c.to_markdown()


def test_evidence_compares_like_frames(cohort):
    ev = {u: optimo.windows(cohort[cohort["user"] == u], 3.0) for u in ("u00", "u02")}
    frames = evidence_frames(ev)
    back = optimo.windows(frames[frames["user"] == "u02"], 3.0)
    for name in ("p", "i", "e", "c", "f"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ev["u02"], name))
    c = compare_models(ev, ["persistence"])
    assert c.users == ["u00", "u02"]


class _Sure:
    """A test model sure that every report is 0.005: an impossible forecast of anything else."""

    name = "sure"

    def fit(self, splits):
        return self

    def predict(self, split):
        n = len(split.targets)
        probs = np.zeros((n, GRID.size))
        probs[:, 0] = 1.0
        return Forecast(np.full(n, 0.005), probs)


def test_an_infinite_log_loss_survives_into_json(cohort):
    import json

    c = compare_models(cohort, [_Sure()])
    assert np.isinf(c.table().loc["sure", "logloss_mean"])
    out = json.loads(json.dumps(c.to_json(), allow_nan=False))
    assert out["models"]["sure"]["logloss_mean"] == "inf"
    assert {r["logloss_f"] for r in out["models"]["sure"]["per_user"]} == {"inf"}


def test_pooled_refinement_keeps_what_the_map_fit_held_fixed(cohort):
    # coarse windows: the MAP fit's noise scales come from the population of that window, which
    # the refinement (without a population) must keep rather than re-derive
    splits, _ = split_frames(cohort, 5)
    model = OPTIMoModel("pooled", window="coarse", restarts=1, seed=0).fit(splits)
    map_only = OPTIMoModel("pooled", window="coarse", restarts=1, seed=0,
                           pooled_ml=False).fit(splits)
    got, start = model.model("u00").params, map_only.model("u00").params
    assert (got.sigma_t, got.sigma_f, got.w_tr) == (start.sigma_t, start.sigma_f, start.w_tr)


def test_the_adv_family_is_offered_in_every_mode():
    from analysis.compare import default_models, default_names, model_names

    names = model_names()
    assert {"OPTIMo_fine_pooled_adv", "OPTIMo_coarse_alone_adv",
            "OPTIMo_fine_cohort_adv"} <= set(names)
    assert [n for n in default_names() if n.endswith("_adv")] == [
        "OPTIMo_fine_pooled_adv", "OPTIMo_fine_cohort_adv", "OPTIMo_fine_archetypes_adv"]
    cohort, alone, auto = default_models(names=["OPTIMo_fine_cohort_adv",
                                                "OPTIMo_fine_alone_adv", "OPTIMo_auto"])
    assert cohort.fits is alone.fits and cohort.fits.options["w_ti"] == "fit"
    # the automatic choice shares the fine window's fits of every family
    assert auto.family_fits["adv"] is cohort.fits
    assert set(auto.family_fits) == {"thesis", "rev", "adv"}


def test_early_stopping_does_not_change_the_winner(monkeypatch):
    # the comparison with every climb stopped when it stalls, and with every climb run to the
    # optimiser's own convergence: the same winner, the same order, nearly the same scores
    import optimo.fitting
    from analysis.baselines.optimo_models import FAMILIES
    from analysis.baselines.persistence import Persistence

    # (stopping every climb after five iterations reorders these models: checked)
    users = datasets.sample_cohort(4, seed=3, sessions=5, session_s=30.0)
    frames = pd.concat([u.frames for u in users], ignore_index=True)

    def models():
        fast = dict(restarts=2, seed=0, bins=60, coarse_bins=30)
        thesis, adv = (OPTIMoFits("fine", **fast, **FAMILIES[f]) for f in ("", "adv"))
        return [OPTIMoModel("pooled", fits=thesis, name="pooled"),
                OPTIMoModel("cohort", fits=thesis, name="cohort"),
                OPTIMoModel("pooled", fits=adv, name="pooled_adv"),
                OPTIMoModel("cohort", fits=adv, name="cohort_adv"), Persistence()]

    early = compare_models(frames, models(), train_sessions=3).table()["rmse_mean"]
    monkeypatch.setattr(optimo.fitting, "EARLY_STOPPING", False)
    full = compare_models(frames, models(), train_sessions=3).table()["rmse_mean"]
    assert early.idxmin() == full.idxmin()
    assert list(early.sort_values().index) == list(full.sort_values().index)
    assert np.max(np.abs(early - full)) < 0.002
