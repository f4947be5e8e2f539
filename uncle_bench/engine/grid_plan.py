"""The plan of a sweep: every stage of every cell is a :class:`Task`, with its dependencies, the
task that trains it when another cell trains the same stage, and its expected cost.

A task depends on the previous stage of its cell, and, when another cell's task trains the same
stage (equal planning keys, the structure of :func:`uncle_bench.engine.identity.training_key`),
on that task: the stage is then trained once and reused from the shared-stage cache.

Ready tasks start longest-expected-first (:func:`schedule_order`): a task's priority is its own
expected cost plus the longest chain of costs it unblocks (its cell's later stages, and the tasks
that reuse its training), so the long chains start first and every worker has work to the end.
A stage's cost is its optimizer steps times the relative cost of a step on its dataset
(:data:`STEP_COST`: the outdoor twins' frames cost about twice the indoor ones'); a stage taken
from the cache costs one step's worth (its evaluation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

from uncle_bench.core.registry import Registries
from uncle_bench.engine.config import RunConfig, stable_hash
from uncle_bench.engine.grid_spec import Cell, GridSpec, expand_grid, load_sweep_registry

__all__ = ["TaskId", "Task", "SweepPlan", "plan_sweep", "format_counts", "schedule_order",
           "stage_steps", "STEP_COST"]

#: relative cost of one optimizer step per dataset setting
STEP_COST = {"indoor": 1.0, "outdoor": 2.0}


class TaskId(NamedTuple):
    """Stage ``stage`` (1-based) of cell ``cell``; printed ``cell:stage``."""

    cell: int
    stage: int

    def __str__(self) -> str:
        return f"{self.cell}:{self.stage}"

    @property
    def previous(self) -> "TaskId | None":
        """The same cell's previous stage (``None`` for stage 1)."""
        return TaskId(self.cell, self.stage - 1) if self.stage > 1 else None


@dataclass
class Task:
    """Stage ``stage`` of cell ``cell``; ``producer`` is the task that trains the stage when it is
    another cell's (this one then reuses it from the cache); ``cost`` its expected cost and
    ``train_cost`` its cost when it trains (``cost`` unless it is planned as a reuse)."""

    id: TaskId
    cell: int
    stage: int
    plan_key: str
    deps: list[TaskId] = field(default_factory=list)
    producer: TaskId | None = None
    cost: float = 1.0
    train_cost: float = 1.0


@dataclass
class SweepPlan:
    grid: GridSpec
    cells: list[Cell]
    tasks: dict[TaskId, Task]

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

    def cell_tasks(self, cell: int) -> list[Task]:
        """The tasks of ``cell`` in stage order."""
        return sorted((t for t in self.tasks.values() if t.cell == cell), key=lambda t: t.stage)

    @cached_property
    def dependents(self) -> dict[TaskId, list[TaskId]]:
        """Task -> the tasks that wait for it."""
        out: dict[TaskId, list[TaskId]] = {i: [] for i in self.tasks}
        for task in self.tasks.values():
            for dep in task.deps:
                out[dep].append(task.id)
        return out

    @cached_property
    def priority(self) -> dict[TaskId, float]:
        """Task -> its cost plus the longest chain of costs that waits for it."""
        out: dict[TaskId, float] = {}
        # a task's dependents are later stages, or reusers of its own stage (which have no
        # reusers themselves): later stages first, and in a stage the reusers first
        for task in sorted(self.tasks.values(), key=lambda t: (-t.stage, t.producer is None)):
            out[task.id] = task.cost + max((out[d] for d in self.dependents[task.id]), default=0.0)
        return out


def schedule_order(tasks: list[Task], priority: dict[TaskId, float],
                   dependents: dict[TaskId, list[TaskId]]) -> list[Task]:
    """``tasks`` (the ready ones) in the order they start: highest ``priority`` first, then the
    one more tasks wait for, then by id (a total, deterministic order)."""
    return sorted(tasks, key=lambda t: (-priority[t.id], -len(dependents.get(t.id, ())), t.id))


def stage_steps(config: RunConfig, setting: str | None) -> int:
    """The optimizer steps of one stage of ``config`` for a model of ``setting``, without reading
    data: with ``train.unit == "epochs"`` an epoch counts ``num_train / batch_size`` steps where
    ``data.common_options`` names ``num_train``, else one step."""
    train = config.train.for_setting(setting)
    if train.unit == "steps":
        return train.length
    num_train = config.data.common_options.get("num_train")
    per_epoch = math.ceil(num_train / train.batch_size) if isinstance(num_train, int) else 1
    return train.length * max(1, per_epoch)


def _setting(registry: Registries, dataset: str) -> str:
    return getattr(registry.dataset(dataset), "setting", "indoor")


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
    """The cells of ``grid`` and their stage tasks with dependencies and expected costs. With
    ``cache``, a stage whose planning key an earlier task has waits for that task (its
    producer)."""
    registry = registry or load_sweep_registry(grid.registry)
    cells = expand_grid(grid, registry)
    tasks: dict[TaskId, Task] = {}
    producers: dict[str, TaskId] = {}
    for cell in cells:
        model_setting = _setting(registry, cell.datasets[0])
        steps = stage_steps(cell.config, model_setting)
        for k, key in enumerate(_planning_keys(cell, registry), start=1):
            tid = TaskId(cell.index, k)
            step_cost = STEP_COST.get(_setting(registry, cell.datasets[k - 1]), 1.0)
            task = Task(id=tid, cell=cell.index, stage=k, plan_key=key, cost=steps * step_cost,
                        train_cost=steps * step_cost)
            if tid.previous is not None:
                task.deps.append(tid.previous)
            if cache:
                producer = producers.setdefault(key, tid)
                if producer != tid:
                    task.producer = producer
                    task.deps.append(producer)
                    task.cost = step_cost
            tasks[tid] = task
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
