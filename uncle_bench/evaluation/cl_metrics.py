"""Continual-learning metrics as pure functions of the result matrix.

``A`` is an ``N x N`` matrix (nested sequences or a numpy array) with ``A[k][j] = a_j^{k}``: the
error on dataset ``D_{j+1}`` after training stage ``k+1`` (0-based indices here, 1-based in the
paper). Only entries with ``j <= k`` are read; the upper triangle (forward transfer) is ignored.
Every error metric of the benchmark (MAE, RMSE in mm; iMAE, iRMSE in 1/km) is lower-is-better,
so positive forgetting means the error grew.

No torch, no database: these functions take numbers and return numbers.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from uncle_bench.evaluation.specs import LOWER_IS_BETTER  # noqa: E402,F401 - direction per metric

CL_METRICS = ("average_forgetting_pct", "average_performance", "spto")


def _matrix(A: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    M = np.asarray(A, dtype=np.float64)
    if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] < 1:
        raise ValueError(f"result matrix must be square N x N with N >= 1, got shape {M.shape}")
    lower = np.tril(np.ones_like(M, dtype=bool))
    if np.isnan(M[lower]).any():
        k, j = np.argwhere(np.isnan(M) & lower)[0]
        raise ValueError(f"result matrix has no value for a_{j + 1}^{k + 1} (stage {k + 1}, dataset {j + 1})")
    return M


def average_forgetting(A) -> float:
    r"""Average Forgetting in percent.

    .. math::
        \bar F = \frac{2}{N(N-1)} \sum_{k=1}^{N} \sum_{j<k} \frac{a_j^k - a_j^j}{a_j^j} \times 100

    the mean relative growth of the error on each earlier dataset after each later stage.
    Needs ``N >= 2``.
    """
    M = _matrix(A)
    n = M.shape[0]
    if n < 2:
        raise ValueError("average forgetting needs at least two stages")
    total = 0.0
    for k in range(n):
        for j in range(k):
            total += (M[k, j] - M[j, j]) / M[j, j]
    return 100.0 * total * 2.0 / (n * (n - 1))


def average_performance(A) -> float:
    r"""Average Performance, in the metric's unit.

    .. math::
        \bar\mu = \frac{2}{N(N+1)} \sum_{k=1}^{N} \sum_{j \le k} a_j^k

    the mean error over every (stage, seen dataset) pair.
    """
    M = _matrix(A)
    n = M.shape[0]
    return float(M[np.tril_indices(n)].sum() * 2.0 / (n * (n + 1)))


def stability(A) -> float:
    r"""Stability term of SPTO: :math:`S = \frac{1}{N}\sum_{k=1}^{N} a_k^N` (final-model errors)."""
    M = _matrix(A)
    return float(M[-1, :].mean())


def plasticity(A) -> float:
    r"""Plasticity term of SPTO: :math:`P = \frac{1}{N}\sum_{k=1}^{N} a_k^k` (just-trained errors)."""
    M = _matrix(A)
    return float(np.diag(M).mean())


def spto(A) -> float:
    r"""Stability-Plasticity Trade-off, in the metric's unit.

    .. math::
        \mathrm{SPTO} = \frac{2 S P}{S + P}, \quad
        S = \frac{1}{N}\sum_{k=1}^{N} a_k^N, \quad P = \frac{1}{N}\sum_{k=1}^{N} a_k^k

    The paper's Table 5 writes S and P as sums, but its reported SPTO values are on the scale of
    Average Performance (mm for MAE), which only holds for **means** over the N datasets; the
    harmonic mean of two sums would be N times larger. We implement the means.
    """
    s, p = stability(A), plasticity(A)
    if s + p == 0:
        return 0.0
    return 2.0 * s * p / (s + p)


def summarize(A) -> dict[str, float]:
    """All three CL metrics of one result matrix (forgetting is NaN when N < 2)."""
    M = _matrix(A)
    return {
        "average_forgetting_pct": average_forgetting(M) if M.shape[0] >= 2 else math.nan,
        "average_performance": average_performance(M),
        "spto": spto(M),
    }
