"""The sortable tables of the site, as data (columns and cells) the templates draw.

:func:`entry_tables` is the leaderboard of one sequence and track: a table per error metric, a
row per entry (model x strategy x everything that keeps runs apart, see
:func:`~uncle_bench.reporting.site.data.comparability_key`), Average Forgetting, Average
Performance and SPTO as mean ± sd over the entry's complete runs (seeds), from
:func:`uncle_bench.reporting.tables.seed_table`.

The switch to the paper tables: ``build_site(..., tables="paper")`` (``leaderboard build --tables
paper``) draws each track with :func:`paper_tables_html` (``uncle_bench.reporting.paper_table``
rendered by ``uncle_bench.reporting.render.render_html_table``) instead; any other table maker
with the signature of :func:`entry_tables` can be passed as ``table_builder``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

from uncle_bench.evaluation.specs import METRIC_SPECS
from uncle_bench.reporting.site.data import SiteRun, comparability_key, page_name
from uncle_bench.reporting.tables import seed_table

__all__ = ["Column", "Cell", "Table", "entry_tables", "runs_table", "paper_tables_html",
           "group_entries"]


@dataclass
class Column:
    key: str
    label: str
    numeric: bool = False
    title: str = ""


@dataclass
class Cell:
    text: str
    #: what sorting compares (a number for numeric columns; ``None`` sorts last)
    sort: float | str | None = None
    href: str | None = None
    title: str = ""
    css: str = ""


@dataclass
class Table:
    id: str
    caption: str
    columns: list[Column]
    rows: list[list[Cell]] = field(default_factory=list)
    note: str = ""


def _mean_sd(mean: float, sd: float, n: int, fmt: str) -> Cell:
    if n == 0 or not math.isfinite(mean):
        return Cell("–", None, title="no complete run")
    if n == 1 or not math.isfinite(sd):
        return Cell(format(mean, fmt), mean, title="one seed: no sd")
    return Cell(f"{format(mean, fmt)} ± {format(sd, fmt)}", mean, title=f"mean ± sd over {n} seeds")


def group_entries(runs: Sequence[SiteRun]) -> dict[tuple, list[SiteRun]]:
    """Complete runs by :func:`comparability_key`, in the order first seen."""
    out: dict[tuple, list[SiteRun]] = {}
    for run in runs:
        if run.complete:
            out.setdefault(comparability_key(run), []).append(run)
    return out


_ENTRY_COLUMNS = [
    Column("model", "Model"),
    Column("strategy", "Strategy"),
    Column("seeds", "Seeds", True, "complete runs averaged"),
    Column("af", "AF (%)", True, "Average Forgetting: mean relative growth of the error on "
           "earlier datasets, in percent (lower is better)"),
    Column("ap", "AP", True, "Average Performance: mean error over every (stage, seen dataset) "
           "pair (lower is better)"),
    Column("spto", "SPTO", True, "Stability-Plasticity Trade-off: harmonic mean of the final and "
           "just-trained errors (lower is better)"),
    Column("harness", "Harness", False, "uncle-bench version"),
    Column("protocol", "Protocol", False, "evaluation protocol version"),
    Column("preset", "Preset"),
    Column("threads", "Threads", True, "torch threads"),
    Column("data", "Data", False, "hash of the dataset fingerprints"),
    Column("setup", "Setup", False, "hash of the configuration without seed, device and data roots"),
    Column("runs", "Runs", False, "the runs averaged"),
]


def entry_tables(runs: Sequence[SiteRun], sequence: str, track: str, *,
                 run_href=lambda run: f"../runs/{page_name(run.id)}.html") -> list[Table]:
    """One table per metric for the runs of ``sequence`` on ``track``; entries whose runs differ
    in harness or protocol version, preset, threads, data or configuration are separate rows."""
    mine = [r for r in runs if r.sequence == sequence and r.track == track]
    groups = group_entries(mine)
    tables = []
    for spec in METRIC_SPECS:
        columns = [
            Column(c.key, f"{c.label} ({spec.unit})" if c.key in ("ap", "spto") else c.label,
                   c.numeric, c.title)
            for c in _ENTRY_COLUMNS
        ]
        table = Table(id=f"{track}-{spec.name}", caption=f"{spec.label} ({spec.unit})",
                      columns=columns)
        for key, members in groups.items():
            rows = [row for run in members for row in run.rows]
            seeds = seed_table(rows, [run.summary_run for run in members])
            mine_metric = seeds[seeds["metric"] == spec.name]
            if mine_metric.empty:
                continue
            rec: dict[str, Any] = mine_metric.iloc[0].to_dict()
            _, _, _, _, harness, protocol, preset, threads, data, setup = key
            n = int(rec["seeds"])
            table.rows.append([
                Cell(str(rec["model"]), str(rec["model"])),
                Cell(str(rec["strategy"]), str(rec["strategy"])),
                Cell(str(n), n),
                _mean_sd(rec["average_forgetting_pct"], rec["average_forgetting_pct_sd"], n, ".2f"),
                _mean_sd(rec["average_performance"], rec["average_performance_sd"], n, spec.fmt),
                _mean_sd(rec["spto"], rec["spto_sd"], n, spec.fmt),
                Cell(str(harness or "?"), str(harness or "")),
                Cell(str(protocol or "?"), str(protocol or "")),
                Cell(str(preset or "none"), str(preset or "")),
                Cell(str(threads if threads is not None else "?"),
                     threads if threads is not None else None),
                Cell(str(data or "?"), str(data or "")),
                Cell(str(setup), str(setup)),
                Cell(" ".join(f"s{run.run.get('seed')}" for run in members), None,
                     title=", ".join(run.id for run in members)),
            ])
            table.rows[-1][-1].href = run_href(members[0])
        table.rows.sort(key=lambda cells: (cells[4].sort is None, cells[4].sort or 0.0))
        tables.append(table)
    return tables


_RUN_COLUMNS = [
    Column("run", "Run"),
    Column("model", "Model"),
    Column("strategy", "Strategy"),
    Column("seed", "Seed", True),
    Column("status", "Status"),
    Column("complete", "Complete matrix"),
    Column("track", "Track"),
    Column("preset", "Preset"),
    Column("threads", "Threads", True),
    Column("harness", "Harness"),
    Column("mae_ap", "AP MAE", True, "Average Performance of MAE (mm) of this run"),
    Column("wall", "Wall time (s)", True),
    Column("source", "Source"),
]


def runs_table(runs: Sequence[SiteRun], table_id: str, *,
               run_href=lambda run: f"../runs/{page_name(run.id)}.html") -> Table:
    """Every run (complete or not) with a link to its page."""
    from uncle_bench.reporting.tables import summary_table

    table = Table(id=table_id, caption="All runs", columns=list(_RUN_COLUMNS))
    for run in runs:
        missing = run.missing()
        ap = math.nan
        if run.rows:
            summary = summary_table(run.rows, [run.summary_run])
            mae = summary[summary["metric"] == "mae"]
            if not mae.empty:
                ap = float(mae.iloc[0]["average_performance"])
        wall = run.run.get("wall_time_s")
        if not run.rows:
            complete = "no rows"
        elif missing:
            complete = f"no (missing {' '.join(missing[:4])}{' …' if len(missing) > 4 else ''})"
        else:
            complete = "yes"
        table.rows.append([
            Cell(run.id[:8], run.id, href=run_href(run), title=run.id),
            Cell(str(run.run.get("model")), str(run.run.get("model"))),
            Cell(str(run.run.get("strategy")), str(run.run.get("strategy"))),
            Cell(str(run.run.get("seed")), run.run.get("seed")),
            Cell(run.status, run.status, css=f"status-{run.status}"),
            Cell(complete, complete),
            Cell(run.track, run.track),
            Cell(str(run.run.get("preset") or "none"), str(run.run.get("preset") or "")),
            Cell(str(run.run.get("num_threads") or "?"), run.run.get("num_threads")),
            Cell(str(run.run.get("harness_version") or "?"), str(run.run.get("harness_version") or "")),
            Cell("–" if not math.isfinite(ap) else f"{ap:.2f}", ap if math.isfinite(ap) else None),
            Cell("–" if wall is None else f"{wall:.1f}", wall),
            Cell(run.source, run.source),
        ])
    return table


def paper_tables_html(runs: Sequence[SiteRun], sequence: str, track: str) -> str | None:
    """The paper tables (:func:`uncle_bench.reporting.paper_table.build_tables`, one HTML
    ``<table class="uncle-table">`` each from :func:`uncle_bench.reporting.render.
    render_html_table`, sortable by ``static/sort.js``) of the complete runs of ``sequence`` on
    ``track``; ``""`` when there are none, ``None`` when that module is not installed."""
    try:
        from uncle_bench.reporting.paper_table import build_tables
        from uncle_bench.reporting.render import render_html_table
    except ImportError:
        return None
    mine = [r for r in runs if r.sequence == sequence and r.track == track and r.complete]
    if not mine:
        return ""
    rows = [row for run in mine for row in run.rows]
    tables = build_tables(rows, [run.summary_run for run in mine], sequences=[sequence])
    return "\n".join(f'<div class="scroll">{render_html_table(t)}</div>' for t in tables)
