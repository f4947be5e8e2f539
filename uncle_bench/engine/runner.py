"""Run a sequence D_1 -> ... -> D_N in named phases around one resumable state.

Phases, in order (each a small function below; :class:`RunHooks` fires an event after each)::

    setup            configure torch, build model / strategy / adapters, prepare the datasets,
                     create the run in the database or reopen it, restore the last checkpoint
    evaluate 0       the untrained model on every dataset (``eval.untrained``): the reference
                     for "did this stage learn"
    for stage k:     before_stage -> steps -> after_stage -> save -> evaluate -> write
                     (every ``train.checkpoint_every`` steps a mid-stage checkpoint
                     ``stage-K.partial.pt``, removed after the write); with
                     ``eval.validation`` the evaluation also scores every dataset's held-out
                     training samples, written as rows of split ``val``
                     (:mod:`uncle_bench.engine.validation`)
    finish           the run's status and wall time

Stage k >= 1 trains on D_k from stage k-1's final weights and optimizer state (as the official
code restores it), then evaluates that final checkpoint on all N datasets: j <= k enter the
continual-learning metrics, j > k are kept for forward transfer. Each stage's rows are written in
one transaction. :class:`RunState` holds everything a resume needs (model, optimizer, strategy,
RNG, the batch stream's position) and its ``state_dict()`` is what a stage checkpoint stores
(:mod:`uncle_bench.core.checkpoint`). Each stage has an identity hash
(:mod:`uncle_bench.engine.identity`).

A resumed run (``resume_run``, or ``run_sequence(resume="missing")`` for a run started again
with the same configuration) restores the last stage-end checkpoint; when the next stage has a
mid-stage checkpoint of its stage key, that stage runs ``before_stage`` as usual (on the model of
stage k-1), then takes the checkpoint's model, optimizer, strategy, stream position, step and
RNG states and continues at that step, to the same numbers as an uninterrupted run.
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

import uncle_bench
from uncle_bench.core.checkpoint import (
    StageCheckpoint,
    load_stage_checkpoint,
    save_stage_checkpoint,
)
from uncle_bench.core.interfaces import (
    CLStrategy,
    DatasetAdapter,
    DepthModel,
    Progress,
    StageContext,
    as_progress,
)
from uncle_bench.core.loader import get_registry
from uncle_bench.core.registry import Registries
from uncle_bench.core.seeding import derive_seed, rng_state, seed_everything, set_rng_state
from uncle_bench.engine import cache as stage_cache
from uncle_bench.engine import interrupts
from uncle_bench.engine.build import (
    build_adapters,
    build_model,
    build_strategy,
    describe_device,
    plugin_provenance,
    resolve_device,
)
from uncle_bench.engine.config import RunConfig, TrainConfig, stable_hash
from uncle_bench.engine.identity import stage_key, untrained_key
from uncle_bench.engine.lease import Lease
from uncle_bench.engine.optim import adam, lr_at_step, make_optimizer, total_steps
from uncle_bench.engine.outage import DATABASE_ERRORS, stop_on_outage
from uncle_bench.engine.stream import BatchStream, make_batch, resolve_crop
from uncle_bench.engine.training import StageLog, train_stage
from uncle_bench.engine.validation import HeldOut, with_validation
from uncle_bench.evaluation.cl_metrics import summarize
from uncle_bench.evaluation.errors import evaluate
from uncle_bench.evaluation.specs import METRICS, PROTOCOL_VERSION, UNITS
from uncle_bench.ops.losses import unsupervised_loss
from uncle_bench.results.matrix import result_matrices
from uncle_bench.results.store import LeaseError, ResultRow, ResultStore, shown_url

__all__ = [
    "RunResult",
    "RunHooks",
    "RunState",
    "RESUME_MODES",
    "RunExistsError",
    "run_sequence",
    "resume_run",
    "same_runs",
    "setup",
    "evaluate_untrained",
    "run_stage",
    "finish",
    "evaluate_all",
    "evaluate_validation",
    "result_matrices",
]


@dataclass
class RunResult:
    run_id: str
    datasets: list[str]
    #: metric -> (N+1) x N array; row 0 = untrained (NaN if not evaluated), row k = after stage k
    matrices: dict[str, np.ndarray]
    summary: dict[str, dict[str, float]]
    wall_time_s: float
    stage_keys: list[str] = field(default_factory=list)


class RunHooks:
    """Named events the runner fires; subclass and override any (all default to nothing).

    Each receives the :class:`RunState`; ``after_stage`` also the stage's :class:`StageLog`,
    ``after_evaluate`` the stage number and its rows.
    """

    def after_setup(self, run: "RunState") -> None: ...

    def before_stage(self, run: "RunState", stage: int) -> None: ...

    def after_stage(self, run: "RunState", stage: int, log: StageLog) -> None: ...

    def after_evaluate(self, run: "RunState", stage: int, rows: list[ResultRow]) -> None: ...

    def after_run(self, run: "RunState", status: str) -> None: ...


@dataclass
class RunState:
    """The state of one run between phases; :meth:`state_dict` is what a resume needs."""

    config: RunConfig
    registry: Registries
    device: torch.device
    adapters: list[DatasetAdapter]
    model: DepthModel
    strategy: CLStrategy
    optimizer: torch.optim.Optimizer
    workdir: Path
    echo: Callable[[str], None]
    progress: Progress
    hooks: RunHooks
    store: ResultStore | None = None
    run_id: str = ""
    #: last finished stage (0: none), and its identity hash
    stage: int = 0
    stage_key: str = ""
    stage_keys: list[str] = field(default_factory=list)
    done_stages: dict[int, dict] = field(default_factory=dict)
    stream: BatchStream | None = None
    lease: Lease | None = None
    started: float = field(default_factory=time.perf_counter)
    #: the shared-stage cache (:mod:`uncle_bench.engine.cache`): a ``StageCache``, ``False`` for
    #: none, ``None`` for ``$UNCLE_BENCH_STAGE_CACHE``; and the run's training keys, once computed
    cache: object = None
    training_keys: list[str] = field(default_factory=list)

    @property
    def names(self) -> list[str]:
        return [a.name for a in self.adapters]

    @property
    def train(self) -> TrainConfig:
        """What this run trains with: ``config.train`` with its ``per_setting`` entry for the
        model's setting applied (:meth:`TrainConfig.for_setting`)."""
        return self.config.train.for_setting(self.model.setting)

    @property
    def run_dir(self) -> Path:
        return self.workdir / "runs" / self.run_id

    def state_dict(self, loss_history: list | None = None) -> StageCheckpoint:
        """Model, optimizer, strategy, RNG and batch-stream position after stage ``stage``."""
        return StageCheckpoint(
            stage=self.stage,
            stage_key=self.stage_key,
            model_name=self.config.model.name,
            setting=self.model.setting,
            model=self.model.state_dict(),
            optimizer=self.optimizer.state_dict(),
            strategy=self.strategy.state_dict(),
            rng=rng_state(),
            stream=self.stream.state_dict() if self.stream is not None else {},
            config=self.config.model_dump(mode="json"),
            loss_history=list(loss_history or []),
        )

    def load_state_dict(self, state: StageCheckpoint) -> None:
        self.model.load_state_dict(state.model)
        self.optimizer.load_state_dict(state.optimizer)
        self.strategy.load_state_dict(state.strategy)
        set_rng_state(state.rng)
        self.stage, self.stage_key = state.stage, state.stage_key


# --------------------------------------------------------------------------------------------
# Setup
# --------------------------------------------------------------------------------------------


def _configure_torch(config: RunConfig) -> torch.device:
    device = resolve_device(config.device)
    if config.num_threads:
        torch.set_num_threads(config.num_threads)
    if device.type == "cpu":
        torch.use_deterministic_algorithms(True, warn_only=True)
    seed_everything(config.seed)
    return device


def _build(config: RunConfig, registry: Registries, device: torch.device, workdir, echo,
           progress, hooks) -> RunState:
    """Model and strategy first: a bad option fails before any dataset is prepared (rendered)."""
    adapters = with_validation(build_adapters(config, registry), config.eval.validation)
    torch.manual_seed(derive_seed(config.seed, "model-init"))
    model = build_model(config, registry, adapters[0].setting).to(device)
    if config.model.checkpoint:
        model.restore(config.model.checkpoint)
    strategy = build_strategy(config, registry)
    optimizer = make_optimizer(model, config.train.for_setting(model.setting))
    return RunState(config, registry, device, adapters, model, strategy, optimizer, Path(workdir),
                    echo, progress, hooks)


def _check_poses(train: TrainConfig, adapter: DatasetAdapter) -> None:
    """``train.pose = "dataset"`` needs a dataset that gives its relative poses (checked before
    the run row is written, not at the first step)."""
    if train.pose != "dataset" or adapter.num_train() == 0:
        return
    sample = adapter.train_sample(0)
    if sample.pose_prev is None or sample.pose_next is None:
        raise ValueError(
            f"train.pose='dataset' but dataset {adapter.name!r} provides no relative poses (the "
            "smoke and quick presets use the synthetic twins' given poses); add "
            "--set train.pose=network to learn them with the pose network"
        )


def _check_workdir(workdir: Path) -> None:
    """The workdir must be a writable folder (checked before any run row is written)."""
    if workdir.exists() and not workdir.is_dir():
        raise ValueError(f"--workdir {workdir}: is a file, expected a folder for checkpoints")
    try:
        (workdir / "runs").mkdir(parents=True, exist_ok=True)
        probe = workdir / "runs" / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"--workdir {workdir}: cannot write there ({exc.strerror or exc})") from None


def _checkpoint_path(run: RunState, stage: int) -> Path:
    """Where stage ``stage``'s checkpoint is: its stored path relative to the workdir (older runs
    stored it relative to the working directory, or absolute), else the workdir's layout."""
    stored = run.done_stages[stage]["checkpoint"] or ""
    default = run.workdir / "runs" / run.run_id / f"stage-{stage}.pt"
    if not stored:
        candidates = [default]
    elif Path(stored).is_absolute():
        candidates = [Path(stored), default]
    else:
        candidates = [run.workdir / stored, default, Path(stored)]
    for path in candidates:
        if path.is_file():
            return path
    tried = ", ".join(dict.fromkeys(str(c) for c in candidates))
    raise FileNotFoundError(
        f"run {run.run_id}: checkpoint of stage {stage} not found (looked at {tried}); "
        "pass the run's --workdir"
    )


def _open_run(run: RunState, resume_id: str | None) -> None:
    """Create the run row, or reopen ``resume_id``; then take its lease (which marks it
    ``running``). Everything that can fail is checked before the lease is taken."""
    config, store = run.config, run.store
    if resume_id is None:
        run.run_id = store.create_run(
            model=config.model.name,
            strategy=config.strategy.name,
            sequence=config.sequence,
            datasets=run.names,
            seed=config.seed,
            preset=config.preset,
            config=config.model_dump(mode="json"),
            config_hash=config.hash(),
            harness_version=uncle_bench.__version__,
            torch_version=torch.__version__,
            device=describe_device(run.device),
            plugins=plugin_provenance(run.registry, config, run.names),
            num_threads=torch.get_num_threads(),
            protocol_version=PROTOCOL_VERSION,
            data_fingerprints={a.name: stable_hash(a.fingerprint()) for a in run.adapters},
        )
    else:
        run.run_id = resume_id
        stored = (store.run(resume_id) or {}).get("data_fingerprints")
        now = {a.name: stable_hash(a.fingerprint()) for a in run.adapters}
        if stored and stored != now:
            changed = sorted(n for n in now if stored.get(n) != now[n])
            raise ValueError(
                f"run {resume_id}: the content of dataset {', '.join(changed)} changed since the "
                "run started (its data fingerprint differs); the finished stages were computed "
                "on the old data, so the run cannot be continued: start a new run"
            )
        run.done_stages = {s["stage"]: s for s in store.stages(resume_id)}
        trained = sorted(k for k in run.done_stages if k >= 1)
        if trained and trained != list(range(1, trained[-1] + 1)):
            raise ValueError(f"run {resume_id}: finished stages {trained} are not contiguous")
        if trained:
            _checkpoint_path(run, trained[-1])
    run.lease = Lease(store, run.run_id).acquire()


def _restore(run: RunState) -> None:
    """Load the checkpoint of the last finished stage, if any; remove temporary files an
    interrupted checkpoint write left (the lease guarantees no live writer)."""
    for tmp in run.run_dir.glob(".stage-*.pt.*.tmp"):
        tmp.unlink(missing_ok=True)
    trained = sorted(k for k in run.done_stages if k >= 1)
    for k in trained:  # killed after the stage's rows were written, before its partial was removed
        _partial_path(run, k).unlink(missing_ok=True)
    if not trained:
        return
    last = trained[-1]
    path = _checkpoint_path(run, last)
    run.load_state_dict(load_stage_checkpoint(path, map_location=run.device))
    run.stage_keys = [run.done_stages[k]["stage_key"] for k in trained]
    run.echo(f"resuming after stage {last} from {path}")


def setup(config: RunConfig, *, db_url: str, workdir: str | Path, registry: Registries | None = None,
          progress: Callable | None = None, echo: Callable[[str], None] | None = None,
          hooks: RunHooks | None = None, resume_id: str | None = None) -> RunState:
    """Phase ``setup``: everything before the first stage. Returns the :class:`RunState`."""
    started = time.perf_counter()
    registry = registry or get_registry()
    device = _configure_torch(config)
    run = _build(config, registry, device, workdir, echo or (lambda _msg: None),
                 as_progress(progress), hooks or RunHooks())
    run.started = started
    for adapter in run.adapters:
        run.echo(f"preparing dataset {adapter.name}")
        adapter.prepare()
        _check_poses(run.train, adapter)
    _check_workdir(run.workdir)
    run.store = ResultStore(db_url)
    try:
        _open_run(run, resume_id)
        run.run_dir.mkdir(parents=True, exist_ok=True)
    except BaseException:
        _close(run, None)
        raise
    run.echo(f"run {run.run_id}: {config.model.name} / {config.strategy.name} on "
             f"{' -> '.join(run.names)}")
    try:
        _restore(run)
        run.hooks.after_setup(run)
    except BaseException:
        _close(run, "failed")
        raise
    return run


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


def evaluate_all(run: RunState) -> list[ResultRow]:
    """Phase ``evaluate``: the current model on every dataset of the sequence, one row per
    (dataset, metric)."""
    rows = []
    for j, adapter in enumerate(run.adapters, start=1):
        scores = evaluate(run.model, adapter, device=run.device, batch_size=run.config.eval.batch_size)
        for metric in METRICS:
            rows.append(
                ResultRow(
                    eval_dataset=adapter.name,
                    eval_index=j,
                    metric=metric,
                    value=float(scores[metric]),
                    unit=UNITS[metric],
                    num_images=int(scores["num_images"]),
                )
            )
    return rows


def evaluate_validation(run: RunState) -> list[ResultRow]:
    """The current model on every dataset's validation split (``eval.validation``; none when it
    is 0): the same rows as :func:`evaluate_all`, of split ``'val'``, scored on the training
    samples held out of the run (:mod:`uncle_bench.engine.validation`)."""
    rows = []
    for j, adapter in enumerate(run.adapters, start=1):
        if not isinstance(adapter, HeldOut):
            continue
        scores = evaluate(run.model, adapter.validation_split(), device=run.device,
                          batch_size=run.config.eval.batch_size)
        for metric in METRICS:
            rows.append(ResultRow(eval_dataset=adapter.name, eval_index=j, metric=metric,
                                  value=float(scores[metric]), unit=UNITS[metric],
                                  num_images=int(scores["num_images"]), split="val"))
    return rows


def evaluate_untrained(run: RunState) -> None:
    """Phase ``evaluate 0``: the untrained model, once, before stage 1 (``eval.untrained``)."""
    if not run.config.eval.untrained or 0 in run.done_stages or run.stage > 0:
        return
    t0 = time.perf_counter()
    rows = evaluate_all(run)
    validation = evaluate_validation(run)
    _check_lease(run)
    run.store.write_stage(run.run_id, 0, None, rows + validation,
                          stage_key=untrained_key(run.config), steps=0,
                          wall_time_s=time.perf_counter() - t0,
                          lease_owner=run.lease.owner if run.lease else None)
    run.hooks.after_evaluate(run, 0, rows)


# --------------------------------------------------------------------------------------------
# One stage
# --------------------------------------------------------------------------------------------


def make_context(run: RunState, k: int) -> StageContext:
    """The :class:`StageContext` of stage ``k`` (its callables close over the run's config)."""
    config, device, train = run.config, run.device, run.train
    adapter = run.adapters[k - 1]
    spe = max(1, adapter.num_train() // train.batch_size)

    def loss_fn(model, batch):
        return unsupervised_loss(model, batch, config.loss, outlier_removal=train.outlier_removal,
                                 pose_source=train.pose)

    return StageContext(
        stage=k,
        model=run.model,
        dataset=adapter,
        previous=run.adapters[: k - 1],
        device=device,
        seed=config.seed,
        batch_size=train.batch_size,
        loss_fn=loss_fn,
        make_optimizer=lambda params: adam(params, train.schedule[0].lr),
        make_batch=lambda a, idx: make_batch(a, idx).to(device),
        # the strategy sees the training values the stage uses (``train.per_setting`` applied)
        config=config if train is config.train else config.model_copy(update={"train": train}),
        progress=run.progress,
        num_stages=len(run.adapters),
        lr_at=lambda step: lr_at_step(train, step, spe),
        train_crop=lambda a: resolve_crop(a, train.crop),
    )


def _save(run: RunState, k: int, log: StageLog) -> Path:
    """Phase ``save``: the stage checkpoint ``runs/RUN_ID/stage-K.pt``."""
    path = run.run_dir / f"stage-{k}.pt"
    save_stage_checkpoint(run.state_dict(log.loss_history), path)
    return path


def _partial_path(run: RunState, k: int) -> Path:
    """Where stage ``k``'s mid-stage checkpoint is while the stage runs."""
    return run.run_dir / f"stage-{k}.partial.pt"


def _save_partial(run: RunState, k: int, key: str, step: int, in_stage: dict,
                  loss_history: list) -> None:
    """The mid-stage checkpoint of stage ``k`` after ``step`` steps (``train_stage`` calls it
    every ``train.checkpoint_every`` steps): the run's state as a stage checkpoint of the stage in
    progress, with the loop's own state; written atomically over the previous one."""
    _check_lease(run, outage=False)  # a process that lost its lease writes nothing
    state = replace(run.state_dict(loss_history), stage=k, stage_key=key, step=step,
                    in_stage=in_stage)
    save_stage_checkpoint(state, _partial_path(run, k))


def _load_partial(run: RunState, k: int, key: str) -> tuple[StageCheckpoint, Path] | None:
    """Stage ``k``'s mid-stage checkpoint, when there is one of this stage (its stage key); one
    of another stage key (it cannot be continued) is removed, an unreadable one is an error."""
    path = _partial_path(run, k)
    if not path.is_file():
        return None
    state = load_stage_checkpoint(path, map_location=run.device)
    if not state.mid_stage or state.stage != k or state.stage_key != key:
        run.echo(f"stage {k}: ignoring {path} (a checkpoint of another stage or stage key); "
                 "the stage starts at step 0")
        path.unlink(missing_ok=True)
        return None
    return state, path


def _resume_inside(run: RunState, ctx: StageContext, state: StageCheckpoint) -> None:
    """Put a mid-stage checkpoint's state into ``run``: after ``before_stage`` (which saw the
    model of stage k-1, as in an uninterrupted run), the model, optimizer, strategy (with its
    in-stage part), batch-stream position, step and RNG states of the checkpoint."""
    run.model.load_state_dict(state.model)
    run.optimizer.load_state_dict(state.optimizer)
    run.strategy.load_state_dict(state.strategy)
    run.stream.load_state_dict(state.stream)
    ctx.step = int(state.step)
    set_rng_state(state.rng)


def run_stage(run: RunState, k: int) -> None:
    """Train stage ``k`` and evaluate it: before_stage, steps, after_stage, save, evaluate, write.
    The steps continue from stage ``k``'s mid-stage checkpoint when there is one."""
    t0 = time.perf_counter()
    adapter, config, train = run.adapters[k - 1], run.config, run.train
    key = stage_key(run.stage_key, config, adapter, k)
    cached = stage_cache.lookup(run, k)  # this stage's training, if another run did it already
    torch.manual_seed(derive_seed(config.seed, "stage", k))
    ctx = make_context(run, k)
    run.stream = BatchStream(adapter, train.batch_size, config.seed, k,
                             resolve_crop(adapter, train.crop), config.data.num_workers)
    run.hooks.before_stage(run, k)
    run.strategy.before_stage(ctx)
    if cached is not None:
        log = stage_cache.restore(run, ctx, cached)
    else:
        start, in_stage, history = 0, None, None
        partial = _load_partial(run, k, key)
        if partial is not None:
            state, path = partial
            _resume_inside(run, ctx, state)
            start, in_stage, history = ctx.step, state.in_stage, state.loss_history
            n_steps = total_steps(train, run.stream.steps_per_epoch)
            run.echo(f"stage {k}: resuming at step {start} of {n_steps} from {path}")
        log = train_stage(run.model, run.strategy, ctx, run.stream, run.optimizer, train,
                          run.progress, start, functools.partial(_check_step, run),
                          in_stage=in_stage,
                          loss_history=history,
                          on_checkpoint=functools.partial(_save_partial, run, k, key))
        stage_cache.store(run, k, log)
    run.strategy.after_stage(ctx)
    run.stage, run.stage_key = k, key
    run.hooks.after_stage(run, k, log)
    checkpoint = _save(run, k, log)
    rows = evaluate_all(run)
    validation = evaluate_validation(run)
    _check_lease(run)
    run.store.write_stage(run.run_id, k, adapter.name, rows + validation, stage_key=key,
                          steps=log.steps,
                          wall_time_s=time.perf_counter() - t0,
                          checkpoint=checkpoint.relative_to(run.workdir).as_posix(),
                          lease_owner=run.lease.owner if run.lease else None,
                          losses=log.loss_history)
    _partial_path(run, k).unlink(missing_ok=True)
    run.stage_keys.append(key)
    run.hooks.after_evaluate(run, k, rows)
    mae = {r.eval_dataset: r.value for r in rows if r.metric == "mae"}
    run.echo(f"stage {k} done: MAE (mm) " + ", ".join(f"{n} {v:.1f}" for n, v in mae.items()))


# --------------------------------------------------------------------------------------------
# The whole run
# --------------------------------------------------------------------------------------------


def _check_lease(run: RunState, outage: bool = True) -> None:
    """Raise :class:`LeaseError` when another process took the lease over; with ``outage``, the
    database error the heartbeat kept failing with (the run then stops,
    :func:`~uncle_bench.engine.outage.stop_on_outage`)."""
    if run.lease is None:
        return
    if run.lease.lost:
        raise LeaseError(f"run {run.run_id}: another process took over the lease; this process "
                         "stops without writing")
    if outage and run.lease.error is not None:
        raise run.lease.error


def _check_step(run: RunState) -> None:
    """After every training step: a stop request (SIGINT/SIGTERM), the lease."""
    interrupts.check()
    _check_lease(run)


def _close(run: RunState, status: str | None) -> None:
    """Record ``status`` (``None``: leave the run as it is), release the lease, close the store."""
    try:
        if run.lease is not None:
            run.lease.stop()
            if status is not None and not run.lease.lost:
                run.store.finish_run(run.run_id, status, time.perf_counter() - run.started,
                                     lease_owner=run.lease.owner)
            elif not run.lease.lost:
                run.store.release_lease(run.run_id, run.lease.owner)
    finally:
        run.store.close()


def _result(run_id: str, names: list[str], rows: list[dict], wall_time_s: float,
            stage_keys: list[str]) -> RunResult:
    matrices = result_matrices(rows, names)
    summary = {m: summarize(matrices[m][1:]) for m in METRICS}
    return RunResult(run_id, names, matrices, summary, wall_time_s, stage_keys)


def finish(run: RunState, status: str) -> RunResult:
    """Phase ``finish``: record ``status`` (adding this session's wall time), release the lease,
    and read the matrices back."""
    rows = run.store.long_rows(run.run_id)
    run.hooks.after_run(run, status)
    _close(run, status)
    return _result(run.run_id, run.names, rows, time.perf_counter() - run.started,
                   list(run.stage_keys))


def execute(run: RunState) -> RunResult:
    """Every phase after setup. The run ends ``complete``; ``interrupted`` on SIGINT/SIGTERM
    (:class:`~uncle_bench.engine.interrupts.RunInterrupted` is raised after the status is
    written); ``failed`` on any other error. A process that lost its lease changes nothing. A
    database error (the database went away) raises
    :class:`~uncle_bench.results.store.DatabaseUnreachable` (:mod:`uncle_bench.engine.outage`)."""
    try:
        with interrupts.handle_signals():
            evaluate_untrained(run)
            for k in range(run.stage + 1, len(run.adapters) + 1):
                interrupts.check()
                run_stage(run, k)
    except interrupts.RunInterrupted as exc:
        exc.run_id = run.run_id
        run.hooks.after_run(run, "interrupted")
        _close(run, "interrupted")
        raise
    except LeaseError:
        _close(run, None)
        raise
    except DATABASE_ERRORS as exc:
        run.hooks.after_run(run, "failed")
        stop_on_outage(run, exc)
    except BaseException:
        run.hooks.after_run(run, "failed")
        _close(run, "failed")
        raise
    try:
        return finish(run, "complete")
    except DATABASE_ERRORS as exc:  # every stage is written: only the status is missing
        stop_on_outage(run, exc, "complete")


#: what ``run_sequence(resume=...)`` (``uncle-bench run --resume MODE``) does when the database
#: already holds a run of the configuration's identity: ``missing`` computes only what is missing
#: (a complete run is kept as it is, an unfinished one is continued), ``always`` computes a new
#: run beside it (the default), ``never`` refuses (:class:`RunExistsError`)
RESUME_MODES = ("missing", "always", "never")


class RunExistsError(ValueError):
    """``resume="never"``: the database already holds a run of this configuration."""


def same_runs(store: ResultStore, config: RunConfig) -> list[dict]:
    """The runs in ``store`` with ``config``'s identity, newest first: the same config hash
    (model, strategy, sequence, seed, data, training, loss, evaluation), torch thread count, and
    harness, torch and protocol versions (results depend on each)."""
    threads, digest = config.num_threads or torch.get_num_threads(), config.hash()

    def same(r: dict) -> bool:
        return (r["config_hash"] == digest and r["harness_version"] == uncle_bench.__version__
                and r["torch_version"] == torch.__version__
                # runs written before these were recorded
                and r.get("num_threads") in (None, threads)
                and r.get("protocol_version") in (None, PROTOCOL_VERSION))

    return [r for r in reversed(store.runs()) if same(r)]


def _existing_run(config: RunConfig, db_url: str, resume: str,
                  echo: Callable[[str], None]) -> str | None:
    """For ``resume`` ``missing``/``never``: the run of this configuration to continue
    (``missing``; a complete one first, else the newest unfinished one), or ``None`` to start a
    new run; raises :class:`RunExistsError` for ``never``."""
    store = ResultStore(db_url)
    try:
        matches = same_runs(store, config)
        near = [r for r in store.runs() if r["config_hash"] == config.hash() and r not in matches]
    finally:
        store.close()
    if not matches:
        for r in near:
            echo(f"run {r['id']} has this configuration but another thread count or harness, torch "
                 f"or protocol version ({r['num_threads']} threads, uncle-bench "
                 f"{r['harness_version']}, torch {r['torch_version']}); its results are not this "
                 "run's")
        return None
    complete = [r for r in matches if r["status"] == "complete"]
    chosen = (complete or matches)[0]
    if resume == "never":
        raise RunExistsError(
            f"--resume never: {shown_url(db_url)} already holds run {chosen['id']} "
            f"({chosen['status']}) of this configuration ({config.model.name} / {config.strategy.name} on "
            f"{config.sequence}, seed {config.seed}, config hash {config.hash()[:12]}); "
            "--resume missing continues it (or keeps it when it is complete), --resume always "
            "computes another run beside it"
        )
    if chosen["status"] != "complete":
        echo(f"run {chosen['id']} ({chosen['status']}) has this configuration: continuing it")
    return chosen["id"]


def run_sequence(config: RunConfig, *, db_url: str, workdir: str | Path,
                 registry: Registries | None = None, progress: Callable | None = None,
                 echo: Callable[[str], None] | None = None,
                 hooks: RunHooks | None = None, resume: str = "always") -> RunResult:
    """Train and evaluate ``config`` end to end; every finished stage is in the database.

    ``resume`` (:data:`RESUME_MODES`) says what happens when the database already holds a run of
    this configuration's identity (:func:`same_runs`): ``"always"`` computes a new run beside it;
    ``"missing"`` returns a complete one as it is and continues an unfinished one (failed,
    interrupted or killed: :func:`resume_run`, from its last stage-end or mid-stage checkpoint,
    under its run id); ``"never"`` raises :class:`RunExistsError`."""
    if resume not in RESUME_MODES:
        raise ValueError(f"resume must be one of {', '.join(RESUME_MODES)}, got {resume!r}")
    if resume != "always":
        existing = _existing_run(config, db_url, resume, echo or (lambda _m: None))
        if existing is not None:
            return resume_run(existing, db_url=db_url, workdir=workdir, registry=registry,
                              progress=progress, echo=echo, hooks=hooks)
    run = setup(config, db_url=db_url, workdir=workdir, registry=registry, progress=progress,
                echo=echo, hooks=hooks)
    return execute(run)


def resume_run(run_id: str, *, db_url: str, workdir: str | Path,
               registry: Registries | None = None, progress: Callable | None = None,
               echo: Callable[[str], None] | None = None,
               hooks: RunHooks | None = None) -> RunResult:
    """Continue run ``run_id`` after its last finished stage, with the configuration stored in
    the database and the model, optimizer, strategy and RNG state of that stage's checkpoint.
    Finished stages are neither retrained nor rewritten."""
    store = ResultStore(db_url)
    try:
        runs = {r["id"]: r for r in store.runs()}
    finally:
        store.close()
    if run_id not in runs:
        raise ValueError(f"run {run_id!r} not found in {shown_url(db_url)}")
    stored = runs[run_id]
    if stored["status"] == "complete":
        (echo or (lambda _m: None))(f"run {run_id} is already complete; nothing to resume")
        store = ResultStore(db_url)
        try:
            rows, stages = store.long_rows(run_id), store.stages(run_id)
        finally:
            store.close()
        return _result(run_id, list(stored["datasets"]), rows, stored["wall_time_s"] or 0.0,
                       [st["stage_key"] for st in stages if st["stage"] >= 1])
    config = RunConfig.model_validate(stored["config"])
    run = setup(config, db_url=db_url, workdir=workdir, registry=registry, progress=progress,
                echo=echo, hooks=hooks, resume_id=run_id)
    return execute(run)

