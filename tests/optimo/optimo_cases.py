"""Shared evidence and parameter cases for the optimo tests."""
import numpy as np

import optimo

MODERATE = optimo.Params(w_tb=-0.01, w_tp=0.02, w_td=0.01, w_ib=3.0, w_it=-5.0, w_id=-50.0,
                         w_ie=2.0, o_c=0.003, k_c=300.0, b_c=0.05)


def random_evidence(rng: np.random.Generator, k: int, p_levels: int = 10, pc: float = 0.3,
                    pf: float = 0.2, pi_missing: float = 0.0) -> optimo.Evidence:
    p = np.round(rng.uniform(size=k) * p_levels) / p_levels
    i = rng.integers(0, 2, k).astype(float)
    i[rng.uniform(size=k) < pi_missing] = np.nan
    e = (rng.uniform(size=k) < 0.1).astype(float)
    c = np.where(rng.uniform(size=k) < pc, rng.integers(-1, 2, k), np.nan)
    f = np.where(rng.uniform(size=k) < pf, rng.uniform(size=k), np.nan)
    return optimo.Evidence.from_arrays(p, i, e, c, f)


def contradictory_evidence(k: int, feedback_every: int) -> optimo.Evidence:
    """A flawless agent, constant interventions, alternating critiques and feedback that
    swings between 0 and 1: evidence that contradicts itself."""
    f = np.full(k, np.nan)
    f[::feedback_every] = np.where(np.arange(len(f[::feedback_every])) % 2, 0.0, 1.0)
    c = np.where(np.arange(k) % 2, 1.0, -1.0)
    return optimo.Evidence.from_arrays(np.ones(k), i=np.ones(k), e=np.zeros(k), c=c, f=f)


#: Table 5-1's extreme weights, and harsher ones.
EXTREME = (optimo.table_5_1(), optimo.table_5_1().replace(w_ib=1e4, w_it=-1e4, k_c=1e5))

