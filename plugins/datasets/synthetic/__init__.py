"""Synthetic twins of the six UnCLe datasets, rendered procedurally (offline, CPU).

``SYNTHETIC_TWINS`` lists the adapter classes; see :mod:`.twins` for their specifications.
"""

from .cache import STATS as CACHE_STATS
from .twins import (
    GENERATOR_VERSION,
    SPECS,
    SYNTHETIC_TWINS,
    SyntheticKITTI,
    SyntheticNYUv2,
    SyntheticScanNet,
    SyntheticTwin,
    SyntheticVKITTI,
    SyntheticVOID,
    SyntheticWaymo,
    TwinSpec,
)

__all__ = [
    "CACHE_STATS",
    "GENERATOR_VERSION",
    "SPECS",
    "SYNTHETIC_TWINS",
    "SyntheticKITTI",
    "SyntheticNYUv2",
    "SyntheticScanNet",
    "SyntheticTwin",
    "SyntheticVKITTI",
    "SyntheticVOID",
    "SyntheticWaymo",
    "TwinSpec",
]
