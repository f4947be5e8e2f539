"""The numbers the UnCLe paper prints, as tables of their own on the real-data sequence pages
(:func:`uncle_bench.reporting.reported.reported_for`): labelled "reported in the paper", with no
rank, seed count, interval or bold, and never merged with, averaged with or sorted among the
measured rows. The synthetic twins have none (the paper measured the real datasets)."""

from __future__ import annotations

from uncle_bench.evaluation.specs import spec
from uncle_bench.reporting.reported import REPORTED_LABEL, reported_for
from uncle_bench.reporting.site.data import page_name
from uncle_bench.reporting.site.ranking import Cell, Column, Table

__all__ = ["REPORTED_LABEL", "reported_labels", "reported_tables"]

_SHORT = {"average_forgetting_pct": "AF", "average_performance": "AP", "spto": "SPTO"}


def _sources(sequence: str):
    return [] if sequence.startswith("synthetic-") else reported_for(sequence)


def reported_labels(sequence: str) -> list[str]:
    """The labels of the paper's tables of ``sequence`` (``["tab:indoor1"]``), ``[]`` for none."""
    return [source.label for source in _sources(sequence)]


def reported_tables(sequence: str) -> list[Table]:
    """One table per paper table of ``sequence`` (``[]`` for a ``synthetic-*`` twin or a sequence
    the paper has no table of). Columns: the paper's model and method names, then every
    ``"<cl metric>.<metric>"`` column with the number as printed."""
    out = []
    for source in _sources(sequence):
        columns = [Column("model", "Model"), Column("method", "Method")]
        for key in source.columns:
            cl_metric, metric = key.split(".")
            unit = source.rows[0].cells[key].unit if source.rows else spec(metric).unit
            columns.append(Column(key, f"{_SHORT.get(cl_metric, cl_metric)} "
                                  f"{spec(metric).label} ({unit})", True,
                                  f"{REPORTED_LABEL} ({source.label}), not measured here"))
        table = Table(id=f"reported-{page_name(source.label)}",
                      caption=f"{source.caption} ({source.label})", columns=columns,
                      meta=f"{REPORTED_LABEL}: {source.title}; numbers as printed, on the real "
                      "datasets; no seeds, intervals or ranks")
        for row in source.rows:
            cells = [Cell(row.paper_model, row.paper_model),
                     Cell(row.paper_method, row.paper_method)]
            for key in source.columns:
                result = row.cells[key]
                cells.append(Cell(result.text, result.value, title=result.note))
            table.rows.append(cells)
        out.append(table)
    return out
