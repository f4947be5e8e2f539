"""``uncle-bench report``: the stored results as a table, over
:func:`uncle_bench.reporting.tables.long_table` / :func:`~uncle_bench.reporting.tables.summary_table`
/ :func:`~uncle_bench.reporting.tables.seed_table`, and the paper's tables
(:func:`uncle_bench.reporting.paper_table.build_tables`, rendered by
:func:`uncle_bench.reporting.render.render_tables`), the hyper-parameter selection on the
validation split and the rank stability across seeds
(:mod:`uncle_bench.reporting.selection`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from uncle_bench.cli.common import DEFAULT_DB, fail

__all__ = ["report", "TABLES", "FORMATS", "PAPER_FORMATS"]

TABLES = ("long", "summary", "seeds", "paper", "runs", "losses", "selection", "ranks")
#: formats of the long, summary and seeds tables
FORMATS = ("csv", "json", "markdown")
#: formats of ``--table paper``; ``latex``, ``md`` and ``html`` imply it
PAPER_FORMATS = ("latex", "md", "csv", "html")


def _read(db: str, run_id: str | None) -> tuple[list, list]:
    """``(rows, runs)`` of the database (of one run with ``run_id``); exits with a message when
    the database, the run or any run is missing."""
    from uncle_bench.results.store import (
        ResultStore,
        StoreError,
        normalize_url,
        shown_status,
        shown_url,
    )

    url, shown = normalize_url(db), shown_url(db)
    if url.startswith("sqlite:///") and not Path(url[len("sqlite:///"):]).exists():
        fail(f"results database {shown} does not exist")
    try:  # it only reads: a read-only file or folder is fine
        store = ResultStore(db, read_only=True)
    except StoreError as exc:
        fail(str(exc))
    try:
        runs = store.runs()
        if run_id is not None:
            runs = [r for r in runs if r["id"] == run_id]
            if not runs:
                fail(f"run {run_id} not found in {shown}")
        if not runs:
            fail(f"no runs in {shown}", code=1)
        # "orphaned": running, but no live process holds its lease (its process is gone)
        runs = [{**r, "run_id": r["id"], "status": shown_status(r)} for r in runs]
        for run in runs:  # the loss history, for --table losses
            run["losses"] = store.loss_history(run["id"])
        for run in runs:  # the validation rows (eval.validation), for --table selection
            run["val_rows"] = store.long_rows(run["id"], split="val")
        status = {r["id"]: r["status"] for r in runs}
        rows = [{**row, "status": status.get(row["run_id"], row["status"])}
                for row in store.long_rows(run_id)]
        return rows, runs
    finally:
        store.close()


def _table(rows: list, runs: list, table: str):
    from uncle_bench.reporting.tables import (
        long_table,
        loss_table,
        runs_table,
        seed_table,
        summary_table,
    )

    if table == "runs":
        return runs_table(runs)
    if table == "losses":
        return loss_table(runs)
    if table == "long":
        return long_table(rows)
    if table == "summary":
        return summary_table(rows, runs)
    if table == "seeds":
        return seed_table(rows, runs)
    if table in ("selection", "ranks"):
        from uncle_bench.reporting.selection import (
            rank_stability,
            ranks_table,
            select_hyperparameters,
            selection_table,
        )

        if table == "ranks":
            return ranks_table(rank_stability(rows, runs))
        val_rows = [row for run in runs for row in run["val_rows"]]
        return selection_table(select_hyperparameters(rows, val_rows, runs))
    fail(f"unknown --table {table!r}; expected {', '.join(TABLES)}")


def _render(df, fmt: str) -> str:
    if fmt == "csv":
        return df.to_csv(index=False)
    if fmt == "json":
        return df.to_json(orient="records", indent=2) + "\n"
    if fmt == "markdown":
        from uncle_bench.reporting.render import markdown_table

        return markdown_table(df)
    fail(f"unknown --format {fmt!r}; expected {', '.join(FORMATS)} "
         f"(or {', '.join(PAPER_FORMATS)} with --table paper)")


def _paper(rows: list, runs: list, fmt: str, sequences: list[str] | None, db: str) -> str:
    from uncle_bench.reporting.paper_table import TableError, build_tables
    from uncle_bench.reporting.render import render_tables

    fmt = "md" if fmt == "markdown" else fmt
    if fmt not in PAPER_FORMATS:
        fail(f"--table paper: unknown --format {fmt!r}; expected {', '.join(PAPER_FORMATS)}")
    try:
        tables = build_tables(rows, runs, sequences=sequences)
    except TableError as exc:
        fail(f"{exc} in {db}")
    if not tables:
        fail(f"no complete runs in {db}", code=1)
    for table in tables:
        for row in table.rows:
            if row.repeats:
                typer.echo(f"note: {table.sequence} {row.model} {row.strategy}: runs "
                           f"{', '.join(row.repeats)} repeat a seed of an earlier run and are "
                           "left out", err=True)
    return render_tables(tables, fmt)


def _warn_incomplete(runs: list, paper: bool) -> None:
    for run in runs:
        if run["status"] != "complete":
            where = ("left out of the paper tables" if paper else
                     "its missing cells are listed in --table summary")
            typer.echo(f"note: run {run['run_id']} is {run['status']}; {where}", err=True)


def _write(text: str, out: Path | None) -> None:
    if out is None:
        sys.stdout.write(text)
        return
    from uncle_bench.core.atomic import atomic_write_bytes

    if out.is_dir():
        fail(f"--out {out}: is a directory, expected a file path")
    try:
        atomic_write_bytes(text.encode("utf-8"), out)
    except OSError as exc:
        fail(f"--out {out}: cannot write ({exc.strerror or exc})")


def report(
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL or SQLite file path"),
    fmt: str = typer.Option("csv", "--format",
                            help="csv | json | markdown; with --table paper: latex | md | csv | "
                                 "html (latex, md and html imply --table paper)"),
    table: Optional[str] = typer.Option(None, "--table",
                                        help="long (default) | summary | seeds | paper | runs "
                                             "| losses | selection | ranks"),
    run_id: Optional[str] = typer.Option(None, "--run", help="only this run"),
    sequences: Optional[List[str]] = typer.Option(None, "--sequence",
                                                  help="only this sequence (repeatable)"),
    out: Optional[Path] = typer.Option(None, "--out", help="write to this file (atomically) "
                                                           "instead of stdout"),
) -> None:
    """Print results: tidy long rows (with each run's status), one summary row per (run, metric)
    naming the cells an incomplete run lacks, mean ± sd over seeds, or the paper's tables (a
    table per sequence, rows model × strategy, Average Forgetting / Average Performance / SPTO
    over MAE, RMSE, iMAE, iRMSE; complete runs only, never mixing versions, presets or thread
    counts), the hyper-parameter value each strategy's validation split selects with its
    evaluation numbers (selection), or whether the strategies' ranking is stable across seeds
    (ranks)."""
    if table is None:
        table = "paper" if fmt in ("latex", "md", "html") else "long"
    if table not in TABLES:
        fail(f"unknown --table {table!r}; expected {', '.join(TABLES)}")
    if table != "paper" and fmt in ("latex", "md", "html"):
        fail(f"--format {fmt} is a paper-table format; use --table paper (or leave --table out)")
    from uncle_bench.results.store import shown_url

    rows, runs = _read(db, run_id)
    db = shown_url(db)  # messages below name the database without its password
    if sequences:
        wanted = set(sequences)
        runs = [r for r in runs if r["sequence"] in wanted]
        rows = [r for r in rows if r["sequence"] in wanted]
        if table != "paper":
            missing = sorted(wanted - {r["sequence"] for r in runs})
            if missing:
                fail(f"no runs of sequence {', '.join(missing)} in {db}")
    if table == "paper":
        text = _paper(rows, runs, fmt, list(sequences) if sequences else None, db)
    else:
        text = _render(_table(rows, runs, table), fmt)
    _warn_incomplete(runs, table == "paper")
    _write(text, out)
