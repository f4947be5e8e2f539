"""Setup phase helpers: the device, and the model, strategy and adapters of a run, each built
from the registry with its options validated first (one line per bad field)."""

from __future__ import annotations

import platform

import torch
from pydantic import ValidationError

from uncle_bench.core.interfaces import CLStrategy, DatasetAdapter, DepthModel
from uncle_bench.core.options import OptionsError, parse_options, validation_lines
from uncle_bench.core.registry import Registries
from uncle_bench.engine.config import RunConfig

__all__ = [
    "resolve_device",
    "describe_device",
    "build_adapters",
    "build_model",
    "build_strategy",
    "plugin_provenance",
    "model_options_class",
]


def resolve_device(name: str) -> torch.device:
    """``cpu``, ``cuda`` or ``auto`` (CUDA when available) -> a ``torch.device``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but torch.cuda.is_available() is False")
    return torch.device(name)


def describe_device(device: torch.device) -> str:
    if device.type == "cuda":
        return f"cuda ({torch.cuda.get_device_name(device)})"
    return f"cpu ({platform.machine()}, {torch.get_num_threads()} threads)"


def build_adapters(config: RunConfig, registry: Registries) -> list[DatasetAdapter]:
    """The sequence's adapters, not yet prepared; each dataset's options validated against its
    ``Options`` (``data.datasets.NAME.options``) first."""
    adapters = []
    for name in registry.sequence(config.sequence):
        cls = registry.dataset(name)
        dcfg = config.data.for_dataset(name)
        parse_options(cls.Options, dcfg.options, kind="dataset", name=name,
                      field=f"data.datasets.{name}.options")
        adapters.append(cls(dcfg.root, dcfg.options))
    return adapters


def model_options_class(factory):
    """The pydantic ``Options`` a model factory declares (an attribute of the factory, or of the
    ``DepthModel`` class registered as its own factory), or ``None``."""
    return getattr(factory, "Options", None)


def build_model(config: RunConfig, registry: Registries, setting: str) -> DepthModel:
    """Build ``config.model`` for ``setting``; bad ``model.options`` fail field by field."""
    factory = registry.model(config.model.name)
    options_cls = model_options_class(factory)
    if options_cls is not None:
        parse_options(options_cls, config.model.options, kind="model", name=config.model.name,
                      field="model.options")
    try:
        model = factory(setting, **config.model.options)
    except ValidationError as exc:  # a factory that validates its own options with pydantic
        lines = validation_lines(exc, "model.options")
        raise OptionsError(
            "\n".join([f"model {config.model.name!r}: invalid model.options:", *lines])
        ) from None
    if not isinstance(model, DepthModel):
        raise TypeError(
            f"model factory {config.model.name!r} returned {type(model).__name__}, not a DepthModel"
        )
    return model


def build_strategy(config: RunConfig, registry: Registries) -> CLStrategy:
    """Build ``config.strategy`` with its ``strategy.params`` validated field by field."""
    cls = registry.strategy(config.strategy.name)
    params = parse_options(cls.Params, config.strategy.params, kind="strategy",
                           name=config.strategy.name, field="strategy.params")
    return cls(params)


def plugin_provenance(registry: Registries, config: RunConfig, datasets: list[str]) -> list[dict]:
    """Distribution and version of every plugin a run uses (stored with the run)."""
    used = [("models", config.model.name), ("strategies", config.strategy.name)]
    used += [("datasets", d) for d in datasets]
    out = []
    for kind, name in used:
        src = registry.entry(kind, name).source
        out.append(
            {"kind": kind, "name": name, "distribution": src.distribution, "version": src.version}
        )
    return out
