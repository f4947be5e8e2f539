"""Did each stage learn? A pure check of the result matrix (no torch, no database).

``M`` is the ``(N+1) x N`` matrix a run returns (``RunResult.matrices[metric]``): row 0 is the
untrained model (NaN where it was not evaluated), row ``k`` the model after stage ``k``, column
``j`` the error on dataset ``D_{j+1}``. Stage ``k`` *learned* when its error on its own dataset,
``a_k^k = M[k, k-1]``, is below both the untrained model's ``M[0, k-1]`` and the previous stage's
``a_k^{k-1} = M[k-1, k-1]`` on the same dataset (for stage 1 those two are the same number).
Lower is better for every error metric of the benchmark.

A stage that fails the test measured noise, not learning; :func:`stage_warnings` words one line
per such stage so that ``uncle-bench run`` can print them after the matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from uncle_bench.evaluation.specs import spec

__all__ = ["StageVerdict", "check_stages", "stage_warnings"]


@dataclass(frozen=True)
class StageVerdict:
    """Stage ``stage`` (1-based) on ``dataset``: its own error and the two references."""

    stage: int
    dataset: str
    error: float  # a_k^k
    untrained: float  # a_k^0 (NaN: not evaluated)
    previous: float  # a_k^{k-1} (the untrained error for stage 1)

    @property
    def beats_untrained(self) -> bool:
        """True when no untrained error was recorded (nothing to compare with)."""
        return math.isnan(self.untrained) or self.error < self.untrained

    @property
    def beats_previous(self) -> bool:
        return math.isnan(self.previous) or self.error < self.previous

    @property
    def learned(self) -> bool:
        return not math.isnan(self.error) and self.beats_untrained and self.beats_previous


def check_stages(
    matrix: Sequence[Sequence[float]] | np.ndarray, datasets: Sequence[str]
) -> list[StageVerdict]:
    """One :class:`StageVerdict` per stage of ``matrix`` (``(N+1) x N``, see the module
    docstring); ``datasets`` names the N columns. Raises ``ValueError`` on another shape."""
    M = np.asarray(matrix, dtype=np.float64)
    n = len(datasets)
    if M.ndim != 2 or M.shape != (n + 1, n):
        raise ValueError(
            f"stage check needs an (N+1) x N result matrix for N = {n} datasets "
            f"(row 0 = untrained), got shape {M.shape}"
        )
    out = []
    for k in range(1, n + 1):
        out.append(
            StageVerdict(
                stage=k,
                dataset=str(datasets[k - 1]),
                error=float(M[k, k - 1]),
                untrained=float(M[0, k - 1]),
                previous=float(M[k - 1, k - 1]),
            )
        )
    return out


def stage_warnings(
    matrix: Sequence[Sequence[float]] | np.ndarray,
    datasets: Sequence[str],
    metric: str = "mae",
) -> list[str]:
    """One line per stage that did not beat the untrained model or the previous stage on its
    own dataset (empty when every stage learned)::

        stage 2 (synthetic-waymo) did not learn: MAE 812.40 mm, not below the untrained 790.10
    """
    label, unit = spec(metric).label, spec(metric).unit
    lines = []
    for v in check_stages(matrix, datasets):
        if v.learned:
            continue
        if math.isnan(v.error):
            lines.append(f"stage {v.stage} ({v.dataset}) has no {label} on its own dataset")
            continue
        failed = []
        if not v.beats_untrained:
            failed.append(f"the untrained {v.untrained:.2f}")
        if v.stage > 1 and not v.beats_previous:
            failed.append(f"stage {v.stage - 1}'s {v.previous:.2f}")
        lines.append(
            f"stage {v.stage} ({v.dataset}) did not learn: {label} {v.error:.2f} {unit}, "
            f"not below {' nor '.join(failed)}"
        )
    return lines
