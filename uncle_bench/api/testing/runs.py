"""A real stage context, a contract registry and tiny runs through the real runner."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any, Callable, Mapping

import torch

import uncle_bench
from uncle_bench.api.testing.tiny import TINY_DATASETS, TINY_SEQUENCE, TinyModel
from uncle_bench.core.interfaces import (
    DatasetAdapter,
    DepthModel,
    StageContext,
)
from uncle_bench.core.registry import PluginSource, Registries
from uncle_bench.core.seeding import derive_seed
from uncle_bench.engine.config import RunConfig, build_config
from uncle_bench.engine.optim import adam
from uncle_bench.engine.runner import RunHooks, RunResult, RunState, resume_run, run_sequence
from uncle_bench.engine.stream import make_batch
from uncle_bench.ops.losses import unsupervised_loss

#: the source the contract registry's entries are recorded with
SOURCE = PluginSource("uncle-bench-testing", uncle_bench.__version__, "uncle_bench.api.testing")

# --------------------------------------------------------------------------------------------
# Registry, configuration, context, runs
# --------------------------------------------------------------------------------------------


def contract_registry(*, strategies: Mapping[str, type] | None = None,
                      models: Mapping[str, Callable] | None = None,
                      datasets: Mapping[str, type] | None = None,
                      sequences: Mapping[str, Iterable[str]] | None = None) -> Registries:
    """Registries holding the tiny datasets, :class:`TinyModel` as ``"tiny"``, the sequence
    ``"tiny-3"`` (``tiny-a -> tiny-b -> tiny-c``) and whatever is passed.

    :param strategies: name -> ``CLStrategy`` subclass (none by default).
    :param models: name -> model factory ``factory(setting, **options)``.
    :param datasets: name -> ``DatasetAdapter`` subclass.
    :param sequences: name -> dataset names (at least two).
    :return: a :class:`Registries` (``Registries.from_objects``); a name given twice raises
        ``DuplicateNameError``.
    """
    return Registries.from_objects(
        SOURCE,
        strategies=dict(strategies or {}),
        models={"tiny": TinyModel, **(models or {})},
        datasets={**{cls.name: cls for cls in TINY_DATASETS}, **(datasets or {})},
        sequences={"tiny-3": list(TINY_SEQUENCE), **(sequences or {})},
    )


def tiny_config(strategy: str = "finetune", *, params: Mapping[str, Any] | None = None,
                model: str = "tiny", sequence: str = "tiny-3", seed: int = 0, steps: int = 4,
                batch_size: int = 4, model_options: Mapping[str, Any] | None = None,
                dataset_options: Mapping[str, Any] | None = None) -> RunConfig:
    """A smoke-test-sized :class:`RunConfig` (``build_config``; the ``smoke`` preset's learning
    rate and loss weights, without its dataset options).

    :param strategy: registered strategy name; ``params`` its ``strategy.params``.
    :param model: registered model name; ``model_options`` its ``model.options``.
    :param sequence: registered sequence name; ``dataset_options`` go to every dataset
        (``data.common_options``).
    :param seed: the run seed.
    :param steps: optimizer steps per stage (``train.unit=steps``).
    :param batch_size: ``train.batch_size``.
    :return: the config: learning rate 1e-3, the dataset's training crop, given poses
        (``train.pose=dataset``), smoothness weight 0.1, untrained evaluation on, CPU, one thread.
    """
    return build_config(overrides={
        "model": {"name": model, "options": dict(model_options or {})},
        "strategy": {"name": strategy, "params": dict(params or {})},
        "sequence": sequence,
        "data": {"common_options": dict(dataset_options or {})},
        "train": {"unit": "steps", "schedule": [{"lr": 1e-3, "until": steps}],
                  "batch_size": batch_size, "crop": "dataset", "log_every": 2, "pose": "dataset"},
        "loss": {"w_smoothness": 0.1},
        "eval": {"untrained": True},
        "seed": seed, "device": "cpu", "num_threads": 1,
    })


def make_context(model: DepthModel | None = None, *, stage: int = 1,
                 datasets: list[DatasetAdapter] | None = None, seed: int = 0, batch_size: int = 4,
                 config: RunConfig | None = None) -> StageContext:
    """A :class:`StageContext` for stage ``stage`` built like the runner's, for unit-testing a
    strategy's hooks by hand.

    :param model: the model (default: a :class:`TinyModel` for the first dataset's setting,
        initialised from ``seed`` without touching the global RNG).
    :param stage: 1-based; ``ctx.dataset = datasets[stage - 1]``, ``ctx.previous`` the ones before.
    :param datasets: adapters, prepared here (default: fresh ``TinyA``, ``TinyB``, ``TinyC``).
    :param seed: ``ctx.seed``.
    :param batch_size: ``ctx.batch_size`` (also ``train.batch_size`` of the default config).
    :param config: the run configuration the callables follow (default: :func:`tiny_config`),
        with its ``train.per_setting`` entry for the model's setting applied, as in a run.
    :return: the context: the run's real loss closure (``unsupervised_loss`` with the config's
        weights, outlier removal and pose source), ``make_batch`` (full frames), ``make_optimizer``
        (Adam at the first learning rate), ``lr_at``, ``train_crop``, ``progress`` (silent).
    """
    datasets = list(datasets) if datasets is not None else [cls() for cls in TINY_DATASETS]
    if not 1 <= stage <= len(datasets):
        raise ValueError(f"stage must be in 1..{len(datasets)}, got {stage}")
    for adapter in datasets:
        adapter.prepare()
    config = config or tiny_config(seed=seed, batch_size=batch_size)
    if model is None:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(derive_seed(seed, "model-init"))
            model = TinyModel(datasets[0].setting)
    device = torch.device("cpu")
    train = config.train.for_setting(getattr(model, "setting", None))
    if train is not config.train:  # as the runner: the model's train.per_setting entry applied
        config = config.model_copy(update={"train": train})

    def loss_fn(m, batch):
        return unsupervised_loss(m, batch, config.loss,
                                 outlier_removal=config.train.outlier_removal,
                                 pose_source=config.train.pose)

    return StageContext(
        stage=stage, model=model, dataset=datasets[stage - 1], previous=datasets[: stage - 1],
        device=device, seed=seed, batch_size=batch_size, loss_fn=loss_fn,
        make_optimizer=lambda params: adam(params, config.train.schedule[0].lr),
        make_batch=lambda adapter, indices: make_batch(adapter, indices).to(device),
        config=config, num_stages=len(datasets),
    )  # lr_at and train_crop follow ``config`` (StageContext.__post_init__)


class SimulatedCrash(RuntimeError):
    """What :func:`run_tiny` raises inside the runner to interrupt a run."""


class _Probe(RunHooks):
    """Records the run id and the strategy; raises :class:`SimulatedCrash` before ``crash_at``."""

    def __init__(self, crash_at: int | None = None):
        self.crash_at, self.crashed = crash_at, False
        self.run_id, self.strategy = "", None

    def after_setup(self, run: RunState) -> None:
        self.run_id = run.run_id

    def before_stage(self, run: RunState, stage: int) -> None:
        if stage == self.crash_at and not self.crashed:
            self.crashed = True
            raise SimulatedCrash(f"simulated crash before stage {stage}")

    def after_run(self, run: RunState, status: str) -> None:
        self.strategy = run.strategy


def _fresh_dir(tmp_path: str | Path, label: str) -> Path:
    root = Path(tmp_path)
    n = 0
    while (root / f"{label}-{n}").exists():
        n += 1
    path = root / f"{label}-{n}"
    path.mkdir(parents=True)
    return path


def _run(config: RunConfig, registry: Registries, tmp_path, crash_in_stage: int | None,
         label: str) -> tuple[RunResult, _Probe]:
    """Run ``config`` in a fresh folder (crash before ``crash_in_stage`` and resume)."""
    where = _fresh_dir(tmp_path, label)
    db_url, workdir = str(where / "results.sqlite"), where / "work"
    probe, threads = _Probe(crash_in_stage), torch.get_num_threads()
    try:
        try:
            result = run_sequence(config, db_url=db_url, workdir=workdir, registry=registry,
                                  hooks=probe)
        except SimulatedCrash:
            resumed = _Probe()
            result = resume_run(probe.run_id, db_url=db_url, workdir=workdir, registry=registry,
                                hooks=resumed)
            return result, resumed
    finally:
        torch.set_num_threads(threads)  # the run sets num_threads=1 for the whole process
    if crash_in_stage is not None:
        raise ValueError(f"crash_in_stage={crash_in_stage}: the run has no such stage")
    return result, probe


def run_tiny(strategy_name: str, *, registry: Registries, tmp_path: str | Path, seed: int = 0,
             params: Mapping[str, Any] | None = None, model: str = "tiny",
             sequence: str = "tiny-3", steps: int = 4, crash_in_stage: int | None = None,
             model_options: Mapping[str, Any] | None = None,
             dataset_options: Mapping[str, Any] | None = None) -> RunResult:
    """Train and evaluate a tiny run with the real runner (``run_sequence``), config
    :func:`tiny_config`, in a new folder under ``tmp_path`` (its own database and workdir).

    :param strategy_name: registered in ``registry`` (e.g. :func:`contract_registry`).
    :param registry: where every name is looked up.
    :param tmp_path: a folder for the run's files.
    :param seed: the run seed.
    :param params: the strategy's ``strategy.params``.
    :param model: registered model name (default ``"tiny"``).
    :param sequence: registered sequence name (default ``"tiny-3"``).
    :param steps: optimizer steps per stage.
    :param model_options: ``model.options``; ``dataset_options``: ``data.common_options``.
    :param crash_in_stage: when given, the run is interrupted just before that stage starts (a
        :class:`SimulatedCrash` raised from ``RunHooks.before_stage``) and then continued with
        ``resume_run``.
    :return: the :class:`RunResult` (of the resumed run with ``crash_in_stage``).
    """
    config = tiny_config(strategy_name, params=params, model=model, sequence=sequence, seed=seed,
                         steps=steps, model_options=model_options,
                         dataset_options=dataset_options)
    return _run(config, registry, tmp_path, crash_in_stage, "run")[0]
