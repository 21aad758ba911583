"""OPTIMo with the intervention as a cause of trust (``w_ti`` != 0), hidden interventions
summed out exactly.

Not in the thesis. With ``Params.w_ti`` the window's intervention moves trust: the mean of
eq 5.1 gains w_ti i_k, and the intervention likelihood is conditioned on t_{k-1} (eq 5.2 with
``w_id = -w_it``), so each window is t_{k-1} -> i_k -> t_k and

    P(t_k, i_k | t_{k-1}) = S(+-(w_ib + w_it t_{k-1} + w_ie e_k)) N(t_k; mu_{k-1} + w_ti i_k)

with N the truncated normal of eq 5.1 (reverting if ``w_tr`` != 0). Where every intervention
is observed this is an ordinary network (a per-step shift plus a factor of eq 5.2's form), and
every backend runs it as it runs the thesis's. Where one is hidden (a gap in the log, or the
prediction of interventions, which hides them all, §5.3.1), trust moves by a mixture of two
transitions weighted by a factor of t_{k-1}, which the backends' banded tables do not hold.
This module runs those cases on the full B x B grid of the histogram, in log space:

    log M_k(j, b) = logsumexp over u in U_k of [log P(u | c_j) + log T_u(b | c_j)]
                    + log O_k(c_b, c_j)

with U_k = {i_k} where it is observed and {0, 1} where not, T_u the bin masses of
:mod:`optimo.cpds` from the centre c_j of source bin j, and O_k the critique and feedback
factors. Filtering is log alpha_k(b) = logsumexp_j(log alpha_{k-1}(j) + log M_k(j, b)); the
predictive of a hidden i_k keeps u apart: P(i_k = v | ...) ∝ sum_{j,b} alpha_{k-1}(j)
exp(log P(v | c_j) + log T_v(b | c_j) + log O_k). It costs O(K B^2) per pass (a fit never
takes it: fits need every intervention observed).

:class:`~optimo.OPTIMo` sends a model with ``w_ti`` != 0 here whenever an intervention is
hidden or predicted; the beliefs are histograms on the backend's bins (300 for a particle
backend).
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from .beliefs import Belief, BeliefResult, ImpossibleEvidenceError, Prediction, moments
from .cpds import FEEDBACK_GRID, Critique, Feedback, trust_propagation
from .evidence import Evidence
from .numerics import log_sigmoid
from .params import Params


class _Grid:
    """The log step matrices of one evidence sequence on B bins, built one step at a time (K
    of them would take 2 K B^2 doubles: 1.4 GB for 1000 windows at 300 bins)."""

    def __init__(self, params: Params, ev: Evidence, bins: int, p_prev0: float | None) -> None:
        self.params, self.ev, self.B = params, ev, int(bins)
        self.centres = (np.arange(self.B) + 0.5) / self.B
        K = len(ev)
        # the transition with i_k = 0 and with i_k = 1 at every step
        self.moves = [trust_propagation(params, ev.p, p_prev0, np.full(K, u)) for u in (0.0, 1.0)]
        self.dest = np.broadcast_to(np.arange(self.B), (1, self.B, self.B))
        # log P(i_k = u | t_{k-1} = c_j): (2, K, B)
        z = params.w_ib + params.w_it * self.centres[None, :] + params.w_ie * ev.e[:, None]
        self.log_i = np.stack([log_sigmoid(-z), log_sigmoid(z)])
        self.critique = Critique(ev.c, params)
        self.feedback = Feedback(ev.f, params.sigma_f)

    def log_obs(self, k: int, skip: str | None = None) -> np.ndarray:
        """log O_k(j, b): the critique and feedback factors observed at step k (B, B)."""
        out = np.zeros((self.B, self.B))
        c, f = self.ev.c[k], self.ev.f[k]
        if skip != "c" and not np.isnan(c):
            out += self.critique.log_factor(c, self.centres[None, :], self.centres[:, None], k)
        if skip != "f" and not np.isnan(f):
            out += self.feedback.log_factor(f, self.centres, self.centres, k)[None, :]
        return out

    def log_move(self, k: int, u: float) -> np.ndarray:
        """log P(i_k = u, t_k = b | t_{k-1} = c_j), (B, B)."""
        u = int(u)
        log_t = self.moves[u].log_bin_mass(self.B, self.dest, np.array([k]))[0]
        return self.log_i[u, k][:, None] + log_t

    def log_step(self, k: int, skip: str | None = None) -> np.ndarray:
        """log M_k(j, b), with the intervention summed out where hidden (or skipped)."""
        if skip == "i" or np.isnan(self.ev.i[k]):
            move = np.logaddexp(self.log_move(k, 0), self.log_move(k, 1))
        else:
            move = self.log_move(k, self.ev.i[k])
        return move + self.log_obs(k, skip)


def _log_prior(prior: Belief | None, bins: int) -> np.ndarray:
    alpha = np.full(bins, 1.0 / bins) if prior is None else prior.histogram(bins)
    with np.errstate(divide="ignore"):
        return np.log(alpha / alpha.sum())


def _advance(joint: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """The normalised log belief over t_k from log P(t_{k-1} = j, t_k = b, evidence_k), and the
    step's log-likelihood; ImpossibleEvidenceError where the evidence has probability 0."""
    log_b = logsumexp(joint, axis=0)
    total = logsumexp(log_b)
    if not np.isfinite(total):
        raise ImpossibleEvidenceError(f"the evidence of step {k} is impossible under the "
                                      f"model", step=k)
    return log_b - total, float(total)


def _forward(grid: _Grid, prior: Belief | None):
    """Normalised log filtered beliefs (K, B), the log-likelihood and the log prior."""
    log_a = start = _log_prior(prior, grid.B)
    out, loglik = np.empty((len(grid.ev), grid.B)), 0.0
    for k in range(len(grid.ev)):
        log_a, step_ll = _advance(log_a[:, None] + grid.log_step(k), k)
        loglik += step_ll
        out[k] = log_a
    return out, loglik, start


def _result(grid: _Grid, log_probs: np.ndarray, loglik: float, smoothed: bool,
            initial: np.ndarray | None = None) -> BeliefResult:
    probs = np.exp(log_probs)
    probs /= probs.sum(axis=1, keepdims=True)
    mean, std = moments(grid.centres, probs)
    init = None if initial is None else Belief(grid.centres, np.exp(initial))
    return BeliefResult(mean=mean, std=std, loglik=loglik, last=Belief(grid.centres, probs[-1]),
                        smoothed=smoothed, probs=probs, initial=init)


def filter(params: Params, ev: Evidence, bins: int, prior: Belief | None = None) -> BeliefResult:
    """Filtered beliefs (eq 5.6) with hidden interventions summed out."""
    grid = _Grid(params, ev, bins, None if prior is None else prior.p)
    log_f, loglik, _ = _forward(grid, prior)
    return _result(grid, log_f, loglik, False)


def smooth(params: Params, ev: Evidence, bins: int, prior: Belief | None = None) -> BeliefResult:
    """Smoothed beliefs (eq 5.7) with hidden interventions summed out; ``initial`` is t_0.

    The backward pass builds each step's matrix again rather than keeping K of them."""
    grid = _Grid(params, ev, bins, None if prior is None else prior.p)
    log_f, loglik, log_a0 = _forward(grid, prior)
    K = len(ev)
    log_beta = np.zeros(grid.B)
    smoothed = np.empty((K + 1, grid.B))
    smoothed[K] = log_f[-1]
    for k in range(K - 1, -1, -1):
        prev = log_a0 if k == 0 else log_f[k - 1]
        # beta_{k-1}(j) = sum_b M_k(j, b) beta_k(b), kept normalised against the belief
        log_beta = logsumexp(grid.log_step(k) + log_beta[None, :], axis=1)
        log_beta -= logsumexp(log_beta + prev)
        smoothed[k] = prev + log_beta
    return _result(grid, smoothed[1:], loglik, True, smoothed[0])


def predict(params: Params, ev: Evidence, target: str, bins: int,
            prior: Belief | None = None) -> Prediction:
    """Predictive distribution of ``target`` per step (eq 5.8), its factor removed from every
    step; for "i" the probabilities are (K, 2) over outcomes (0, 1)."""
    grid = _Grid(params, ev, bins, None if prior is None else prior.p)
    centres = grid.centres
    log_a, loglik, rows = _log_prior(prior, grid.B), 0.0, []
    for k in range(len(ev)):
        if target == "i":
            # P(i_k = u, t_k, the rest of step k | the past), kept apart per u
            obs = grid.log_obs(k)
            parts = [log_a[:, None] + grid.log_move(k, u) + obs for u in (0.0, 1.0)]
            q = np.array([logsumexp(x) for x in parts])
            joint = np.logaddexp(*parts)
        else:
            joint = log_a[:, None] + grid.log_step(k, skip=target)          # (j, b)
            if target == "c":
                q = np.array([logsumexp(joint + grid.critique.log_factor(v, centres[None, :],
                                                                         centres[:, None], k))
                              for v in Critique.outcomes])
            else:
                dens = grid.feedback.log_factor(FEEDBACK_GRID[:, None], centres[None, :],
                                                centres[None, :], k)
                q = logsumexp(dens + logsumexp(joint, axis=0)[None, :], axis=1)
        rows.append(np.exp(q - logsumexp(q)))
        log_a, step_ll = _advance(joint, k)
        loglik += step_ll
    probs = np.array(rows)
    outcomes = np.array([0.0, 1.0]) if target == "i" else (
        Critique.outcomes.copy() if target == "c" else FEEDBACK_GRID.copy())
    return Prediction(target=target, outcomes=outcomes, probs=probs,
                      mle=outcomes[np.argmax(probs, axis=1)], loglik=loglik)


def needed(params: Params, ev: Evidence, target: str | None = None) -> bool:
    """Whether ``ev`` (or predicting ``target`` on it) needs this module under ``params``."""
    return params.w_ti != 0.0 and (target == "i" or bool(np.isnan(ev.i).any()))


__all__ = ["filter", "needed", "predict", "smooth"]
