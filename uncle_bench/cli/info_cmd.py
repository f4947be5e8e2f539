"""``uncle-bench info KIND NAME``: a model's parameter counts, configuration and declared options,
a strategy's hyper-parameters, or a dataset adapter's setting, protocol, crop and options."""

from __future__ import annotations

from typing import Any

import typer

from uncle_bench.cli.common import describe_fields, echo_fields, echo_json, fail
from uncle_bench.core.loader import get_registry
from uncle_bench.core.registry import PluginError, Registries, did_you_mean

__all__ = ["info", "INFO_KINDS", "strategy_info", "dataset_info", "official_loss_info"]

INFO_KINDS = ("model", "strategy", "dataset")
SETTINGS = ("indoor", "outdoor")


def info(
    kind: str = typer.Argument(..., help="model | strategy | dataset"),
    name: str = typer.Argument(..., help="registered model, strategy or dataset name"),
    setting: str = typer.Option("indoor", "--setting", help="indoor | outdoor (models)"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """A model's parameter counts (trainable depth network, frozen parts, pose network),
    configuration and declared options, a strategy's hyper-parameters with their defaults, or a
    dataset's setting, evaluation protocol, training crop and options."""
    if kind == "strategy":
        _strategy_info(name, as_json)
    elif kind == "dataset":
        _dataset_info(name, as_json)
    elif kind == "model":
        _model_info(name, setting, as_json)
    else:
        fail(
            f"info supports 'model', 'strategy' and 'dataset', got {kind!r}."
            f"{did_you_mean(kind, INFO_KINDS)}"
        )


def _summary(registry: Registries, kind: str, name: str, obj: Any) -> str:
    """The registered description, or the first line of the docstring."""
    doc = (getattr(obj, "__doc__", None) or "").strip()
    return registry.entry(kind, name).description or (doc.splitlines()[0] if doc else "")


# -- model ------------------------------------------------------------------------------------


def _model_info(name: str, setting: str, as_json: bool) -> None:
    from uncle_bench.engine.build import model_options_class

    if setting not in SETTINGS:
        fail(f"--setting must be indoor or outdoor, got {setting!r}")
    try:
        factory = get_registry().model(name)
        model = factory(setting)
    except (PluginError, ValueError) as exc:
        fail(str(exc))
    data = model.describe()
    official = official_loss_info(model)
    options_cls = model_options_class(factory)
    fields = describe_fields(options_cls) if options_cls is not None else None
    if as_json:
        data = {**data, "official_loss": official}
        if fields is not None:
            data = {**data, "option_fields": fields}
        echo_json(data, sort_keys=True)
        return
    for key, value in data.items():
        typer.echo(f"{key}: {value}")
    _echo_official_loss(official)
    if fields is not None:
        typer.echo("model.options:")
        echo_fields("model.options", fields)
        if not fields:
            typer.echo("  no options")


def official_loss_info(model: Any) -> dict:
    """The model's official loss variant (``loss.variant=official``) as JSON-ready data: its
    fields, ``model_terms`` and ``differs_from_unified`` (``{field: [official, unified]}``)."""
    from uncle_bench.ops.losses import resolve_loss_variant

    return resolve_loss_variant(model, "official").describe()


def _echo_official_loss(info: dict) -> None:
    typer.echo("official loss (loss.variant=official, the paper preset's default):")
    changes = info["differs_from_unified"]
    if not changes:
        typer.echo("  shared terms: as unified (reflection-padded SSIM, plain means, no clamp)")
    for name, (official, unified) in changes.items():
        typer.echo(f"  {name}: {official} (unified: {unified})")
    terms = ", ".join(info["model_terms"]) or "none"
    typer.echo(f"  model terms (extra_losses, under both variants): {terms}")


# -- strategy ---------------------------------------------------------------------------------


def strategy_info(registry: Registries, name: str) -> dict:
    """``{"name", "summary", "params"}`` of a registered strategy."""
    cls = registry.strategy(name)
    return {"name": name, "summary": _summary(registry, "strategies", name, cls),
            "params": cls.Params.describe()}


def _strategy_info(name: str, as_json: bool) -> None:
    try:
        data = strategy_info(get_registry(), name)
    except PluginError as exc:
        fail(str(exc))
    if as_json:
        echo_json(data)
        return
    typer.echo(f"{name}: {data['summary']}")
    if not data["params"]:
        typer.echo("  no hyper-parameters")
    echo_fields("strategy.params", data["params"])


# -- dataset ----------------------------------------------------------------------------------


def _accepts_any_key(options_cls: Any) -> bool:
    if options_cls is None:
        return True
    return getattr(options_cls, "model_config", {}).get("extra") == "allow"


def dataset_info(registry: Registries, name: str) -> dict:
    """``{"name", "summary", "setting", "protocol", "train_crop", "options",
    "any_option_accepted"}`` of a registered dataset adapter class."""
    cls = registry.dataset(name)
    protocol = getattr(cls, "protocol", None)
    crop = getattr(protocol, "crop", None)
    train_crop = getattr(cls, "train_crop", None)
    options_cls = getattr(cls, "Options", None)
    return {
        "name": name,
        "summary": _summary(registry, "datasets", name, cls),
        "setting": getattr(cls, "setting", None),
        "protocol": None if protocol is None else {
            "min_depth": protocol.min_depth,
            "max_depth": protocol.max_depth,
            "crop": None if crop is None else list(crop),
        },
        "train_crop": None if train_crop is None else list(train_crop),
        "options": describe_fields(options_cls) if options_cls is not None else [],
        "any_option_accepted": _accepts_any_key(options_cls),
    }


def _size(hw: list[int] | None, none: str = "none") -> str:
    return none if hw is None else f"{hw[0]}x{hw[1]}"


def _echo_dataset_options(data: dict) -> None:
    fields, any_key = data["options"], data["any_option_accepted"]
    if not fields:
        typer.echo("  options: not declared (any key accepted)" if any_key else "  options: none")
        return
    typer.echo("  options:")
    echo_fields(f"data.datasets.{data['name']}.options", fields, indent="    ")
    if any_key:
        typer.echo("    (other keys are accepted unvalidated)")


def _dataset_info(name: str, as_json: bool) -> None:
    try:
        data = dataset_info(get_registry(), name)
    except PluginError as exc:
        fail(str(exc))
    if as_json:
        echo_json(data)
        return
    typer.echo(f"{name}: {data['summary']}")
    typer.echo(f"  setting: {data['setting']}")
    p = data["protocol"]
    if p is None:
        typer.echo("  protocol: not declared")
    else:
        crop = _size(p["crop"], "none (full frame)")
        crop += " (bottom centre)" if p["crop"] is not None else ""
        typer.echo(f"  protocol: min_depth {p['min_depth']} m, max_depth {p['max_depth']} m, "
                   f"crop {crop}")
    typer.echo(f"  train_crop: {_size(data['train_crop'], 'none (full frame)')}")
    _echo_dataset_options(data)
