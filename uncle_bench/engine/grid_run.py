"""The sweep driver: runs a :class:`~uncle_bench.engine.grid_plan.SweepPlan` on an executor
(:mod:`uncle_bench.engine.executors`) and is the only writer of its results.

Workers get a task description, run it (:func:`uncle_bench.engine.grid_task.run_task`) against a
workdir shared with the driver (checkpoints, cache) and return rows, which the driver writes, one
transaction per stage, under the run's lease. Ready tasks start longest-expected-first
(:func:`~uncle_bench.engine.grid_plan.schedule_order`), no more at once than the executor has
workers. A task that fails is retried ``retries`` times, then marked failed with its error; the
tasks that depend on it are skipped with a message naming it, and everything else goes on.

A driver claims a cell's run by inserting it with its lease (or by taking over a failed,
interrupted or stale one and resuming it after its last finished stage); a run that is complete
is skipped, one a live process holds is waited for. One :class:`~uncle_bench.engine.lease.Heartbeat`
renews the leases of all the driver's cells.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from uncle_bench.core.registry import Registries
from uncle_bench.engine.grid_plan import SweepPlan, Task, TaskId, schedule_order
from uncle_bench.engine.grid_progress import GridProgress
from uncle_bench.engine.grid_spec import Cell, GridSpec, load_sweep_registry

__all__ = ["CellOutcome", "SweepResult", "run_sweep", "run_fields"]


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
    failed_tasks: dict[TaskId, str]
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


def run_fields(cell: Cell, registry: Registries, grid: GridSpec) -> dict[str, Any]:
    """The columns of a cell's run row, written when the driver claims it."""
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


class _Driver:
    """The state of one :func:`run_sweep` call."""

    def __init__(self, plan: SweepPlan, executor: Any, store: Any, workdir: Path, cache: bool,
                 echo: Callable[[str], None], registry: Registries, owner: str, stale: float,
                 progress: GridProgress):
        from uncle_bench.engine.lease import Heartbeat

        self.plan, self.executor, self.store, self.workdir = plan, executor, store, workdir
        self.cache_dir = str(workdir / "cache") if cache else None
        self.echo, self.registry, self.owner, self.stale = echo, registry, owner, stale
        self.progress = progress
        self.grid = plan.grid
        self.capacity = getattr(executor, "workers", None)  # None: the executor queues
        self.beat = Heartbeat(store, owner, max(0.05, stale / 4))
        self.poll_s = max(0.05, min(2.0, stale / 4))  # how often other processes' cells are read
        self.last_poll = time.monotonic()
        self.outcomes = {c.index: CellOutcome(c.run_id, c.label, "pending") for c in plan.cells}
        self.done: dict[TaskId, dict] = {}  # -> {"checkpoint", "stage_key"} of its stage
        self.failed: dict[TaskId, str] = {}
        self.skipped: set[TaskId] = set()  # tasks of cells that are not this driver's
        self.attempts: dict[TaskId, int] = {}
        self.roots: dict[TaskId, TaskId] = {}  # a task not run -> the failed task it waited for
        self.cell_wall: dict[int, float] = {}
        self.claimed: dict[int, dict[int, dict]] = {}  # cell -> its finished stages
        self.held: dict[int, str] = {}  # cells a live process executes -> its owner
        self.fields: dict[int, dict[str, Any]] = {}
        self.pending: list[Task] = []
        self.running: dict[TaskId, Task] = {}
        self.trained = self.reused = 0

    # -- claiming cells -----------------------------------------------------------------------

    def claim(self, cell: Cell) -> None:
        """Claim ``cell``: a complete run is skipped, one a live process holds is waited for,
        anything else is this driver's (its finished stages are kept)."""
        if cell.index not in self.fields:
            self.fields[cell.index] = run_fields(cell, self.registry, self.grid)
        state, stages = self.store.claim_run(cell.run_id, self.owner, self.stale,
                                             **self.fields[cell.index])
        waited = self.held.pop(cell.index, None)
        if state == "complete":
            self.outcomes[cell.index] = CellOutcome(
                cell.run_id, cell.label, "skipped",
                "completed by another process" if waited else "already complete")
        elif state == "held":
            holder = (self.store.run(cell.run_id) or {}).get("lease_owner") or "another process"
            if waited is None:
                self.echo(f"{cell.label}: run {cell.run_id} is being executed by {holder}; "
                          "waiting for it")
            self.held[cell.index] = holder
        else:
            if waited is not None:
                self.echo(f"{cell.label}: {waited} stopped before completing it; taking it over")
            self.claimed[cell.index] = {s["stage"]: s for s in stages}
            self.beat.add(cell.run_id)
        for task in self.plan.cell_tasks(cell.index):
            if cell.index not in self.claimed:
                self.skipped.add(task.id)  # another process's cell (or complete): its stages exist
                continue
            self.skipped.discard(task.id)
            if task.stage in self.claimed[cell.index]:
                self.done[task.id] = self.claimed[cell.index][task.stage]
            elif task.id not in self.done and task not in self.pending:
                self.pending.append(task)
                self.progress.add(task.cost)

    def poll_held(self) -> None:
        self.last_poll = time.monotonic()
        for index in sorted(self.held):
            self.claim(self.plan.cells[index])

    # -- starting tasks -----------------------------------------------------------------------

    def ready(self, task: Task) -> bool:
        return all(d in self.done or (d in self.skipped and d != task.id.previous)
                   for d in task.deps)

    def drop_blocked(self) -> None:
        """Pending tasks that wait for a failed task fail with a message naming it."""
        for task in list(self.pending):
            bad = next((d for d in task.deps if d in self.failed), None)
            if bad is None:
                continue
            self.pending.remove(task)
            root = self.roots.get(bad, bad)
            self.roots[task.id] = root
            self.failed[task.id] = (f"not run: depends on failed task {root} "
                                    f"({self.failed[root].splitlines()[0]})")

    def start_ready(self) -> None:
        """Submit the ready tasks, longest-expected first, up to the executor's workers."""
        ready = [t for t in self.pending if t.id not in self.running and self.ready(t)]
        free = len(ready) if self.capacity is None else self.capacity - len(self.running)
        for task in schedule_order(ready, self.plan.priority, self.plan.dependents)[:max(0, free)]:
            self.pending.remove(task)
            self.running[task.id] = task
            self.attempts[task.id] = self.attempts.get(task.id, 0) + 1
            self.executor.submit(task.id, self.spec_for(task), training=True)

    def spec_for(self, task: Task) -> dict[str, Any]:
        cell = self.plan.cells[task.cell]
        previous = None
        if task.id.previous is not None:
            prev = self.done[task.id.previous]
            previous = {"stage": task.stage - 1, "checkpoint": prev["checkpoint"],
                        "stage_key": prev["stage_key"]}
        return {"config": cell.config.model_dump(mode="json"), "run_id": cell.run_id,
                "stage": task.stage, "workdir": str(self.workdir), "cache": self.cache_dir,
                "previous": previous, "registry": self.grid.registry,
                "evaluate_untrained": task.stage == 1 and cell.config.eval.untrained
                and 0 not in self.claimed[task.cell]}

    # -- finishing tasks and cells ------------------------------------------------------------

    def collect(self, task_id: TaskId, result: dict | None, error: str | None) -> None:
        """Write a finished task's stages, or retry or fail it."""
        from uncle_bench.results.store import ResultRow

        task = self.running.pop(task_id)
        cell = self.plan.cells[task.cell]
        if error is not None:
            first = error.splitlines()[0] if error else ""
            if self.attempts[task_id] <= self.grid.retries:
                self.echo(f"task {task_id} ({cell.label} stage {task.stage}) failed, retrying: "
                          f"{first}")
                self.pending.append(task)
            else:
                self.failed[task_id] = error
                self.echo(f"task {task_id} ({cell.label} stage {task.stage}) failed after "
                          f"{self.attempts[task_id]} attempts: {first}")
            return
        if cell.run_id in self.beat.lost:
            self.failed[task_id] = "lease lost: another process took the run over"
            return
        for st in result["stages"]:
            rows = [ResultRow(**r) for r in st["rows"]]
            self.store.write_stage(cell.run_id, st["stage"], st["train_dataset"], rows,
                                   stage_key=st["stage_key"], steps=st["steps"],
                                   wall_time_s=st["wall_time_s"], checkpoint=st["checkpoint"],
                                   lease_owner=self.owner, losses=st["losses"])
        if task.stage == 1:
            self.store.set_run_fields(cell.run_id, data_fingerprints=result["data_fingerprints"],
                                      device=result["device"])
        last = result["stages"][-1]
        self.done[task_id] = {"checkpoint": last["checkpoint"], "stage_key": last["stage_key"]}
        self.cell_wall[task.cell] = self.cell_wall.get(task.cell, 0.0) + result["wall_time_s"]
        outcome = self.outcomes[task.cell]
        if result["reused"]:
            self.reused += 1
            outcome.reused += 1
        else:
            self.trained += 1
            outcome.trained += 1
        how = "reused" if result["reused"] else "trained"
        cost = task.cost if result["reused"] else task.train_cost
        self.progress.task_done(f"{cell.label} stage {task.stage}: {how} (pid {result['pid']})",
                                result["wall_time_s"], cost, planned=task.cost)

    def finish_cell(self, index: int, status: str, message: str = "") -> None:
        cell = self.plan.cells[index]
        outcome = self.outcomes[index]
        outcome.status, outcome.message = status, message
        self.beat.remove(cell.run_id)
        if cell.run_id in self.beat.lost:
            outcome.status, outcome.message = "unfinished", "lease taken over by another process"
        else:
            self.store.finish_run(cell.run_id, status, self.cell_wall.get(index, 0.0),
                                  lease_owner=self.owner)
        self.progress.cell_done(cell.label, outcome.status, self.cell_wall.get(index, 0.0))

    def first_failure(self, index: int) -> TaskId | None:
        return next((t.id for t in self.plan.cell_tasks(index) if t.id in self.failed), None)

    def finish_cells(self) -> None:
        """End every claimed cell whose tasks are all done, or failed with none running."""
        for index in sorted(self.claimed):
            if self.outcomes[index].status != "pending":
                continue
            ids = [t.id for t in self.plan.cell_tasks(index)]
            first = self.first_failure(index)
            if first is not None:
                if not any(i in self.running for i in ids):
                    self.finish_cell(index, "failed", f"task {first}: {self.failed[first]}")
            elif all(i in self.done for i in ids):
                self.finish_cell(index, "complete")

    def step(self) -> bool:
        """One round: start what can start, end finished cells, wait for results. ``False`` when
        nothing is left to do."""
        if self.beat.error is not None:  # the database stopped answering the heartbeat
            raise self.beat.error
        self.drop_blocked()
        self.start_ready()
        self.finish_cells()
        if not self.running:
            if self.pending:  # nothing can run: a dependency is not satisfiable
                for task in self.pending:
                    self.failed[task.id] = "not run: its dependencies never finished"
                self.pending.clear()
                return True
            if self.held:  # only other processes' cells are left: wait for them
                time.sleep(max(0.0, self.poll_s - (time.monotonic() - self.last_poll)))
                self.poll_held()
                return True
            return False
        for task_id, result, error in self.executor.wait():
            self.collect(task_id, result, error)
        if self.held and time.monotonic() - self.last_poll >= self.poll_s:
            self.poll_held()
        return True

    def run(self) -> None:
        for cell in self.plan.cells:
            self.claim(cell)
        while (self.pending or self.running or self.held) and self.step():
            pass
        for index in sorted(self.claimed):
            if self.outcomes[index].status == "pending":
                first = self.first_failure(index)
                self.finish_cell(index, "failed" if first else "complete",
                                 f"task {first}: {self.failed[first]}" if first else "")

    def interrupted(self) -> None:
        """Mark this driver's unfinished cells interrupted (best effort: on an error or a
        signal)."""
        for index, outcome in self.outcomes.items():
            if outcome.status == "pending" and self.plan.cells[index].run_id in self.beat.runs:
                try:
                    self.store.finish_run(self.plan.cells[index].run_id, "interrupted",
                                          self.cell_wall.get(index, 0.0), lease_owner=self.owner)
                except Exception:  # noqa: BLE001 - leave it: its lease dies with this process
                    pass
                outcome.status = "interrupted"


def run_sweep(plan: SweepPlan, *, executor: Any, db_url: str, workdir: str | os.PathLike,
              cache: bool = True, echo: Callable[[str], None] | None = None,
              registry: Registries | None = None, progress: bool = True) -> SweepResult:
    """Execute ``plan`` on ``executor`` (:mod:`uncle_bench.engine.executors`), writing every
    stage into ``db_url`` from this process. Returns what happened to each cell.

    ``echo`` receives the messages, and with ``progress`` the progress display
    (:mod:`uncle_bench.engine.grid_progress`). First the workers that a dead driver of this host
    left running on ``workdir`` are ended (:mod:`uncle_bench.engine.sweep_workers`). A cell
    whose lease a dead process holds is taken over (the liveness rule of
    :mod:`uncle_bench.engine.lease`); one a live process executes is waited for, and taken over
    if that process stops before completing it."""
    from uncle_bench.engine.lease import new_owner, stale_after
    from uncle_bench.engine.sweep_workers import close_driver, end_orphaned_workers, open_driver
    from uncle_bench.results.store import ResultStore

    echo = echo or (lambda _m: None)
    started = time.perf_counter()
    registry = registry or load_sweep_registry(plan.grid.registry)
    workdir = Path(workdir).resolve()
    (workdir / "runs").mkdir(parents=True, exist_ok=True)
    store = ResultStore(db_url)
    owner = new_owner()
    for line in end_orphaned_workers(workdir):  # before any cell is claimed: they write there
        echo(line)
    record = open_driver(workdir, owner)
    if hasattr(executor, "track_workers"):
        executor.track_workers(record)
    driver = _Driver(plan, executor, store, workdir, cache, echo, registry, owner, stale_after(),
                     GridProgress(echo if progress else None))
    try:
        driver.run()
    except BaseException:
        driver.interrupted()
        raise
    finally:
        driver.beat.stop()
        executor.close()
        store.close()
        close_driver(record)
    return SweepResult([driver.outcomes[i] for i in sorted(driver.outcomes)], driver.failed,
                       time.perf_counter() - started, driver.trained, driver.reused)
