"""What the leaderboard shows, gathered from a results database and/or submission bundles.

A :class:`SiteRun` is one run with everything its page needs: the run row (provenance), its long
result rows, its stages and its logged losses. :func:`comparability_key` says which runs may be
averaged over seeds: only runs of the same model, strategy and sequence that also agree on the
harness version, the evaluation protocol version, the preset, the thread count, the device, the
dataset fingerprints and the rest of the configuration (everything but the seed and the data
roots). :func:`data_digest` is the data's short fingerprint, the same 12 hex characters as
``uncle-bench report`` prints (:class:`uncle_bench.reporting.paper_table.Setup`).
:func:`track_of` puts a run on the standard track or, when its strategy uses the dataset identity
at test time (``CLStrategy.uses_dataset_identity``), on the dataset-identity track.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from uncle_bench.core.registry import PluginError, Registries
from uncle_bench.engine.bundle_labels import check_bundle
from uncle_bench.evaluation.specs import METRICS
from uncle_bench.reporting.paper_table import Setup as PaperSetup
from uncle_bench.reporting.tables import missing_cells
from uncle_bench.results.bundle_schema import MAX_DEPTH, json_depth
from uncle_bench.results.matrix import datasets_of, result_matrix

__all__ = [
    "STANDARD_TRACK",
    "IDENTITY_TRACK",
    "TRACKS",
    "LeaderboardError",
    "SiteRun",
    "comparability_key",
    "data_digest",
    "track_of",
    "runs_from_store",
    "runs_from_bundles",
    "merge_runs",
    "config_text",
    "page_name",
]

STANDARD_TRACK = "standard"
IDENTITY_TRACK = "dataset-identity"
#: track -> its title on the pages
TRACKS = {STANDARD_TRACK: "Standard track",
          IDENTITY_TRACK: "Dataset-identity track"}


class LeaderboardError(ValueError):
    """The leaderboard cannot be built from what was given (one line, names the input)."""


@dataclass
class SiteRun:
    """One run as the site shows it."""

    run: dict[str, Any]
    rows: list[dict[str, Any]]
    stages: list[dict[str, Any]] = field(default_factory=list)
    losses: list[dict[str, Any]] = field(default_factory=list)
    #: where it came from: ``"database"`` or ``"bundle FILE"``
    source: str = "database"
    track: str = STANDARD_TRACK
    #: how the site marks a run from a bundle (a :class:`~.submissions.Submission`; set by
    #: :func:`~.build.build_site`), ``None`` for a run from the database
    submission: Any = None

    @property
    def id(self) -> str:
        return str(self.run.get("id") or self.run.get("run_id"))

    @property
    def sequence(self) -> str:
        return str(self.run.get("sequence") or (self.rows[0]["sequence"] if self.rows else ""))

    @property
    def datasets(self) -> list[str]:
        return list(self.run.get("datasets") or datasets_of(self.rows))

    @property
    def status(self) -> str:
        return str(self.run.get("status") or "")

    def matrix(self, metric: str):
        """``(N+1) x N`` array of ``metric`` (row 0 untrained), NaN where a cell has no row."""
        return result_matrix(self.rows, metric, self.datasets)

    def missing(self) -> list[str]:
        """The cells a_j^k (j <= k) the CL metrics need and this run lacks, over all metrics."""
        out: list[str] = []
        for metric in METRICS:
            for cell in missing_cells(self.matrix(metric)[1:]):
                if cell not in out:
                    out.append(cell)
        return out

    @property
    def complete(self) -> bool:
        """Finished (status ``complete``) with every a_j^k (j <= k) of every metric."""
        return self.status == "complete" and bool(self.rows) and not self.missing()

    @property
    def summary_run(self) -> dict[str, Any]:
        """The run row as :func:`uncle_bench.reporting.tables.summary_table` takes it."""
        return {**self.run, "run_id": self.id, "datasets": self.datasets}


def page_name(text: str) -> str:
    """A file-name-safe form of a sequence name or run id (the name of its page)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "_"


def _short_hash(obj: Any) -> str:
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:10]


def data_digest(run: SiteRun) -> str | None:
    """12 hex characters of the run's datasets and their content fingerprints, as ``uncle-bench
    report`` shows them (``data 1a2b3c4d5e6f``); ``None`` when no fingerprints are stored."""
    return PaperSetup.of(run.summary_run).data


def setup_identity(config: Mapping[str, Any] | None) -> dict[str, Any]:
    """A run's configuration without what may differ between the seeds of one entry (the seed)
    or is a key of its own (the device, the thread count), and without where the data lie
    (``root``; the data's content is in the fingerprints)."""
    data = copy.deepcopy(dict(config or {}))
    for key in ("seed", "device", "num_threads"):
        data.pop(key, None)
    datasets = (data.get("data") or {}).get("datasets") or {}
    for options in datasets.values():
        if isinstance(options, dict):
            options.pop("root", None)
    return data


#: the parts of :func:`comparability_key` after model, strategy, sequence and track
KEY_FIELDS = ("harness", "protocol", "preset", "threads", "device", "data", "setup")


def comparability_key(run: SiteRun) -> tuple:
    """Runs with equal keys are seeds of one leaderboard entry; any other difference (harness or
    protocol version, preset, thread count, device, dataset fingerprints, configuration) keeps
    them apart. ``(model, strategy, sequence, track, harness, protocol, preset, threads, device,
    data, setup)``."""
    r = run.run
    return (
        r.get("model"), r.get("strategy"), run.sequence, run.track,
        r.get("harness_version"), r.get("protocol_version"), r.get("preset"),
        r.get("num_threads"), r.get("device"), data_digest(run),
        _short_hash(setup_identity(r.get("config"))),
    )


def track_of(run: Mapping[str, Any], registry: Registries | None) -> str:
    """:data:`IDENTITY_TRACK` when the run's strategy uses the dataset identity at test time:
    its class says so (``CLStrategy.uses_dataset_identity``, when ``registry`` has it) or the
    run row does (a ``uses_dataset_identity`` field, e.g. a bundle's declaration for a strategy
    not installed here); either is enough. Else :data:`STANDARD_TRACK`."""
    if run.get("uses_dataset_identity"):
        return IDENTITY_TRACK
    name = run.get("strategy")
    if registry is not None and name in registry.names("strategies"):
        try:
            cls = registry.strategy(name)
        except PluginError:  # a clashing name: not usable here
            cls = None
        if getattr(cls, "uses_dataset_identity", False):
            return IDENTITY_TRACK
    return STANDARD_TRACK


def _by_run(rows: Iterable[Mapping[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        out.setdefault(str(row["run_id"]), []).append(dict(row))
    return out


def runs_from_store(store: Any, registry: Registries | None = None) -> list[SiteRun]:
    """Every run of a :class:`~uncle_bench.results.store.ResultStore`, with rows, stages and
    losses."""
    rows = _by_run(store.long_rows())
    out = []
    for run in store.runs():
        out.append(SiteRun(run=dict(run), rows=rows.get(run["id"], []),
                           stages=store.stages(run["id"]), losses=store.loss_history(run["id"]),
                           source="database", track=track_of(run, registry)))
    return out


def runs_from_bundles(folder: str | Path, registry: Registries | None = None, *,
                      rejected: list[tuple[Path, str]] | None = None) -> list[SiteRun]:
    """The runs of every JSON bundle in ``folder``, read with
    ``uncle_bench.results.bundle.load_bundles(folder) -> [(rows, run), ...]`` (the dict shapes of
    ``store.long_rows()`` / ``store.runs()``; a run may also carry ``stages`` and ``losses``).

    :param rejected: a list: a bundle that is refused is left out and appended to it as
        ``(path, reason)`` (``uncle_bench.results.bundle.scan_bundles``) instead of raising.
    :raises LeaderboardError: ``folder`` does not exist; without ``rejected``, a bundle is
        refused (naming it).
    """
    path = Path(folder)
    if not path.exists():
        raise LeaderboardError(f"--bundles {folder}: does not exist")
    name = "load_bundles" if rejected is None else "scan_bundles"
    try:
        read = getattr(importlib.import_module("uncle_bench.results.bundle"), name)
    except (ImportError, AttributeError):
        raise LeaderboardError(
            f"--bundles {folder}: this uncle-bench cannot read bundles "
            f"(uncle_bench.results.bundle.{name} is missing)"
        ) from None
    def labels(bundle) -> None:  # every label the site shows is its config's
        check_bundle(bundle, registry=registry)

    try:
        pairs = read(path, check=labels)
    except ValueError as exc:  # BundleError: a rejected bundle, named in the message
        raise LeaderboardError(f"--bundles {folder}: {exc}") from None
    if rejected is not None:
        pairs, refused = pairs
        rejected.extend(refused)
    out = []
    for rows, run in pairs:
        run = dict(run)
        run.setdefault("id", run.get("run_id"))
        rows = [{**row, "run_id": row.get("run_id", run["id"])} for row in rows]
        stages = list(run.pop("stages", None) or [])
        losses = list(run.pop("losses", None) or run.pop("loss_history", None) or [])
        source = f"bundle {Path(run.get('bundle_file') or path).name}"
        out.append(SiteRun(run=run, rows=rows, stages=stages, losses=losses, source=source,
                           track=track_of(run, registry)))
    return out


def config_text(config: Any) -> str:
    """A run's configuration as indented JSON for its page; a value nested deeper than the
    bundle schema allows (``MAX_DEPTH``) is not rendered (the JSON encoder recurses)."""
    if json_depth(config) > MAX_DEPTH:
        return f"(not shown: nested deeper than {MAX_DEPTH} levels)"
    return json.dumps(config or {}, indent=2, sort_keys=True, default=str)


def merge_runs(*groups: Iterable[SiteRun]) -> tuple[list[SiteRun], list[str]]:
    """One list, each run id once (the first source wins: the database before the bundles), and
    a note per duplicate left out."""
    seen: dict[str, SiteRun] = {}
    notes = []
    for group in groups:
        for run in group:
            if run.id in seen:
                notes.append(f"run {run.id} from {run.source} is also in {seen[run.id].source}; "
                             f"the one from {seen[run.id].source} is shown")
                continue
            seen[run.id] = run
    return list(seen.values()), notes


def finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
