"""``uncle-bench report``: the stored results as a table, over
:func:`uncle_bench.reporting.tables.long_table` / :func:`~uncle_bench.reporting.tables.summary_table`."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from uncle_bench.cli.common import DEFAULT_DB, fail

__all__ = ["report", "TABLES", "FORMATS"]

TABLES = ("long", "summary", "seeds")
FORMATS = ("csv", "json", "markdown")


def _read(db: str, run_id: str | None) -> tuple[list, list]:
    """``(rows, runs)`` of the database (of one run with ``run_id``); exits with a message when
    the database, the run or any run is missing."""
    from uncle_bench.results.store import ResultStore, normalize_url

    url = normalize_url(db)
    if url.startswith("sqlite:///") and not Path(url[len("sqlite:///"):]).exists():
        fail(f"results database {db} does not exist")
    store = ResultStore(db)
    try:
        runs = store.runs()
        if run_id is not None:
            runs = [r for r in runs if r["id"] == run_id]
            if not runs:
                fail(f"run {run_id} not found in {db}")
        if not runs:
            fail(f"no runs in {db}", code=1)
        return store.long_rows(run_id), [{**r, "run_id": r["id"]} for r in runs]
    finally:
        store.close()


def _table(rows: list, runs: list, table: str):
    from uncle_bench.reporting.tables import long_table, seed_table, summary_table

    if table == "long":
        return long_table(rows)
    if table == "summary":
        return summary_table(rows, runs)
    if table == "seeds":
        return seed_table(rows, runs)
    fail(f"unknown --table {table!r}; expected {', '.join(TABLES)}")


def _render(df, fmt: str) -> str:
    if fmt == "csv":
        return df.to_csv(index=False)
    if fmt == "json":
        return df.to_json(orient="records", indent=2) + "\n"
    if fmt == "markdown":
        return df.to_string(index=False) + "\n"
    fail(f"unknown --format {fmt!r}; expected {', '.join(FORMATS)}")


def _warn_incomplete(runs: list) -> None:
    for run in runs:
        if run["status"] != "complete":
            typer.echo(f"note: run {run['run_id']} is {run['status']}; its missing cells are "
                       "listed in --table summary", err=True)


def report(
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL or SQLite file path"),
    fmt: str = typer.Option("csv", "--format", help="csv | json | markdown"),
    table: str = typer.Option("long", "--table", help="long | summary | seeds"),
    run_id: Optional[str] = typer.Option(None, "--run", help="only this run"),
) -> None:
    """Print results: tidy long rows (with each run's status), one summary row per (run, metric)
    naming the cells an incomplete run lacks, or mean ± sd over seeds."""
    rows, runs = _read(db, run_id)
    df = _table(rows, runs, table)
    _warn_incomplete(runs)
    sys.stdout.write(_render(df, fmt))
