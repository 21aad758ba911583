"""Compiled kernels of :mod:`optimo.grouped`: OPTIMo's log-likelihood and gradient, one parameter
row at a time, each row over the sequences of its own group (numba).

The numpy engines (:mod:`optimo.dense`, :mod:`optimo.batched`) evaluate every row against every
sequence. Fitting many users at once needs the opposite: row r belongs to one user (group) and
sees only that user's sequences. Each row here is one pass over its group's steps:

1. **Factors of the row.** For every input configuration its group uses (the pair of
   performances and any transition input), the transition of eq 5.1 from each source bin's
   centre with the mean mu_j = c_j + shift - rate c_j (``rate`` the sum of the coefficients of
   terms that pull trust back, e.g. the reversion rate ``w_tr``): the bin masses over their
   normaliser M[j, b] and the derivative numerators of the mass in mu and sigma_t over the
   normaliser. Without such a term the masses depend on the bin difference alone and come from
   2B edge values per configuration; with one, from B + 1 edge values per source bin. The
   intervention factor of eq 5.2 per external cause over (source, destination) -- over the
   source only when ``w_id == -w_it`` (the intervention then depends on t_{k-1}, as with
   ``w_ti``); the critique factor of eq 5.3 per outcome over bin differences; the feedback
   normaliser of eq 5.4 per bin.
2. **Forward** (eq 5.6) in probability space: each step's prediction is scaled to a maximum of 1
   and the feedback factor is applied through its logarithm, scaled to its own maximum, so a
   report far from the belief (feedback noise 0.01) cannot underflow the step.
3. **Backward** (eq 5.7) with the gradient by Fisher's identity: the pair posterior of every
   step, contracted on the fly with the derivatives of the log factors.

**Certified or refused.** Every factor is at most 1 and every belief sums to 1, so a product that
underflows, or an entry below :data:`TINY` that is set to 0, moves a prediction by at most
``TINY`` per bin. Each step's bound on the absolute error of its normalised belief is weighed by
how strongly the later evidence favours any state (the backward message's maximum over its
expectation), as in :mod:`optimo.dense`; a row whose bounds add up to more than 1e-12 of its
likelihood, or whose evidence the arithmetic finds impossible, is refused (``ok`` False) and gets
a lower bound as its ``estimate``.

The kernels are tested against :class:`optimo.dense.DenseLikelihood` (numpy), which is tested
against :class:`~optimo.HistogramBackend` and brute-force enumeration.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: Every kernel is compiled on first use and cached on disk; a division by zero gives inf or nan
#: (caught by the checks that refuse a row), not an exception.
_jit = numba.njit(cache=True, error_model="numpy")

#: Entries, beliefs and messages below this are set to 0 (they cannot matter; see the bound).
TINY = 1e-300
#: A source row whose transition normaliser is below exp(FAR_ROW) is built in log space.
FAR_ROW = -7.0
#: Largest relative error of a row's likelihood the certificate accepts.
MAX_SHARE = 1e-12
#: Mass of each source's transition that the first pass of a row may leave out of its band.
CUT = 1e-30

#: Kinds of terms added to the transition's mean: -coef * t_{k-1}, +coef * i_k, +coef * e_k.
TRUST, INPUT_I, INPUT_E = 0, 1, 2

_SQRT1_2 = 0.7071067811865476
_LOG_SQRT_2PI = 0.9189385332046727
_INV_SQRT_2PI = 0.3989422804014327


@_jit
def _tail(z):
    """Phi(-|z|): the smaller of Phi(z) and 1 - Phi(z), to relative precision."""
    return 0.5 * math.erfc(abs(z) * _SQRT1_2)


@_jit
def _interval(zl, zh, tl, th):
    """Phi(zh) - Phi(zl) for zl <= zh from their tails tl = _tail(zl), th = _tail(zh)."""
    if zh <= 0.0:
        return th - tl
    if zl > 0.0:
        return tl - th
    return (1.0 - tl) - th


@_jit
def _log_tail(z):
    """log Phi(-|z|), accurate far beyond where Phi underflows."""
    x = abs(z)
    if x < 37.0:
        return math.log(0.5 * math.erfc(x * _SQRT1_2))
    x2 = x * x
    r = 1.0 / x2
    s = 1.0 - r * (1.0 - 3.0 * r * (1.0 - 5.0 * r * (1.0 - 7.0 * r * (1.0 - 9.0 * r
                                                                        * (1.0 - 11.0 * r)))))
    return -0.5 * x2 - math.log(x) - _LOG_SQRT_2PI + math.log(s)


@_jit
def _log1mexp(x):
    """log(1 - exp(x)) for x <= 0."""
    if x > -0.6931471805599453:
        return math.log(-math.expm1(x))
    return math.log1p(-math.exp(x))


@_jit
def _log_interval(zl, zh):
    """log(Phi(zh) - Phi(zl)) for zl < zh (-inf if equal)."""
    if not zh > zl:
        return -math.inf
    if zl > 0.0:                     # mirror to the lower side
        zl, zh = -zh, -zl
    if zh > 0.0:                     # straddles 0: at least a bin's worth of central mass
        return math.log(_interval(zl, zh, _tail(zl), _tail(zh)))
    hi = _log_tail(zh)
    d = _log_tail(zl) - hi
    if d >= 0.0:
        return -math.inf
    return hi + _log1mexp(d)


@_jit
def _log_phi(z):
    return -0.5 * z * z - _LOG_SQRT_2PI


@_jit
def _log_sigmoid(x):
    if x >= 0.0:
        return -math.log1p(math.exp(-x))
    return x - math.log1p(math.exp(x))


@_jit
def _logaddexp(a, b):
    if a == -math.inf:
        return b
    if b == -math.inf:
        return a
    if a > b:
        return a + math.log1p(math.exp(b - a))
    return b + math.log1p(math.exp(a - b))


@_jit
def _sigmoid(x):
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    u = math.exp(x)
    return u / (1.0 + u)


# --------------------------------------------------------------------------- transition rows


@_jit
def _row_from_edges(z, tz, pz, lo, sigma, M, Dm, Ds, j, B):
    """Masses over the normaliser and their derivative numerators for source j, whose
    destination bin b spans the standardised edges z[lo + b] and z[lo + b + 1] (``tz`` their
    tails, ``pz`` the standard normal density there); returns (d log Z / d mu,
    d log Z / d sigma), Z the mass between the edges of destination bins 0 and B."""
    za, zb = z[lo], z[lo + B]
    Z = _interval(za, zb, tz[lo], tz[lo + B])
    if Z > math.exp(FAR_ROW):
        inv = 1.0 / Z
        for b in range(B):
            n = lo + b
            m = _interval(z[n], z[n + 1], tz[n], tz[n + 1]) * inv
            if m < TINY:
                M[j, b] = 0.0
                Dm[j, b] = 0.0
                Ds[j, b] = 0.0
            else:
                M[j, b] = m
                Dm[j, b] = (pz[n] - pz[n + 1]) / sigma * inv
                Ds[j, b] = (z[n] * pz[n] - z[n + 1] * pz[n + 1]) / sigma * inv
        return (pz[lo] - pz[lo + B]) / sigma * inv, (za * pz[lo] - zb * pz[lo + B]) / sigma * inv
    # far row: the normaliser is tiny, so the ratios are taken in log space
    lz = _log_interval(za, zb)
    if lz == -math.inf:
        for b in range(B):
            M[j, b] = 0.0
            Dm[j, b] = 0.0
            Ds[j, b] = 0.0
        return 0.0, 0.0
    ql = math.exp(_log_phi(za) - lz)
    qa, qb = ql, math.exp(_log_phi(zb) - lz)
    for b in range(B):
        zl, zh = z[lo + b], z[lo + b + 1]
        qh = math.exp(_log_phi(zh) - lz)
        m = math.exp(_log_interval(zl, zh) - lz)
        if m < TINY:
            M[j, b] = 0.0
            Dm[j, b] = 0.0
            Ds[j, b] = 0.0
        else:
            M[j, b] = m
            Dm[j, b] = (ql - qh) / sigma
            Ds[j, b] = (zl * ql - zh * qh) / sigma
        ql = qh
    return (qa - qb) / sigma, (za * qa - zb * qb) / sigma


@_jit
def _band(M, j, B, cut, first, last, lost):
    """The band of source j: the destinations whose mass is at least ``cut`` / B (all nonzero
    ones when ``cut`` is 0); ``lost[j]`` gets the mass left out (at most ``cut``)."""
    floor = cut / B
    a, z = B, -1
    for b in range(B):
        if M[j, b] > floor:
            if a == B:
                a = b
            z = b
    out = 0.0
    for b in range(B):
        if b < a or b > z:
            out += M[j, b]
    first[j], last[j], lost[j] = a, z, out


@_jit
def _edges(zbuf, tbuf, pbuf, n):
    for m in range(n):
        z = zbuf[m]
        tbuf[m] = _tail(z)
        pbuf[m] = math.exp(-0.5 * z * z) * _INV_SQRT_2PI


@_jit
def build_transition(shift, rate, sigma, B, cut, M, Dm, Ds, dZm, dZs, first, last, lost, zbuf,
                     tbuf, pbuf):
    """The transition of one configuration into M, Dm, Ds (B, B), dZm, dZs (B,) and each
    source's band (``first``, ``last``, ``lost``: see :func:`_band`): mean
    mu_j = c_j + shift - rate c_j, s.d. ``sigma``."""
    if rate == 0.0:
        # the edges of the bin differences d = b - j, x_m = (m - B + 0.5) / B for
        # m = 0 .. 2B - 1, serve every source: j's destinations run over edges B - 1 - j ..
        for m in range(2 * B):
            zbuf[m] = ((m - B + 0.5) / B - shift) / sigma
        _edges(zbuf, tbuf, pbuf, 2 * B)
        for j in range(B):
            dZm[j], dZs[j] = _row_from_edges(zbuf, tbuf, pbuf, B - 1 - j, sigma, M, Dm, Ds, j, B)
            _band(M, j, B, cut, first, last, lost)
        return
    for j in range(B):
        mu = (j + 0.5) / B * (1.0 - rate) + shift
        for b in range(B + 1):
            zbuf[b] = (b / B - mu) / sigma
        _edges(zbuf, tbuf, pbuf, B + 1)
        dZm[j], dZs[j] = _row_from_edges(zbuf, tbuf, pbuf, 0, sigma, M, Dm, Ds, j, B)
        _band(M, j, B, cut, first, last, lost)


# ------------------------------------------------------------------------------- critique


@_jit
def critique_tables(o, k, beta, B, Oc, Gc, logOc):
    """Eq 5.3 per outcome c (index c + 1) at trust changes d / B, d = -(B - 1) .. B - 1:
    Oc[c, d + B - 1] = P(c | Δt), logOc its logarithm and Gc[c, q, .] =
    d log P / d (o_c, k_c, b_c)[q]."""
    log_b = math.log(beta) if beta > 0.0 else -math.inf
    log_scale = math.log1p(-3.0 * beta) if beta < 1.0 / 3.0 else -math.inf
    scale = 1.0 - 3.0 * beta
    for n in range(2 * B - 1):
        dt = (n - (B - 1)) / B
        up = k * (dt - o)
        down = k * (-dt - o)
        lp_up = _logaddexp(log_b, log_scale + _log_sigmoid(up))
        lp_dn = _logaddexp(log_b, log_scale + _log_sigmoid(down))
        ls_neg_up, ls_dn = _log_sigmoid(-up), _log_sigmoid(down)
        if ls_neg_up > ls_dn:
            gap = ls_neg_up + _log1mexp(min(ls_dn - ls_neg_up, 0.0))
        else:
            gap = -math.inf
        lp_zero = _logaddexp(log_b, log_scale + gap)
        Oc[0, n] = math.exp(lp_dn)
        Oc[1, n] = math.exp(lp_zero)
        Oc[2, n] = math.exp(lp_up)
        logOc[0, n], logOc[1, n], logOc[2, n] = lp_dn, lp_zero, lp_up
        s_up, s_dn = _sigmoid(up), _sigmoid(down)
        d_up, d_dn = s_up * (1.0 - s_up), s_dn * (1.0 - s_dn)
        # derivatives of P(+1) and P(-1) in (o, k, b); P(0) takes minus their sum
        u0, u1, u2 = -scale * d_up * k, scale * d_up * (dt - o), 1.0 - 3.0 * s_up
        w0, w1, w2 = -scale * d_dn * k, scale * d_dn * (-dt - o), 1.0 - 3.0 * s_dn
        for c in range(3):
            lp = lp_dn if c == 0 else (lp_zero if c == 1 else lp_up)
            if c == 0:
                g0, g1, g2 = w0, w1, w2
            elif c == 2:
                g0, g1, g2 = u0, u1, u2
            else:
                g0, g1, g2 = -(u0 + w0), -(u1 + w1), -(u2 + w2)
            if lp > -700.0:
                inv = math.exp(-lp)
                Gc[c, 0, n] = g0 * inv
                Gc[c, 1, n] = g1 * inv
                Gc[c, 2, n] = g2 * inv
            else:
                Gc[c, 0, n] = 0.0
                Gc[c, 1, n] = 0.0
                Gc[c, 2, n] = 0.0


# --------------------------------------------------------------------------------- the row

#: How the intervention factor of a row is held: none observed, over sources (t_{k-1} only),
#: as a product exp(-alpha_b) exp(-beta_j) of the odds, or as a full table.
_NONE, _PREV, _PRODUCT, _TABLE = 0, 1, 2, 3


@_jit
def _row_factors(j, a0, a1, code, crit, imode, P1, P0, Ea, Fj, Oc, B, fac, res):
    """fac[b] = intervention x critique factor of source j at destinations a0..a1, and
    res[b] = d log P(i) / d logit there (the residual i - P(i = 1))."""
    iv = code // 2
    e = code % 2
    for b in range(a0, a1 + 1):
        o = 1.0
        r = 0.0
        if code >= 0:
            if imode == _PREV:
                p1 = P1[e, j, 0]
                p0 = P0[e, j, 0]
            elif imode == _PRODUCT:
                u = Ea[e, b] * Fj[j]
                p1 = 1.0 / (1.0 + u)
                p0 = u * p1
            else:
                p1 = P1[e, j, b]
                p0 = P0[e, j, b]
            if iv == 1:
                o, r = p1, p0
            else:
                o, r = p0, -p1
        if crit >= 0:
            o *= Oc[crit, b - j + B - 1]
        fac[b] = o
        res[b] = r


@_jit
def _log_step(alpha, out, shift, rate, sigma, B, code, crit, w_ib, w_it, w_id, w_ie, logOc,
              f, sigma_f, log_zf, work):
    """One forward step entirely in log space, every factor from its exact logarithm: the
    normalised belief into ``out`` and the step's log-likelihood (-inf where the evidence is
    impossible). For steps whose probability-space products all underflow; O(B^2) logarithms
    of normal tails, so only taken there."""
    iv = code // 2
    e = code % 2
    for b in range(B):
        work[b] = -math.inf
    for j in range(B):
        a = alpha[j]
        if a <= 0.0:
            continue
        la = math.log(a)
        cj = (j + 0.5) / B
        mu = cj * (1.0 - rate) + shift
        lz = _log_interval(-mu / sigma, (1.0 - mu) / sigma)
        if lz == -math.inf:
            continue
        for b in range(B):
            cb = (b + 0.5) / B
            x = la + _log_interval((b / B - mu) / sigma, ((b + 1) / B - mu) / sigma) - lz
            if code >= 0:
                logit = w_ib + w_it * cb + w_id * (cb - cj) + w_ie * e
                x += _log_sigmoid(logit if iv == 1 else -logit)
            if crit >= 0:
                x += logOc[crit, b - j + B - 1]
            work[b] = _logaddexp(work[b], x)
    if not math.isnan(f):
        for b in range(B):
            cb = (b + 0.5) / B
            z = (f - cb) / sigma_f
            work[b] += -0.5 * z * z - math.log(sigma_f) - _LOG_SQRT_2PI - log_zf[b]
    top = -math.inf
    for b in range(B):
        if work[b] > top:
            top = work[b]
    if top == -math.inf:
        for b in range(B):
            out[b] = 1.0 / B
        return -math.inf
    total = 0.0
    for b in range(B):
        total += math.exp(work[b] - top)
    for b in range(B):
        x = math.exp(work[b] - top) / total
        out[b] = x if x >= TINY else 0.0
    return top + math.log(total)


@_jit
def evaluate_row(theta, kinds, B, alpha0, cfg_p, cfg_prev, cfg_i, cfg_e, key_cfg, key_code,
                 key_crit, step_key, step_f, seq_start, seqs, cfgs, keys, budget, uses_e,
                 uses_crit, grad):
    """Log-likelihood of one row over the sequences ``seqs`` (indices) and its gradient into
    ``grad`` (P,); returns (loglik, share, bad, estimate). The transition is first cut to the
    bands that hold all but 1e-30 of each source's mass; where the certificate finds that cut
    could matter, the row is computed again on the full bands."""
    out = _row_pass(theta, kinds, B, alpha0, cfg_p, cfg_prev, cfg_i, cfg_e, key_cfg, key_code,
                    key_crit, step_key, step_f, seq_start, seqs, cfgs, keys, budget, uses_e,
                    uses_crit, grad, CUT)
    if not out[2] and out[1] > MAX_SHARE:
        out = _row_pass(theta, kinds, B, alpha0, cfg_p, cfg_prev, cfg_i, cfg_e, key_cfg,
                        key_code, key_crit, step_key, step_f, seq_start, seqs, cfgs, keys,
                        budget, uses_e, uses_crit, grad, 0.0)
    return out


@_jit
def _row_pass(theta, kinds, B, alpha0, cfg_p, cfg_prev, cfg_i, cfg_e, key_cfg, key_code,
              key_crit, step_key, step_f, seq_start, seqs, cfgs, keys, budget, uses_e, uses_crit,
              grad, cut):
    P = theta.size
    n_terms = kinds.size
    sigma_t, sigma_f = theta[10], theta[11]
    w_tb, w_tp, w_td = theta[0], theta[1], theta[2]
    w_ib, w_it, w_id, w_ie = theta[3], theta[4], theta[5], theta[6]
    rate = 0.0
    for m in range(n_terms):
        if kinds[m] == TRUST:
            rate += theta[12 + m]
    centres = (np.arange(B) + 0.5) / B
    for q in range(P):
        grad[q] = 0.0

    # feedback normaliser of eq 5.4 per bin
    log_zf = np.empty(B)
    dlog_zf = np.empty(B)
    for b in range(B):
        za, zb = -centres[b] / sigma_f, (1.0 - centres[b]) / sigma_f
        lz = _log_interval(za, zb)
        log_zf[b] = lz
        qa, qb = math.exp(_log_phi(za) - lz), math.exp(_log_phi(zb) - lz)
        dlog_zf[b] = (za * qa - zb * qb) / sigma_f

    # intervention factors of eq 5.2 per external cause
    imode = _NONE
    if uses_e[0] or uses_e[1]:
        if w_id == -w_it:
            imode = _PREV
        else:
            # logit = w_ib + (w_it + w_id) c_b + w_ie e - w_id c_j: the odds of i = 0 factor
            top = abs(w_ib) + abs(w_it + w_id) + abs(w_ie) + abs(w_id)
            imode = _PRODUCT if top < 300.0 else _TABLE
    Ea = np.ones((2, B))
    Fj = np.ones(B)
    nP = B if imode == _PREV or imode == _TABLE else 1
    wP = B if imode == _TABLE else 1
    P1 = np.zeros((2, nP, wP))
    P0 = np.zeros((2, nP, wP))
    for e in range(2):
        if not uses_e[e]:
            continue
        if imode == _PREV:
            for j in range(B):
                x = w_ib + w_it * centres[j] + w_ie * e
                P1[e, j, 0] = _sigmoid(x)
                P0[e, j, 0] = _sigmoid(-x)
        elif imode == _PRODUCT:
            for b in range(B):
                Ea[e, b] = math.exp(-(w_ib + (w_it + w_id) * centres[b] + w_ie * e))
        elif imode == _TABLE:
            for j in range(B):
                for b in range(B):
                    x = w_ib + w_it * centres[b] + w_id * (centres[b] - centres[j]) + w_ie * e
                    P1[e, j, b] = _sigmoid(x)
                    P0[e, j, b] = _sigmoid(-x)
    if imode == _PRODUCT:
        for j in range(B):
            Fj[j] = math.exp(w_id * centres[j])

    Oc = np.zeros((3, 2 * B - 1))
    Gc = np.zeros((3, 3, 2 * B - 1))
    logOc = np.zeros((3, 2 * B - 1))
    if uses_crit:
        critique_tables(theta[7], theta[8], theta[9], B, Oc, Gc, logOc)

    # transitions per configuration (M, its derivative numerators Dm and Ds, the normaliser's
    # derivatives dZm and dZs, each source's band) and tables per key (T = M x intervention x
    # critique), all kept when they fit in ``budget`` bytes, else rebuilt where a step needs one
    n_cfg, n_key = cfgs.size, keys.size
    cached = (3 * n_cfg + 2 * n_key) * B * B * 8 <= budget
    cs = n_cfg if cached else 1
    ks = n_key if cached else 1
    M = np.empty((cs, B, B))
    Dm = np.empty((cs, B, B))
    Ds = np.empty((cs, B, B))
    dZm = np.zeros((cs, B))
    dZs = np.zeros((cs, B))
    first = np.zeros((cs, B), dtype=np.int64)
    last = np.zeros((cs, B), dtype=np.int64)
    lost = np.zeros((cs, B))
    T = np.empty((ks, B, B))
    W = np.zeros((ks if cached else 0, B, B))
    zbuf = np.empty(2 * B + 1)
    tbuf = np.empty(2 * B + 1)
    pbuf = np.empty(2 * B + 1)
    fac = np.ones(B)
    res = np.zeros(B)
    cslot_of = np.full(cfg_p.size, -1, dtype=np.int64)
    kslot_of = np.full(key_cfg.size, -1, dtype=np.int64)
    for n in range(n_cfg):
        cslot_of[cfgs[n]] = n if cached else 0
    for n in range(n_key):
        kslot_of[keys[n]] = n if cached else 0
    shifts = np.empty(cfg_p.size)
    for n in range(n_cfg):
        g = cfgs[n]
        sh = w_tb + w_tp * cfg_p[g] + w_td * (cfg_p[g] - cfg_prev[g])
        for m in range(n_terms):
            if kinds[m] == INPUT_I:
                sh += theta[12 + m] * cfg_i[g]
            elif kinds[m] == INPUT_E:
                sh += theta[12 + m] * cfg_e[g]
        shifts[g] = sh
    state = np.full(2, -1, dtype=np.int64)      # the configuration and key last built
    if cached:
        for n in range(n_cfg):
            g = cfgs[n]
            build_transition(shifts[g], rate, sigma_t, B, cut, M[n], Dm[n], Ds[n], dZm[n],
                             dZs[n], first[n], last[n], lost[n], zbuf, tbuf, pbuf)
        for n in range(n_key):
            q = keys[n]
            c = cslot_of[key_cfg[q]]
            _fill_table(T[n], M[c], first[c], last[c], key_code[q], key_crit[q], imode, P1,
                        P0, Ea, Fj, Oc, B, fac, res)

    # per configuration: d loglik / d mean (summed over sources, and weighted by c_j), sigma_t
    g_mu = np.zeros(cfg_p.size)
    g_muc = np.zeros(cfg_p.size)
    g_sig = np.zeros(cfg_p.size)
    acc = np.zeros(3)            # eq 5.2's summed residuals (times 1, c_b, c_j)
    g_i1 = np.zeros(1)           # ... at steps with an external cause
    g_c = np.zeros((3, 2 * B - 1))
    g_sf = 0.0

    n = seqs.size
    lengths = np.empty(n, dtype=np.int64)
    K = 0
    for p in range(n):
        lengths[p] = seq_start[seqs[p] + 1] - seq_start[seqs[p]]
        K = max(K, lengths[p])
    alph = np.empty((K + 1, n, B))
    for p in range(n):
        for b in range(B):
            alph[0, p, b] = alpha0[b]
    err = np.zeros((K, n))
    lof = np.empty(B)
    post = np.empty(B)
    loglik = 0.0
    estimate = 0.0
    share = 0.0
    bad = False
    log_sf = math.log(sigma_f)
    # forward (eq 5.6): the sequences advance together, a matrix product per table
    for k in range(K):
        pos, qs = _active(k, seqs, lengths, seq_start, step_key)
        r0 = 0
        while r0 < pos.size:
            r1 = r0
            while r1 < pos.size and qs[r1] == qs[r0]:
                r1 += 1
            q = qs[r0]
            g = key_cfg[q]
            c, t = _prepare(q, cached, state, cslot_of, kslot_of, key_cfg, key_code, key_crit,
                            shifts, rate, sigma_t, B, cut, M, Dm, Ds, dZm, dZs, first, last,
                            lost, zbuf, tbuf, pbuf, T, imode, P1, P0, Ea, Fj, Oc, fac, res)
            m = r1 - r0
            A = np.empty((m, B))
            for i in range(m):
                A[i] = alph[k, pos[r0 + i]]
            P = _times(A, T[t])
            code, crit = key_code[q], key_crit[q]
            for i in range(m):
                p = pos[r0 + i]
                f = step_f[seq_start[seqs[p]] + k]
                pred = P[i]
                cutmass = 0.0
                for j in range(B):
                    cutmass += A[i, j] * lost[c, j]
                top = 0.0
                for b in range(B):
                    if pred[b] > top:
                        top = pred[b]
                total = 0.0
                mx = 0.0
                if top > 0.0:
                    if not math.isnan(f):
                        mx = -math.inf
                        for b in range(B):
                            z = (f - centres[b]) / sigma_f
                            lof[b] = -0.5 * z * z - log_sf - _LOG_SQRT_2PI - log_zf[b]
                            if lof[b] > mx:
                                mx = lof[b]
                        for b in range(B):
                            post[b] = pred[b] / top * math.exp(lof[b] - mx)
                    else:
                        for b in range(B):
                            post[b] = pred[b] / top
                    for b in range(B):
                        total += post[b]
                if not total > 1e-280:
                    # every prediction, or every weighed one, underflowed: this step in log
                    # space, the row's gradient left to the exact backend (the estimate is
                    # its exact log-likelihood)
                    bad = True
                    step_ll = _log_step(A[i], alph[k + 1, p], shifts[g], rate, sigma_t, B,
                                        code, crit, w_ib, w_it, w_id, w_ie, logOc, f,
                                        sigma_f, log_zf, post)
                    loglik += step_ll
                    estimate += step_ll
                    continue
                step_ll = math.log(top) + mx + math.log(total)
                loglik += step_ll
                estimate += step_ll
                flushed = 0.0
                for b in range(B):
                    x = post[b] / total
                    if x < TINY:
                        flushed += x
                        x = 0.0
                    alph[k + 1, p, b] = x
                # absolute error of the normalised belief: underflow and flushing (TINY per
                # bin) and the mass the bands left out (at most cutmass, scaled as the belief)
                err[k, p] = (B * TINY + cutmass) / top / total + flushed + B * TINY
            r0 = r1
    if bad:
        return estimate, share, True, estimate
    # backward (eq 5.7) with the gradient by Fisher's identity: each table's pair posteriors
    # W[j, b] / T[j, b] summed over the steps that use it, contracted at the end
    beta = np.ones((n, B))
    for k in range(K - 1, -1, -1):
        pos, qs = _active(k, seqs, lengths, seq_start, step_key)
        r0 = 0
        while r0 < pos.size:
            r1 = r0
            while r1 < pos.size and qs[r1] == qs[r0]:
                r1 += 1
            q = qs[r0]
            g = key_cfg[q]
            c, t = _prepare(q, cached, state, cslot_of, kslot_of, key_cfg, key_code, key_crit,
                            shifts, rate, sigma_t, B, cut, M, Dm, Ds, dZm, dZs, first, last,
                            lost, zbuf, tbuf, pbuf, T, imode, P1, P0, Ea, Fj, Oc, fac, res)
            m = r1 - r0
            A = np.empty((m, B))
            V = np.empty((m, B))
            for i in range(m):
                p = pos[r0 + i]
                A[i] = alph[k, p]
                f = step_f[seq_start[seqs[p]] + k]
                # the smoothed belief of t_k: certificate and sigma_f's gradient
                ab = 0.0
                for b in range(B):
                    ab += alph[k + 1, p, b] * beta[p, b]
                if not ab > 0.0:
                    bad = True
                    break
                share += err[k, p] / ab
                if not math.isnan(f):
                    mx = -math.inf
                    gs = 0.0
                    for b in range(B):
                        z = (f - centres[b]) / sigma_f
                        lof[b] = -0.5 * z * z - log_sf - _LOG_SQRT_2PI - log_zf[b]
                        if lof[b] > mx:
                            mx = lof[b]
                        gs += alph[k + 1, p, b] * beta[p, b] * ((z * z - 1.0) / sigma_f
                                                                 - dlog_zf[b])
                    g_sf += gs / ab
                    for b in range(B):
                        V[i, b] = beta[p, b] * math.exp(lof[b] - mx)
                else:
                    for b in range(B):
                        V[i, b] = beta[p, b]
            if bad:
                break
            NB = _times_transposed(V, T[t])
            for i in range(m):
                norm = 0.0
                for j in range(B):
                    norm += A[i, j] * NB[i, j]
                if not norm > 0.0:
                    bad = True
                    break
                inv = 1.0 / norm
                for b in range(B):
                    V[i, b] *= inv
            if bad:
                break
            if cached:
                _add_outer(A, V, W[t])
            else:
                Wk = np.zeros((B, B))
                _add_outer(A, V, Wk)
                _contract(Wk, q, c, key_cfg, key_code, key_crit, M, Dm, Ds, dZm, dZs, first,
                          last, imode, P1, P0, Ea, Fj, Oc, B, fac, res, centres, g_mu, g_muc,
                          g_sig, acc, g_i1, g_c)
            for i in range(m):
                p = pos[r0 + i]
                top = 0.0
                for j in range(B):
                    if NB[i, j] > top:
                        top = NB[i, j]
                if not top > 0.0:
                    bad = True
                    break
                for j in range(B):
                    x = NB[i, j] / top
                    beta[p, j] = x if x >= TINY else 0.0
                share += 2.0 * B * TINY / top
            if bad:
                break
            r0 = r1
        if bad:
            break
    if bad:
        return estimate, share, True, estimate
    if cached:
        for nk in range(n_key):
            q = keys[nk]
            _contract(W[nk], q, cslot_of[key_cfg[q]], key_cfg, key_code, key_crit, M, Dm, Ds,
                      dZm, dZs, first, last, imode, P1, P0, Ea, Fj, Oc, B, fac, res, centres,
                      g_mu, g_muc, g_sig, acc, g_i1, g_c)
    # the gradient: each configuration's mean derivative times the inputs of its mean
    for g in cfgs:
        grad[0] += g_mu[g]
        grad[1] += g_mu[g] * cfg_p[g]
        grad[2] += g_mu[g] * (cfg_p[g] - cfg_prev[g])
        grad[10] += g_sig[g]
        for m in range(n_terms):
            if kinds[m] == TRUST:
                grad[12 + m] -= g_muc[g]
            elif kinds[m] == INPUT_I:
                grad[12 + m] += g_mu[g] * cfg_i[g]
            else:
                grad[12 + m] += g_mu[g] * cfg_e[g]
    # eq 5.2's logit is linear in (1, t_k, t_k - t_{k-1}, e_k)
    grad[3] = acc[0]
    grad[4] = acc[1]
    grad[5] = acc[1] - acc[2]
    grad[6] = g_i1[0]
    for cc in range(3):
        for q in range(3):
            tot = 0.0
            for nn in range(2 * B - 1):
                tot += g_c[cc, nn] * Gc[cc, q, nn]
            grad[7 + q] += tot
    grad[11] = g_sf
    return loglik, share, False, estimate


#: Below this many sequences a step's products are plain loops (BLAS costs more per call).
_BLAS_ROWS = 8


@_jit
def _times(A, T):
    """A @ T for A (m, B) and T (B, B)."""
    if A.shape[0] >= _BLAS_ROWS:
        return np.dot(A, T)
    m, B = A.shape
    out = np.zeros((m, B))
    for i in range(m):
        for j in range(B):
            a = A[i, j]
            if a != 0.0:
                for b in range(B):
                    out[i, b] += a * T[j, b]
    return out


@_jit
def _times_transposed(V, T):
    """V @ T.T for V (m, B) and T (B, B)."""
    if V.shape[0] >= _BLAS_ROWS:
        return np.dot(V, T.T)
    m, B = V.shape
    out = np.empty((m, B))
    for i in range(m):
        for j in range(B):
            acc = 0.0
            for b in range(B):
                acc += T[j, b] * V[i, b]
            out[i, j] = acc
    return out


@_jit
def _add_outer(A, V, W):
    """W += A.T @ V for A, V (m, B)."""
    if A.shape[0] >= _BLAS_ROWS:
        W += np.dot(A.T, V)
        return
    m, B = A.shape
    for i in range(m):
        for j in range(B):
            a = A[i, j]
            if a != 0.0:
                for b in range(B):
                    W[j, b] += a * V[i, b]


@_jit
def _active(k, seqs, lengths, seq_start, step_key):
    """The positions of the group's sequences with a step k, sorted by that step's key, and
    the keys."""
    cnt = 0
    for p in range(seqs.size):
        if lengths[p] > k:
            cnt += 1
    pos = np.empty(cnt, dtype=np.int64)
    qs = np.empty(cnt, dtype=np.int64)
    i = 0
    for p in range(seqs.size):
        if lengths[p] > k:
            pos[i] = p
            qs[i] = step_key[seq_start[seqs[p]] + k]
            i += 1
    order = np.argsort(qs, kind="mergesort")
    return pos[order], qs[order]


@_jit
def _fill_table(T, M, first, last, code, crit, imode, P1, P0, Ea, Fj, Oc, B, fac, res):
    """T[j, b] = M[j, b] x the intervention and critique factors, 0 outside the bands."""
    plain = code < 0 and crit < 0
    for j in range(B):
        for b in range(B):
            T[j, b] = 0.0
        lo, hi = first[j], last[j]
        if plain:
            for b in range(lo, hi + 1):
                T[j, b] = M[j, b]
        else:
            _row_factors(j, lo, hi, code, crit, imode, P1, P0, Ea, Fj, Oc, B, fac, res)
            for b in range(lo, hi + 1):
                T[j, b] = M[j, b] * fac[b]


@_jit
def _prepare(q, cached, state, cslot_of, kslot_of, key_cfg, key_code, key_crit, shifts, rate,
             sigma, B, cut, M, Dm, Ds, dZm, dZs, first, last, lost, zbuf, tbuf, pbuf, T, imode,
             P1, P0, Ea, Fj, Oc, fac, res):
    """The slots of key q's transition and table, built first where they are not kept."""
    g = key_cfg[q]
    if cached:
        return cslot_of[g], kslot_of[q]
    if state[0] != g:
        build_transition(shifts[g], rate, sigma, B, cut, M[0], Dm[0], Ds[0], dZm[0], dZs[0],
                         first[0], last[0], lost[0], zbuf, tbuf, pbuf)
        state[0] = g
        state[1] = -1
    if state[1] != q:
        _fill_table(T[0], M[0], first[0], last[0], key_code[q], key_crit[q], imode, P1, P0,
                    Ea, Fj, Oc, B, fac, res)
        state[1] = q
    return 0, 0


@_jit
def _contract(Wk, q, c, key_cfg, key_code, key_crit, M, Dm, Ds, dZm, dZs, first, last, imode,
              P1, P0, Ea, Fj, Oc, B, fac, res, centres, g_mu, g_muc, g_sig, acc, g_i1, g_c):
    """Key q's summed pair posteriors xi = Wk x T, contracted with the derivatives of its log
    factors: eq 5.1's mean and sigma_t (per configuration), eq 5.2's logit, eq 5.3 by bin
    difference."""
    g = key_cfg[q]
    code, crit = key_code[q], key_crit[q]
    plain = code < 0 and crit < 0
    gm = 0.0
    gmc = 0.0
    gs = 0.0
    gi0 = 0.0
    gib = 0.0
    gij = 0.0
    for j in range(B):
        lo, hi = first[c, j], last[c, j]
        if hi < lo:
            continue
        if not plain:
            _row_factors(j, lo, hi, code, crit, imode, P1, P0, Ea, Fj, Oc, B, fac, res)
        s = 0.0
        dm = 0.0
        ds = 0.0
        ri = 0.0
        rib = 0.0
        for b in range(lo, hi + 1):
            w = Wk[j, b]
            o = 1.0 if plain else fac[b]
            wo = w * o
            x = wo * M[c, j, b]
            s += x
            dm += wo * Dm[c, j, b]
            ds += wo * Ds[c, j, b]
            if code >= 0:
                ri += x * res[b]
                rib += x * res[b] * centres[b]
            if crit >= 0:
                g_c[crit, b - j + B - 1] += x
        y = dm - s * dZm[c, j]
        gm += y
        gmc += y * centres[j]
        gs += ds - s * dZs[c, j]
        gi0 += ri
        gib += rib
        gij += ri * centres[j]
    g_mu[g] += gm
    g_muc[g] += gmc
    g_sig[g] += gs
    if code >= 0:
        acc[0] += gi0
        acc[1] += gib
        acc[2] += gij
        if code % 2 == 1:
            g_i1[0] += gi0


@numba.njit(cache=True, parallel=True, error_model="numpy")
def evaluate(rows, row_group, kinds, B, alpha0, cfg_p, cfg_prev, cfg_i, cfg_e, key_cfg,
             key_code, key_crit, step_key, step_f, seq_start, gseq_start, gseq, gcfg_start,
             gcfg, gkey_start, gkey, g_uses_e, g_uses_crit, budget, loglik, grad, share, bad,
             estimate):
    """Every row (R, P) over its group's sequences (rows in parallel; each is independent)."""
    R = rows.shape[0]
    for r in numba.prange(R):
        g = row_group[r]
        seqs = gseq[gseq_start[g]:gseq_start[g + 1]]
        cfgs = gcfg[gcfg_start[g]:gcfg_start[g + 1]]
        keys = gkey[gkey_start[g]:gkey_start[g + 1]]
        ll, sh, bd, est = evaluate_row(rows[r], kinds, B, alpha0, cfg_p, cfg_prev, cfg_i, cfg_e,
                                       key_cfg, key_code, key_crit, step_key, step_f,
                                       seq_start, seqs, cfgs, keys, budget, g_uses_e[g],
                                       g_uses_crit[g], grad[r])
        loglik[r] = ll
        share[r] = sh
        bad[r] = bd
        estimate[r] = est
