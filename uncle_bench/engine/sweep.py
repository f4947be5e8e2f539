"""Sweeps: a grid of runs as a graph of stage tasks, run by worker processes or Ray tasks.

A grid file (YAML or JSON, :class:`GridSpec`) names models × strategies (each with fixed params
and optionally a ``grid`` of hyper-parameter values) × sequences × seeds over one base
configuration (a preset, a config mapping or file, ``--set`` items). Every combination is a
*cell*, one run. Every stage of every cell is a *task*: it trains (or takes from the shared-stage
cache, :mod:`uncle_bench.engine.cache`) and evaluates that stage and returns its rows. A task
depends on the previous stage of its cell, and, when another cell's task trains the same stage
(equal planning keys, the structure of :func:`uncle_bench.engine.identity.training_key`), on
that task: the stage is then trained once and reused.

The driver (:func:`run_sweep`) is the only writer of results: workers get a task description,
run it with the real runner phases against a workdir shared with the driver (checkpoints, cache)
and return rows, which the driver writes, one transaction per stage, under the run's lease.
A task that fails is retried ``retries`` times, then marked failed with its error; the tasks that
depend on it are skipped with a message naming it, and everything else goes on.

Each cell's run id is derived from its configuration (with the thread count and device), so a
sweep started again, or several drivers started at once on one database, share the work: a
driver claims a run by inserting it with its lease (or by taking over a failed, interrupted or
stale one and resuming it after its last finished stage); a run that is complete or held by a
live driver is skipped.
"""

from __future__ import annotations

import itertools
import os
import time
import traceback
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Mapping

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from uncle_bench.core.options import validation_lines
from uncle_bench.core.registry import Registries
from uncle_bench.engine.config import (
    ConfigError,
    RunConfig,
    build_config,
    load_config_file,
    stable_hash,
)

__all__ = [
    "GridSpec",
    "StrategySpec",
    "Cell",
    "Task",
    "SweepPlan",
    "SweepResult",
    "load_grid",
    "expand_grid",
    "plan_sweep",
    "run_sweep",
    "run_task",
    "load_sweep_registry",
    "format_counts",
]

# --------------------------------------------------------------------------------------------
# The grid file
# --------------------------------------------------------------------------------------------


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class StrategySpec(_Strict):
    """One strategy of the grid: fixed ``params`` and a ``grid`` of values per param (every
    combination is a setting of its own)."""

    name: str
    params: dict[str, Any] = Field(default_factory=dict, description="fixed strategy.params")
    grid: dict[str, list[Any]] = Field(
        default_factory=dict, description="param -> values; the product is the hyper-parameter axis"
    )

    @field_validator("grid")
    @classmethod
    def _non_empty(cls, grid: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in grid.items():
            if not values:
                raise ValueError(f"grid.{key}: expected a non-empty list of values")
        return grid

    def settings(self) -> list[dict[str, Any]]:
        """Every params mapping of this strategy (fixed params plus one grid combination)."""
        keys = sorted(self.grid)
        return [{**self.params, **dict(zip(keys, combo))}
                for combo in itertools.product(*(self.grid[k] for k in keys))]


class ModelSpec(_Strict):
    name: str
    options: dict[str, Any] = Field(default_factory=dict)


class GridSpec(_Strict):
    """A sweep grid (``uncle-bench sweep GRID.yaml``)."""

    models: list[ModelSpec | str] = Field(min_length=1)
    strategies: list[StrategySpec | str] = Field(min_length=1)
    sequences: list[str] = Field(min_length=1)
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    preset: str | None = None
    config: dict[str, Any] = Field(default_factory=dict, description="base configuration mapping")
    config_file: str | None = Field(default=None, description="base YAML/JSON config file")
    set: list[str] = Field(default_factory=list, description="--set items for every cell")
    num_threads: int = Field(default=1, ge=1, description="torch threads per task")
    workers: int | None = Field(default=None, ge=1, description="local worker processes")
    retries: int = Field(default=1, ge=0, description="retries of a failed task")
    gpus_per_task: float | None = Field(
        default=None, ge=0, description="GPUs per training task (Ray); default 1 if CUDA is there"
    )
    registry: str | None = Field(
        default=None, description="module:function returning the Registries (default: installed)"
    )

    def model_specs(self) -> list[ModelSpec]:
        return [ModelSpec(name=m) if isinstance(m, str) else m for m in self.models]

    def strategy_specs(self) -> list[StrategySpec]:
        return [StrategySpec(name=s) if isinstance(s, str) else s for s in self.strategies]


def load_grid(path: str | os.PathLike) -> GridSpec:
    """Read and validate a grid file; errors name the file and the field."""
    data = load_config_file(path)
    try:
        grid = GridSpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError("\n".join([f"invalid sweep grid {path}:", *validation_lines(exc)])) from None
    if grid.config_file is not None and not Path(grid.config_file).is_absolute():
        grid.config_file = str((Path(path).parent / grid.config_file).resolve())
    return grid


# --------------------------------------------------------------------------------------------
# Cells and tasks
# --------------------------------------------------------------------------------------------


@dataclass
class Cell:
    """One run of the grid."""

    index: int
    config: RunConfig
    datasets: list[str]
    run_id: str

    @property
    def label(self) -> str:
        params = self.config.strategy.params
        hp = "" if not params else "[" + ",".join(f"{k}={v}" for k, v in sorted(params.items())) + "]"
        return (f"{self.config.model.name}/{self.config.strategy.name}{hp}/"
                f"{self.config.sequence}/seed{self.config.seed}")


@dataclass
class Task:
    """Stage ``stage`` of cell ``cell``; ``producer`` is the task that trains the stage when it is
    another cell's (this one then reuses it from the cache)."""

    id: str
    cell: int
    stage: int
    plan_key: str
    deps: list[str] = field(default_factory=list)
    producer: str | None = None


@dataclass
class SweepPlan:
    grid: GridSpec
    cells: list[Cell]
    tasks: dict[str, Task]

    @property
    def stage_trainings(self) -> int:
        """Stage trainings without the cache: every stage of every cell."""
        return len(self.tasks)

    @property
    def cached_trainings(self) -> int:
        """Stage trainings with the cache: one per distinct planning key."""
        return len({t.plan_key for t in self.tasks.values()})

    def per_stage(self) -> dict[int, tuple[int, int]]:
        out: dict[int, tuple[int, int]] = {}
        for stage in sorted({t.stage for t in self.tasks.values()}):
            tasks = [t for t in self.tasks.values() if t.stage == stage]
            out[stage] = (len(tasks), len({t.plan_key for t in tasks}))
        return out


def load_sweep_registry(spec: str | None) -> Registries:
    """``None``: the installed plugins (:func:`get_registry`); ``"module:function"``: what that
    function returns (for tests and private plugin sets)."""
    from uncle_bench.core.loader import get_registry

    if spec is None:
        return get_registry()
    import importlib

    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ConfigError(f"registry {spec!r}: expected module:function")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"registry {spec!r}: cannot be imported ({exc})") from None
    registry = factory()
    if not isinstance(registry, Registries):
        raise ConfigError(f"registry {spec!r} returned {type(registry).__name__}, not Registries")
    return registry


def _cell_run_id(config: RunConfig, num_threads: int) -> str:
    """A run id that only this configuration (and thread count and device) maps to."""
    digest = stable_hash({"config": config.identity(), "num_threads": num_threads,
                          "device": config.device})
    return str(uuid.UUID(digest[:32]))


def expand_grid(grid: GridSpec, registry: Registries) -> list[Cell]:
    """Every cell of ``grid`` as a validated :class:`RunConfig`, in grid order (models, then
    strategies and their settings, sequences, seeds)."""
    cells: list[Cell] = []
    seen: set[str] = set()
    for model in grid.model_specs():
        for strategy in grid.strategy_specs():
            for params in strategy.settings():
                for sequence in grid.sequences:
                    for seed in grid.seeds:
                        overrides = deep_overrides(grid, model, strategy.name, params, sequence, seed)
                        config = build_config(preset=grid.preset, config_file=grid.config_file,
                                              overrides=overrides, set_items=grid.set)
                        datasets = list(registry.sequence(config.sequence))
                        registry.model(config.model.name)
                        registry.strategy(config.strategy.name)
                        run_id = _cell_run_id(config, grid.num_threads)
                        if run_id in seen:
                            continue  # the same cell twice in the grid
                        seen.add(run_id)
                        cells.append(Cell(len(cells), config, datasets, run_id))
    return cells


def deep_overrides(grid: GridSpec, model: ModelSpec, strategy: str, params: Mapping[str, Any],
                   sequence: str, seed: int) -> dict[str, Any]:
    from uncle_bench.engine.config import deep_merge

    cell = {"model": {"name": model.name, **({"options": model.options} if model.options else {})},
            "strategy": {"name": strategy, "params": dict(params)},
            "sequence": sequence, "seed": seed, "num_threads": grid.num_threads}
    return deep_merge(grid.config, cell)


def _planning_keys(cell: Cell, registry: Registries) -> list[str]:
    """The structure of the cell's training keys: the same chain as
    :func:`~uncle_bench.engine.identity.training_key`, with each dataset's configuration in
    place of its content fingerprint (no data is read) and without the environment (one per
    sweep)."""
    from uncle_bench.engine.build import build_strategy
    from uncle_bench.engine.identity import training_key

    config = cell.config
    strategy = build_strategy(config, registry)
    previous = stable_hash({"untrained": config.identity()["model"], "seed": config.seed})
    keys = []
    for k, name in enumerate(cell.datasets, start=1):
        dcfg = config.data.for_dataset(name)
        stand_in = {"name": name, "root": dcfg.root, "options": dcfg.options}
        previous = training_key(previous, config, stand_in, k, strategy)
        keys.append(previous)
    return keys


def plan_sweep(grid: GridSpec, registry: Registries | None = None, *, cache: bool = True) -> SweepPlan:
    """The cells of ``grid`` and their stage tasks with dependencies. With ``cache``, a stage
    whose planning key an earlier task has waits for that task (its producer)."""
    registry = registry or load_sweep_registry(grid.registry)
    cells = expand_grid(grid, registry)
    tasks: dict[str, Task] = {}
    producers: dict[str, str] = {}
    for cell in cells:
        for k, key in enumerate(_planning_keys(cell, registry), start=1):
            task = Task(id=f"{cell.index}:{k}", cell=cell.index, stage=k, plan_key=key)
            if k > 1:
                task.deps.append(f"{cell.index}:{k - 1}")
            if cache:
                producer = producers.setdefault(key, task.id)
                if producer != task.id:
                    task.producer = producer
                    task.deps.append(producer)
            tasks[task.id] = task
    return SweepPlan(grid, cells, tasks)


def format_counts(plan: SweepPlan) -> list[str]:
    """The lines ``uncle-bench sweep --dry-run`` prints."""
    grid = plan.grid
    settings = sum(len(s.settings()) for s in grid.strategy_specs())
    lines = [
        f"{len(grid.models)} models x {len(grid.strategies)} strategies ({settings} settings) x "
        f"{len(grid.sequences)} sequences x {len(grid.seeds)} seeds = {len(plan.cells)} runs",
        f"stage trainings: {plan.stage_trainings} without the cache, {plan.cached_trainings} "
        f"with it ({plan.stage_trainings - plan.cached_trainings} reused)",
    ]
    for stage, (without, with_cache) in plan.per_stage().items():
        lines.append(f"  stage {stage}: {without} without, {with_cache} with the cache")
    return lines


# --------------------------------------------------------------------------------------------
# The worker side: one task
# --------------------------------------------------------------------------------------------


class _Collector:
    """Stands in for the store in a worker: records what the runner would write."""

    def __init__(self):
        self.stages: list[dict[str, Any]] = []

    def write_stage(self, run_id, stage, train_dataset, rows, *, stage_key, steps, wall_time_s,
                    checkpoint=None, lease_owner=None, losses=()):
        self.stages.append({
            "stage": stage, "train_dataset": train_dataset, "rows": [asdict(r) for r in rows],
            "stage_key": stage_key, "steps": steps, "wall_time_s": wall_time_s,
            "checkpoint": checkpoint,
            "losses": [(int(s), {k: float(v) for k, v in values.items()}) for s, values in losses],
        })

    def close(self) -> None:
        pass


def run_task(spec: Mapping[str, Any]) -> dict[str, Any]:
    """Run one stage task in this process and return what the driver writes.

    ``spec``: ``config`` (a RunConfig as JSON), ``run_id``, ``stage``, ``workdir``, ``cache`` (a
    folder or ``None``), ``previous`` (``{"stage", "checkpoint", "stage_key"}`` of the last
    finished stage, or ``None``), ``evaluate_untrained`` and ``registry``. Returns ``stages``
    (the stage records, stage 0 first when evaluated here), ``reused`` (the training came from
    the cache), ``device``, ``num_threads``, ``data_fingerprints`` and ``wall_time_s``."""
    import torch

    from uncle_bench.engine import runner
    from uncle_bench.engine.build import describe_device
    from uncle_bench.engine.cache import StageCache

    started = time.perf_counter()
    config = RunConfig.model_validate(spec["config"])
    registry = load_sweep_registry(spec.get("registry"))
    device = runner._configure_torch(config)
    run = runner._build(config, registry, device, spec["workdir"], lambda _m: None,
                        runner.as_progress(None), runner.RunHooks())
    for adapter in run.adapters:
        adapter.prepare()
        runner._check_poses(run.train, adapter)
    runner._check_workdir(run.workdir)
    collector = _Collector()
    run.store = collector
    run.run_id = spec["run_id"]
    cache = StageCache(spec["cache"]) if spec.get("cache") else None
    run.cache = cache if cache is not None else False
    previous = spec.get("previous")
    if previous is not None:
        run.done_stages = {previous["stage"]: dict(previous)}
    run.run_dir.mkdir(parents=True, exist_ok=True)
    runner._restore(run)
    if spec.get("evaluate_untrained"):
        runner.evaluate_untrained(run)
    runner.run_stage(run, int(spec["stage"]))
    return {
        "stages": collector.stages,
        "reused": bool(cache is not None and cache.hits > 0),
        "device": describe_device(device),
        "num_threads": torch.get_num_threads(),
        "data_fingerprints": {a.name: stable_hash(a.fingerprint()) for a in run.adapters},
        "wall_time_s": time.perf_counter() - started,
        "pid": os.getpid(),
    }


# --------------------------------------------------------------------------------------------
# The driver
# --------------------------------------------------------------------------------------------


@dataclass
class CellOutcome:
    run_id: str
    label: str
    #: complete | failed | skipped (complete before, or completed by another process) |
    #: interrupted | unfinished (another process took its lease over)
    status: str
    message: str = ""
    trained: int = 0
    reused: int = 0


@dataclass
class SweepResult:
    cells: list[CellOutcome]
    failed_tasks: dict[str, str]
    wall_time_s: float
    stage_trainings: int
    stage_reuses: int

    @property
    def unfinished(self) -> list[CellOutcome]:
        """The cells whose run is not complete."""
        return [c for c in self.cells if c.status not in ("complete", "skipped")]

    @property
    def ok(self) -> bool:
        return not self.failed_tasks and not self.unfinished


def _run_fields(cell: Cell, registry: Registries, grid: GridSpec) -> dict[str, Any]:
    import platform

    import torch

    import uncle_bench
    from uncle_bench.engine.build import plugin_provenance
    from uncle_bench.evaluation.specs import PROTOCOL_VERSION

    config = cell.config
    if config.device == "cpu" or (config.device == "auto" and not torch.cuda.is_available()):
        device = f"cpu ({platform.machine()}, {grid.num_threads} threads)"
    else:
        device = "cuda"
    return dict(
        model=config.model.name, strategy=config.strategy.name, sequence=config.sequence,
        datasets=cell.datasets, seed=config.seed, preset=config.preset,
        config=config.model_dump(mode="json"), config_hash=config.hash(),
        harness_version=uncle_bench.__version__, torch_version=torch.__version__, device=device,
        plugins=plugin_provenance(registry, config, cell.datasets), num_threads=grid.num_threads,
        protocol_version=PROTOCOL_VERSION, data_fingerprints=None,
    )


def run_sweep(plan: SweepPlan, *, executor: Any, db_url: str, workdir: str | os.PathLike,
              cache: bool = True, echo: Callable[[str], None] | None = None,
              registry: Registries | None = None) -> SweepResult:
    """Execute ``plan`` on ``executor`` (:mod:`uncle_bench.engine.executors`), writing every
    stage into ``db_url`` from this process. Returns what happened to each cell.

    First the workers that a dead driver of this host left running on ``workdir`` are ended
    (:mod:`uncle_bench.engine.sweep_workers`). A cell whose lease a dead process holds is taken
    over (the liveness rule of :mod:`uncle_bench.engine.lease`); one a live process executes is
    waited for, and taken over if that process stops before completing it."""
    from uncle_bench.engine.lease import Heartbeat, new_owner, stale_after
    from uncle_bench.engine.sweep_workers import close_driver, end_orphaned_workers, open_driver
    from uncle_bench.results.store import ResultRow, ResultStore

    echo = echo or (lambda _m: None)
    started = time.perf_counter()
    grid = plan.grid
    registry = registry or load_sweep_registry(grid.registry)
    workdir = Path(workdir).resolve()
    (workdir / "runs").mkdir(parents=True, exist_ok=True)
    cache_dir = str(workdir / "cache") if cache else None
    store = ResultStore(db_url)
    owner = new_owner()
    stale = stale_after()
    for line in end_orphaned_workers(workdir):  # before any cell is claimed: they write there
        echo(line)
    record = open_driver(workdir, owner)
    if hasattr(executor, "track_workers"):
        executor.track_workers(record)
    beat = Heartbeat(store, owner, max(0.05, stale / 4))
    poll_s = max(0.05, min(2.0, stale / 4))  # how often the cells of other processes are read
    outcomes = {c.index: CellOutcome(c.run_id, c.label, "pending") for c in plan.cells}
    done: dict[str, dict] = {}  # task id -> {"checkpoint", "stage_key"} of its finished stage
    failed: dict[str, str] = {}
    skipped: set[str] = set()  # tasks of cells that are not this driver's
    attempts: dict[str, int] = {}
    roots: dict[str, str] = {}  # a task not run -> the failed task it waited for
    cell_wall: dict[int, float] = {}
    claimed: dict[int, dict[int, dict]] = {}
    held: dict[int, str] = {}  # cells a live process executes -> its owner
    fields: dict[int, dict[str, Any]] = {}
    pending: list[Task] = []
    trained = reused = 0

    def claim(cell: Cell) -> None:
        """Claim ``cell``: a complete run is skipped, one a live process holds is waited for,
        anything else is this driver's (its finished stages are kept)."""
        if cell.index not in fields:
            fields[cell.index] = _run_fields(cell, registry, grid)
        state, stages = store.claim_run(cell.run_id, owner, stale, **fields[cell.index])
        waited = held.pop(cell.index, None)
        if state == "complete":
            outcomes[cell.index] = CellOutcome(
                cell.run_id, cell.label, "skipped",
                "completed by another process" if waited else "already complete")
        elif state == "held":
            holder = (store.run(cell.run_id) or {}).get("lease_owner") or "another process"
            if waited is None:
                echo(f"{cell.label}: run {cell.run_id} is being executed by {holder}; waiting "
                     "for it")
            held[cell.index] = holder
        else:
            if waited is not None:
                echo(f"{cell.label}: {waited} stopped before completing it; taking it over")
            claimed[cell.index] = {s["stage"]: s for s in stages}
            beat.add(cell.run_id)
        for task in plan.tasks.values():
            if task.cell != cell.index:
                continue
            if cell.index not in claimed:
                skipped.add(task.id)  # another process's cell (or complete): its stages exist
                continue
            skipped.discard(task.id)
            if task.stage in claimed[cell.index]:
                done[task.id] = claimed[cell.index][task.stage]
            elif task.id not in done:
                pending.append(task)

    try:
        for cell in plan.cells:
            claim(cell)
        running: dict[str, Task] = {}
        last_poll = time.monotonic()

        def ready(task: Task) -> bool:
            return all(d in done or (d in skipped and d != f"{task.cell}:{task.stage - 1}")
                       for d in task.deps)

        def blocked_by(task: Task) -> str | None:
            for d in task.deps:
                if d in failed:
                    return d
            return None

        def spec_for(task: Task) -> dict[str, Any]:
            cell = plan.cells[task.cell]
            stages = claimed[task.cell]
            prev_id = f"{task.cell}:{task.stage - 1}"
            previous = None
            if task.stage > 1:
                prev = done[prev_id]
                previous = {"stage": task.stage - 1, "checkpoint": prev["checkpoint"],
                            "stage_key": prev["stage_key"]}
            return {"config": cell.config.model_dump(mode="json"), "run_id": cell.run_id,
                    "stage": task.stage, "workdir": str(workdir), "cache": cache_dir,
                    "previous": previous, "registry": grid.registry,
                    "evaluate_untrained": task.stage == 1 and cell.config.eval.untrained
                    and 0 not in stages}

        def finish_cell(index: int, status: str, message: str = "") -> None:
            cell = plan.cells[index]
            outcome = outcomes[index]
            outcome.status, outcome.message = status, message
            beat.remove(cell.run_id)
            if cell.run_id in beat.lost:
                outcome.status, outcome.message = "unfinished", "lease taken over by another process"
                return
            store.finish_run(cell.run_id, status, cell_wall.get(index, 0.0), lease_owner=owner)

        def poll_held() -> None:
            nonlocal last_poll
            last_poll = time.monotonic()
            for index in sorted(held):
                claim(plan.cells[index])

        while pending or running or held:
            if beat.error is not None:  # the database stopped answering the heartbeat
                raise beat.error
            for task in list(pending):
                bad = blocked_by(task)
                if bad is not None:
                    pending.remove(task)
                    root = roots.get(bad, bad)
                    roots[task.id] = root
                    failed[task.id] = (f"not run: depends on failed task {root} "
                                       f"({failed[root].splitlines()[0]})")
                    continue
                if task.id not in running and ready(task):
                    pending.remove(task)
                    running[task.id] = task
                    attempts[task.id] = attempts.get(task.id, 0) + 1
                    executor.submit(task.id, spec_for(task), training=True)
            for cell_index in {t.cell for t in plan.tasks.values()}:
                if outcomes[cell_index].status != "pending" or cell_index not in claimed:
                    continue
                ids = [t.id for t in plan.tasks.values() if t.cell == cell_index]
                if any(i in failed for i in ids):
                    if not any(i in running for i in ids):
                        first = min((i for i in ids if i in failed), key=lambda i: int(i.split(":")[1]))
                        finish_cell(cell_index, "failed", f"task {first}: {failed[first]}")
                elif all(i in done for i in ids):
                    finish_cell(cell_index, "complete")
            if not running:
                if pending:  # nothing can run: a dependency is not satisfiable
                    for task in pending:
                        failed[task.id] = "not run: its dependencies never finished"
                    pending.clear()
                    continue
                if held:  # only other processes' cells are left: wait for them
                    time.sleep(max(0.0, poll_s - (time.monotonic() - last_poll)))
                    poll_held()
                    continue
                break
            for task_id, result, error in executor.wait():
                task = running.pop(task_id)
                cell = plan.cells[task.cell]
                if error is not None:
                    if attempts[task_id] <= grid.retries:
                        echo(f"task {task_id} ({cell.label} stage {task.stage}) failed, retrying: "
                             f"{error.splitlines()[0] if error else ''}")
                        pending.append(task)
                    else:
                        failed[task_id] = error
                        echo(f"task {task_id} ({cell.label} stage {task.stage}) failed after "
                             f"{attempts[task_id]} attempts: {error.splitlines()[0]}")
                    continue
                if cell.run_id in beat.lost:
                    failed[task_id] = "lease lost: another process took the run over"
                    continue
                for st in result["stages"]:
                    rows = [ResultRow(**r) for r in st["rows"]]
                    store.write_stage(cell.run_id, st["stage"], st["train_dataset"], rows,
                                      stage_key=st["stage_key"], steps=st["steps"],
                                      wall_time_s=st["wall_time_s"], checkpoint=st["checkpoint"],
                                      lease_owner=owner, losses=st["losses"])
                if task.stage == 1:
                    store.set_run_fields(cell.run_id, data_fingerprints=result["data_fingerprints"],
                                         device=result["device"])
                last = result["stages"][-1]
                done[task_id] = {"checkpoint": last["checkpoint"], "stage_key": last["stage_key"]}
                cell_wall[task.cell] = cell_wall.get(task.cell, 0.0) + result["wall_time_s"]
                outcome = outcomes[task.cell]
                if result["reused"]:
                    reused += 1
                    outcome.reused += 1
                else:
                    trained += 1
                    outcome.trained += 1
                echo(f"{cell.label} stage {task.stage}: "
                     f"{'reused' if result['reused'] else 'trained'} "
                     f"({result['wall_time_s']:.1f} s, pid {result['pid']})")
            if held and time.monotonic() - last_poll >= poll_s:
                poll_held()
        for index, outcome in outcomes.items():
            if outcome.status == "pending" and index in claimed:
                ids = [t.id for t in plan.tasks.values() if t.cell == index]
                first = next((i for i in ids if i in failed), None)
                finish_cell(index, "failed" if first else "complete",
                            f"task {first}: {failed[first]}" if first else "")
    except BaseException:
        for index, outcome in outcomes.items():
            if outcome.status == "pending" and plan.cells[index].run_id in beat.runs:
                try:
                    store.finish_run(plan.cells[index].run_id, "interrupted",
                                     cell_wall.get(index, 0.0), lease_owner=owner)
                except Exception:  # noqa: BLE001 - leave it: its lease dies with this process
                    pass
                outcome.status = "interrupted"
        raise
    finally:
        beat.stop()
        executor.close()
        store.close()
        close_driver(record)
    return SweepResult([outcomes[i] for i in sorted(outcomes)], failed,
                       time.perf_counter() - started, trained, reused)


def describe_failure(exc: BaseException) -> str:
    """The error text a failed task reports: the exception line, then the traceback."""
    return f"{type(exc).__name__}: {exc}\n" + "".join(traceback.format_exception(exc))


ExecutorName = Literal["local", "ray"]
