"""The runs behind check (f) of ``check_strategy``: the stages a strategy declares unchanged.

A strategy whose ``changes_training`` is false for stage 1 (``first_changed_stage`` 2 or
``None``) claims that the shared-stage cache may give it those stages as another strategy trained
them: its ``before_stage`` and ``after_stage`` run, its steps do not. :func:`shared_stage_runs`
puts that claim to the test with three tiny runs of one configuration:

1. *plain*: a strategy without hooks (Finetuned's training) fills a fresh cache;
2. *served*: the strategy under test, its training keys those of its declaration alone
   (``run_training_keys(run, trust_declaration=True)``), takes the stages it declares unchanged
   from that cache;
3. *own*: the strategy under test trains every stage itself (no cache).

The claim holds when *served* and *own* agree after every stage (model, optimizer, strategy
state, RNG, batch stream, loss log) and in every matrix; the caller compares them.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch

from uncle_bench.api.testing.runs import _fresh_dir
from uncle_bench.core.interfaces import CLStrategy, StrategyParams
from uncle_bench.core.registry import Registries
from uncle_bench.engine.cache import StageCache, run_training_keys
from uncle_bench.engine.config import RunConfig
from uncle_bench.engine.runner import RunHooks, RunResult, RunState, run_sequence
from uncle_bench.engine.training import StageLog

__all__ = ["SharedStageRun", "declared_unchanged", "shared_stage_runs", "SNAPSHOT_PARTS"]

#: what is compared after each stage: the parts of the stage checkpoint and the loss log
SNAPSHOT_PARTS = ("model", "optimizer", "strategy", "rng", "stream", "loss_history")


class _PlainParams(StrategyParams):
    """No hyper-parameters."""


class _Plain(CLStrategy):
    """No hooks at all: every stage trains as Finetuned trains it."""

    name = "plain"
    Params = _PlainParams
    first_changed_stage = None


def declared_unchanged(strategy: CLStrategy, stages: int) -> list[int]:
    """The leading stages (of ``stages``) whose training ``strategy`` declares unchanged: what
    the cache may serve it from another strategy's training."""
    out = []
    for k in range(1, stages + 1):
        if strategy.changes_training(k):
            break
        out.append(k)
    return out


@dataclass
class SharedStageRun:
    """One of the runs: its result (``None`` when it raised ``error``), its state after each
    stage it finished (:data:`SNAPSHOT_PARTS`) and how many stages it took from the cache."""

    result: RunResult | None
    after_stage: dict[int, dict[str, Any]] = field(default_factory=dict)
    from_cache: int = 0
    error: Exception | None = None


class _Recorder(RunHooks):
    """Prepares the run after setup (``prepare(run)``) and records its state after each stage."""

    def __init__(self, prepare: Callable[[RunState], None]):
        self.prepare = prepare
        self.after: dict[int, dict[str, Any]] = {}

    def after_setup(self, run: RunState) -> None:
        self.prepare(run)

    def after_stage(self, run: RunState, stage: int, log: StageLog) -> None:
        state = run.state_dict(log.loss_history)
        self.after[stage] = copy.deepcopy({part: getattr(state, part) for part in SNAPSHOT_PARTS})


def _run(config: RunConfig, registry: Registries, where: Path,
         prepare: Callable[[RunState], None], *, keep_error: bool = False) -> SharedStageRun:
    """``config`` run in ``where``; with ``keep_error`` an exception of the run is returned in
    ``error`` instead of raised."""
    hooks, threads = _Recorder(prepare), torch.get_num_threads()
    try:
        result = run_sequence(config, db_url=str(where / "results.sqlite"),
                              workdir=where / "work", registry=registry, hooks=hooks)
    except Exception as exc:  # noqa: BLE001 - the caller reports it
        if not keep_error:
            raise
        return SharedStageRun(None, hooks.after, error=exc)
    finally:
        torch.set_num_threads(threads)  # the run sets num_threads=1 for the whole process
    return SharedStageRun(result, hooks.after)


def shared_stage_runs(config: RunConfig, registry: Registries, tmp_path: str | Path
                      ) -> tuple[SharedStageRun, SharedStageRun]:
    """The *served* and the *own* run of ``config`` (see the module docstring), in new folders
    under ``tmp_path``. ``served.from_cache`` counts the stages the served run took from the plain
    run's cache; an exception of the served run is in ``served.error`` (one of the others is
    raised)."""
    root = _fresh_dir(tmp_path, "shared-stages")
    cache_dir = root / "cache"

    def plain(run: RunState) -> None:
        run.strategy, run.cache = _Plain(), StageCache(cache_dir)

    served_cache = StageCache(cache_dir)

    def served(run: RunState) -> None:
        run.cache = served_cache
        run.training_keys = run_training_keys(run, trust_declaration=True)

    def own(run: RunState) -> None:
        run.cache = False

    _run(config, registry, root / "plain", plain)
    served_run = _run(config, registry, root / "served", served, keep_error=True)
    served_run.from_cache = served_cache.hits
    return served_run, _run(config, registry, root / "own", own)
