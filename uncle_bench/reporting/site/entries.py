"""Leaderboard entries: the complete runs of one setup and track, grouped into rows by
:func:`~uncle_bench.reporting.site.data.comparability_key` (model, strategy and everything that
keeps runs apart), each run's continual-learning metrics per error metric, and the labels that
tell rows of one table apart.

A seed counts once per entry: of several complete runs with the same seed, the first created
enters and the others are kept as ``repeats`` (the rule of :mod:`uncle_bench.reporting.
paper_table`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

from uncle_bench.evaluation.cl_metrics import CL_METRICS, summarize
from uncle_bench.evaluation.specs import METRICS
from uncle_bench.evaluation.stage_check import check_stages, stage_warnings
from uncle_bench.reporting.site.data import KEY_FIELDS, SiteRun, comparability_key

__all__ = ["Entry", "group_entries", "not_learned", "not_learned_stages", "row_labels",
           "threads_text"]

#: the key fields that may differ between rows of one table, with how a label names them
_LABELLED = {"harness": "harness {}", "threads": "{} threads", "device": "device {}",
             "data": "data {}", "setup": "config {}"}


def threads_text(threads: Any) -> str:
    """``"1 thread"``, ``"2 threads"``, ``"? threads"``."""
    return "? threads" if threads is None else f"{threads} thread{'' if threads == 1 else 's'}"


def _created(run: SiteRun) -> str:
    return str(run.run.get("created_at") or "")


def _scores(run: SiteRun) -> dict[str, dict[str, float]]:
    """``{metric: {cl metric: value}}`` of a complete run (NaN where a matrix cannot give it)."""
    out = {}
    for metric in METRICS:
        try:
            out[metric] = summarize(run.matrix(metric)[1:])
        except ValueError:  # a matrix without a cell a_j^k
            out[metric] = dict.fromkeys(CL_METRICS, math.nan)
    return out


@dataclass
class Entry:
    """One row of a ranking table: the runs (one per seed, by creation) of one key."""

    key: tuple
    runs: list[SiteRun]
    repeats: list[SiteRun] = field(default_factory=list)
    _cl: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict, repr=False)

    @property
    def model(self) -> str:
        return str(self.key[0])

    @property
    def strategy(self) -> str:
        return str(self.key[1])

    @property
    def name(self) -> str:
        """``model + strategy``."""
        return f"{self.model} + {self.strategy}"

    @property
    def fields(self) -> dict[str, Any]:
        """The key's parts after model, strategy, sequence and track, by
        :data:`~uncle_bench.reporting.site.data.KEY_FIELDS` name."""
        return dict(zip(KEY_FIELDS, self.key[4:]))

    def scores(self, metric: str, cl_metric: str) -> dict[int, float]:
        """``{seed: value}`` of one CL metric (``average_forgetting_pct``, ...) of ``metric``."""
        out = {}
        for run in self.runs:
            if run.id not in self._cl:
                self._cl[run.id] = _scores(run)
            out[int(run.run.get("seed") or 0)] = self._cl[run.id][metric][cl_metric]
        return out

    @property
    def seeds(self) -> list[int]:
        return [int(run.run.get("seed") or 0) for run in self.runs]


def group_entries(runs: Sequence[SiteRun]) -> list[Entry]:
    """The complete runs of ``runs`` by :func:`comparability_key`, in the order first seen."""
    groups: dict[tuple, Entry] = {}
    for run in sorted((r for r in runs if r.complete), key=_created):
        key = comparability_key(run)
        entry = groups.setdefault(key, Entry(key, []))
        seed = run.run.get("seed")
        if any(other.run.get("seed") == seed for other in entry.runs):
            entry.repeats.append(run)
        else:
            entry.runs.append(run)
    order = {id(run): i for i, run in enumerate(runs)}
    return sorted(groups.values(), key=lambda e: min(order[id(r)] for r in e.runs))


def row_labels(entries: Sequence[Entry]) -> dict[int, str]:
    """``{id(entry): label}``: for each entry, the key fields that differ between the entries
    of one table (``"2 threads"``, ``"harness 0.1.1"``), and its configuration's digest where
    another entry of the same model and strategy has another configuration (``"config
    3e6d07fbbb"``); ``""`` where nothing needs telling apart."""
    varying = [name for name in _LABELLED if name != "setup"
               and len({e.fields[name] for e in entries}) > 1]
    configs: dict[tuple[str, str], set] = {}
    for entry in entries:
        configs.setdefault((entry.model, entry.strategy), set()).add(entry.fields["setup"])
    out = {}
    for entry in entries:
        names = varying + (["setup"] if len(configs[(entry.model, entry.strategy)]) > 1 else [])
        parts = [threads_text(entry.fields[name]) if name == "threads" else
                 _LABELLED[name].format("?" if entry.fields[name] is None else entry.fields[name])
                 for name in names]
        out[id(entry)] = ", ".join(parts)
    return out


def not_learned(run: SiteRun, metric: str = "mae") -> list[str]:
    """The run's "did not learn" lines (:func:`uncle_bench.evaluation.stage_check.
    stage_warnings` of its ``metric`` matrix, the check ``uncle-bench run`` prints); ``[]`` when
    every stage learned or the run has no rows."""
    if not run.rows or not run.datasets:
        return []
    return stage_warnings(run.matrix(metric), run.datasets, metric)


def not_learned_stages(run: SiteRun, metric: str = "mae") -> list[int]:
    """The stages k whose a_k^k of ``metric`` is there and beats neither the untrained model nor
    the previous stage (:func:`uncle_bench.evaluation.stage_check.check_stages`)."""
    if not run.rows or not run.datasets:
        return []
    return [v.stage for v in check_stages(run.matrix(metric), run.datasets)
            if not math.isnan(v.error) and not v.learned]
