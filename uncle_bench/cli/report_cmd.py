"""``uncle-bench report``: the stored results as a table, over
:func:`uncle_bench.reporting.tables.long_table` / :func:`~uncle_bench.reporting.tables.summary_table`."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from uncle_bench.cli.common import DEFAULT_DB, fail

__all__ = ["report", "TABLES", "FORMATS"]

TABLES = ("long", "summary")
FORMATS = ("csv", "json", "markdown")


def _read_rows(db: str, run_id: str | None) -> list:
    from uncle_bench.results.store import ResultStore, normalize_url

    url = normalize_url(db)
    if url.startswith("sqlite:///") and not Path(url[len("sqlite:///"):]).exists():
        fail(f"results database {db} does not exist")
    store = ResultStore(url)
    try:
        return store.long_rows(run_id)
    finally:
        store.close()


def _table(rows: list, table: str):
    from uncle_bench.reporting.tables import long_table, summary_table

    if table == "long":
        return long_table(rows)
    if table == "summary":
        return summary_table(rows)
    fail(f"unknown --table {table!r}; expected long or summary")


def _render(df, fmt: str) -> str:
    if fmt == "csv":
        return df.to_csv(index=False)
    if fmt == "json":
        return df.to_json(orient="records", indent=2) + "\n"
    if fmt == "markdown":
        return df.to_string(index=False) + "\n"
    fail(f"unknown --format {fmt!r}; expected csv, json or markdown")


def report(
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL or SQLite file path"),
    fmt: str = typer.Option("csv", "--format", help="csv | json | markdown"),
    table: str = typer.Option("long", "--table", help="long | summary"),
    run_id: Optional[str] = typer.Option(None, "--run", help="only this run"),
) -> None:
    """Print results: tidy long rows, or one summary row per (run, metric)."""
    df = _table(_read_rows(db, run_id), table)
    sys.stdout.write(_render(df, fmt))
