"""analysis package: statistics, model comparisons, figures and reports (imports only light
modules).

The ranking and classical statistics of :mod:`analysis.stats` are re-exported here, with
:func:`compare_models` (:mod:`analysis.compare`, Table 5-2 on any study log); matplotlib and
statsmodels load lazily on first use.
"""

from . import stats
from .compare import Comparison, compare_models
from .stats import *  # noqa: F403  (the public names listed in stats.__all__)

__all__ = ["Comparison", "compare_models", *stats.__all__]
