"""The sortable tables of the site, as data (columns and cells) the templates draw.

:func:`entry_tables` is the ranking of one setup (:mod:`.setups`) and track on one sequence: a
table per error metric, a row per entry (:mod:`.entries`), Average Forgetting, Average
Performance and SPTO as the mean and 95 % bootstrap interval over the entry's seeds, and a rank
column: the rank interval of the table's Average Performance from paired comparisons over
common seeds. Means, intervals, ranks and the bold cells all come from
:func:`uncle_bench.evaluation.ranking.rank_entries` and :func:`~uncle_bench.evaluation.ranking.
best_entries`; nothing is computed here. Rows with fewer than three seeds are listed, unranked
("needs >= 3 seeds"); a setup that is never ranked (the ``smoke`` preset) lists every row
unranked. What the rows share (versions, preset, threads, device, data) is one line under the
table; what tells rows apart is in the row's label.

The switch to the paper tables: ``build_site(..., tables="paper")`` (``leaderboard build --tables
paper``) draws each track with :func:`paper_tables_html` (``uncle_bench.reporting.paper_table``
rendered by ``uncle_bench.reporting.render.render_html_table``) instead; any other table maker
with the signature of :func:`entry_tables` can be passed as ``table_builder``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

from uncle_bench.evaluation.cl_metrics import average_performance
from uncle_bench.evaluation.ranking import EntryRank, best_entries, rank_entries
from uncle_bench.evaluation.specs import METRIC_SPECS, MetricSpec
from uncle_bench.reporting.site.data import SiteRun, page_name
from uncle_bench.reporting.site.entries import (
    Entry,
    group_entries,
    not_learned,
    not_learned_stages,
    row_labels,
    threads_text,
)
from uncle_bench.reporting.site.setups import setup_of

__all__ = ["Column", "Cell", "Part", "Table", "CL_COLUMNS", "RANK_BY", "entry_tables",
           "rank_table", "runs_table", "paper_tables_html"]

#: the CL metrics of a ranking table: key -> (column key, label, format, unit); ``None``: the
#: error metric's own format or unit
CL_COLUMNS = {"average_forgetting_pct": ("af", "AF", ".2f", "%"),
              "average_performance": ("ap", "AP", None, None),
              "spto": ("spto", "SPTO", None, None)}
#: the CL metric the rank column ranks by
RANK_BY = "average_performance"


@dataclass
class Column:
    key: str
    label: str
    numeric: bool = False
    title: str = ""


@dataclass
class Part:
    """A piece of a cell drawn after its text: a link or a badge."""

    text: str
    href: str | None = None
    css: str = ""
    title: str = ""


@dataclass
class Cell:
    text: str
    #: what sorting compares (a number for numeric columns; ``None`` sorts last)
    sort: float | str | None = None
    href: str | None = None
    title: str = ""
    css: str = ""
    parts: list[Part] = field(default_factory=list)


@dataclass
class Table:
    id: str
    caption: str
    columns: list[Column]
    rows: list[list[Cell]] = field(default_factory=list)
    note: str = ""
    #: one compact line under the table: what every row shares
    meta: str = ""


def _run_href(run: SiteRun) -> str:
    return f"../runs/{page_name(run.id)}.html"


def _interval_cell(rank: EntryRank, fmt: str, bold: bool) -> Cell:
    if rank.n == 0 or not math.isfinite(rank.mean):
        return Cell("–", None, title="no value")
    text = format(rank.mean, fmt)
    if rank.n >= 2 and math.isfinite(rank.low):
        text += f" [{format(rank.low, fmt)}, {format(rank.high, fmt)}]"
        title = f"mean and 95 % bootstrap interval over {rank.n} seeds"
    else:
        title = "one seed: no interval"
    return Cell(text, rank.mean, title=title, css="best" if bold else "")


def submission_parts(run: SiteRun) -> list[Part]:
    """The badge of a run from a bundle: its distribution and version, linked to the bundle,
    and "verified by rerun" where the bundle was reproduced."""
    sub = run.submission
    if sub is None:
        return []
    href = f"../{sub.href}" if sub.href else None
    parts = [Part(sub.badge, href, "badge submission", f"submitted in bundle {sub.bundle}")]
    if sub.verified:
        parts.append(Part("verified by rerun", None, "badge verified",
                          "verify-bundle --rerun reproduced this bundle's smoke runs exactly"))
    return parts


def _method_cell(entry: Entry, label: str) -> Cell:
    parts: list[Part] = []
    seen = set()
    for run in entry.runs:
        for part in submission_parts(run):
            if part.text not in seen:
                seen.add(part.text)
                parts.append(part)
    failed = [f"seed {run.run.get('seed')}: {line}" for run in entry.runs
              for line in not_learned(run) if not_learned_stages(run)]
    if failed:
        parts.append(Part("did not learn", None, "badge warn", "; ".join(failed)))
    text = entry.name + (f" ({label})" if label else "")
    return Cell(text, text, parts=parts)


def _meta(entries: Sequence[Entry]) -> str:
    """What the rows share, in one line: ``harness 0.1.0 · protocol 1 · preset quick · 2
    threads · device cpu (x86_64, 2 threads) · data 9fb895b49aa1``."""
    shown = (("harness", "harness {}"), ("protocol", "protocol {}"), ("preset", "preset {}"),
             ("threads", "{}"), ("device", "device {}"), ("data", "data {}"))
    parts = []
    for name, form in shown:
        values = {e.fields[name] for e in entries}
        if len(values) > 1:
            parts.append(form.format("per row") if name != "threads" else "threads per row")
            continue
        (value,) = values
        if name == "threads":
            parts.append(threads_text(value))
        else:
            parts.append(form.format("none" if value is None and name == "preset"
                                     else "?" if value is None else value))
    return " · ".join(parts)


def rank_table(entries: Sequence[Entry], spec: MetricSpec, table_id: str, *,
               ranked: bool = True, unranked_reason: str = "") -> Table:
    """One metric's ranking table of ``entries`` (all of one setup and track)."""
    columns = [
        Column("rank", "Rank", True, "rank interval of the Average Performance from paired "
               "comparisons over common seeds (two rows share a rank unless the 95 % interval "
               "of their paired difference excludes 0)"),
        Column("method", "Method"),
        Column("n", "n", True, "seeds (complete runs, one per seed)"),
    ]
    for column, label, _, unit in CL_COLUMNS.values():
        columns.append(Column(column, f"{label} ({unit or spec.unit})", True,
                              f"{label}: mean [95 % interval] over seeds; lower is better"))
    columns.append(Column("runs", "Runs", False, "the runs, one per seed"))
    table = Table(id=table_id, caption=f"{spec.label} ({spec.unit})", columns=columns)
    if not entries:
        return table
    labels = row_labels(entries)
    ranks = {key: rank_entries({i: e.scores(spec.name, key) for i, e in enumerate(entries)})
             for key in CL_COLUMNS}
    bold = {key: set(best_entries(r)) if ranked else set() for key, r in ranks.items()}
    rows = []
    for i, entry in enumerate(entries):
        by = ranks[RANK_BY][i]
        if not ranked:
            rank = Cell("not ranked", None, title=unranked_reason, css="unranked")
        elif by.ranked:
            rank = Cell(by.rank_text, by.rank_lo, title=f"rank {by.rank_lo} to {by.rank_hi}")
        else:
            rank = Cell(by.reason, None, title=by.reason, css="unranked")
        cells = [rank, _method_cell(entry, labels[id(entry)]), Cell(str(by.n), by.n)]
        for key, (_, _, fmt, _) in CL_COLUMNS.items():
            cells.append(_interval_cell(ranks[key][i], fmt or spec.fmt, i in bold[key]))
        repeats = f"; {len(entry.repeats)} repeated seed(s) left out" if entry.repeats else ""
        cells.append(Cell("", None, title=", ".join(r.id for r in entry.runs) + repeats,
                          parts=[Part(f"s{r.run.get('seed')}", _run_href(r), "",
                                      r.id) for r in entry.runs]))
        order = (not (ranked and by.ranked), by.rank_lo or 0, by.rank_hi or 0,
                 by.mean if math.isfinite(by.mean) else math.inf)
        rows.append((order, cells))
    table.rows = [cells for _, cells in sorted(rows, key=lambda r: r[0])]
    table.meta = _meta(entries)
    return table


def entry_tables(runs: Sequence[SiteRun], sequence: str, track: str) -> list[Table]:
    """One ranking table per metric for the complete runs of ``sequence`` on ``track`` in
    ``runs`` (the runs of one setup); unranked when that setup is (:mod:`.setups`)."""
    mine = [r for r in runs if r.sequence == sequence and r.track == track]
    entries = group_entries(mine)
    setup = setup_of(mine[0]) if mine else None
    ranked = setup.ranked if setup is not None else True
    prefix = f"{setup.id}-" if setup is not None else ""
    return [rank_table(entries, spec, f"{prefix}{track}-{spec.name}", ranked=ranked,
                       unranked_reason=setup.unranked_reason if setup is not None else "")
            for spec in METRIC_SPECS]


_RUN_COLUMNS = [
    Column("run", "Run"),
    Column("method", "Method"),
    Column("seed", "Seed", True),
    Column("status", "Status"),
    Column("complete", "Matrix", False, "every a_j^k (j <= k) of every metric"),
    Column("learned", "Stages", False, "did each stage beat the untrained model and the "
           "previous stage on its own dataset (MAE)?"),
    Column("setup", "Setup", False, "preset, threads"),
    Column("mae_ap", "AP MAE", True, "Average Performance of MAE (mm) of this run"),
    Column("wall", "Wall (s)", True),
    Column("source", "Source"),
]


def runs_table(runs: Sequence[SiteRun], table_id: str) -> Table:
    """Every run (complete or not) with a link to its page."""
    table = Table(id=table_id, caption="All runs", columns=list(_RUN_COLUMNS))
    for run in runs:
        missing = run.missing()
        try:
            ap = average_performance(run.matrix("mae")[1:]) if run.rows else math.nan
        except ValueError:  # a cell a_j^k is missing
            ap = math.nan
        wall = run.run.get("wall_time_s")
        if not run.rows:
            complete = "no rows"
        elif missing:
            complete = f"missing {' '.join(missing[:3])}{' …' if len(missing) > 3 else ''}"
        else:
            complete = "complete"
        failed = not_learned_stages(run)
        learned = Cell("stage " + ", ".join(map(str, failed)) + " did not learn", 1,
                       title="; ".join(not_learned(run)), css="warn") if failed else Cell(
            "all learned" if run.rows and not missing else "–", 0)
        method = f"{run.run.get('model')} + {run.run.get('strategy')}"
        threads = run.run.get("num_threads")
        setup = f"{run.run.get('preset') or 'no preset'}, {threads or '?'} thr"
        source = Cell("database", "database") if run.submission is None else Cell(
            "", run.source, title=run.source, parts=submission_parts(run))
        table.rows.append([
            Cell(run.id[:8], run.id, href=_run_href(run), title=run.id),
            Cell(method, method),
            Cell(str(run.run.get("seed")), run.run.get("seed")),
            Cell(run.status, run.status, css=f"status-{run.status}"),
            Cell(complete, complete),
            learned,
            Cell(setup, setup),
            Cell("–" if not math.isfinite(ap) else f"{ap:.2f}", ap if math.isfinite(ap) else None),
            Cell("–" if wall is None else f"{wall:.1f}", wall),
            source,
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
