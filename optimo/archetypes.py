"""Trust archetypes (thesis §7.2): a population that is a mixture of K Gaussian components over Θ.

The thesis closes (§7.2) with the idea that supervisors fall into a few kinds -- some lose trust at
the first failure and are slow to give it back, some barely react -- so that a robot meeting a new
person could tell early which kind it is dealing with. :func:`fit_archetypes` learns such kinds
from a cohort:

    z_j ~ Categorical(pi)                      (user j's archetype)
    u_j | z_j = k ~ N(mu_k, diag(tau_k^2))     (their parameters on the natural scale)
    evidence_j ~ OPTIMo(Θ(u_j))

**How.** Every user is fitted (maximum a posteriori) under the current prior, and their
log-likelihood is expanded to second order there (the pictures of :mod:`optimo.cohort`). With a
quadratic picture the marginal likelihood of user j under component k, Z_jk, is a closed form, so
the mixture is fitted by EM over users on the pictures: responsibilities r_jk ∝ pi_k Z_jk, then
each component's centre and spread from its users' posterior means and variances (weighted by
r_jk; the hyperprior of :func:`optimo.fit_cohort` keeps uninformed coordinates in place and a
Dirichlet(2, ..., 2) prior keeps every component alive), until the mixture's marginal likelihood
stops rising. The users are then fitted again under the mixture itself (its log density is their
prior), and the two steps alternate for ``rounds`` rounds. Everything starts from the pooled fit,
as the cohort fit does.

**How many.** K is chosen by BIC over 1 .. ``max_k`` on the users' Laplace marginal likelihood:
-2 log L_K + p_K log n, with p_K = K (2 d) + K - 1 for d free parameters (a centre and a spread
each). BIC, not held-out likelihood: each K would otherwise cost a cohort fit per fold.

**A new user** (:meth:`ArchetypeFit.posterior`) is fitted under the mixture on whatever sessions
there are (one or two), and their posterior over archetypes is r_k ∝ pi_k Z_k from their picture;
:meth:`ArchetypeFit.personalise` returns that fit as a model.

:meth:`ArchetypeFit.archetypes` describes each component in words computed from its centre:
how much trust a window of good performance adds and a window of failure takes away, how fast
trust returns to its level, what an intervention does to it, against the weighted average of
the components.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.special import logsumexp

from .cohort import (
    _EXTRA,
    Setup,
    _inverse,
    _Picture,
    _pictures,
    _stacked,
    _template_options,
    check_train,
    log_spread,
)
from .evidence import Evidence
from .fitting import POLISH_STALL, REFINE_BINS, fit_pooled
from .histogram import HistogramBackend
from .many import fit_many, template_objective
from .model import OPTIMo
from .params import PERSONAL
from .population import NAMES, Population, natural_bounds

log = logging.getLogger(__name__)

#: Early stopping of the users' climbs in the rounds (looser stopping, (5, 1e-3), fed the
#: mixture cruder optima: on the VR data its models forecast at 0.0654 against 0.0621).
ROUND_STALL = (10, 1e-4)


@dataclass(frozen=True, eq=False)
class Mixture:
    """A mixture of Gaussian populations over the natural coordinates; the prior of an archetype
    fit (it has :meth:`Population.log_density`'s signature, so fits take it as a prior)."""

    components: tuple
    weights: np.ndarray
    source: str = "archetypes"

    def __post_init__(self) -> None:
        w = np.asarray(self.weights, dtype=float)
        if (w.shape != (len(self.components),) or not np.all(w > 0)
                or not math.isclose(w.sum(), 1.0, rel_tol=1e-9)):
            raise ValueError("mixture weights must be positive, one per component, summing "
                             "to 1")
        object.__setattr__(self, "weights", w)

    @property
    def k(self) -> int:
        return len(self.components)

    def log_density(self, u: np.ndarray, free: np.ndarray | None = None):
        """Log density (...,) and gradient (..., n) of the mixture at natural points ``u``."""
        parts = [c.log_density(u, free) for c in self.components]
        logs = np.stack([np.log(w) + v for w, (v, _) in zip(self.weights, parts)])
        value = logsumexp(logs, axis=0)
        resp = np.exp(logs - value)
        grad = sum(r[..., None] * g for r, (_, g) in zip(resp, parts))
        return value, grad

    def responsibilities(self, u: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
        """P(component | u) for natural points (..., n): (..., K)."""
        logs = np.stack([np.log(w) + c.log_density(u, free)[0]
                         for w, c in zip(self.weights, self.components)], axis=-1)
        return np.exp(logs - logsumexp(logs, axis=-1, keepdims=True))

    def centre(self):
        """The parameters at the centre of the heaviest component."""
        return self.components[int(np.argmax(self.weights))].centre()

    def to_dict(self) -> dict:
        return {"format": "optimo-archetypes", "version": 1, "weights": self.weights.tolist(),
                "components": [c.to_dict() for c in self.components]}

    @classmethod
    def from_dict(cls, data: dict) -> Mixture:
        if data.get("format") != "optimo-archetypes" or data.get("version") != 1:
            raise ValueError("not an optimo-archetypes file of version 1")
        return cls(tuple(Population.from_dict(c) for c in data["components"]),
                   np.array(data["weights"], dtype=float))


@dataclass(frozen=True, eq=False)
class ArchetypeFit:
    """Archetypes learned from a cohort, and every user's model under them.

    Attributes
    ----------
    mixture : Mixture
        The learned components (centres and spreads on the natural scale) and their weights.
    models : dict
        User -> :class:`~optimo.OPTIMo`, fitted under the mixture.
    membership : DataFrame
        One row per user, one column per archetype: the posterior probability that the user
        is of that archetype.
    pooled : OPTIMo
        One Θ for all users (the centre the fit started from).
    summary : dict
        K, BIC per K, rounds, settings, seconds.
    """

    mixture: Mixture
    models: dict
    membership: pd.DataFrame
    pooled: OPTIMo
    summary: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict, repr=False)

    def archetypes(self) -> pd.DataFrame:
        """One row per archetype: weight, members (users most probably of it), the centre's
        parameters, the natural spread, and a plain description computed from the centre."""
        traits = [_traits(c.centre(), self.summary.get("window_s", 3.0))
                  for c in self.mixture.components]
        words = _describe(traits, self.mixture.weights)
        best = self.membership.to_numpy().argmax(axis=1)
        users = list(self.membership.index)
        rows = []
        for k, comp in enumerate(self.mixture.components):
            centre = comp.centre()
            rows.append({
                "archetype": k, "weight": float(self.mixture.weights[k]),
                "members": [users[j] for j in np.flatnonzero(best == k)],
                "description": words[k], **traits[k],
                **{n: getattr(centre, n) for n in PERSONAL + _EXTRA},
                "spread": comp.sd[:self.summary["size"]].tolist(),
            })
        return pd.DataFrame(rows).set_index("archetype")

    def describe(self) -> list[str]:
        """A sentence per archetype: its weight, members and description."""
        table = self.archetypes()
        return [f"archetype {k} ({100 * r.weight:.0f} % of the cohort, {len(r.members)} "
                f"users): {r.description}" for k, r in table.iterrows()]

    def posterior(self, ev: Evidence) -> np.ndarray:
        """A new user's posterior probability of each archetype (K,), from their evidence
        (e.g. their first one or two sessions): their fit under the mixture and its picture."""
        _, r = self._new_user(ev)
        return r

    def personalise(self, ev: Evidence) -> OPTIMo:
        """A new user's model: fitted under the mixture on ``ev``."""
        model, _ = self._new_user(ev)
        return model

    def _new_user(self, ev: Evidence):
        if not isinstance(ev, Evidence) or len(ev) == 0:
            raise ValueError("ev must be a non-empty Evidence")
        o = self.options
        template, _, _ = template_objective([ev], o["base"], **_template_options(o["fit"]),
                                            bins=o["work"])
        starts = [[template.point(c.centre()) for c in self.mixture.components]]
        fits = fit_many([ev], priors=[self.mixture], starts=starts, population=o["base"],
                        bins=o["work"], coarse_bins=None, stall=o["stall"], **o["fit"])
        u = template.point(fits.models[0].params)
        pic = _pictures([ev], [u], self.mixture.components[0], template, o["work"],
                        o["fit"]["prior"], 1)[0]
        log_z = np.array([_log_marginal(pic, c) for c in self.mixture.components])
        logs = np.log(self.mixture.weights) + log_z
        final = fit_many([ev], priors=[self.mixture], starts=[[u]], population=o["base"],
                         bins=o["bins"], coarse_bins=None, stall=o["stall"], **o["fit"])
        return final.models[0], np.exp(logs - logsumexp(logs))


def fit_archetypes(train: Mapping, k: int | str = "bic", max_k: int = 3, restarts: int = 10,
                   seed: int | None = 0, jobs: int = 1, *,
                   population: Population | str = "default", window_s: float | None = None,
                   sigma_t=None, sigma_f=None, w_tr=None, w_ti=None,
                   prior_sd: dict[str, float] | None = None, prior=None, bins: int = 300,
                   coarse_bins: int | None = 60, rounds: int = 2, spread: float = 1.0,
                   centre: OPTIMo | None = None,
                   stall: tuple[int, float] | None = (10, 1e-4)) -> ArchetypeFit:
    """Learn trust archetypes from a cohort (module docstring) and fit every user under them.

    Parameters
    ----------
    train : mapping
        User -> training :class:`~optimo.Evidence`.
    k : int or "bic"
        The number of archetypes, or ``"bic"`` to choose it among 1 .. ``max_k``.
    restarts, seed, jobs, population, window_s, sigma_t, sigma_f, w_tr, w_ti, prior_sd, prior,
    bins, coarse_bins, stall :
        As in :func:`optimo.fit_cohort` (``jobs``: threads of the engine; the result does not
        depend on it).
    rounds : int
        Rounds of fitting the users under the mixture and fitting the mixture to them.
    spread : float
        The spread of the single population (a multiple of the hyperprior's) under which the
        users are first fitted, before there are archetypes.
    centre : OPTIMo, optional
        The users' pooled fit with these options (:func:`optimo.fit_pooled`), when made
        already.

    Returns
    -------
    ArchetypeFit
    """
    check_train(train)
    if len(train) < 2:
        raise ValueError("train must map at least two users to Evidence")
    if k != "bic" and (isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= len(train)):
        raise ValueError(f"k must be 'bic' or an integer in 1 .. {len(train)}, got {k!r}")
    if isinstance(max_k, bool) or not isinstance(max_k, int) or max_k < 1:
        raise ValueError(f"max_k must be a positive integer, got {max_k!r}")
    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 1:
        raise ValueError(f"rounds must be a positive integer, got {rounds!r}")
    began = time.perf_counter()
    users = list(train)
    seqs = [train[u] for u in users]
    setup = Setup.of(seqs, population, window_s, sigma_t, sigma_f, w_tr, w_ti, prior,
                     prior_sd, bins, coarse_bins)
    hyper, base, options, work = setup.hyper, setup.base, setup.options, setup.work
    window_s, fit_noise = setup.window_s, setup.fit_noise
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        pooled = centre if centre is not None else fit_pooled(
            seqs, restarts, seed, population=hyper, bins=bins, coarse_bins=coarse_bins,
            threads=jobs, **options)
    template = setup.template
    size, free = template.size, template.free
    u_pool = template.point(pooled.params)
    mean = base.mean.copy()
    mean[:size] = np.where(free, u_pool, base.mean[:size])
    centre = dataclasses.replace(base, mean=mean, source="cohort")
    single = dataclasses.replace(centre, sd=base.sd * spread)
    fits = fit_many(seqs, priors=[single] * len(seqs), starts=[[u_pool] for _ in seqs],
                    population=base, bins=work, coarse_bins=None, stall=stall, threads=jobs,
                    **options)
    optima = [template.point(m.params) for m in fits.models]
    pictures = _pictures(seqs, optima, single, template, work, prior, jobs)
    rng = np.random.default_rng(seed)
    n_free = int(np.count_nonzero(free))
    candidates = range(1, max_k + 1) if k == "bic" else [k]
    scores, mixtures = {}, {}
    single = _mixture_em(pictures, 1, centre, free, rng)[0]
    for kk in candidates:
        if kk > len(users):
            break
        mixtures[kk], loglik = _mixture_em(pictures, kk, centre, free, rng, single=single)
        p = kk * 2 * n_free + kk - 1
        scores[kk] = {"loglik": loglik, "bic": -2.0 * loglik + p * math.log(len(users)),
                      "parameters": p}
    chosen = min(scores, key=lambda x: (scores[x]["bic"], x)) if k == "bic" else k
    mixture = mixtures[chosen]
    history = []
    for r in range(1, rounds + 1):
        round_began = time.perf_counter()
        fits = fit_many(seqs, priors=[mixture] * len(seqs), starts=[[u] for u in optima],
                        population=base, bins=work, coarse_bins=None, stall=ROUND_STALL,
                        threads=jobs, **options)
        optima = [template.point(m.params) for m in fits.models]
        pictures = _pictures(seqs, optima, single, template, work, prior, jobs)
        mixture, loglik = _mixture_em(pictures, chosen, centre, free, rng, start=mixture)
        history.append({"round": r, "loglik": loglik,
                        "weights": mixture.weights.tolist(),
                        "seconds": time.perf_counter() - round_began})
    final = fit_many(seqs, priors=[mixture] * len(seqs), starts=[[u] for u in optima],
                     population=base, bins=work, coarse_bins=None, stall=stall, threads=jobs,
                     **options)
    polish = min(REFINE_BINS, bins)
    if work < polish:          # a short climb at REFINE_BINS; the models predict at ``bins``
        final = fit_many(seqs, priors=[mixture] * len(seqs),
                         starts=[[template.point(m.params)] for m in final.models],
                         population=base, bins=polish, coarse_bins=None, stall=POLISH_STALL,
                         threads=jobs, backend=HistogramBackend(bins), **options)
    elif work < bins:
        final = dataclasses.replace(final, models=[
            OPTIMo(m.params, HistogramBackend(bins), m.window_s, m.summary, m.population)
            for m in final.models])
    resp = _responsibilities(pictures, mixture)
    membership = pd.DataFrame(resp, index=pd.Index(users, name="user"),
                              columns=[f"archetype_{j}" for j in range(chosen)])
    summary = {"users": len(users), "k": chosen, "k_rule": "bic" if k == "bic" else "given",
               "scores": {str(a): b for a, b in scores.items()}, "rounds": rounds,
               "history": history, "window_s": window_s, "bins": bins, "round_bins": work,
               "size": size, "spread": spread, "prior_sd": dict(prior_sd or {}),
               "noise_fitted": [n for n, f in zip(("sigma_t", "sigma_f"), fit_noise) if f],
               "w_tr_fitted": setup.fit_reversion, "w_ti_fitted": setup.fit_advice,
               "seconds": time.perf_counter() - began}
    opts = {"base": base, "work": work, "bins": bins, "stall": stall, "fit": options}
    return ArchetypeFit(mixture, dict(zip(users, final.models)), membership, pooled, summary,
                        opts)


# ------------------------------------------------------------------------- mixture EM


def _log_marginal(p: _Picture, comp: Population) -> float:
    """log of the integral of exp(picture) over N(mu, diag(tau^2)) (closed form)."""
    size = p.u.size
    mu, tau = comp.mean[:size], comp.sd[:size]
    prec = 1.0 / tau**2
    a = p.curv + np.diag(prec)
    b = p.curv @ p.u + p.grad + prec * mu
    m = _inverse(a, prec.min()) @ b
    return float(p.loglik - p.grad @ p.u - 0.5 * p.u @ p.curv @ p.u - 0.5 * mu @ (prec * mu)
                 + 0.5 * b @ m + 0.5 * np.sum(np.log(prec)) - 0.5 * np.linalg.slogdet(a)[1])


def _responsibilities(pictures, mixture: Mixture) -> np.ndarray:
    logs = np.array([[math.log(w) + _log_marginal(p, c)
                      for w, c in zip(mixture.weights, mixture.components)] for p in pictures])
    return np.exp(logs - logsumexp(logs, axis=1, keepdims=True))


def _mixture_em(pictures, k: int, hyper: Population, free: np.ndarray,
                rng: np.random.Generator, start: Mixture | None = None,
                iterations: int = 200, tol: float = 1e-7,
                single: Mixture | None = None) -> tuple[Mixture, float]:
    """EM over users for a mixture of k diagonal Gaussians on the pictures, from ``start`` or
    the best of a few k-means starts (:func:`_initial`; ``single``, the fit with one
    component, sets the scale the users are clustered on). Returns the mixture and its
    marginal log-likelihood."""
    if start is not None:
        return _em(pictures, start, hyper, free, iterations, tol)
    if k == 1:
        return _em(pictures, Mixture((hyper,), np.ones(1)), hyper, free, iterations, tol)
    if single is None:
        single = _mixture_em(pictures, 1, hyper, free, rng, iterations=iterations, tol=tol)[0]
    best = None
    for _ in range(5):
        init = _initial(pictures, k, single.components[0], free, rng)
        out = _em(pictures, init, hyper, free, iterations, tol)
        if best is None or out[1] > best[1]:
            best = out
    return best


def _initial(pictures, k: int, one: Population, free: np.ndarray,
             rng: np.random.Generator) -> Mixture:
    """k components at the k-means centres (k-means++ seeds, then Lloyd's iterations) of the
    users' posterior means under the one-component population ``one``, standardised by its
    spread (so that a parameter the users differ in counts, and one they agree on does not),
    each as wide as ``one``."""
    size = pictures[0].u.size
    mu, tau = one.mean[:size], one.sd[:size]
    prec = 1.0 / tau**2
    m = np.stack([_inverse(p.curv + np.diag(prec), prec.min()) @ (p.curv @ p.u + p.grad
                                                                  + prec * mu)
                  for p in pictures])
    z = np.where(free, (m - mu) / tau, 0.0)
    seeds = [int(rng.integers(len(z)))]
    for _ in range(1, k):
        d2 = np.min([np.sum((z - z[s]) ** 2, axis=1) for s in seeds], axis=0)
        total = d2.sum()
        seeds.append(int(rng.choice(len(z), p=d2 / total)) if total > 0
                     else int(rng.integers(len(z))))
    centres = z[seeds].copy()
    for _ in range(20):
        label = np.argmin(((z[:, None, :] - centres[None]) ** 2).sum(axis=2), axis=1)
        for c in range(k):
            if np.any(label == c):
                centres[c] = z[label == c].mean(axis=0)
    comps = []
    for c in range(k):
        mean = one.mean.copy()
        mean[:size] = np.where(free, mu + centres[c] * tau, one.mean[:size])
        comps.append(dataclasses.replace(one, mean=mean, source="archetype"))
    return Mixture(tuple(comps), np.full(k, 1.0 / k))




def _em(pictures, mixture: Mixture, hyper: Population, free: np.ndarray, iterations: int,
        tol: float) -> tuple[Mixture, float]:
    n, size, k = len(pictures), pictures[0].u.size, mixture.k
    mu0, sd0 = hyper.mean[:size], hyper.sd[:size]
    lo, hi = natural_bounds(size)
    curv, u, g, cu = _stacked(pictures)
    eye = np.eye(size)[None]
    comps = list(mixture.components)
    weights = mixture.weights.copy()
    last = -math.inf
    for _ in range(iterations):
        posts, log_z = [], np.empty((n, k))
        for c, comp in enumerate(comps):
            mu, tau = comp.mean[:size], comp.sd[:size]
            prec = 1.0 / tau**2
            a = curv + prec[None, :, None] * eye
            cov = _inverse(a, prec.min())
            b = cu + g + prec * mu
            m = np.einsum("nij,nj->ni", cov, b)
            logdet = np.linalg.slogdet(a)[1]
            log_z[:, c] = (np.array([p.loglik for p in pictures]) - np.einsum("ni,ni->n", g, u)
                           - 0.5 * np.einsum("ni,ni->n", u, cu) - 0.5 * mu @ (prec * mu)
                           + 0.5 * np.einsum("ni,ni->n", b, m) + 0.5 * np.sum(np.log(prec))
                           - 0.5 * logdet)
            posts.append((np.minimum(np.maximum(m, lo), hi), np.einsum("nii->ni", cov)))
        logs = np.log(weights)[None, :] + log_z
        total = logsumexp(logs, axis=1)
        loglik = float(total.sum())
        resp = np.exp(logs - total[:, None])
        # Dirichlet(2, ..., 2): no component is emptied
        weights = (resp.sum(axis=0) + 1.0) / (n + k)
        new = []
        for c, comp in enumerate(comps):
            m, var = posts[c]
            w = resp[:, c]
            tau = comp.sd[:size].copy()
            mu = comp.mean[:size].copy()
            total_w = w.sum()
            log_sd0 = np.log(sd0)
            for _ in range(4):           # alternate the centre and the spread (a few suffice)
                prec = 1.0 / tau**2
                mu = np.minimum(np.maximum((prec * (w @ m) + mu0 / sd0**2)
                                           / (total_w * prec + 1.0 / sd0**2), lo), hi)
                spread = w @ ((m - mu) ** 2 + var)
                tau = np.exp(log_spread(total_w, spread, log_sd0, np.log(tau)))
            mean, sd = comp.mean.copy(), comp.sd.copy()
            mean[:size] = np.where(free, mu, comp.mean[:size])
            sd[:size] = np.where(free, tau, comp.sd[:size])
            new.append(dataclasses.replace(comp, mean=mean, sd=sd))
        comps = new
        if abs(loglik - last) < tol * max(1.0, abs(loglik)):
            break
        last = loglik
    return Mixture(tuple(comps), weights / weights.sum()), loglik


# ------------------------------------------------------------------------- words


def _traits(params, window_s: float) -> dict:
    """What a component's centre does to trust, per window from a trust of 0.5: the change
    while the robot performs well and while it fails, the change an intervention adds, and the
    fraction of the way back to its level trust goes per window."""
    mid = 0.5
    good = (1 - params.w_tr) * mid + params.w_tb + params.w_tp - mid
    bad = (1 - params.w_tr) * mid + params.w_tb - mid
    return {"gain_per_window": float(good), "loss_per_window": float(-bad),
            "intervention_change": float(params.w_ti), "reversion": float(params.w_tr),
            "feedback_noise": float(params.sigma_f)}


def _describe(traits: list[dict], weights: np.ndarray) -> list[str]:
    """Words for each component from its traits against the weighted average of all of them:
    a trait is named when it lies more than a quarter of the components' range from the
    average (one component alone is "the cohort's single archetype")."""
    if len(traits) == 1:
        t = traits[0]
        return [f"the cohort's single archetype: trust rises {t['gain_per_window']:+.3f} per "
                f"window of good performance and changes {-t['loss_per_window']:+.3f} per "
                f"window of failure (from 0.5)"]
    words = {"gain_per_window": ("quick to gain trust", "slow to gain trust"),
             "loss_per_window": ("quick to lose trust", "slow to lose trust"),
             "intervention_change": ("interventions cost them little trust",
                                     "interventions cost them much trust"),
             "reversion": ("trust returns quickly to its level", "trust holds where it moved"),
             "feedback_noise": ("noisy reports", "steady reports")}
    out = []
    for t in traits:
        parts = []
        for name, (above, below) in words.items():
            values = np.array([x[name] for x in traits])
            avg = float(weights @ values)
            span = float(values.max() - values.min())
            if span <= 0:
                continue
            if t[name] > avg + 0.25 * span:
                parts.append(above)
            elif t[name] < avg - 0.25 * span:
                parts.append(below)
        text = ", ".join(parts) if parts else "close to the cohort's average"
        out.append(f"{text} (per window from 0.5: {t['gain_per_window']:+.3f} when the robot "
                   f"does well, {-t['loss_per_window']:+.3f} when it fails)")
    return out


__all__ = ["ArchetypeFit", "Mixture", "NAMES", "fit_archetypes"]
