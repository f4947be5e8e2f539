"""Results a paper reports, shipped as data and always shown apart from measured results.

The UnCLe paper's four sequence tables (Average Forgetting, Average Performance and SPTO of MAE,
RMSE, iMAE and iRMSE, per model and method) are transcribed once into
``leaderboard/reported/uncle_paper.json`` (package data ``uncle_bench_leaderboard``;
``scripts/transcribe_paper.py`` writes it from the .tex). They are numbers of the *real*
datasets, printed by the paper's authors: a page shows them labelled :data:`REPORTED_LABEL`,
beside the measured tables, never ranked with, averaged with or bolded among measured rows.

API:

``load_reported(source="uncle_paper") -> list[ReportedResult]``
    Every cell of a source, in the paper's order, validated on load (:class:`ReportedError`
    names the file, the entry and the field). ``source`` is a shipped name
    (:func:`reported_sources`) or an ``os.PathLike`` to a file of the same schema.
``reported_tables(source="uncle_paper") -> list[ReportedTable]``
    The same cells as tables: ``label``, ``caption``, ``sequence``, ``title``, ``header_units``,
    ``columns`` (``"<cl metric>.<metric>"`` keys, the same keys as
    :attr:`uncle_bench.reporting.paper_table.Column.key`), ``rows`` (:class:`ReportedRow`:
    ``model``, ``strategy``, ``paper_model``, ``paper_method``, ``cells``: column key ->
    :class:`ReportedResult`), ``cell(model, strategy, column)``.
``reported_for(sequence, source="uncle_paper") -> list[ReportedTable]``
    The tables of one harness sequence; ``[]`` for a sequence the paper has no table of (its
    mixed sequence ``kitti-nyu_v2-waymo``, every ``synthetic-*`` twin).

Kept apart by type: a :class:`ReportedResult` has no run id, seed, sd, count or config, and
code written for measured rows cannot read it by accident. Indexing it (``row["run_id"]``, as
:func:`~uncle_bench.reporting.paper_table.build_tables` reads the database's rows) raises
``TypeError`` and a missing attribute (``row.eval_dataset``, as the results store reads
:class:`~uncle_bench.results.store.ResultRow`) raises ``AttributeError``, both saying what the
object is. Its ``text`` is the number as printed (2 or 3 decimals); ``note`` flags a printed cell
that breaks a bound of its metric (kept as printed).

File schema (``schema: 1``): ``source`` {``id`` (the file's name without ``.json``), ``title``,
``file``, ``note``}; ``tables`` [{``label``, ``caption``, ``sequence``, ``header_units`` (CL
metric -> the unit the column group's header prints), ``models``, ``strategies``}]; ``results``
[{``table``, ``sequence``, ``model``, ``strategy`` (harness names), ``cl_metric``
(:data:`~uncle_bench.evaluation.cl_metrics.CL_METRICS`), ``metric``
(:data:`~uncle_bench.evaluation.specs.METRICS`), ``value``, ``text``, ``unit`` (``%`` for
Average Forgetting, else the metric's unit), ``paper_model``, ``paper_method``, optional
``note``}]. Every table holds its full models x strategies x CL metrics x metrics grid.
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar, Mapping

import uncle_bench_leaderboard

from uncle_bench.core.registry import did_you_mean
from uncle_bench.evaluation.cl_metrics import CL_METRICS
from uncle_bench.evaluation.specs import METRICS, UNITS

__all__ = [
    "REPORTED_LABEL", "ReportedError", "ReportedResult", "ReportedRow", "ReportedTable",
    "load_reported", "reported_for", "reported_sources", "reported_tables",
]

#: how a page labels these numbers
REPORTED_LABEL = "reported in the paper"
SCHEMA = 1

_NAME = re.compile(r"[a-z0-9][a-z0-9_.-]*")
_DECIMAL = re.compile(r"-?\d+(?:\.\d+)?")
_TOP = {"schema", "source", "tables", "results"}
_SOURCE = {"id": str, "title": str, "file": str}
_TABLE = {"label": str, "caption": str, "sequence": str, "header_units": dict, "models": list,
          "strategies": list}
_RESULT = {"table": str, "sequence": str, "model": str, "strategy": str, "cl_metric": str,
           "metric": str, "value": float, "text": str, "unit": str, "paper_model": str,
           "paper_method": str}
_OPTIONAL = {"note": str}


class ReportedError(ValueError):
    """A reported-results file or source name is not what the schema expects (one line)."""


@dataclass(frozen=True, slots=True)
class ReportedResult:
    """One number a paper prints: a CL metric of an error metric, for a model and method on a
    sequence. Not a measured row: no run id, seed, sd or count."""

    source: str
    table: str
    sequence: str
    model: str
    strategy: str
    cl_metric: str
    metric: str
    value: float
    text: str
    unit: str
    paper_model: str
    paper_method: str
    note: str = ""

    provenance: ClassVar[str] = "reported"

    @property
    def column(self) -> str:
        """``"<cl metric>.<metric>"``, e.g. ``"spto.mae"``."""
        return f"{self.cl_metric}.{self.metric}"

    def _what(self) -> str:
        return (f"a number reported in {self.source} ({self.table}: {self.paper_model} "
                f"{self.paper_method}, {self.column}), not a measured result: it has no run "
                f"id or seed and is shown beside measured results, never among them")

    def __getitem__(self, key: Any):
        raise TypeError(f"ReportedResult[{key!r}]: {self._what()}")

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        raise AttributeError(f"ReportedResult has no {name!r}: {self._what()}")


@dataclass(frozen=True)
class ReportedRow:
    """One model and method of a reported table; ``cells``: column key -> result."""

    model: str
    strategy: str
    paper_model: str
    paper_method: str
    cells: Mapping[str, ReportedResult]


@dataclass(frozen=True)
class ReportedTable:
    """One table of a paper, on one harness sequence."""

    source: str
    title: str
    label: str
    caption: str
    sequence: str
    header_units: Mapping[str, str]
    columns: tuple[str, ...]
    rows: tuple[ReportedRow, ...]

    label_text: ClassVar[str] = REPORTED_LABEL

    @property
    def results(self) -> list[ReportedResult]:
        return [row.cells[c] for row in self.rows for c in self.columns]

    def cell(self, model: str, strategy: str, column: str) -> ReportedResult:
        for row in self.rows:
            if (row.model, row.strategy) == (model, strategy):
                if column not in row.cells:
                    raise KeyError(f"{self.label}: no column {column!r};"
                                   f"{did_you_mean(column, self.columns)} Known: "
                                   f"{', '.join(self.columns)}")
                return row.cells[column]
        raise KeyError(f"{self.label}: no row {model} / {strategy}")


def _shipped() -> dict[str, Any]:
    folder = uncle_bench_leaderboard.resource("reported")
    return {n.name[:-len(".json")]: n for n in folder.iterdir() if n.name.endswith(".json")}


def reported_sources() -> list[str]:
    """The names of the shipped sources (``uncle_paper``)."""
    return sorted(_shipped())


def _fail(path: str, where: str, message: str) -> None:
    raise ReportedError(f"{path}: {where}: {message}")


def _fields(path: str, where: str, obj: Any, required: dict, optional: dict | None = None):
    if not isinstance(obj, dict):
        _fail(path, where, f"expected an object, got {type(obj).__name__}")
    optional = optional or {}
    for key in obj:
        if key not in required and key not in optional:
            _fail(path, f"{where}.{key}", f"unexpected field; expected {', '.join(required)}")
    for key, kind in {**required, **optional}.items():
        if key not in obj:
            if key in required:
                _fail(path, f"{where}.{key}", "missing")
            continue
        value = obj[key]
        if kind is float:
            good = isinstance(value, (int, float)) and not isinstance(value, bool) \
                and math.isfinite(value)
            expected = "a finite number"
        else:
            good = isinstance(value, kind) and (kind is not str or value.strip() != "")
            expected = {str: "a non-empty string", dict: "an object", list: "a list"}[kind]
        if not good:
            _fail(path, f"{where}.{key}", f"expected {expected}, got {value!r}")


def _names(path: str, where: str, values: Any) -> list[str]:
    if not values or any(not isinstance(v, str) or not _NAME.fullmatch(v) for v in values):
        _fail(path, where, f"expected harness names (lower case), got {values!r}")
    if len(set(values)) != len(values):
        _fail(path, where, f"repeated name in {values!r}")
    return list(values)


def _table(path: str, i: int, obj: Any, seen: dict) -> dict:
    where = f"tables[{i}]"
    _fields(path, where, obj, _TABLE)
    if obj["label"] in seen:
        _fail(path, f"{where}.label", f"{obj['label']!r} is used by an earlier table")
    _names(path, f"{where}.sequence", [obj["sequence"]])
    units = obj["header_units"]
    if set(units) != set(CL_METRICS) or not all(isinstance(u, str) for u in units.values()):
        _fail(path, f"{where}.header_units", f"expected a unit for each of "
              f"{', '.join(CL_METRICS)}, got {units!r}")
    _names(path, f"{where}.models", obj["models"])
    _names(path, f"{where}.strategies", obj["strategies"])
    return obj


def _result(path: str, i: int, obj: Any, tables: dict, source: str) -> ReportedResult:
    where = f"results[{i}]"
    if isinstance(obj, dict):
        name = [obj.get(k) for k in ("table", "model", "strategy", "cl_metric", "metric")]
        if all(isinstance(v, str) for v in name):
            where += f" ({' '.join(name[:3])} {name[3]}.{name[4]})"
    _fields(path, where, obj, _RESULT, _OPTIONAL)
    table = tables.get(obj["table"])
    if table is None:
        _fail(path, f"{where}.table", f"expected one of the tables {', '.join(tables)}")
    if obj["sequence"] != table["sequence"]:
        _fail(path, f"{where}.sequence", f"expected {table['sequence']!r} (its table's)")
    for key, known in (("model", table["models"]), ("strategy", table["strategies"]),
                       ("cl_metric", CL_METRICS), ("metric", METRICS)):
        if obj[key] not in known:
            _fail(path, f"{where}.{key}", f"expected one of {', '.join(known)}, "
                  f"got {obj[key]!r}.{did_you_mean(obj[key], list(known))}")
    unit = "%" if obj["cl_metric"] == CL_METRICS[0] else UNITS[obj["metric"]]
    if obj["unit"] != unit:
        _fail(path, f"{where}.unit", f"expected {unit!r}, got {obj['unit']!r}")
    if not _DECIMAL.fullmatch(obj["text"]) or float(obj["text"]) != obj["value"]:
        _fail(path, f"{where}.text", f"expected the printed decimal of value {obj['value']!r}, "
              f"got {obj['text']!r}")
    return ReportedResult(source=source, value=float(obj["value"]),
                          **{k: v for k, v in obj.items() if k != "value"})


def _parse(path: str, text: str, source: str | None) -> tuple[ReportedTable, ...]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ReportedError(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} "
                            f"column {exc.colno}") from None
    if not isinstance(data, dict) or set(data) != _TOP:
        keys = sorted(data) if isinstance(data, dict) else type(data).__name__
        _fail(path, "top level", f"expected the fields {', '.join(sorted(_TOP))}, got {keys}")
    if data["schema"] != SCHEMA:
        _fail(path, "schema", f"expected {SCHEMA}, got {data['schema']!r}")
    _fields(path, "source", data["source"], _SOURCE, _OPTIONAL)
    name = data["source"]["id"]
    if source is not None and name != source:
        _fail(path, "source.id", f"expected {source!r} (the file's name), got {name!r}")
    for key in ("tables", "results"):
        if not isinstance(data[key], list) or not data[key]:
            _fail(path, key, f"expected a non-empty list, got {data[key]!r}")
    tables: dict[str, dict] = {}
    for i, obj in enumerate(data["tables"]):
        table = _table(path, i, obj, tables)
        tables[table["label"]] = table
    cells: dict[str, dict[tuple, ReportedResult]] = {label: {} for label in tables}
    for i, obj in enumerate(data["results"]):
        result = _result(path, i, obj, tables, name)
        key = (result.model, result.strategy, result.column)
        if key in cells[result.table]:
            _fail(path, f"results[{i}]", f"a second value for {result.table} "
                  f"{result.model} {result.strategy} {result.column}")
        cells[result.table][key] = result
    columns = tuple(f"{c}.{m}" for c in CL_METRICS for m in METRICS)
    out = []
    for label, table in tables.items():
        rows = []
        for model in table["models"]:
            for strategy in table["strategies"]:
                found = {c: cells[label].get((model, strategy, c)) for c in columns}
                missing = [c for c, r in found.items() if r is None]
                if missing:
                    _fail(path, f"table {label}", f"no value for {model} {strategy} "
                          f"{missing[0]} (every model x strategy x column is expected)")
                first = found[columns[0]]
                rows.append(ReportedRow(model, strategy, first.paper_model, first.paper_method,
                                        MappingProxyType(found)))
        out.append(ReportedTable(name, data["source"]["title"], label, table["caption"],
                                 table["sequence"], MappingProxyType(dict(table["header_units"])),
                                 columns, tuple(rows)))
    return tuple(out)


@functools.lru_cache(maxsize=None)
def _load_shipped(source: str) -> tuple[ReportedTable, ...]:
    shipped = _shipped()
    if source not in shipped:
        raise ReportedError(f"unknown reported source {source!r}.{did_you_mean(source, shipped)}"
                            f" Known: {', '.join(sorted(shipped))}")
    node = shipped[source]
    return _parse(str(node), node.read_text(encoding="utf-8"), source)


def _tables(source: str | os.PathLike) -> tuple[ReportedTable, ...]:
    if isinstance(source, os.PathLike):
        path = Path(source)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ReportedError(f"{path}: cannot read: {exc.strerror or exc}") from None
        return _parse(str(path), text, None)
    return _load_shipped(source)


def reported_tables(source: str | os.PathLike = "uncle_paper") -> list[ReportedTable]:
    """The tables of ``source``, in the paper's order."""
    return list(_tables(source))


def load_reported(source: str | os.PathLike = "uncle_paper") -> list[ReportedResult]:
    """Every reported cell of ``source``, table by table, row by row, column by column."""
    return [r for table in _tables(source) for r in table.results]


def reported_for(sequence: str, source: str | os.PathLike = "uncle_paper") -> list[ReportedTable]:
    """The tables of ``source`` on harness sequence ``sequence`` (``[]`` when it has none)."""
    return [t for t in _tables(source) if t.sequence == sequence]
