"""Stage identity: the hash of everything a stage's result depends on.

``stage_key`` chains: the previous stage's key plus this stage's model, strategy, training and
loss settings, the seed and the dataset's fingerprint (and ``eval.validation`` when it holds
training samples out). Equal keys mean equal results (on one
torch build and thread count), so a key can name a cached stage.

``training_key`` is the key of the shared-stage cache: the same chain, but with the strategy only
in the stages whose training it changes (``CLStrategy.changes_training``) or whose steps it may
observe (:func:`strategy_in_key`), and with the code, torch build, thread count and device
(``environment_identity``) at its root.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import platform
import sys
from pathlib import Path
from typing import Any

import torch

from uncle_bench.core.interfaces import CLStrategy, DatasetAdapter
from uncle_bench.engine.config import RunConfig, stable_hash

__all__ = ["stage_key", "untrained_key", "training_key", "untrained_training_key",
           "environment_identity", "source_fingerprint", "torch_build", "STEP_HOOKS",
           "step_hooks", "first_observed_stage", "strategy_in_key"]

#: the ``CLStrategy`` hooks that run before or during a stage's steps: a strategy that overrides
#: one can observe or change the steps, which a stage taken from the cache does not run
STEP_HOOKS = ("before_stage", "transform_batches", "loss_terms", "after_step")


def _held_out(config: RunConfig) -> dict[str, Any]:
    """``{"validation": v}`` when ``eval.validation`` holds training samples out (it changes the
    training data), else nothing, so keys without validation are those of before the field."""
    value = config.identity()["eval"].get("validation")
    return {"validation": value} if value else {}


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
            **_held_out(config),
        }
    )


def untrained_key(config: RunConfig) -> str:
    """The key of stage 0 (the untrained model)."""
    return stable_hash({"untrained": config.identity()["model"], "seed": config.seed})


# --------------------------------------------------------------------------------------------
# Training keys: what the shared-stage cache is keyed by (uncle_bench.engine.cache)
# --------------------------------------------------------------------------------------------


def _package_dir(module_name: str) -> Path | None:
    """The folder of the top-level package that ``module_name`` belongs to (``None`` when it
    is not a package on disk)."""
    top = module_name.split(".")[0]
    module = sys.modules.get(top) or importlib.import_module(top)
    file = getattr(module, "__file__", None)
    if not file:
        return None
    path = Path(file)
    return path.parent if path.name == "__init__.py" else path


@functools.lru_cache(maxsize=None)
def source_fingerprint(module_name: str) -> str:
    """SHA-256 over the ``.py`` files (relative path and bytes) of the top-level package of
    ``module_name``: the code version of uncle-bench itself and of the package that defines a
    model, strategy or dataset. Any edit changes it, so a cached stage never outlives its code."""
    folder = _package_dir(module_name)
    digest = hashlib.sha256()
    if folder is None:
        digest.update(module_name.encode())
        return digest.hexdigest()
    files = [folder] if folder.is_file() else sorted(folder.rglob("*.py"))
    for file in files:
        digest.update(file.relative_to(folder.parent).as_posix().encode() + b"\0")
        digest.update(file.read_bytes() + b"\0")
    return digest.hexdigest()


def torch_build() -> dict[str, Any]:
    """The torch build and CPU kernels a result depends on."""
    capability = getattr(torch.backends.cpu, "get_cpu_capability", lambda: "unknown")()
    return {"torch": torch.__version__, "git": getattr(torch.version, "git_version", None),
            "cuda": torch.version.cuda, "cpu_capability": capability,
            "machine": platform.machine()}


def _file_hash(path: str) -> str:
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
    except OSError as exc:
        raise ValueError(f"model.checkpoint {path}: cannot be read ({exc.strerror or exc})") from None
    return digest.hexdigest()


def environment_identity(config: RunConfig, *, device: str, code: list[str],
                         num_threads: int | None = None) -> dict[str, Any]:
    """What every stage of a run depends on beyond its configuration: the code (the source
    fingerprints of ``code``: the modules defining uncle-bench, the model and the datasets; a
    strategy's own code enters :func:`training_key` where it changes a stage), the torch build, the thread count and the device (``"cpu"`` or the CUDA device
    name)."""
    threads = num_threads or config.num_threads or torch.get_num_threads()
    return {
        "code": {name.split(".")[0]: source_fingerprint(name) for name in sorted(set(code))},
        "torch": torch_build(),
        "num_threads": int(threads),
        "device": device,
    }


def untrained_training_key(config: RunConfig, environment: dict[str, Any]) -> str:
    """The root of a run's chain of training keys: the model before stage 1 (its name, options
    and initial checkpoint *content*, the seed that initialises it) in ``environment``."""
    model = config.identity()["model"]
    checkpoint = model.get("checkpoint")
    return stable_hash({
        "untrained": {**model, "checkpoint": _file_hash(checkpoint) if checkpoint else None},
        "seed": config.seed,
        "environment": environment,
    })


def _defining_class(cls: type, attribute: str) -> type | None:
    """The first class of ``cls``'s MRO whose body sets ``attribute``."""
    return next((c for c in cls.__mro__ if attribute in vars(c)), None)


def step_hooks(strategy: CLStrategy) -> list[str]:
    """The :data:`STEP_HOOKS` that ``strategy`` overrides: in its class or a base below
    ``CLStrategy``, or on the instance."""
    own = getattr(strategy, "__dict__", {})
    return [name for name in STEP_HOOKS
            if name in own or _defining_class(type(strategy), name) is not CLStrategy]


def first_observed_stage(strategy: CLStrategy) -> int | None:
    """The first stage whose steps ``strategy`` may observe: ``None`` when it overrides no step
    hook; else its ``first_observed_stage``, or 1 when a step hook is overridden below the class
    that declares it (a subclass adding a hook) or on the instance, which the declaration does
    not cover."""
    hooks = step_hooks(strategy)
    if not hooks:
        return None
    value = strategy.first_observed_stage
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        name = getattr(strategy, "name", type(strategy).__name__)
        raise ValueError(f"strategy {name!r}: first_observed_stage must be None or a stage "
                         f"number >= 1, got {value!r}")
    declared = _defining_class(type(strategy), "first_observed_stage")
    own = getattr(strategy, "__dict__", {})
    for hook in hooks:
        if hook in own or not issubclass(declared, _defining_class(type(strategy), hook)):
            return 1
    return value


def strategy_in_key(strategy: CLStrategy, stage: int, *, trust_declaration: bool = False) -> bool:
    """Whether ``strategy`` enters stage ``stage``'s training key: where it changes the stage's
    training (``changes_training``) or may observe its steps (:func:`first_observed_stage`).
    ``trust_declaration`` reads ``changes_training`` alone: the keys under which
    ``check_strategy`` serves a run the stages its declaration calls unchanged."""
    if strategy.changes_training(stage):
        return True
    if trust_declaration:
        return False
    first = first_observed_stage(strategy)
    return first is not None and stage >= first


def training_key(previous: str, config: RunConfig, dataset_fingerprint: Any, stage: int,
                 strategy: CLStrategy, *, trust_declaration: bool = False) -> str:
    """The key of stage ``stage``'s training: the previous stage's training key (the chain from
    :func:`untrained_training_key`: model, environment, the earlier datasets and strategies),
    the training and loss settings, the seed, this dataset's fingerprint, the validation samples
    held out of the training data (``eval.validation``, only when it is not 0), and the strategy (its
    name, resolved params and code) only when :func:`strategy_in_key` (``trust_declaration``
    passed on). Once the strategy enters a key, every later key of the chain depends on it
    through ``previous``.

    Unlike :func:`stage_key` (the identity stored with each stage, strategy always included),
    equal training keys mean the same trained weights, optimizer, RNG and batch-stream state
    for any strategies that neither change nor observe the stage."""
    ident = config.identity()
    changes = strategy_in_key(strategy, stage, trust_declaration=trust_declaration)
    return stable_hash({
        "previous": previous,
        "stage": stage,
        "train": ident["train"],
        "loss": ident["loss"],
        "seed": config.seed,
        "dataset": dataset_fingerprint,
        "strategy": {"name": config.strategy.name,
                     "params": strategy.params.model_dump(mode="json"),
                     "code": source_fingerprint(type(strategy).__module__)} if changes else None,
        **_held_out(config),
    })
