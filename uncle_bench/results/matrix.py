"""Rows -> the result matrix a_j^k: the one conversion that reports, the runner and benchmarks
share (pure numpy)."""

from __future__ import annotations

from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from uncle_bench.evaluation.specs import METRICS

__all__ = ["datasets_of", "result_matrix", "result_matrices"]


def datasets_of(rows: Iterable[Mapping[str, Any]]) -> list[str]:
    """The evaluated datasets of one run's rows in sequence order (``eval_index``)."""
    order: dict[str, int] = {}
    for row in rows:
        order.setdefault(row["eval_dataset"], int(row.get("eval_index") or 0))
    return sorted(order, key=lambda name: (order[name], name))


def result_matrix(
    rows: Iterable[Mapping[str, Any]], metric: str, datasets: Sequence[str] | None = None
) -> np.ndarray:
    """One run's long rows -> ``(N+1) x N`` matrix of ``metric``: ``M[k, j] = a_{j+1}^k``, row 0
    the untrained model, row k the model after stage k; NaN where a cell has no row.

    ``datasets`` fixes the column order (default: :func:`datasets_of` the rows). The CL metrics
    take ``M[1:]``.
    """
    rows = list(rows)
    names = list(datasets) if datasets is not None else datasets_of(rows)
    n = len(names)
    column = {d: i for i, d in enumerate(names)}
    out = np.full((n + 1, n), np.nan)
    for row in rows:
        stage = int(row["stage"])
        if row["metric"] == metric and row["eval_dataset"] in column and 0 <= stage <= n:
            out[stage, column[row["eval_dataset"]]] = row["value"]
    return out


def result_matrices(
    rows: Iterable[Mapping[str, Any]], datasets: Sequence[str] | None = None
) -> dict[str, np.ndarray]:
    """:func:`result_matrix` for every metric of :data:`~uncle_bench.evaluation.specs.METRICS`."""
    rows = list(rows)
    names = list(datasets) if datasets is not None else datasets_of(rows)
    return {m: result_matrix(rows, m, names) for m in METRICS}
