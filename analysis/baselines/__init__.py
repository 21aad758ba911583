"""Trust models to compare OPTIMo against, all behind one fit/predict shape (:mod:`.base`).

=============== ======================================================================
``persistence`` trust stays at the last training report
``armav``       ARMAV (Lee & Moray): first-order lag regression on agent performance
``delta_t``     ΔT (thesis §4.2.5, eq 4.1): stepwise regression of trust changes
``autc``        AUTC (Desai & Yanco): cumulative sum of critiques (correlation only)
``beta``        Beta-distribution trust (after Guo & Yang 2021), per person with a population prior
``optimo_models`` OPTIMo variants (fine, coarse; pooled, cohort, per user) in the same shape
=============== ======================================================================
"""

from .base import (ACCURACY, GRID, PERFORMANCE, Forecast, NotApplicable, TrustModel, UserSplit,
                   truncated_normal_probs)

__all__ = ["ACCURACY", "GRID", "PERFORMANCE", "Forecast", "NotApplicable", "TrustModel",
           "UserSplit", "truncated_normal_probs"]
