"""Aggregation over seeds: the ``mean ± sd`` cells of every table (pure numpy, no torch)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np

__all__ = ["SeedAggregate", "aggregate_seeds"]


@dataclass(frozen=True)
class SeedAggregate:
    """``mean`` and sample standard deviation ``sd`` (ddof 1; NaN for one seed) over ``n``
    finite values; NaN values (a failed seed) are left out and counted in ``missing``."""

    mean: float
    sd: float
    n: int
    missing: int = 0

    def format(self, fmt: str = ".2f") -> str:
        """``"12.34"`` for one seed, ``"12.34±0.56"`` for several, ``"nan"`` for none."""
        if self.n == 0:
            return "nan"
        if self.n == 1:
            return format(self.mean, fmt)
        return f"{format(self.mean, fmt)}±{format(self.sd, fmt)}"


def aggregate_seeds(values: Iterable[float]) -> SeedAggregate:
    r"""Mean and sample standard deviation over seeds.

    .. math::
        \bar x = \frac{1}{n}\sum_i x_i, \qquad
        s = \sqrt{\frac{1}{n-1}\sum_i (x_i - \bar x)^2}
    """
    all_values = [float(v) for v in values]
    finite = [v for v in all_values if not math.isnan(v)]
    missing = len(all_values) - len(finite)
    if not finite:
        return SeedAggregate(math.nan, math.nan, 0, missing)
    mean = float(np.mean(finite))
    sd = float(np.std(finite, ddof=1)) if len(finite) > 1 else math.nan
    return SeedAggregate(mean, sd, len(finite), missing)
