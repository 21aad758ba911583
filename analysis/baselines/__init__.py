"""Trust models to compare OPTIMo against, all behind one fit/predict shape (:mod:`.base`).

================= ======================================================================
``persistence``   trust stays at the last training report
``armav``         ARMAV (Lee & Moray): first-order lag regression on agent performance
``delta_t``       ΔT (thesis §4.2.5, eq 4.1): stepwise regression of trust changes
``autc``          AUTC (Desai & Yanco): cumulative sum of critiques (correlation only)
``beta``          Beta trust (after Guo & Yang 2021), per person with a population prior
``optimo_models`` OPTIMo variants (fine, coarse; pooled, cohort, per user) in the same shape
================= ======================================================================

ARMAV, ΔT and the Beta model learn from report intervals (the frames between two consecutive
trust reports; :mod:`._intervals`), so they work on frame logs with one report per session and on
the hybrid VR data's one report per trial alike.
"""

from .armav import ARMAV
from .autc import AUTC
from .base import (
    ACCURACY,
    GRID,
    PERFORMANCE,
    Forecast,
    NotApplicable,
    TrustModel,
    UserSplit,
    truncated_normal_probs,
)
from .beta import BetaTrust
from .delta_t import DeltaT
from .persistence import Persistence

__all__ = ["ACCURACY", "ARMAV", "AUTC", "GRID", "PERFORMANCE", "BetaTrust", "DeltaT", "Forecast",
           "NotApplicable", "Persistence", "TrustModel", "UserSplit", "truncated_normal_probs"]
