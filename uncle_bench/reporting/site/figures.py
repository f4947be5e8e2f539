"""The paper's pictures across methods, for one setup and track of a sequence page:

* :func:`progression_plots`: the paper's Figure 1 for every method at once: per dataset, its
  error after each stage (x: untrained, after stage 1..N), one line per entry (the mean over
  its seeds) with a band from its lowest to its highest seed.
* :func:`stability_plasticity`: Average Forgetting against Average Performance, one point per
  entry with the 95 % bootstrap interval over seeds on both axes
  (:func:`uncle_bench.evaluation.ranking.rank_entries`); an entry with fewer than three seeds
  is an open marker.
"""

from __future__ import annotations

import math
import warnings
from typing import Sequence

import numpy as np

from uncle_bench.evaluation.ranking import MIN_SEEDS, rank_entries
from uncle_bench.evaluation.specs import MetricSpec
from uncle_bench.reporting.site import svg
from uncle_bench.reporting.site.entries import Entry, row_labels
from uncle_bench.reporting.site.scatter import Point, scatter_plot

__all__ = ["progression_plots", "stability_plasticity", "stage_ticks"]


def stage_ticks(datasets: Sequence[str]) -> list[tuple[float, str]]:
    """The x ticks of a per-stage plot: ``untrained``, then ``after stage k`` over the dataset
    trained in stage k (two lines)."""
    return [(0, "untrained")] + [(k, f"after stage {k}\n{d}")
                                 for k, d in enumerate(datasets, start=1)]


def _names(entries: Sequence[Entry]) -> list[str]:
    labels = row_labels(entries)
    return [e.name + (f" ({labels[id(e)]})" if labels[id(e)] else "") for e in entries]


def progression_plots(entries: Sequence[Entry], datasets: Sequence[str], spec: MetricSpec, *,
                      id_prefix: str) -> list[str]:
    """One line plot per dataset of ``datasets`` (module docstring), element ids
    ``{id_prefix}-progression-{j}``."""
    if not entries:
        return []
    names = _names(entries)
    xs = list(range(len(datasets) + 1))
    plots = []
    for j, dataset in enumerate(datasets):
        series = []
        for entry, name in zip(entries, names):
            values = np.array([run.matrix(spec.name)[:, j] for run in entry.runs], dtype=float)
            with warnings.catch_warnings():  # an all-NaN column (no untrained evaluation)
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(values, axis=0)
                low = np.nanmin(values, axis=0) if len(entry.runs) > 1 else None
                high = np.nanmax(values, axis=0) if len(entry.runs) > 1 else None
            series.append(svg.Series(
                f"{name} (n={len(entry.runs)})", xs, [float(v) for v in mean],
                low=None if low is None else [float(v) for v in low],
                high=None if high is None else [float(v) for v in high]))
        plots.append(svg.line_plot(
            series, title=f"{spec.label} on {dataset} after each stage",
            y_label=f"{spec.label} ({spec.unit})", x_label="", x_ticks=stage_ticks(datasets),
            log_y=False, markers=True, width=620, height=360,
            element_id=f"{id_prefix}-progression-{j + 1}", css_class="plot progression"))
    return plots


def stability_plasticity(entries: Sequence[Entry], spec: MetricSpec, *, id_prefix: str) -> str:
    """The AF-against-AP scatter of ``entries`` for ``spec`` (module docstring), element id
    ``{id_prefix}-stability-plasticity``; ``""`` without entries."""
    if not entries:
        return ""
    af = rank_entries({i: e.scores(spec.name, "average_forgetting_pct")
                       for i, e in enumerate(entries)})
    ap = rank_entries({i: e.scores(spec.name, "average_performance")
                       for i, e in enumerate(entries)})
    points = [Point(name, f.mean, p.mean, f.low, f.high, p.low, p.high,
                    hollow=f.n < MIN_SEEDS)
              for name, f, p in zip(_names(entries), af, ap)]
    if not any(math.isfinite(p.x) and math.isfinite(p.y) for p in points):
        return ""
    return scatter_plot(
        points, title=f"Stability against plasticity ({spec.label})",
        x_label="Average Forgetting (%)", y_label=f"Average Performance ({spec.unit})",
        element_id=f"{id_prefix}-stability-plasticity", width=620, height=420,
        note=f"bars: 95 % intervals over seeds; open marker: fewer than {MIN_SEEDS} seeds; "
        "lower left is better")
