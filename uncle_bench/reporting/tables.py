"""Tables from the results database: tidy long rows, per-run CL summaries, printed matrices."""

from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np
import pandas as pd

from uncle_bench.evaluation.aggregate import aggregate_seeds
from uncle_bench.evaluation.cl_metrics import summarize
from uncle_bench.evaluation.ranking import bootstrap_interval
from uncle_bench.evaluation.specs import METRICS, UNITS
from uncle_bench.results.matrix import datasets_of, result_matrix

LONG_COLUMNS = [
    "run_id", "model", "strategy", "sequence", "seed", "stage",
    "train_dataset", "eval_dataset", "metric", "value", "unit", "status",
]
SUMMARY_COLUMNS = [
    "run_id", "model", "strategy", "sequence", "seed", "status", "metric", "unit",
    "average_forgetting_pct", "average_performance", "spto", "missing",
]
_CL = ("average_forgetting_pct", "average_performance", "spto")


def long_table(rows: Iterable[dict[str, Any]]) -> pd.DataFrame:
    """Tidy long format, one row per (run, stage, eval dataset, metric), with the run's status."""
    df = pd.DataFrame(list(rows))
    if df.empty:
        return pd.DataFrame(columns=LONG_COLUMNS)
    if "status" not in df:
        df["status"] = ""
    return df[LONG_COLUMNS]


def run_matrix(df: pd.DataFrame, metric: str) -> tuple[np.ndarray, list[str]]:
    """A[k-1, j-1] = a_j^k for stages k = 1..N of one run's long rows (NaN where missing), and the
    datasets in sequence order (:func:`uncle_bench.results.matrix.result_matrix`)."""
    rows = df.to_dict("records")
    datasets = datasets_of(rows)
    return result_matrix(rows, metric, datasets)[1:], datasets


def missing_cells(A: np.ndarray) -> list[str]:
    """The cells ``a_j^k`` (j <= k) the CL metrics need that ``A`` (``A[k-1, j-1]``) lacks."""
    n = A.shape[0]
    return [f"a_{j + 1}^{k + 1}" for k in range(n) for j in range(k + 1) if math.isnan(A[k, j])]


def _summary_rows(run: dict[str, Any], rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary row per metric of one run; an incomplete matrix names its missing cells."""
    datasets = list(run.get("datasets") or datasets_of(rows))
    out = []
    for metric in METRICS:
        A = result_matrix(rows, metric, datasets)[1:]
        missing = missing_cells(A)
        if missing:
            scores = {k: math.nan for k in _CL}
        else:
            scores = summarize(A)
        out.append({
            "run_id": run["run_id"], "model": run["model"], "strategy": run["strategy"],
            "sequence": run["sequence"], "seed": run["seed"], "status": run.get("status", ""),
            "metric": metric, "unit": UNITS[metric], **scores, "missing": " ".join(missing),
        })
    return out


def summary_table(rows: Iterable[dict[str, Any]],
                  runs: Iterable[dict[str, Any]] | None = None) -> pd.DataFrame:
    """One row per (run, metric) with Average Forgetting (%), Average Performance and SPTO, the
    run's status, and ``missing``: the cells a_j^k an incomplete matrix lacks (its CL metrics are
    NaN). With ``runs`` (the store's run rows) runs without any result are listed too."""
    rows = list(rows)
    by_run: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        by_run.setdefault(row["run_id"], []).append(row)
    if runs is None:
        runs = [{**group[0], "datasets": None} for group in by_run.values()]
    out = []
    for run in runs:
        run = {**run, "run_id": run.get("run_id", run.get("id"))}
        out += _summary_rows(run, by_run.get(run["run_id"], []))
    return pd.DataFrame(out, columns=SUMMARY_COLUMNS)


SEED_COLUMNS = [
    "model", "strategy", "sequence", "metric", "unit", "seeds",
    "average_forgetting_pct", "average_forgetting_pct_sd",
    "average_performance", "average_performance_sd", "spto", "spto_sd",
    "average_forgetting_pct_low", "average_forgetting_pct_high",
    "average_performance_low", "average_performance_high", "spto_low", "spto_high",
]


def seed_table(rows: Iterable[dict[str, Any]],
               runs: Iterable[dict[str, Any]] | None = None) -> pd.DataFrame:
    """One row per (model, strategy, sequence, metric): each CL metric's mean and sample standard
    deviation over the runs' seeds (:func:`uncle_bench.evaluation.aggregate.aggregate_seeds`)
    and its 95 % bootstrap interval ``<cl metric>_low``..``_high``
    (:func:`uncle_bench.evaluation.ranking.bootstrap_interval`, NaN for one seed), the seeds in
    ascending order; ``seeds`` counts the runs with a complete matrix."""
    summary = summary_table(rows, runs)
    if summary.empty:
        return pd.DataFrame(columns=SEED_COLUMNS)
    out = []
    keys = ["model", "strategy", "sequence", "metric"]
    for (model, strategy, sequence, metric), group in summary.groupby(keys, sort=False):
        record: dict[str, Any] = {"model": model, "strategy": strategy, "sequence": sequence,
                                  "metric": metric, "unit": UNITS[metric]}
        by_seed = group.sort_values("seed", kind="stable")
        for column in ("average_forgetting_pct", "average_performance", "spto"):
            agg = aggregate_seeds(group[column].tolist())
            record[column], record[f"{column}_sd"], record["seeds"] = agg.mean, agg.sd, agg.n
            finite = [v for v in by_seed[column].tolist() if not math.isnan(v)]
            record[f"{column}_low"], record[f"{column}_high"] = bootstrap_interval(finite)
        out.append(record)
    return pd.DataFrame(out, columns=SEED_COLUMNS)


RUN_COLUMNS = [
    "run_id", "model", "strategy", "sequence", "seed", "preset", "status", "harness_version",
    "protocol_version", "torch_version", "num_threads", "device", "wall_time_s", "plugins",
    "config_hash",
]
LOSS_COLUMNS = ["run_id", "model", "strategy", "stage", "step", "name", "value"]


def runs_table(runs: Iterable[dict[str, Any]]) -> pd.DataFrame:
    """One row per run with its provenance; ``plugins`` lists each plugin the run used as
    ``kind:name=distribution version``."""
    out = []
    for run in runs:
        plugins = " ".join(f"{p['kind']}:{p['name']}={p['distribution']} {p['version']}"
                           for p in run.get("plugins") or [])
        out.append({**{c: run.get(c) for c in RUN_COLUMNS}, "run_id": run.get("run_id", run.get("id")),
                    "plugins": plugins})
    return pd.DataFrame(out, columns=RUN_COLUMNS)


def loss_table(runs: Iterable[dict[str, Any]]) -> pd.DataFrame:
    """The logged loss terms of every run (``total``, each term, a strategy's own terms such as
    ``ewc``, ``saturated``): one row per (run, stage, step, term), from ``run["losses"]``
    (:meth:`~uncle_bench.results.store.ResultStore.loss_history`)."""
    out = [
        {"run_id": r["run_id"], "model": run["model"], "strategy": run["strategy"],
         "stage": r["stage"], "step": r["step"], "name": r["name"], "value": r["value"]}
        for run in runs for r in run.get("losses") or []
    ]
    return pd.DataFrame(out, columns=LOSS_COLUMNS)


def format_matrix(matrix: np.ndarray, datasets: list[str], metric: str) -> str:
    """Text table: rows = evaluated dataset j, columns = untrained, after stage 1..N."""
    n = len(datasets)
    headers = ["eval \\ after"] + (["untrained"] if matrix.shape[0] == n + 1 else [])
    headers += [f"{k}:{d}" for k, d in enumerate(datasets, start=1)]
    start = 0 if matrix.shape[0] == n + 1 else 1
    lines = [f"{metric.upper()} ({UNITS[metric]}), a_j^k: row j = evaluated dataset, column k = after stage k"]
    body = []
    for j, name in enumerate(datasets):
        cells = [name] + [
            "-" if math.isnan(matrix[k - start, j]) else f"{matrix[k - start, j]:.2f}"
            for k in range(start, n + 1)
        ]
        body.append(cells)
    widths = [max(len(h), *(len(r[i]) for r in body)) for i, h in enumerate(headers)]
    lines.append("  ".join(h.rjust(w) for h, w in zip(headers, widths)))
    lines += ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in body]
    return "\n".join(lines)


def format_summary(summary: dict[str, dict[str, float]]) -> str:
    lines = [f"{'metric':<7} {'unit':<5} {'avg forgetting %':>17} {'avg performance':>16} {'SPTO':>10}"]
    for metric, s in summary.items():
        lines.append(
            f"{metric:<7} {UNITS[metric]:<5} {s['average_forgetting_pct']:>17.3f} "
            f"{s['average_performance']:>16.3f} {s['spto']:>10.3f}"
        )
    return "\n".join(lines)
