"""A plain dense transcription of OPTIMo's histogram recursions (eqs 5.1-5.8).

This module exists to check and to time :mod:`optimo.histogram`: it builds the full B x B
transition and observation matrices at every step straight from the equations with
``scipy.stats`` and ``scipy.special``, with none of the backend's windowing, caching or log-space
care. It is slow (O(K B^2)) and can underflow under extreme parameters; use it on ordinary
inputs only.
"""

from __future__ import annotations

import numpy as np
from scipy import special, stats

from .params import Params


def _pairwise(params: Params, p_k, p_prev, i_k, e_k, c_k, f_k, bins: int, skip=()):
    centres = (np.arange(bins) + 0.5) / bins
    edges = np.arange(bins + 1) / bins
    # source j; w_tr = 0 is eq 5.1, otherwise trust reverts (optimo.cpds.RevertingPropagation)
    mu = ((1.0 - params.w_tr) * centres + params.w_tb + params.w_tp * p_k
          + params.w_td * (p_k - p_prev))
    if params.w_ti != 0.0:    # the intervention moves trust (optimo.advice)
        if np.isnan(i_k) or "i" in skip:
            raise ValueError("the reference takes w_ti only with the intervention observed")
        mu = mu + params.w_ti * i_k
    # masses as differences of the upper tail for means below the middle and of the lower tail
    # above it, so that a mean pushed outside [0, 1] does not cancel to 0 / 0
    low = (mu < 0.5)[:, None]
    cdf = stats.norm.cdf(edges[None, :], loc=mu[:, None], scale=params.sigma_t)   # (j, edge)
    sf = stats.norm.sf(edges[None, :], loc=mu[:, None], scale=params.sigma_t)
    trans = np.where(low, -np.diff(sf, axis=1), np.diff(cdf, axis=1))  # (source j, dest b)
    trans /= np.where(low, sf[:, :1] - sf[:, -1:], cdf[:, -1:] - cdf[:, :1])
    t = centres[None, :]          # destination t_k along columns
    tp = centres[:, None]         # source t_{k-1} along rows
    obs = np.ones((bins, bins))
    if not np.isnan(i_k) and "i" not in skip:
        z = params.w_ib + params.w_it * t + params.w_id * (t - tp) + params.w_ie * e_k
        s = special.expit(z)
        obs *= s if i_k == 1 else 1.0 - s
    if not np.isnan(c_k) and "c" not in skip:
        obs *= critique_prob(params, c_k, t - tp)
    if not np.isnan(f_k) and "f" not in skip:
        dens = stats.truncnorm.pdf(f_k, -centres / params.sigma_f, (1 - centres) / params.sigma_f,
                                   loc=centres, scale=params.sigma_f)
        obs *= dens[None, :]
    return trans * obs  # (source j, destination b)


def critique_prob(params: Params, c: float, dt):
    up = params.b_c + (1 - 3 * params.b_c) * special.expit(params.k_c * (dt - params.o_c))
    down = params.b_c + (1 - 3 * params.b_c) * special.expit(params.k_c * (-dt - params.o_c))
    return up if c == 1 else down if c == -1 else 1.0 - up - down


def dense_filter(params: Params, p, i, e, c, f, bins: int = 300, prior=None, skip=()):
    """Filtered bin probabilities (K, B) and the log-likelihood, by dense matrices."""
    K = len(p)
    alpha = np.full(bins, 1.0 / bins) if prior is None else np.asarray(prior, float)
    out = np.empty((K, bins))
    loglik = 0.0
    joints = []
    for k in range(K):
        m = _pairwise(params, p[k], p[k - 1] if k else p[0], i[k], e[k], c[k], f[k], bins, skip)
        joint = alpha[:, None] * m
        pred = joint.sum(axis=0)
        tot = pred.sum()
        loglik += np.log(tot)
        alpha = pred / tot
        out[k] = alpha
        joints.append(joint / tot)
    return out, loglik, joints


def dense_smooth(params: Params, p, i, e, c, f, bins: int = 300, prior=None):
    """Smoothed bin probabilities (K+1, B), row 0 being t_0, by eq 5.7 with dense matrices."""
    filt, loglik, joints = dense_filter(params, p, i, e, c, f, bins, prior)
    K = len(p)
    out = np.empty((K + 1, bins))
    out[K] = filt[-1]
    for k in range(K - 1, -1, -1):
        joint = joints[k]                     # P(t_k-1 = j, t_k = b | data up to k)
        cond = joint / np.where(joint.sum(axis=0) > 0, joint.sum(axis=0), 1.0)[None, :]
        out[k] = cond @ out[k + 1]
    return out, loglik


def dense_predict(params: Params, target: str, p, i, e, c, f, bins: int = 300, prior=None):
    """Predictive probabilities of ``target`` per step (eq 5.8), by dense matrices."""
    K = len(p)
    alpha = np.full(bins, 1.0 / bins) if prior is None else np.asarray(prior, float)
    centres = (np.arange(bins) + 0.5) / bins
    t, tp = centres[None, :], centres[:, None]
    rows = []
    for k in range(K):
        m = _pairwise(params, p[k], p[k - 1] if k else p[0], i[k], e[k], c[k], f[k], bins,
                      skip=(target,))
        joint = alpha[:, None] * m
        joint /= joint.sum()
        if target == "i":
            s = special.expit(params.w_ib + params.w_it * t + params.w_id * (t - tp)
                              + params.w_ie * e[k])
            rows.append(float((joint * s).sum()))
        elif target == "c":
            rows.append([float((joint * critique_prob(params, v, t - tp)).sum())
                         for v in (-1, 0, 1)])
        else:
            grid = (np.arange(100) + 0.5) / 100
            marg = joint.sum(axis=0)
            dens = stats.truncnorm.pdf(grid[:, None], -centres / params.sigma_f,
                                       (1 - centres) / params.sigma_f, loc=centres,
                                       scale=params.sigma_f)
            q = dens @ marg
            rows.append(q / q.sum())
        alpha = joint.sum(axis=0)
    return np.array(rows)
