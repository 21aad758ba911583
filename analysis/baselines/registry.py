"""Baseline models by name, as ``trustseek compare --models`` and ``compare_models`` take them."""

from __future__ import annotations

#: Baseline names in table order (the OPTIMo variants are named in :mod:`analysis.compare`).
NAMES = ("persistence", "ARMAV_online", "ARMAV_perf", "ARMAV_aggr", "DeltaT_online",
         "DeltaT_gt", "DeltaT_aggr", "AUTC", "Beta_person", "Beta_population")


def build(name: str):
    """A new, unfitted baseline called ``name`` (one of :data:`NAMES`)."""
    if name == "persistence":
        from .persistence import Persistence
        model = Persistence()
    elif name.startswith("ARMAV_"):
        from .armav import ARMAV
        model = ARMAV(variant=name.split("_", 1)[1])
    elif name.startswith("DeltaT_"):
        from .delta_t import DeltaT
        model = DeltaT(variant=name.split("_", 1)[1])
    elif name == "AUTC":
        from .autc import AUTC
        model = AUTC()
    elif name in ("Beta_person", "Beta_population"):
        from .beta import BetaTrust
        model = BetaTrust(prior="population" if name == "Beta_population" else None)
    else:
        raise ValueError(f"unknown baseline {name!r}; choose from {NAMES}")
    model.name = name
    return model
