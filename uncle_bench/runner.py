"""Run a sequence D_1 -> ... -> D_N: train each stage under the strategy, evaluate on every
dataset after it, and write every a_j^k to the results database.

Stage 0 (optional, ``eval.untrained``) evaluates the model before any training: the reference for
"did this stage learn". Stage k >= 1 trains on D_k starting from stage k-1's final weights (and
optimizer state, as the official code restores it), then evaluates that final checkpoint on all N
datasets: j <= k enter the continual-learning metrics, j > k are kept for forward transfer.

Each stage has an identity hash (``stage_key``): the previous stage's key plus everything this
stage depends on (model, strategy, training, loss, seed, and the dataset's fingerprint). It is
stored with the stage and in its checkpoint, ready for a stage cache.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from pydantic import ValidationError

import uncle_bench
from uncle_bench.config import RunConfig, stable_hash, validation_lines
from uncle_bench.data import BatchStream, make_batch, resolve_crop
from uncle_bench.database import ResultRow, ResultStore
from uncle_bench.evaluation import METRICS, UNITS, evaluate
from uncle_bench.interfaces import CLStrategy, DatasetAdapter, DepthModel, StageContext
from uncle_bench.io import atomic_torch_save
from uncle_bench.losses import unsupervised_loss
from uncle_bench.metrics import summarize
from uncle_bench.plugins import Registry, get_registry
from uncle_bench.seeding import derive_seed, rng_state, seed_everything, set_rng_state
from uncle_bench.training import make_optimizer, train_stage


@dataclass
class RunResult:
    run_id: str
    datasets: list[str]
    #: metric -> (N+1) x N array; row 0 = untrained (NaN if not evaluated), row k = after stage k
    matrices: dict[str, np.ndarray]
    summary: dict[str, dict[str, float]]
    wall_time_s: float
    stage_keys: list[str] = field(default_factory=list)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but torch.cuda.is_available() is False")
    return torch.device(name)


def build_adapters(config: RunConfig, registry: Registry) -> list[DatasetAdapter]:
    names = registry.sequence(config.sequence)
    adapters = []
    for name in names:
        cls = registry.dataset(name)
        dcfg = config.data.for_dataset(name)
        adapter = cls(dcfg.root, dcfg.options)
        adapters.append(adapter)
    return adapters


def _invalid(kind: str, name: str, field: str, exc: ValidationError) -> ValueError:
    """``kind 'name': invalid field:`` and one line per failing sub-field of ``field``."""
    return ValueError("\n".join([f"{kind} {name!r}: invalid {field}:", *validation_lines(exc, field)]))


def build_model(config: RunConfig, registry: Registry, setting: str) -> DepthModel:
    factory = registry.model(config.model.name)
    try:
        model = factory(setting, **config.model.options)
    except ValidationError as exc:
        raise _invalid("model", config.model.name, "model.options", exc) from exc
    if not isinstance(model, DepthModel):
        raise TypeError(
            f"model factory {config.model.name!r} returned {type(model).__name__}, not a DepthModel"
        )
    return model


def build_strategy(config: RunConfig, registry: Registry) -> CLStrategy:
    cls = registry.strategy(config.strategy.name)
    try:
        params = cls.Params(**config.strategy.params)
    except ValidationError as exc:
        raise _invalid("strategy", config.strategy.name, "strategy.params", exc) from exc
    except Exception as exc:
        raise ValueError(f"strategy {config.strategy.name!r}: invalid strategy.params: {exc}") from exc
    return cls(params)


def plugin_provenance(registry: Registry, config: RunConfig, datasets: list[str]) -> list[dict]:
    used = [("models", config.model.name), ("strategies", config.strategy.name)]
    used += [("datasets", d) for d in datasets]
    out = []
    for kind, name in used:
        src = registry.entry(kind, name).source
        out.append(
            {"kind": kind, "name": name, "distribution": src.distribution, "version": src.version}
        )
    return out


def stage_key(previous: str, config: RunConfig, adapter: DatasetAdapter, stage: int) -> str:
    ident = config.identity()
    return stable_hash(
        {
            "previous": previous,
            "stage": stage,
            "model": ident["model"],
            "strategy": ident["strategy"],
            "train": ident["train"],
            "loss": ident["loss"],
            "seed": config.seed,
            "dataset": adapter.fingerprint(),
        }
    )


def _evaluate_all(model, adapters, device, config, progress) -> list[ResultRow]:
    rows = []
    for j, adapter in enumerate(adapters, start=1):
        scores = evaluate(model, adapter, device=device, batch_size=config.eval.batch_size)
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


def run_sequence(
    config: RunConfig,
    *,
    db_url: str,
    workdir: str | Path,
    registry: Registry | None = None,
    progress: Callable | None = None,
    echo: Callable[[str], None] | None = None,
) -> RunResult:
    """Train and evaluate ``config`` end to end; every finished stage is in the database."""
    return _execute(config, db_url=db_url, workdir=workdir, registry=registry,
                    progress=progress, echo=echo, resume_id=None)


def resume_run(
    run_id: str,
    *,
    db_url: str,
    workdir: str | Path,
    registry: Registry | None = None,
    progress: Callable | None = None,
    echo: Callable[[str], None] | None = None,
) -> RunResult:
    """Continue run ``run_id`` after its last finished stage, with the configuration stored in
    the database and the model, optimizer, strategy and RNG state of that stage's checkpoint.
    Finished stages are neither retrained nor rewritten."""
    store = ResultStore(db_url)
    try:
        runs = {r["id"]: r for r in store.runs()}
    finally:
        store.close()
    if run_id not in runs:
        raise ValueError(f"no run {run_id!r} in {db_url}")
    config = RunConfig.model_validate(runs[run_id]["config"])
    return _execute(config, db_url=db_url, workdir=workdir, registry=registry,
                    progress=progress, echo=echo, resume_id=run_id)


def _execute(config, *, db_url, workdir, registry, progress, echo, resume_id) -> RunResult:
    registry = registry or get_registry()
    echo = echo or (lambda _msg: None)
    start = time.perf_counter()
    device = resolve_device(config.device)
    if config.num_threads:
        torch.set_num_threads(config.num_threads)
    if device.type == "cpu":
        torch.use_deterministic_algorithms(True, warn_only=True)
    seed_everything(config.seed)

    adapters = build_adapters(config, registry)
    setting = adapters[0].setting
    # model and strategy first: a bad option fails before any dataset is prepared (rendered)
    torch.manual_seed(derive_seed(config.seed, "model-init"))
    model = build_model(config, registry, setting).to(device)
    if config.model.checkpoint:
        model.restore(config.model.checkpoint)
    strategy = build_strategy(config, registry)
    optimizer = make_optimizer(model, config.train)
    for adapter in adapters:
        echo(f"preparing dataset {adapter.name}")
        adapter.prepare()

    store = ResultStore(db_url)
    names = [a.name for a in adapters]
    done_stages: dict[int, dict] = {}
    if resume_id is None:
        run_id = store.create_run(
            model=config.model.name,
            strategy=config.strategy.name,
            sequence=config.sequence,
            datasets=names,
            seed=config.seed,
            preset=config.preset,
            config=config.model_dump(mode="json"),
            config_hash=config.hash(),
            harness_version=uncle_bench.__version__,
            torch_version=torch.__version__,
            device=describe_device(device),
            plugins=plugin_provenance(registry, config, names),
        )
    else:
        run_id = resume_id
        done_stages = {s["stage"]: s for s in store.stages(run_id)}
        store.mark_running(run_id)
    run_dir = Path(workdir) / "runs" / run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    echo(f"run {run_id}: {config.model.name} / {config.strategy.name} on {' -> '.join(names)}")

    previous_key = ""
    first = 1
    trained = [k for k in done_stages if k >= 1]
    if trained:
        last = max(trained)
        if sorted(trained) != list(range(1, last + 1)):
            raise ValueError(f"run {run_id}: finished stages {sorted(trained)} are not contiguous")
        ckpt_path = done_stages[last]["checkpoint"]
        if not ckpt_path or not Path(ckpt_path).is_file():
            raise FileNotFoundError(f"run {run_id}: checkpoint of stage {last} not found at {ckpt_path}")
        state = torch.load(ckpt_path, map_location=device, weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        strategy.load_state_dict(state["strategy"])
        set_rng_state(state["rng"])
        previous_key, first = state["stage_key"], last + 1
        echo(f"resuming after stage {last} from {ckpt_path}")

    def loss_fn(m, batch):
        return unsupervised_loss(m, batch, config.loss, outlier_removal=config.train.outlier_removal,
                                 pose_source=config.train.pose)

    status = "failed"
    keys: list[str] = []
    try:
        if config.eval.untrained and 0 not in done_stages and first == 1:
            t0 = time.perf_counter()
            rows = _evaluate_all(model, adapters, device, config, progress)
            untrained_key = stable_hash({"untrained": config.identity()["model"], "seed": config.seed})
            store.write_stage(run_id, 0, None, rows, stage_key=untrained_key, steps=0,
                              wall_time_s=time.perf_counter() - t0)
        for k, adapter in enumerate(adapters, start=1):
            if k < first:
                keys.append(done_stages[k]["stage_key"])
                continue
            t0 = time.perf_counter()
            key = stage_key(previous_key, config, adapter, k)
            torch.manual_seed(derive_seed(config.seed, "stage", k))
            ctx = StageContext(
                stage=k,
                model=model,
                dataset=adapter,
                previous=adapters[: k - 1],
                device=device,
                seed=config.seed,
                batch_size=config.train.batch_size,
                loss_fn=loss_fn,
                make_optimizer=lambda params: torch.optim.Adam(params, lr=config.train.schedule[0].lr),
                make_batch=lambda a, idx: make_batch(a, idx).to(device),
                config=config,
                progress=progress,
                num_stages=len(adapters),
            )
            stream = BatchStream(
                adapter,
                config.train.batch_size,
                config.seed,
                k,
                resolve_crop(adapter, config.train.crop),
                config.data.num_workers,
            )
            strategy.before_stage(ctx)
            log = train_stage(model, strategy, ctx, stream, optimizer, config.train, progress)
            strategy.after_stage(ctx)
            checkpoint = run_dir / f"stage-{k}.pt"
            atomic_torch_save(
                {
                    "stage": k,
                    "stage_key": key,
                    "model_name": config.model.name,
                    "setting": setting,
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "strategy": strategy.state_dict(),
                    "rng": rng_state(),
                    "config": config.model_dump(mode="json"),
                    "loss_history": log.loss_history,
                },
                checkpoint,
            )
            rows = _evaluate_all(model, adapters, device, config, progress)
            store.write_stage(run_id, k, adapter.name, rows, stage_key=key, steps=log.steps,
                              wall_time_s=time.perf_counter() - t0, checkpoint=str(checkpoint))
            keys.append(key)
            previous_key = key
            mae = {r.eval_dataset: r.value for r in rows if r.metric == "mae"}
            echo(f"stage {k} done: MAE (mm) " + ", ".join(f"{n} {v:.1f}" for n, v in mae.items()))
        status = "complete"
    finally:
        store.finish_run(run_id, status, time.perf_counter() - start)

    matrices = result_matrices(store.long_rows(run_id), names)
    store.close()
    summary = {m: summarize(matrices[m][1:]) for m in METRICS}
    return RunResult(run_id, names, matrices, summary, time.perf_counter() - start, keys)


def describe_device(device: torch.device) -> str:
    if device.type == "cuda":
        return f"cuda ({torch.cuda.get_device_name(device)})"
    return f"cpu ({platform.machine()}, {torch.get_num_threads()} threads)"


def result_matrices(rows: list[dict[str, Any]], datasets: list[str]) -> dict[str, np.ndarray]:
    """Long rows of one run -> metric -> (N+1) x N matrix (row 0 untrained, NaN where missing)."""
    n = len(datasets)
    index = {d: i for i, d in enumerate(datasets)}
    out = {m: np.full((n + 1, n), np.nan) for m in METRICS}
    for row in rows:
        if row["metric"] in out and row["eval_dataset"] in index and row["stage"] <= n:
            out[row["metric"]][row["stage"], index[row["eval_dataset"]]] = row["value"]
    return out
