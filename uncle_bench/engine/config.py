"""Typed run configuration, presets, config files and overrides.

A run is described by one :class:`RunConfig`. It is built in this order, each layer overriding
the previous one: the defaults (the official continual-learning scripts' values, see
``shared/spec/official-code.md`` §3.4–3.5), a named preset (``smoke``, ``quick`` or ``paper``),
a YAML/JSON config file, then command-line overrides (``--set train.batch_size=8`` and the named
flags). Invalid values raise :class:`ConfigError` naming the field.
"""

from __future__ import annotations

import copy
import hashlib
import json
import re
import typing
from pathlib import Path
from typing import Any, Literal, Mapping

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)

from uncle_bench.core.options import check_per_setting, for_setting, validation_lines
from uncle_bench.engine.model_identity import model_identity
from uncle_bench.ops.losses import LossWeights


class ConfigError(ValueError):
    """A configuration value, file or override is invalid; the message names it."""


class _Strict(BaseModel):
    """Unknown keys are errors, and so is a boolean where a number is expected (pydantic would
    read ``true`` as 1)."""

    model_config = ConfigDict(extra="forbid")

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_numbers(cls, value: Any, info) -> Any:
        if isinstance(value, bool):
            annotation = cls.model_fields[info.field_name].annotation
            if annotation is not bool and bool not in typing.get_args(annotation):
                raise ValueError(f"expected a number, got the boolean {value!r}")
        return value


class ModelConfig(_Strict):
    name: str = Field(description="registered model name (uncle-bench ls models)")
    options: dict[str, Any] = Field(default_factory=dict, description="factory options")
    checkpoint: str | None = Field(
        default=None, description="uncle-bench checkpoint to load before stage 1"
    )


class StrategyConfig(_Strict):
    name: str = "finetune"
    params: dict[str, Any] = Field(default_factory=dict)


class DatasetConfig(_Strict):
    root: str | None = None
    options: dict[str, Any] = Field(default_factory=dict)


class DataConfig(_Strict):
    #: options merged into every dataset's options (per-dataset entries win)
    common_options: dict[str, Any] = Field(default_factory=dict)
    datasets: dict[str, DatasetConfig] = Field(default_factory=dict)
    num_workers: int = Field(default=0, ge=0)

    def for_dataset(self, name: str) -> DatasetConfig:
        own = self.datasets.get(name, DatasetConfig())
        return DatasetConfig(root=own.root, options={**self.common_options, **own.options})


class LRPhase(_Strict):
    lr: float = Field(gt=0)
    until: int = Field(gt=0, description="last epoch (or step) of this phase, inclusive")


class TrainConfig(_Strict):
    unit: Literal["epochs", "steps"] = "epochs"
    schedule: list[LRPhase] = Field(
        default_factory=lambda: [
            LRPhase(lr=5e-5, until=2),
            LRPhase(lr=1e-4, until=8),
            LRPhase(lr=2e-4, until=30),
            LRPhase(lr=1e-4, until=45),
            LRPhase(lr=5e-5, until=60),
        ]
    )
    batch_size: int = Field(default=4, ge=1)
    crop: tuple[int, int] | Literal["dataset", "none"] = "dataset"
    weight_decay_depth: float = Field(default=0.0, ge=0)
    weight_decay_pose: float = Field(default=0.0, ge=0)
    outlier_removal: bool = True
    pose: Literal["network", "dataset"] = Field(
        default="network",
        description="relative poses from the model's pose network, or given by the dataset",
    )
    log_every: int = Field(default=10, ge=1, description="steps between loss read-outs")
    checkpoint_every: int | None = Field(
        default=5000, ge=1,
        description="optimizer steps between mid-stage checkpoints (runs/RUN_ID/stage-K.partial.pt), "
        "from which a killed run resumes inside the stage; null: only the stage-end checkpoints. "
        "Default 5000, the official scripts' n_step_per_checkpoint. Not part of a result's "
        "identity (results do not depend on it)",
    )
    per_setting: dict[Literal["indoor", "outdoor"], dict[str, Any]] = Field(
        default_factory=dict,
        description="values that replace the ones above for a model of that setting (the "
        "first dataset's), e.g. {outdoor: {schedule: [{lr: 1e-3, until: 100}]}}",
    )

    @model_validator(mode="after")
    def _check_per_setting(self) -> "TrainConfig":
        check_per_setting(self)
        return self

    def for_setting(self, setting: str | None) -> "TrainConfig":
        """This configuration with ``per_setting[setting]`` applied (``self`` when there is
        none): what a run whose model has that setting trains with."""
        return for_setting(self, setting)

    @model_serializer(mode="wrap")
    def _omit_empty_per_setting(self, handler):
        # empty, ``per_setting`` is left out of the dump, so a config without entries has the
        # stage keys (which hash this dump) of one without the field
        data = handler(self)
        if isinstance(data, dict) and not data.get("per_setting"):
            data.pop("per_setting", None)
        return data

    @field_validator("schedule")
    @classmethod
    def _increasing(cls, phases: list[LRPhase]) -> list[LRPhase]:
        if not phases:
            raise ValueError("schedule needs at least one phase")
        ends = [p.until for p in phases]
        if any(b <= a for a, b in zip(ends, ends[1:])):
            raise ValueError(f"schedule 'until' values must increase, got {ends}")
        return phases

    @property
    def length(self) -> int:
        return self.schedule[-1].until

    def lr_at_step(self, step: int, steps_per_epoch: int) -> float:
        """Learning rate at 0-based optimizer step ``step`` of a stage: the step itself is the
        schedule position with ``unit == "steps"``, its 0-based epoch otherwise."""
        position = step if self.unit == "steps" else step // max(1, steps_per_epoch)
        return self.lr_at(position)

    def lr_at(self, position: int) -> float:
        """Learning rate for 0-based epoch (or step) ``position``."""
        for phase in self.schedule:
            if position < phase.until:
                return phase.lr
        return self.schedule[-1].lr


class EvalConfig(_Strict):
    batch_size: int = Field(default=1, ge=1)
    max_images: int | None = Field(default=None, ge=1)
    untrained: bool = Field(default=True, description="also evaluate before stage 1 (stage 0)")
    validation: float = Field(
        default=0, ge=0, allow_inf_nan=False,
        description="training samples of every dataset held out as its validation split "
        "(uncle_bench/engine/validation.py): a count (1, 2, ...) or a fraction in (0, 1) of "
        "num_train; removed from training and scored after every stage as rows of split 'val'. "
        "0 (default): none",
    )

    @field_validator("validation")
    @classmethod
    def _count_or_fraction(cls, value: float) -> float:
        if value >= 1 and value != int(value):
            raise ValueError(f"expected a count (1, 2, ...) or a fraction in (0, 1), got {value}")
        return value

    @model_serializer(mode="wrap")
    def _omit_default_validation(self, handler):
        # off (0), ``validation`` is left out of the dump, so such a config has the hash and
        # stage keys of one without the field
        data = handler(self)
        if isinstance(data, dict) and "validation" in data:
            if data["validation"] == 0:
                data.pop("validation")
            elif data["validation"] >= 1:
                data["validation"] = int(data["validation"])  # 4 and 4.0: one hash
        return data


class RunConfig(_Strict):
    model: ModelConfig
    strategy: StrategyConfig = Field(default_factory=StrategyConfig)
    sequence: str
    data: DataConfig = Field(default_factory=DataConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    loss: LossWeights = Field(default_factory=LossWeights)
    eval: EvalConfig = Field(default_factory=EvalConfig)
    seed: int = Field(default=0, ge=0)
    device: Literal["cpu", "cuda", "auto"] = "cpu"
    num_threads: int | None = Field(default=None, ge=1)
    preset: str | None = None

    @model_validator(mode="after")
    def _check(self) -> "RunConfig":
        for where, train in [("train", self.train)] + [
            (f"train.per_setting.{s}", self.train.for_setting(s)) for s in self.train.per_setting
        ]:
            if isinstance(train.crop, tuple) and min(train.crop) < 8:
                raise ValueError(f"{where}.crop must be at least 8x8, got {train.crop}")
        return self

    def identity(self) -> dict[str, Any]:
        """Everything results depend on (not where they are written, not the device)."""
        data = self.model_dump(mode="json")
        data["model"] = model_identity(data["model"])  # e.g. the paper models' resolved paths
        data.pop("device", None)
        data.pop("num_threads", None)
        data["train"].pop("checkpoint_every", None)  # where a resume may start, not the result
        for values in data["train"].get("per_setting", {}).values():
            values.pop("checkpoint_every", None)
        return data

    def hash(self) -> str:
        return stable_hash(self.identity())


def stable_hash(obj: Any) -> str:
    """SHA-256 of the canonical JSON of ``obj`` (sorted keys)."""
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()


# --------------------------------------------------------------------------------------------
# Presets: the only way defaults are scaled down.
# --------------------------------------------------------------------------------------------

#: The quick preset's loss for outdoor-setting models (docs/measurements/outdoor-twins.md):
#: reprojections that leave the source frame are masked, as the border they read otherwise pulled
#: the bottom rows (the road at 5-10 m) away; the smoothness term's edge weight is exp(-10 |grad
#: I|) instead of exp(-|grad I|), so the faint skyline of a twin (an intensity step of about 0.1
#: under 90 m of depth) does not cost the true depth more than the photometric terms gain.
#: Smoothness stays metric at 0.1: the normalised forms, and weights low enough for the truth to
#: win under the official edge weight (<= 0.005), pushed Waymo's far field away in training.
QUICK_OUTDOOR_LOSS: dict[str, Any] = {"out_of_view": "mask", "edge_sharpness": 10.0}

#: The quick preset's schedule for outdoor-setting models: 150 steps per stage, LR
#: halved after step 100, instead of 300 / 200. The outdoor twins' 48x160 frames cost about
#: twice the indoor twins' per step, and at 150 steps each outdoor stage still learned its twin
#: (docs/measurements/runs.md, "Outdoor sequences").
QUICK_OUTDOOR_TRAIN: dict[str, Any] = {
    "schedule": [{"lr": 1e-3, "until": 100}, {"lr": 5e-4, "until": 150}],
}

#: ``paper``: the official CL scripts' schedule (60 epochs, batch 4, LR 5e-5/1e-4/2e-4/1e-4/5e-5 at
#: epochs 2/8/30/45/60, loss weights 0.15/0.95/2.0/2.0, each dataset's official crop), and each
#: model's own official loss (``loss.variant = "official"``; the other presets keep ``unified``).
#: ``quick``: the README's main job on the synthetic twins (<= 10 min on 2 CPU cores).
#: ``smoke``: three tiny stages for tests (< 1 min on 2 CPU cores).
#: ``data.common_options`` scales every dataset: ``num_train`` / ``num_eval`` are the synthetic
#: twins' counts and, on the real (file-list) datasets, a seeded random subset of that many entries
#: (``subset_seed``, default 0; list order kept). ``--set data.common_options={}`` clears them.
#: At the twins' 48x64 size the official smoothness weight 2.0 makes a linear interpolation of the
#: sparse points score a lower loss than the true depth (spec/synthetic-feasibility.md), so the
#: synthetic presets use 0.1; the learning rate 1e-3 is the one that learned there.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"loss": {"variant": "official"}},
    "quick": {
        "train": {
            "unit": "steps",
            "schedule": [{"lr": 1e-3, "until": 200}, {"lr": 5e-4, "until": 300}],
            "batch_size": 8,
            "crop": "none",
            "log_every": 20,
            "checkpoint_every": 100,
            "pose": "dataset",
            "per_setting": {"outdoor": QUICK_OUTDOOR_TRAIN},
        },
        "loss": {"w_smoothness": 0.1, "per_setting": {"outdoor": QUICK_OUTDOOR_LOSS}},
        "data": {"common_options": {"num_train": 384, "num_eval": 64}},
    },
    "smoke": {
        "train": {
            "unit": "steps",
            "schedule": [{"lr": 1e-3, "until": 6}],
            "batch_size": 4,
            "crop": "none",
            "log_every": 2,
            "checkpoint_every": 2,
            "pose": "dataset",
        },
        "loss": {"w_smoothness": 0.1},
        "data": {"common_options": {"num_train": 12, "num_eval": 4}},
    },
}


def _normalize(layer: Mapping[str, Any]) -> dict[str, Any]:
    """``model: NAME`` / ``strategy: NAME`` shorthands -> ``{"name": NAME}``."""
    out = dict(layer)
    for key in ("model", "strategy"):
        if isinstance(out.get(key), str):
            out[key] = {"name": out[key]}
    return out


def deep_merge(
    base: dict[str, Any], update: Mapping[str, Any], *, empty_replaces: bool = False
) -> dict[str, Any]:
    """``base`` with ``update`` merged in, mapping by mapping (``update`` wins on other values).
    With ``empty_replaces``, an empty mapping in ``update`` replaces what ``base`` holds there
    instead of merging nothing into it (how ``--set key={}`` clears a mapping)."""
    out = copy.deepcopy(base)
    update = _normalize(update) if isinstance(update, Mapping) else update
    for key, value in update.items():
        merge = isinstance(value, Mapping) and isinstance(out.get(key), dict)
        if merge and (value or not empty_replaces):
            out[key] = deep_merge(out[key], value, empty_replaces=empty_replaces)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_config_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"config file {path} is a directory, expected a YAML or JSON file")
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"config file {path} is not UTF-8 text (byte {exc.start}: {exc.reason}); save it as "
            "UTF-8 YAML or JSON"
        ) from None
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.strerror or exc}") from None
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"config file {path} is not valid {path.suffix or 'YAML'}: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path}: expected a mapping at the top, got {type(data).__name__}")
    return data


def parse_override(text: str) -> dict[str, Any]:
    """``"train.batch_size=8"`` -> ``{"train": {"batch_size": 8}}`` (value parsed as YAML)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like key.path=value")
    key, raw = text.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"override {text!r} has an empty key")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise ConfigError(f"override {text!r}: cannot parse value {raw!r}: {exc}") from exc
    out: dict[str, Any] = {}
    cursor = out
    for part in parts[:-1]:
        cursor = cursor.setdefault(part, {})
    cursor[parts[-1]] = value
    return out


def _format_error(exc: ValidationError, source: str) -> str:
    return "\n".join([f"invalid configuration ({source}):", *validation_lines(exc)])


def build_config(
    *,
    preset: str | None = None,
    config_file: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    set_items: list[str] | None = None,
) -> RunConfig:
    """Resolve defaults <- preset <- config file <- overrides <- ``key=value`` items.

    Each layer is merged into the ones below mapping by mapping: a key it names replaces that
    key's value, a key it leaves out keeps the lower layer's. One exception: an empty mapping in a
    ``key=value`` item (the command line's ``--set``) replaces the mapping below instead of
    merging nothing into it, so ``--set data.common_options={}`` drops the preset's dataset
    options (and ``--set model.options={}`` a config file's model options). An empty mapping in a
    config file or in ``overrides`` still merges nothing.
    """
    data: dict[str, Any] = {}
    sources = []
    if config_file is not None:
        file_data = load_config_file(config_file)
        preset = preset or file_data.get("preset")
        sources.append(str(config_file))
    if preset is not None:
        if preset not in PRESETS:
            import difflib

            close = difflib.get_close_matches(preset, list(PRESETS), n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"unknown preset {preset!r}.{hint} Known: {', '.join(PRESETS)}")
        data = deep_merge(data, PRESETS[preset])
        data["preset"] = preset
        sources.insert(0, f"preset {preset}")
    if config_file is not None:
        data = deep_merge(data, file_data)
    if overrides:
        data = deep_merge(data, overrides)
        sources.append("command line")
    for item in set_items or []:
        data = deep_merge(data, parse_override(item), empty_replaces=True)
    data = _normalize(data)
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_error(exc, ", ".join(sources) or "defaults")) from None


# --------------------------------------------------------------------------------------------
# What a run changes of its preset
# --------------------------------------------------------------------------------------------

#: settings a run under a preset may change (they change no value)
_FREE_FIELDS = re.compile(r"^(train(\.per_setting\.[^.]+)?\.log_every|data\.num_workers)$")


def _leaves(obj: Any, prefix: str = "") -> dict[str, Any]:
    """``{"train.batch_size": 4, ...}``: every value of nested mappings by its dotted path."""
    if isinstance(obj, Mapping) and obj:
        return {k: v for key, item in obj.items()
                for k, v in _leaves(item, f"{prefix}.{key}" if prefix else str(key)).items()}
    return {prefix: obj}


def _protocol(config: RunConfig) -> dict[str, Any]:
    """What a preset fixes: the config's identity without the cell (model name, strategy,
    sequence, seed, preset), the dataset roots and the fields that change no value."""
    data = config.identity()
    for key in ("strategy", "sequence", "seed", "preset"):
        data.pop(key, None)
    data["model"].pop("name", None)
    data["data"]["datasets"] = {name: d["options"] for name, d in data["data"]["datasets"].items()
                                if d.get("options")}
    return {k: v for k, v in _leaves(data).items() if not _FREE_FIELDS.match(k)}


def preset_changes(config: RunConfig) -> list[str]:
    """The settings of ``config.preset`` that ``config`` changes, as ``"key = ours (preset:
    theirs)"`` (sorted; empty without a preset or when it changes none). A run under a preset
    keeps every setting that can change a value (train, loss, data and eval settings, model
    options; not ``train.log_every`` or ``data.num_workers``): one that changes them is a custom
    run, preset null (the bundle rules, :mod:`uncle_bench.engine.bundle_labels`)."""
    preset = config.preset
    if preset is None or preset not in PRESETS:
        return []
    cell = {"model": {"name": config.model.name}, "strategy": config.strategy.model_dump(),
            "sequence": config.sequence, "seed": config.seed}
    expected, ours = _protocol(build_config(preset=preset, overrides=cell)), _protocol(config)

    def shown(values: dict[str, Any], key: str) -> str:
        return repr(values[key]) if key in values else "not set"

    return [f"{k} = {shown(ours, k)} ({preset}: {shown(expected, k)})"
            for k in sorted(set(expected) | set(ours)) if expected.get(k) != ours.get(k)]
