"""Submission bundles: a method's results as one self-checking JSON file (never a pickle).

A bundle is what ``uncle-bench submit`` writes and what a pull request adds under
``leaderboard/submissions/``. The site is built from bundles, and CI verifies each one
(:func:`load_bundle`: limits and schema, content hash, completeness, harness and protocol
versions); the site build skips a bundle that fails (:func:`scan_bundles`).

Format (``format_version`` 1; keys of every object sorted on disk)::

    {"format": "uncle-bench-bundle", "format_version": 1,
     "harness_version": "0.1.0", "protocol_version": "1",
     "plugin": {"distribution": "uncle-bench-mas", "version": "0.1.0",
                "strategies": [{"name": "mas", "uses_dataset_identity": false}]},
     "requested": {"models": [...], "strategies": [...], "sequences": [...], "seeds": [...],
                   "preset": "smoke"},
     "runs": [{"run_id", "model", "strategy", "sequence", "datasets", "seed", "preset", "status",
               "config", "config_hash", "harness_version", "protocol_version", "torch_version",
               "num_threads", "device", "data_fingerprints", "plugins", "wall_time_s",
               "created_at", "finished_at",
               "stages": [{"stage", "train_dataset", "stage_key", "steps", "wall_time_s"}, ...],
               "losses": [{"stage", "step", "name", "value"}, ...],
               "rows": [{"stage", "eval_dataset", "eval_index", "metric", "value", "unit",
                         "num_images"}, ...]}, ...],
     "content_hash": "<sha256 hex>"}

* ``content_hash`` is the SHA-256 of the canonical JSON of everything else (:func:`canonical_json`:
  sorted keys, no spaces, UTF-8, no NaN). Values are JSON floats written with ``repr`` (the
  shortest string that reads back to the same double), so a value read back is bit-identical and
  ``verify --rerun`` can compare exactly.
* **Complete** means: every run of ``requested`` (each model x strategy x sequence x seed) is
  present once, ``complete``, and has every a_j^k of every metric: j = 1..N for k = 1..N, and k = 0
  (the untrained model) when its config evaluates it (``eval.untrained``, the default). Nothing
  else: no duplicate, no cell outside the matrix, every value finite.
* **Versions**: the protocol's major version must be this harness's (results of another protocol
  are never compared); a bundle of a newer harness than this one is refused (upgrade).
* **Schema**: every key and type, the limits (file size, nesting depth, string and list lengths)
  and the values a real run can have (errors >= 0 and RMSE >= MAE, counts >= 1, seeds >= 0,
  ISO 8601 times): :mod:`uncle_bench.results.bundle_schema`, checked before anything else.

A rejected bundle raises :class:`BundleError` naming the file and what is wrong, on one line (a
field by its JSON path, ``runs[0].rows[3].value: must be >= 0 (got -1.0)``; the missing cells as
``a_2^3 (synthetic-scannet after stage 3, mae)``).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import itertools
import json
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from sqlalchemy import select
from sqlalchemy.orm import Session

import uncle_bench
from uncle_bench.core.atomic import atomic_write_bytes
from uncle_bench.evaluation.specs import METRICS, PROTOCOL_VERSION, UNITS
from uncle_bench.results import bundle_schema as schema
from uncle_bench.results.store import Result, ResultStore

__all__ = [
    "BUNDLE_FORMAT",
    "BUNDLE_FORMAT_VERSION",
    "Bundle",
    "BundleError",
    "bundle_runs",
    "thin_losses",
    "canonical_json",
    "cell_label",
    "content_hash",
    "load_bundle",
    "load_bundles",
    "make_bundle",
    "missing_cells",
    "save_bundle",
    "scan_bundles",
    "write_bundle",
]

BUNDLE_FORMAT = "uncle-bench-bundle"
BUNDLE_FORMAT_VERSION = 1

_REQUESTED_KEYS = tuple(schema.Requested.model_fields)


class BundleError(ValueError):
    """A bundle cannot be written or is rejected; the message names the file and the reason
    (``bundle PATH: REASON``; ``path`` and ``reason`` hold the two parts when a file is named)."""

    def __init__(self, message: str, *, path: Path | None = None, reason: str | None = None):
        super().__init__(message)
        self.path = path
        self.reason = reason if reason is not None else message


def _rejected(path: Path, reason: str) -> BundleError:
    return BundleError(f"bundle {path}: {reason}", path=path, reason=reason)


# --------------------------------------------------------------------------------------------
# Canonical JSON and the hash
# --------------------------------------------------------------------------------------------


def canonical_json(obj: Any) -> bytes:
    """The canonical bytes of ``obj``: sorted keys, no whitespace, UTF-8, finite floats only
    (floats as ``repr``, which reads back to the same double)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode("utf-8")


def content_hash(payload: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of the canonical JSON of ``payload`` without its ``content_hash`` key."""
    return hashlib.sha256(canonical_json({k: v for k, v in payload.items()
                                          if k != "content_hash"})).hexdigest()


# --------------------------------------------------------------------------------------------
# Cells
# --------------------------------------------------------------------------------------------


def cell_label(stage: int, j: int, dataset: str, metric: str) -> str:
    """``a_2^3 (synthetic-scannet after stage 3, mae)``; stage 0 reads ``untrained``."""
    when = "untrained" if stage == 0 else f"after stage {stage}"
    return f"a_{j}^{stage} ({dataset} {when}, {metric})"


def _expects_untrained(config: Mapping[str, Any]) -> bool:
    evaluation = config.get("eval") if isinstance(config, Mapping) else None
    return bool(evaluation.get("untrained", True)) if isinstance(evaluation, Mapping) else True


def _expected_cells(run: Mapping[str, Any]) -> list[tuple[int, int, str]]:
    """``(stage, j, metric)`` of every a_j^k the run must have, in matrix order."""
    n = len(run["datasets"])
    first = 0 if _expects_untrained(run["config"]) else 1
    return [(k, j, m) for k in range(first, n + 1) for j in range(1, n + 1) for m in METRICS]


def missing_cells(run: Mapping[str, Any]) -> list[str]:
    """The labels (:func:`cell_label`) of the a_j^k that ``run``'s ``rows`` lack."""
    have = {(int(r["stage"]), int(r["eval_index"]), r["metric"]) for r in run["rows"]}
    names = list(run["datasets"])
    return [cell_label(k, j, names[j - 1], m) for k, j, m in _expected_cells(run)
            if (k, j, m) not in have]


def _row_problems(run: Mapping[str, Any]) -> list[str]:
    """Duplicates, cells outside the matrix, a dataset name that is not the j-th, a unit that
    is not the metric's: everything about the rows but missing cells (the values themselves
    are the schema's, :mod:`uncle_bench.results.bundle_schema`)."""
    names = list(run["datasets"])
    expected = set(_expected_cells(run))
    seen: set[tuple[int, int, str]] = set()
    problems = []
    for row in run["rows"]:
        cell = (row["stage"], row["eval_index"], row["metric"])
        k, j, m = cell
        label = f"a_{j}^{k} ({m})"
        if cell in seen:
            problems.append(f"{label} appears twice")
        seen.add(cell)
        if cell not in expected:
            problems.append(f"{label} is not a cell of this run's {len(names)}-dataset matrix")
        elif row["eval_dataset"] != names[j - 1]:
            problems.append(f"{label} is for dataset {row['eval_dataset']!r}, but dataset {j} of "
                            f"the sequence is {names[j - 1]!r}")
        elif row["unit"] != UNITS[m]:
            problems.append(f"{label} has unit {row['unit']!r}, the metric's is {UNITS[m]!r}")
    return problems


# --------------------------------------------------------------------------------------------
# Versions
# --------------------------------------------------------------------------------------------


def _version_tuple(text: str) -> tuple[int, ...]:
    match = re.match(r"^(\d+(?:\.\d+)*)", text.strip())
    if not match:
        raise ValueError(f"{text!r} is not a version")
    return tuple(int(p) for p in match.group(1).split("."))


def _major(text: str) -> int:
    return _version_tuple(text)[0]


def _check_versions(payload: Mapping[str, Any], harness_version: str,
                    protocol_version: str) -> None:
    bundle_protocol, bundle_harness = payload["protocol_version"], payload["harness_version"]
    if _major(bundle_protocol) != _major(protocol_version):
        raise ValueError(
            f"evaluation protocol {bundle_protocol} is not this harness's protocol "
            f"{protocol_version} (another major version: results are not comparable)"
        )
    if _version_tuple(bundle_harness) > _version_tuple(harness_version):
        raise ValueError(f"written by uncle-bench {bundle_harness}, newer than this uncle-bench "
                         f"{harness_version}; upgrade uncle-bench to read it")
    for run in payload["runs"]:
        for key in ("harness_version", "protocol_version"):
            if run[key] != payload[key]:
                raise ValueError(f"run {run['run_id']}: {key} {run[key]} differs from the "
                                 f"bundle's {payload[key]}")


# --------------------------------------------------------------------------------------------
# Consistency and completeness
# --------------------------------------------------------------------------------------------


def _run_name(run: Mapping[str, Any]) -> str:
    return f"{run['model']} / {run['strategy']} / {run['sequence']} / seed {run['seed']}"


def _check_plugin(payload: Mapping[str, Any]) -> None:
    plugin = payload["plugin"]
    names = [s["name"] for s in plugin["strategies"]]
    if not names or len(set(names)) != len(names):
        raise ValueError(f"plugin.strategies {names} must be a non-empty list of distinct names")
    if sorted(payload["requested"]["strategies"]) != sorted(names):
        raise ValueError(f"requested.strategies {payload['requested']['strategies']} are not the "
                         f"plugin's strategies {names}")
    for run in payload["runs"]:
        if run["strategy"] not in names:
            raise ValueError(f"run {run['run_id']} ({_run_name(run)}): strategy "
                             f"{run['strategy']!r} is not one of the plugin's {names}")
        origin = [p for p in run["plugins"]
                  if isinstance(p, Mapping) and p.get("kind") == "strategies"
                  and p.get("name") == run["strategy"]]
        where = (plugin["distribution"], plugin["version"])
        if not origin or (origin[0].get("distribution"), origin[0].get("version")) != where:
            got = (f"{origin[0].get('distribution')} {origin[0].get('version')}" if origin
                   else "no recorded plugin")
            raise ValueError(f"run {run['run_id']} ({_run_name(run)}): strategy "
                             f"{run['strategy']!r} came from {got}, the bundle names "
                             f"{where[0]} {where[1]}")


def _check_complete(payload: Mapping[str, Any]) -> None:
    requested = payload["requested"]
    wanted = list(itertools.product(requested["models"], requested["strategies"],
                                    requested["sequences"], requested["seeds"]))
    if not wanted:
        raise ValueError("requested names no cell (an empty model, strategy, sequence or seed list)")
    by_cell: dict[tuple, list[Mapping[str, Any]]] = {}
    for run in payload["runs"]:
        by_cell.setdefault((run["model"], run["strategy"], run["sequence"], run["seed"]),
                           []).append(run)
    problems = []
    absent = [w for w in wanted if w not in by_cell]
    if absent:
        problems.append("missing runs: " + "; ".join(
            f"{m} / {s} / {q} / seed {n}" for m, s, q, n in absent))
    for cell, runs in by_cell.items():
        if cell not in wanted:
            problems.append(f"run {runs[0]['run_id']} ({_run_name(runs[0])}) was not requested")
        if len(runs) > 1:
            problems.append(f"{len(runs)} runs of {_run_name(runs[0])}")
    ids = [run["run_id"] for run in payload["runs"]]
    if len(set(ids)) != len(ids):
        problems.append("a run id appears twice")
    for run in payload["runs"]:
        where = f"run {run['run_id']} ({_run_name(run)})"
        if run["preset"] != requested["preset"]:
            problems.append(f"{where}: preset {run['preset']!r}, requested "
                            f"{requested['preset']!r}")
        if run["status"] != "complete":
            problems.append(f"{where}: status {run['status']!r}, not 'complete'")
        if not run["datasets"]:
            problems.append(f"{where}: no datasets")
            continue
        if sorted(run["data_fingerprints"]) != sorted(run["datasets"]):
            problems.append(f"{where}: data_fingerprints name {sorted(run['data_fingerprints'])}, "
                            f"the datasets are {run['datasets']}")
        trained = sorted(st["stage"] for st in run["stages"] if st["stage"] >= 1)
        if trained != list(range(1, len(run["datasets"]) + 1)):
            problems.append(f"{where}: stage records {trained}, expected 1..{len(run['datasets'])}")
        missing = missing_cells(run)
        if missing:
            problems.append(f"{where}: incomplete matrix, missing {len(missing)} cell(s): "
                            + ", ".join(missing))
        problems += [f"{where}: {p}" for p in _row_problems(run)]
    if problems:
        raise ValueError("; ".join(problems))


# --------------------------------------------------------------------------------------------
# The bundle
# --------------------------------------------------------------------------------------------


@dataclass
class Bundle:
    """A verified bundle: the parsed JSON and where it came from."""

    path: Path | None
    payload: dict[str, Any]

    @property
    def content_hash(self) -> str:
        return self.payload["content_hash"]

    @property
    def plugin(self) -> dict[str, Any]:
        return self.payload["plugin"]

    @property
    def runs(self) -> list[dict[str, Any]]:
        return self.payload["runs"]

    @property
    def harness_version(self) -> str:
        return self.payload["harness_version"]

    @property
    def protocol_version(self) -> str:
        return self.payload["protocol_version"]

    def long_rows(self, run: Mapping[str, Any]) -> list[dict[str, Any]]:
        """``run``'s rows shaped like :meth:`ResultStore.long_rows` (same keys, same order)."""
        names = list(run["datasets"])
        rows = [
            {
                "run_id": run["run_id"],
                "model": run["model"],
                "strategy": run["strategy"],
                "sequence": run["sequence"],
                "seed": run["seed"],
                "stage": r["stage"],
                "train_dataset": names[r["stage"] - 1] if r["stage"] >= 1 else None,
                "eval_dataset": r["eval_dataset"],
                "eval_index": r["eval_index"],
                "metric": r["metric"],
                "value": r["value"],
                "unit": r["unit"],
                "status": run["status"],
            }
            for r in run["rows"]
        ]
        return sorted(rows, key=lambda r: (r["stage"], r["eval_index"], r["metric"]))

    def run_row(self, run: Mapping[str, Any]) -> dict[str, Any]:
        """``run`` shaped like a :meth:`ResultStore.runs` row (``id``, timestamps as aware
        datetimes, no lease), plus ``stages`` (as :meth:`ResultStore.stages` rows, without
        checkpoint), ``losses`` (as :meth:`ResultStore.loss_history` rows), ``bundle_file`` (the
        file), ``bundle_hash`` (its content hash), ``submission`` (the plugin's distribution and
        version) and
        ``uses_dataset_identity`` (the strategy's, as the plugin block records it: the site's
        track for a strategy not installed where the site is built)."""
        row = {k: v for k, v in run.items() if k not in ("rows", "run_id", "stages", "losses")}
        row["stages"] = [{**st, "run_id": run["run_id"], "checkpoint": None}
                         for st in run["stages"]]
        row["losses"] = [{**loss, "run_id": run["run_id"]} for loss in run["losses"]]
        row["id"] = run["run_id"]
        for key in ("created_at", "finished_at"):
            row[key] = dt.datetime.fromisoformat(run[key]) if run[key] is not None else None
        row["lease_owner"] = row["lease_heartbeat"] = None
        row["bundle_file"] = str(self.path) if self.path is not None else None
        row["bundle_hash"] = self.content_hash
        row["submission"] = {"distribution": self.plugin["distribution"],
                             "version": self.plugin["version"]}
        row["uses_dataset_identity"] = any(
            s["name"] == run["strategy"] and s["uses_dataset_identity"]
            for s in self.plugin["strategies"])
        return row

    def pairs(self) -> list[tuple[list[dict[str, Any]], dict[str, Any]]]:
        """``(long_rows, run_row)`` per run, in the bundle's order."""
        return [(self.long_rows(run), self.run_row(run)) for run in self.runs]


def _format_time(t: Any) -> str | None:
    if t is None:
        return None
    if isinstance(t, dt.datetime):
        t = t if t.tzinfo is not None else t.replace(tzinfo=dt.timezone.utc)
        return t.isoformat()
    return str(t)


def _check_semantics(payload: Mapping[str, Any], harness_version: str,
                     protocol_version: str) -> None:
    """Every check of :func:`load_bundle` after the schema and the hash (raises
    ``ValueError``): format version, versions, plugin, completeness."""
    if payload["format_version"] != BUNDLE_FORMAT_VERSION:
        raise ValueError(f"bundle format version {payload['format_version']!r}; this uncle-bench "
                         f"reads version {BUNDLE_FORMAT_VERSION}")
    _check_versions(payload, harness_version, protocol_version)
    _check_plugin(payload)
    _check_complete(payload)


def _read_json(path: Path) -> Any:
    """The JSON value of the file at ``path``, after the size limit (from ``stat``, before
    reading), the nesting depth of the text (before parsing) and the limits of the value
    (:mod:`~uncle_bench.results.bundle_schema`)."""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise _rejected(path, "no such file") from None
    except OSError as exc:
        raise _rejected(path, f"cannot be read ({exc})") from None
    if not stat.S_ISREG(info.st_mode):
        raise _rejected(path, "cannot be read (not a regular file)")
    try:
        schema.check_size(info.st_size)
        with path.open("rb") as handle:
            data = handle.read(schema.MAX_BUNDLE_BYTES + 1)
        schema.check_size(len(data))
        text = data.decode("utf-8")
        schema.check_text_nesting(text)
    except schema.SchemaError as exc:
        raise _rejected(path, f"rejected: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise _rejected(path, f"cannot be read ({exc})") from None
    try:
        payload = json.loads(text, object_pairs_hook=schema.json_object_pairs)
    except ValueError as exc:
        raise _rejected(path, f"not valid bundle JSON ({exc})") from None
    try:
        schema.check_json(payload)
    except schema.SchemaError as exc:
        raise _rejected(path, f"rejected: {exc}") from None
    return payload


def load_bundle(path: str | os.PathLike, *, harness_version: str | None = None,
                protocol_version: str | None = None) -> Bundle:
    """Read and verify the bundle at ``path``: the limits and strict JSON (size, nesting,
    string lengths, finite numbers, no duplicate key), the format, the schema (keys, types,
    possible values: :mod:`~uncle_bench.results.bundle_schema`), the content hash, the harness
    and protocol versions (against this harness's unless given), the plugin of every run, and
    completeness.

    :raises BundleError: naming ``path`` and the first problem (a tampered file: "content hash
        does not match"; a refused field: its JSON path, ``runs[0].rows[3].value: must be >= 0
        (got -1.0)``; an incomplete one: the missing runs and cells).
    """
    path = Path(path)
    payload = _read_json(path)
    if not isinstance(payload, dict) or payload.get("format") != BUNDLE_FORMAT:
        raise _rejected(path, f"not an uncle-bench bundle (no \"format\": \"{BUNDLE_FORMAT}\")")
    try:
        schema.check_bundle(payload)
    except schema.SchemaError as exc:
        raise _rejected(path, f"rejected: {exc}") from None
    stored = payload["content_hash"]
    actual = content_hash(payload)
    if stored != actual:
        raise _rejected(path, f"content hash does not match (stored {stored}, computed "
                        f"{actual}): the file was changed after it was written")
    try:
        _check_semantics(payload, harness_version or uncle_bench.__version__,
                         protocol_version or PROTOCOL_VERSION)
    except ValueError as exc:
        raise _rejected(path, f"rejected: {exc}") from None
    return Bundle(path, payload)


Pairs = list[tuple[list[dict[str, Any]], dict[str, Any]]]


def scan_bundles(directory: str | os.PathLike, *,
                 check: Callable[[Bundle], None] | None = None,
                 ) -> tuple[Pairs, list[tuple[Path, str]]]:
    """Every bundle under ``directory`` (``*.json``, recursively, in path order; or one bundle
    file), each verified by :func:`load_bundle`: ``(pairs, rejected)``. ``pairs`` holds one
    ``(rows, run)`` per run of the bundles that passed, ``rows`` shaped like
    ``ResultStore.long_rows(run_id)`` and ``run`` like a ``ResultStore.runs()`` row (plus
    ``stages``, ``losses``, ``bundle_file``, ``bundle_hash``, ``submission`` and
    ``uses_dataset_identity``: :meth:`Bundle.run_row`); ``rejected`` one ``(path, reason)`` per bundle left out: refused by
    :func:`load_bundle`, sharing a run id with an earlier bundle, or failing to be checked at
    all. An empty folder gives ``([], [])``. ``check`` (e.g.
    :func:`uncle_bench.engine.bundle_labels.check_bundle`, labels against configs) is called on
    each bundle :func:`load_bundle` accepted; a :class:`BundleError` it raises leaves that bundle
    out too.

    :raises BundleError: ``directory`` does not exist.
    """
    root = Path(directory)
    if root.is_file():
        files = [root]
    elif root.is_dir():
        files = sorted(root.rglob("*.json"))
    else:
        raise BundleError(f"bundles folder {root}: does not exist")
    out: Pairs = []
    rejected: list[tuple[Path, str]] = []
    seen: dict[str, Path] = {}
    for path in files:
        try:
            bundle = load_bundle(path)
            if check is not None:
                check(bundle)
            pairs = bundle.pairs()
        except BundleError as exc:
            rejected.append((path, exc.reason.removeprefix(f"bundle {path}: ")))
            continue
        except Exception as exc:  # noqa: BLE001 - one file must not stop the others
            text = " ".join(str(exc).split())
            rejected.append((path, f"could not be checked ({type(exc).__name__}: {text})"))
            continue
        shared = next((run["id"] for _, run in pairs if run["id"] in seen), None)
        if shared is not None:
            rejected.append((path, f"run {shared} is also in {seen[shared]}"))
            continue
        seen.update((run["id"], path) for _, run in pairs)
        out += pairs
    return out, rejected


def load_bundles(directory: str | os.PathLike, *,
                 check: Callable[[Bundle], None] | None = None) -> Pairs:
    """The ``pairs`` of :func:`scan_bundles` (with ``check``), when no bundle was left out.

    :raises BundleError: a missing path, or the first bundle left out (naming it: rejected, or
        a run id that two bundles share).
    """
    pairs, rejected = scan_bundles(directory, check=check)
    if rejected:
        raise _rejected(*rejected[0])
    return pairs


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


#: the most loss read-outs a bundle keeps per (stage, loss term); a ``paper`` run logs ~10^5
MAX_LOSS_POINTS = 500


def thin_losses(losses: Sequence[Mapping[str, Any]],
                max_points: int = MAX_LOSS_POINTS) -> list[dict[str, Any]]:
    """At most ``max_points`` read-outs per ``(stage, name)``, evenly spaced by position and
    always with the first and the last, in the input's order. The loss curves of a bundle are for
    plots (the site's run page); a ``paper``-preset run logs so many read-outs that its bundle
    would pass the file-size limit otherwise. Fewer read-outs than ``max_points`` are kept as
    they are."""
    groups: dict[tuple[int, str], list[int]] = {}
    for i, loss in enumerate(losses):
        groups.setdefault((int(loss["stage"]), str(loss["name"])), []).append(i)
    keep: set[int] = set()
    for positions in groups.values():
        n = len(positions)
        if n <= max_points:
            keep.update(positions)
            continue
        keep.update(positions[round(k * (n - 1) / (max_points - 1))] for k in range(max_points))
    return [dict(loss) for i, loss in enumerate(losses) if i in keep]


def bundle_runs(store: ResultStore, run_ids: Iterable[str]) -> list[dict[str, Any]]:
    """The bundle entries (provenance and rows) of ``run_ids`` in ``store``, in that order."""
    runs = {r["id"]: r for r in store.runs()}
    out = []
    for run_id in run_ids:
        if run_id not in runs:
            raise BundleError(f"run {run_id} is not in {store.shown}")
        r = runs[run_id]
        results = store.long_rows(run_id)
        counts = _num_images(store, run_id)
        out.append({
            "run_id": run_id,
            "model": r["model"],
            "strategy": r["strategy"],
            "sequence": r["sequence"],
            "datasets": list(r["datasets"]),
            "seed": int(r["seed"]),
            "preset": r["preset"],
            "status": r["status"],
            "config": r["config"],
            "config_hash": r["config_hash"],
            "harness_version": r["harness_version"],
            "protocol_version": r["protocol_version"],
            "torch_version": r["torch_version"],
            "num_threads": r["num_threads"],
            "device": r["device"],
            "data_fingerprints": dict(r["data_fingerprints"] or {}),
            "plugins": list(r["plugins"] or []),
            "wall_time_s": float(r["wall_time_s"]) if r["wall_time_s"] is not None else None,
            "created_at": _format_time(r["created_at"]),
            "finished_at": _format_time(r["finished_at"]),
            "stages": [{"stage": int(st["stage"]), "train_dataset": st["train_dataset"],
                        "stage_key": st["stage_key"], "steps": int(st["steps"]),
                        "wall_time_s": float(st["wall_time_s"])}
                       for st in store.stages(run_id)],
            "losses": thin_losses([{"stage": int(x["stage"]), "step": int(x["step"]),
                                    "name": x["name"], "value": float(x["value"])}
                                   for x in store.loss_history(run_id)]),
            "rows": [
                {
                    "stage": int(row["stage"]),
                    "eval_dataset": row["eval_dataset"],
                    "eval_index": int(row["eval_index"]),
                    "metric": row["metric"],
                    "value": float(row["value"]),
                    "unit": row["unit"],
                    "num_images": counts.get((int(row["stage"]), row["eval_dataset"],
                                              row["metric"]), 0),
                }
                for row in results
            ],
        })
    return out


def _num_images(store: ResultStore, run_id: str) -> dict[tuple[int, str, str], int]:
    with Session(store.engine) as session:
        stmt = select(Result).where(Result.run_id == run_id).where(Result.split == "eval")
        return {(r.stage, r.eval_dataset, r.metric): int(r.num_images)
                for r in session.scalars(stmt)}


def make_bundle(*, plugin: Mapping[str, Any], requested: Mapping[str, Any],
                runs: Sequence[Mapping[str, Any]], harness_version: str | None = None,
                protocol_version: str | None = None) -> Bundle:
    """A verified bundle (not yet written: ``path`` is ``None``), checked as :func:`load_bundle`
    checks a file, so an incomplete or inconsistent bundle is never made.

    :param plugin: ``{"distribution", "version", "strategies": [{"name",
        "uses_dataset_identity"}]}``.
    :param requested: ``{"models", "strategies", "sequences", "seeds", "preset"}``.
    :param runs: entries as :func:`bundle_runs` makes them.
    :param harness_version: default this uncle-bench's; ``protocol_version`` this protocol's.
    :raises BundleError: what :func:`load_bundle` would reject (the schema's limits and values
        included, naming the field), e.g. a value that is not finite.
    """
    payload: dict[str, Any] = {
        "format": BUNDLE_FORMAT,
        "format_version": BUNDLE_FORMAT_VERSION,
        "harness_version": harness_version or uncle_bench.__version__,
        "protocol_version": protocol_version or PROTOCOL_VERSION,
        "plugin": {"distribution": plugin["distribution"], "version": plugin["version"],
                   "strategies": [dict(s) for s in plugin["strategies"]]},
        "requested": {k: (list(requested[k]) if k != "preset" else requested[k])
                      for k in _REQUESTED_KEYS},
        "runs": [dict(r) for r in runs],
    }
    try:
        schema.check_json(payload)
        payload = json.loads(canonical_json(payload))  # plain JSON types from here on
        payload["content_hash"] = content_hash(payload)
        schema.check_bundle(payload)
        schema.check_size(len(_file_bytes(payload)))
        _check_semantics(payload, payload["harness_version"], payload["protocol_version"])
    except ValueError as exc:
        raise BundleError(f"bundle not made: {exc}") from None
    return Bundle(None, payload)


def save_bundle(bundle: Bundle, path: str | os.PathLike) -> Bundle:
    """Write ``bundle`` to ``path`` atomically (sorted keys, one-space indent, UTF-8); sets and
    returns ``bundle`` with its ``path``."""
    path = Path(path)
    atomic_write_bytes(_file_bytes(bundle.payload), path)
    bundle.path = path
    return bundle


def _file_bytes(payload: Mapping[str, Any]) -> bytes:
    text = json.dumps(payload, sort_keys=True, indent=1, ensure_ascii=False, allow_nan=False)
    return (text + "\n").encode("utf-8")


def write_bundle(path: str | os.PathLike, *, plugin: Mapping[str, Any],
                 requested: Mapping[str, Any], runs: Sequence[Mapping[str, Any]],
                 harness_version: str | None = None,
                 protocol_version: str | None = None) -> Bundle:
    """:func:`make_bundle` then :func:`save_bundle` to ``path`` (atomically)."""
    try:
        bundle = make_bundle(plugin=plugin, requested=requested, runs=runs,
                             harness_version=harness_version, protocol_version=protocol_version)
    except BundleError as exc:
        raise BundleError(f"{path}: {exc}") from None
    return save_bundle(bundle, path)
