"""The plugin interfaces under their original import path (kept for plugins written against it).

New code imports from :mod:`uncle_bench.api`, which holds these names and the rest of the public
API; the definitions live in :mod:`uncle_bench.core.interfaces` and :mod:`uncle_bench.core.samples`.
"""

from uncle_bench.core.interfaces import (  # noqa: F401
    CLStrategy,
    DatasetAdapter,
    DatasetOptions,
    DepthModel,
    StageContext,
    StrategyParams,
)
from uncle_bench.core.samples import (  # noqa: F401
    Batch,
    EvalProtocol,
    EvalSample,
    Setting,
    TrainSample,
    collate,
)

__all__ = [
    "Setting",
    "EvalProtocol",
    "TrainSample",
    "EvalSample",
    "Batch",
    "DatasetAdapter",
    "DatasetOptions",
    "DepthModel",
    "StageContext",
    "CLStrategy",
    "StrategyParams",
    "collate",
]
