"""The paper's results tables as a data model (no jinja, no pandas): one table per sequence and
setup, rows model x strategy, columns Average Forgetting (%), Average Performance and SPTO, each
over MAE, RMSE, iMAE and iRMSE, cells mean and 95 % bootstrap interval over seeds, ranks with
uncertainty (:mod:`uncle_bench.evaluation.ranking`).

:mod:`uncle_bench.reporting.render` turns the tables into LaTeX, Markdown, tidy CSV and HTML; the
static site builds its sortable tables from the same model. This module's API is stable:

``build_tables(rows, runs, *, sequences=None, rank_by=RANK_BY) -> list[SequenceTable]``
    ``rows`` are :meth:`ResultStore.long_rows() <uncle_bench.results.store.ResultStore.long_rows>`,
    ``runs`` :meth:`ResultStore.runs() <uncle_bench.results.store.ResultStore.runs>` (a run's key
    is ``run_id`` or ``id``). ``sequences`` picks sequences and their order (default: every
    sequence with a complete run, in the order of its first run); a named sequence without a
    complete run raises :class:`TableError`. Nothing complete and no ``sequences``: ``[]``.
    ``rank_by`` is the column key of the tables' rank column (:data:`RANK_BY`).
``SequenceTable``
    ``sequence``, ``datasets`` (the sequence's datasets in order), ``setup`` (a :class:`Setup`),
    ``columns`` (12 :class:`Column`, group-major), ``groups`` (3 :class:`ColumnGroup`), ``rows``
    (:class:`Row`), ``show_variants`` (some (model, strategy) has rows of two configs),
    ``caption()`` (one line: sequence, datasets, setup), ``best(column)`` (the rows in bold),
    ``rank_by`` (the column of the rank column), ``rank_column`` (its :class:`Column`),
    ``rank(row)`` (the row's :class:`~uncle_bench.evaluation.ranking.EntryRank` in it).
``Row``
    ``model``, ``strategy``, ``variant`` (``""``, or what distinguishes this row's config from
    the other rows of the same model and strategy), ``config`` (digest of the seed-free config),
    ``seeds``, ``run_ids`` (the runs that entered, one per seed), ``repeats`` (complete runs left
    out because an earlier run has the same seed), ``n`` (the seed count), ``cells`` (column key
    -> :class:`Cell`), ``cell(column)``.
``Cell``
    ``mean``, ``sd`` (sample sd, NaN for one seed), ``n`` (finite values), ``missing`` (seeds
    whose matrix lacks a cell a_j^k), ``best``, ``fmt``, ``rank`` (the cell's
    :class:`~uncle_bench.evaluation.ranking.EntryRank` among the table's rows in its column:
    ``low``, ``high``, ``rank_lo``, ``rank_hi``, ``ranked``, ``reason``); ``low``, ``high``,
    ``mean_text``, ``sd_text``, ``interval_text`` (``"[low, high]"``), ``rank_text``
    (``"1"``, ``"1-2"``, ``""`` unranked), ``empty``.
``Column``
    ``key`` (``"<cl metric>.<metric>"``, e.g. ``"spto.mae"``), ``group``, ``group_label``,
    ``metric``, ``label``, ``unit``, ``lower_is_better``, ``fmt``.
``tidy_records(tables) -> list[dict]``
    One record per (sequence, setup, model, strategy, config, CL metric, metric):
    :data:`TIDY_COLUMNS`.

Rules:

* **Only ``complete`` runs enter.** Failed, interrupted and running runs are left out (the
  command line names them on stderr).
* **Nothing is mixed in one cell.** A cell's identity is (sequence, model, strategy) and the
  run's *setup*: harness version, protocol version, preset, torch thread count and the data
  (digest of the run's datasets and their content fingerprints); plus the run's *config* without
  its seed, device and thread count (:func:`config_digest`). Runs that differ in their setup go
  into **separate tables** (each captioned with its setup, so bold marks the best of comparable
  results only); runs of one setup that differ in their config (another hyper-parameter, say)
  become **separate rows**, labelled with the config keys that differ (``variant``, e.g.
  ``strategy.params.lambda_ewc=3`` and ``strategy.params.lambda_ewc=default``). A value the
  database lacks (an older database) is ``None`` and shows as ``?``; it is equal only to itself.
* **Seeds.** Per run and error metric, the CL metrics are :func:`~uncle_bench.evaluation.
  cl_metrics.summarize` of ``result_matrix(run_rows, metric, run_datasets)[1:]``; a cell is
  :func:`~uncle_bench.evaluation.aggregate.aggregate_seeds` over the row's runs (mean, sample sd
  with ddof 1, n). A seed counts once: of several complete runs with the same seed and identity,
  the first (by creation) enters and the others are listed in ``Row.repeats``. A complete run
  whose matrix lacks a cell gives NaN for that metric, counted in ``Cell.missing``.
* **Ranks and bold per column** by :func:`~uncle_bench.evaluation.ranking.rank_entries` over
  the rows of the table, each row's per-seed values of the column (by seed), in the metric's
  direction (``METRIC_SPECS``): lower is better for every error metric, for their Average
  Performance and SPTO, and for Average Forgetting too (signed: negative forgetting, i.e. the
  error on earlier datasets fell, beats positive). A cell shows the mean and its 95 % bootstrap
  interval over seeds; rows with fewer than 3 seeds with a value are listed but unranked; two
  rows share a rank unless the interval of their paired difference over common seeds excludes
  0. A cell is bold only when :func:`~uncle_bench.evaluation.ranking.best_entries` names its
  row: the one row ranked ``"1"`` alone; an indistinguishable best is not bold. The tables'
  rank column is the rank in column ``rank_by`` (default :data:`RANK_BY`, Average Performance
  on MAE).
* **Order.** Rows by model, then strategy, then variant: the paper's models (VOICED, FusionNet,
  KBNet) and strategies (Finetuned, EWC, LwF, Replay, ANCL, CMP) in the paper's order, other
  names after them alphabetically (never by value: the rank column says what the seeds
  separate). Tables of one sequence by setup.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from uncle_bench.evaluation.aggregate import aggregate_seeds
from uncle_bench.evaluation.cl_metrics import CL_METRICS, summarize
from uncle_bench.evaluation.ranking import EntryRank, best_entries, rank_entries
from uncle_bench.evaluation.specs import METRIC_SPECS, MetricSpec
from uncle_bench.results.matrix import datasets_of, result_matrix

__all__ = [
    "CL_GROUPS", "TIDY_COLUMNS", "RANK_BY", "TableError", "Setup", "Column", "ColumnGroup", "Cell", "Row",
    "SequenceTable", "build_tables", "config_digest", "tidy_records",
]

#: the column groups: CL metric key -> (label, unit or None for the error metric's own unit)
CL_GROUPS: dict[str, tuple[str, str | None]] = {
    "average_forgetting_pct": ("Average Forgetting", "%"),
    "average_performance": ("Average Performance", None),
    "spto": ("SPTO", None),
}
assert tuple(CL_GROUPS) == CL_METRICS

#: the paper's order of models and strategies; other names follow alphabetically
MODEL_ORDER = ("voiced", "fusionnet", "kbnet")
STRATEGY_ORDER = ("finetune", "ewc", "lwf", "replay", "ancl", "cmp")

TIDY_COLUMNS = [
    "sequence", "harness_version", "protocol_version", "preset", "num_threads", "data",
    "model", "strategy", "config", "variant", "cl_metric", "metric", "unit",
    "mean", "sd", "n", "missing", "best", "low", "high", "rank", "rank_note", "seeds", "run_ids",
]
#: the column of the tables' rank column unless told: Average Performance on MAE
RANK_BY = "average_performance.mae"

#: config keys that are not part of a result's identity (the seed varies across the seeds of a
#: cell; device and threads are not results' inputs or are in the setup; data is in the setup
#: through the datasets' content fingerprints)
_NOT_CONFIG_IDENTITY = ("seed", "device", "num_threads", "data")
#: nested keys that are not either: where a resumed run may start inside a stage
_NOT_CONFIG_IDENTITY_NESTED = (("train", "checkpoint_every"),)


def _identity_part(config: Mapping[str, Any]) -> dict[str, Any]:
    """``config`` without the keys that are not part of a result's identity."""
    out = {k: v for k, v in config.items() if k not in _NOT_CONFIG_IDENTITY}
    for section, key in _NOT_CONFIG_IDENTITY_NESTED:
        if isinstance(out.get(section), Mapping) and key in out[section]:
            out[section] = {k: v for k, v in out[section].items() if k != key}
    return out


class TableError(ValueError):
    """A table cannot be built (e.g. a named sequence has no complete run)."""


def _digest(obj: Any, length: int = 12) -> str:
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:length]


def config_digest(config: Mapping[str, Any] | None) -> str | None:
    """Digest of a run's stored config without its seed, device, thread count and data section
    (the data is identified by the run's fingerprints); ``None`` when no config is stored."""
    if not config:
        return None
    return _digest(_identity_part(config))


@dataclass(frozen=True)
class Setup:
    """What makes results comparable: runs of another setup are never in the same table."""

    harness_version: str | None
    protocol_version: str | None
    preset: str | None
    num_threads: int | None
    #: digest of the run's datasets and their content fingerprints (``runs.data_fingerprints``)
    data: str | None

    @classmethod
    def of(cls, run: Mapping[str, Any]) -> "Setup":
        fingerprints = run.get("data_fingerprints")
        data = None if fingerprints is None else _digest(
            {"datasets": list(run.get("datasets") or []), "fingerprints": fingerprints})
        threads = run.get("num_threads")
        return cls(run.get("harness_version"), run.get("protocol_version"), run.get("preset"),
                   None if threads is None else int(threads), data)

    def as_dict(self) -> dict[str, Any]:
        return {"harness_version": self.harness_version, "protocol_version": self.protocol_version,
                "preset": self.preset, "num_threads": self.num_threads, "data": self.data}

    def label(self) -> str:
        """``harness 0.1.0, protocol 1, preset smoke, 2 threads, data 1a2b3c4d5e6f``."""
        def show(value: Any) -> str:
            return "?" if value is None else str(value)

        threads = "? threads" if self.num_threads is None else (
            f"{self.num_threads} thread" + ("s" if self.num_threads != 1 else ""))
        return (f"harness {show(self.harness_version)}, protocol {show(self.protocol_version)}, "
                f"preset {show(self.preset)}, {threads}, data {show(self.data)}")

    def _key(self) -> tuple:
        return tuple((v is None, 0 if v is None else v) for v in self.as_dict().values())


@dataclass(frozen=True)
class Column:
    """One numeric column: a CL metric (``group``) of one error metric."""

    group: str
    group_label: str
    metric: str
    label: str
    unit: str
    lower_is_better: bool
    fmt: str

    @property
    def key(self) -> str:
        return f"{self.group}.{self.metric}"


@dataclass(frozen=True)
class ColumnGroup:
    """A CL metric's columns; ``unit`` is their common unit (``"%"``), or ``None`` when each
    column carries its own (Average Performance and SPTO: mm, 1/km)."""

    key: str
    label: str
    unit: str | None
    columns: tuple[Column, ...]


def _columns(specs: Sequence[MetricSpec] = METRIC_SPECS) -> tuple[Column, ...]:
    out = []
    for group, (label, unit) in CL_GROUPS.items():
        for spec in specs:
            # forgetting is the signed relative change of the error, so it has the error's
            # direction: lower (negative: the earlier error fell) is better for an error metric
            out.append(Column(group, label, spec.name, spec.label, unit or spec.unit,
                              spec.lower_is_better, spec.fmt))
    return tuple(out)


COLUMNS: tuple[Column, ...] = _columns()


@dataclass(frozen=True)
class Cell:
    """Mean and sample sd over the seeds of one row, for one column, and the row's rank among
    the table's rows in that column (``rank``: mean, 95 % interval, rank interval)."""

    mean: float
    sd: float
    n: int
    missing: int = 0
    best: bool = False
    fmt: str = ".2f"
    rank: EntryRank | None = None

    @property
    def low(self) -> float:
        return self.rank.low if self.rank is not None else math.nan

    @property
    def high(self) -> float:
        return self.rank.high if self.rank is not None else math.nan

    @property
    def empty(self) -> bool:
        return self.n == 0

    @property
    def mean_text(self) -> str:
        return "" if self.empty else format(self.mean, self.fmt)

    @property
    def sd_text(self) -> str:
        """The sd, formatted; ``""`` for fewer than two seeds."""
        return "" if self.n < 2 or math.isnan(self.sd) else format(self.sd, self.fmt)

    @property
    def interval_text(self) -> str:
        """``"[low, high]"``, formatted; ``""`` without an interval (fewer than two seeds)."""
        if math.isnan(self.low) or math.isnan(self.high):
            return ""
        return f"[{format(self.low, self.fmt)}, {format(self.high, self.fmt)}]"

    @property
    def rank_text(self) -> str:
        """``"1"``, ``"1-2"``, or ``""`` when the row is not ranked in this column."""
        return self.rank.rank_text if self.rank is not None else ""


@dataclass
class Row:
    model: str
    strategy: str
    config: str | None
    seeds: tuple[int, ...]
    run_ids: tuple[str, ...]
    cells: dict[str, Cell]
    variant: str = ""
    repeats: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        """The number of seeds (runs) in this row."""
        return len(self.run_ids)

    def cell(self, column: Column | str) -> Cell:
        return self.cells[column if isinstance(column, str) else column.key]


@dataclass
class SequenceTable:
    sequence: str
    datasets: tuple[str, ...]
    setup: Setup
    rows: list[Row]
    columns: tuple[Column, ...] = field(default=COLUMNS)
    rank_by: str = RANK_BY

    @property
    def rank_column(self) -> Column:
        return next(c for c in self.columns if c.key == self.rank_by)

    def rank(self, row: Row) -> EntryRank | None:
        """``row``'s rank in the rank column (``None`` for a table built without ranks)."""
        return row.cell(self.rank_by).rank

    @property
    def groups(self) -> tuple[ColumnGroup, ...]:
        out = []
        for key in CL_GROUPS:
            cols = tuple(c for c in self.columns if c.group == key)
            units = {c.unit for c in cols}
            out.append(ColumnGroup(key, cols[0].group_label, units.pop() if len(units) == 1 else None,
                                   cols))
        return tuple(out)

    @property
    def show_variants(self) -> bool:
        return any(r.variant for r in self.rows)

    def best(self, column: Column | str) -> list[Row]:
        return [r for r in self.rows if r.cell(column).best]

    def caption(self) -> str:
        """``SEQ (D1 -> D2 -> D3); harness ..., protocol ..., preset ..., N threads, data ...``."""
        return f"{self.sequence} ({' -> '.join(self.datasets)}); {self.setup.label()}"


# -- building -------------------------------------------------------------------------------


def _order(name: str, known: Sequence[str]) -> tuple[int, str]:
    return (known.index(name), "") if name in known else (len(known), name)


def _run_scores(run_rows: list[Mapping[str, Any]], datasets: Sequence[str]) -> dict[str, float]:
    """``{"<cl metric>.<metric>": value}`` of one run; NaN where its matrix lacks a cell."""
    out = {}
    for spec in METRIC_SPECS:
        A = result_matrix(run_rows, spec.name, datasets)[1:]
        try:
            scores = summarize(A)
        except ValueError:  # a cell a_j^k (j <= k) is missing
            scores = {k: math.nan for k in CL_METRICS}
        for group in CL_METRICS:
            out[f"{group}.{spec.name}"] = scores[group]
    return out


def _flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, Mapping):
        out: dict[str, Any] = {}
        for key, value in obj.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: obj}


def _variant_labels(configs: dict[str | None, Mapping[str, Any] | None]) -> dict[str | None, str]:
    """For the configs of one (model, strategy): the keys whose values differ, per config
    (``key=default`` where a config does not set the key)."""
    if len(configs) < 2:
        return {digest: "" for digest in configs}
    flat = {d: _flatten(_identity_part(c or {})) for d, c in configs.items()}
    keys = sorted({k for f in flat.values() for k in f})
    differing = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True, default=str)
                                         for f in flat.values()}) > 1]
    out = {}
    for digest, f in flat.items():
        parts = [f"{k}={f[k]}" if k in f else f"{k}=default" for k in differing[:3]]
        if len(differing) > 3:
            parts.append(f"+{len(differing) - 3} more")
        out[digest] = ", ".join(parts) or f"config {digest or '?'}"
    return out


def _rank(rows: list[Row], scores: list[list[dict[str, float]]],
          columns: Sequence[Column]) -> None:
    """Set each cell's rank and bold from :func:`rank_entries` over the rows of one table;
    ``scores[i]`` are row ``i``'s per-seed scores, in the order of its ``seeds``."""
    for column in columns:
        entries = {i: {seed: s[column.key] for seed, s in zip(row.seeds, scores[i])}
                   for i, row in enumerate(rows)}
        ranks = rank_entries(entries, lower_is_better=column.lower_is_better)
        best = set(best_entries(ranks))
        for i, rank in enumerate(ranks):
            old = rows[i].cells[column.key]
            rows[i].cells[column.key] = Cell(old.mean, old.sd, old.n, old.missing, i in best,
                                             old.fmt, rank)


def build_tables(rows: Iterable[Mapping[str, Any]], runs: Iterable[Mapping[str, Any]], *,
                 sequences: Sequence[str] | None = None,
                 rank_by: str = RANK_BY) -> list[SequenceTable]:
    """The paper tables of the database (see the module docstring for the rules)."""
    if rank_by not in {c.key for c in COLUMNS}:
        raise TableError(f"rank_by {rank_by!r}: expected a column key '<cl metric>.<metric>', "
                         f"e.g. {RANK_BY}")
    by_run: dict[str, list[Mapping[str, Any]]] = {}
    for row in rows:
        by_run.setdefault(row["run_id"], []).append(row)
    runs = [{**r, "run_id": r.get("run_id", r.get("id"))} for r in runs]
    complete = [r for r in runs if r.get("status") == "complete"]

    order = list(dict.fromkeys(r["sequence"] for r in complete))
    if sequences is not None:
        wanted = list(dict.fromkeys(sequences))
        for name in wanted:
            if name not in order:
                others = sorted({r["status"] for r in runs if r["sequence"] == name})
                why = f" (its runs are {', '.join(others)})" if others else " (no runs)"
                raise TableError(f"sequence {name!r} has no complete run{why}")
        order = wanted

    # (sequence, setup) -> (model, strategy, config) -> [runs], in creation order
    groups: dict[tuple[str, Setup], dict[tuple[str, str, str | None], list[dict]]] = {}
    configs: dict[tuple[str, Setup, str, str], dict[str | None, Any]] = {}
    for run in complete:
        if run["sequence"] not in order:
            continue
        setup, digest = Setup.of(run), config_digest(run.get("config"))
        key = (run["model"], run["strategy"], digest)
        groups.setdefault((run["sequence"], setup), {}).setdefault(key, []).append(run)
        configs.setdefault((run["sequence"], setup, run["model"], run["strategy"]), {}) \
            .setdefault(digest, run.get("config"))

    tables = []
    table_keys = sorted(groups, key=lambda k: (order.index(k[0]), k[1]._key()))
    for sequence, setup in table_keys:
        cells = groups[(sequence, setup)]
        table_rows, row_scores = [], []
        for (model, strategy, digest), members in cells.items():
            labels = _variant_labels(configs[(sequence, setup, model, strategy)])
            used: dict[int, dict] = {}
            repeats = []
            for run in members:
                if int(run["seed"]) in used:
                    repeats.append(run["run_id"])
                else:
                    used[int(run["seed"])] = run
            entered = sorted(used.values(), key=lambda r: int(r["seed"]))
            scores = []
            for run in entered:
                run_rows = by_run.get(run["run_id"], [])
                datasets = list(run.get("datasets") or datasets_of(run_rows))
                scores.append(_run_scores(run_rows, datasets))
            row_cells = {}
            for column in COLUMNS:
                agg = aggregate_seeds(s[column.key] for s in scores)
                row_cells[column.key] = Cell(agg.mean, agg.sd, agg.n, agg.missing, False, column.fmt)
            table_rows.append(Row(model, strategy, digest,
                                  tuple(int(r["seed"]) for r in entered),
                                  tuple(r["run_id"] for r in entered), row_cells,
                                  variant=labels[digest], repeats=tuple(repeats)))
            row_scores.append(scores)
        order = sorted(range(len(table_rows)), key=lambda i: (
            _order(table_rows[i].model, MODEL_ORDER), _order(table_rows[i].strategy, STRATEGY_ORDER),
            table_rows[i].variant))
        table_rows, row_scores = [table_rows[i] for i in order], [row_scores[i] for i in order]
        _rank(table_rows, row_scores, COLUMNS)
        first = next(iter(cells.values()))[0]
        datasets = tuple(first.get("datasets") or datasets_of(by_run.get(first["run_id"], [])))
        tables.append(SequenceTable(sequence, datasets, setup, table_rows, rank_by=rank_by))
    return tables


def tidy_records(tables: Iterable[SequenceTable]) -> list[dict[str, Any]]:
    """One record per (sequence, setup, model, strategy, config, CL metric, metric), with the
    cell's mean, sd, n, missing seeds, whether it is the column's best, its 95 % interval, rank
    (``"1"``, ``"1-2"``, ``""`` unranked) and why it is unranked (:data:`TIDY_COLUMNS`)."""
    out = []
    for table in tables:
        for row in table.rows:
            for column in table.columns:
                cell = row.cell(column)
                out.append({
                    "sequence": table.sequence, **table.setup.as_dict(),
                    "model": row.model, "strategy": row.strategy, "config": row.config,
                    "variant": row.variant, "cl_metric": column.group, "metric": column.metric,
                    "unit": column.unit, "mean": cell.mean, "sd": cell.sd, "n": cell.n,
                    "missing": cell.missing, "best": cell.best, "low": cell.low,
                    "high": cell.high, "rank": cell.rank_text,
                    "rank_note": cell.rank.reason if cell.rank is not None else "",
                    "seeds": " ".join(map(str, row.seeds)), "run_ids": " ".join(row.run_ids),
                })
    return out
