"""OPTIMo: the Online Probabilistic Trust Inference Model (Xu 2016, ch. 5).

A dynamic Bayesian network over a supervisor's latent trust t_k in [0, 1], propagated by the
robot's task performance p_k (eq 5.1) and checked against interventions i_k (eq 5.2), trust-change
critiques c_k (eq 5.3) and trust feedback f_k (eq 5.4).

>>> import optimo
>>> model = optimo.OPTIMo(optimo.table_5_1())
>>> ev = optimo.Evidence.from_arrays(p=[1, 1, 0, 0], i=[0, 0, 1, 1])
>>> result = model.filter(ev)          # result.mean, result.std, result.probs (K, 300)
"""

from .beliefs import Belief, BeliefResult, ImpossibleEvidenceError, Prediction
from .dbn import Network, Observation, Transition
from .evidence import FRAME_COLUMNS, Evidence, windows
from .histogram import HistogramBackend
from .model import OnlineEstimator, OPTIMo
from .params import BOUNDS, PERSONAL, Params, table_5_1
from .population import Population, default_population

__all__ = [
    "BOUNDS", "Belief", "BeliefResult", "Evidence", "FRAME_COLUMNS", "HistogramBackend",
    "ImpossibleEvidenceError", "Network", "OPTIMo", "Observation", "OnlineEstimator", "PERSONAL",
    "Params", "Population", "Prediction", "Transition", "default_population", "table_5_1",
    "windows",
]


def __getattr__(name):
    # The particle backend, EM and evaluation pull in extra modules; load them on first use.
    if name == "ParticleBackend":
        from .particle import ParticleBackend

        return ParticleBackend
    if name in ("fit", "fit_pooled"):
        from . import fitting

        return getattr(fitting, name)
    if name == "fit_archetypes":
        from .archetypes import fit_archetypes

        return fit_archetypes
    if name == "fit_auto":
        from .auto import fit_auto

        return fit_auto
    if name == "ModelAverage":
        from .average import ModelAverage

        return ModelAverage
    if name == "cross_validate":
        from .selection import cross_validate

        return cross_validate
    if name == "fit_cohort":
        from .cohort import fit_cohort

        return fit_cohort
    if name in ("evaluate", "evaluate_cohort"):
        from . import evaluation

        return getattr(evaluation, name)
    raise AttributeError(f"module 'optimo' has no attribute {name!r}")
