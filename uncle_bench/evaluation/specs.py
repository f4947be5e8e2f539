"""The error metrics of the benchmark, in one place: name, unit, direction, display.

Read by evaluation (which metrics to compute), the CL metrics (direction), the results writer
(units), reports and benchmarks (labels, formats). No torch.
"""

from __future__ import annotations

from dataclasses import dataclass

#: version of the evaluation protocol (the metrics, each dataset's crop and depth range, the
#: untrained stage 0, a_j^k from one checkpoint): results of different versions are never
#: compared or aggregated together. Bump it when any of these changes.
PROTOCOL_VERSION = "1"

__all__ = ["PROTOCOL_VERSION", "MetricSpec", "METRIC_SPECS", "METRICS", "UNITS", "LOWER_IS_BETTER", "spec"]


@dataclass(frozen=True)
class MetricSpec:
    """One error metric: ``name`` (database key), ``label`` (for tables), ``unit``,
    ``lower_is_better`` and ``fmt`` (a format spec for one value)."""

    name: str
    label: str
    unit: str
    lower_is_better: bool = True
    fmt: str = ".2f"
    description: str = ""

    def format(self, value: float) -> str:
        return format(value, self.fmt)


#: the four error metrics of the paper's tables, in their order (spec 5.1)
METRIC_SPECS: tuple[MetricSpec, ...] = (
    MetricSpec("mae", "MAE", "mm", description="mean |1000 gt - 1000 pred| over valid pixels"),
    MetricSpec("rmse", "RMSE", "mm", description="sqrt(mean (1000 gt - 1000 pred)^2)"),
    MetricSpec("imae", "iMAE", "1/km", description="mean |1/(0.001 gt) - 1/(0.001 pred)|"),
    MetricSpec("irmse", "iRMSE", "1/km", description="sqrt(mean (1/(0.001 gt) - 1/(0.001 pred))^2)"),
)
METRICS: tuple[str, ...] = tuple(m.name for m in METRIC_SPECS)
UNITS: dict[str, str] = {m.name: m.unit for m in METRIC_SPECS}
LOWER_IS_BETTER: dict[str, bool] = {m.name: m.lower_is_better for m in METRIC_SPECS}
_BY_NAME = {m.name: m for m in METRIC_SPECS}


def spec(name: str) -> MetricSpec:
    """The :class:`MetricSpec` of metric ``name``."""
    if name not in _BY_NAME:
        raise KeyError(f"unknown metric {name!r}; known: {', '.join(METRICS)}")
    return _BY_NAME[name]
