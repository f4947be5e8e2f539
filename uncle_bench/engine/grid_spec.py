"""The grid of a sweep: the grid file (:class:`GridSpec`), its cells (one run each) and the
registry its workers load.

A grid file (YAML or JSON) names models × strategies (each with fixed params and optionally a
``grid`` of hyper-parameter values) × sequences × seeds over one base configuration (a preset, a
config mapping or file, ``--set`` items). Every combination is a *cell*: one validated
:class:`~uncle_bench.engine.config.RunConfig` whose run id is derived from the configuration,
the thread count and the device (:func:`cell_run_id`), so the same cell always maps to the same
run.
"""

from __future__ import annotations

import importlib
import itertools
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from uncle_bench.core.options import validation_lines
from uncle_bench.core.registry import Registries
from uncle_bench.engine.config import (
    ConfigError,
    RunConfig,
    build_config,
    deep_merge,
    load_config_file,
    preset_changes,
    stable_hash,
)

__all__ = ["GridSpec", "StrategySpec", "ModelSpec", "Cell", "load_grid", "expand_grid",
           "deep_overrides", "cell_run_id", "load_sweep_registry"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class StrategySpec(_Strict):
    """One strategy of the grid: fixed ``params`` and a ``grid`` of values per param (every
    combination is a setting of its own)."""

    name: str
    params: dict[str, Any] = Field(default_factory=dict, description="fixed strategy.params")
    grid: dict[str, list[Any]] = Field(
        default_factory=dict, description="param -> values; the product is the hyper-parameter axis"
    )

    @field_validator("grid")
    @classmethod
    def _non_empty(cls, grid: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in grid.items():
            if not values:
                raise ValueError(f"grid.{key}: expected a non-empty list of values")
        return grid

    def settings(self) -> list[dict[str, Any]]:
        """Every params mapping of this strategy (fixed params plus one grid combination)."""
        keys = sorted(self.grid)
        return [{**self.params, **dict(zip(keys, combo))}
                for combo in itertools.product(*(self.grid[k] for k in keys))]


class ModelSpec(_Strict):
    name: str
    options: dict[str, Any] = Field(default_factory=dict)


class GridSpec(_Strict):
    """A sweep grid (``uncle-bench sweep GRID.yaml``)."""

    models: list[ModelSpec | str] = Field(min_length=1)
    strategies: list[StrategySpec | str] = Field(min_length=1)
    sequences: list[str] = Field(min_length=1)
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    preset: str | None = None
    config: dict[str, Any] = Field(default_factory=dict, description="base configuration mapping")
    config_file: str | None = Field(default=None, description="base YAML/JSON config file")
    set: list[str] = Field(default_factory=list, description="--set items for every cell")
    num_threads: int = Field(default=1, ge=1, description="torch threads per task")
    workers: int | None = Field(default=None, ge=1, description="local worker processes")
    retries: int = Field(default=1, ge=0, description="retries of a failed task")
    gpus_per_task: float | None = Field(
        default=None, ge=0, description="GPUs per training task (Ray); default 1 if CUDA is there"
    )
    registry: str | None = Field(
        default=None, description="module:function returning the Registries (default: installed)"
    )

    def model_specs(self) -> list[ModelSpec]:
        return [ModelSpec(name=m) if isinstance(m, str) else m for m in self.models]

    def strategy_specs(self) -> list[StrategySpec]:
        return [StrategySpec(name=s) if isinstance(s, str) else s for s in self.strategies]


def load_grid(path: str | os.PathLike) -> GridSpec:
    """Read and validate a grid file; errors name the file and the field."""
    data = load_config_file(path)
    try:
        grid = GridSpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError("\n".join([f"invalid sweep grid {path}:", *validation_lines(exc)])) from None
    if grid.config_file is not None and not Path(grid.config_file).is_absolute():
        grid.config_file = str((Path(path).parent / grid.config_file).resolve())
    return grid


@dataclass
class Cell:
    """One run of the grid."""

    index: int
    config: RunConfig
    datasets: list[str]
    run_id: str

    @property
    def label(self) -> str:
        return (f"{self.config.model.name}/{self.config.strategy.name}{self.setting}/"
                f"{self.config.sequence}/seed{self.config.seed}")

    @property
    def setting(self) -> str:
        """The strategy's params as ``[k=v,...]`` (sorted; empty without params)."""
        params = self.config.strategy.params
        return "" if not params else "[" + ",".join(f"{k}={v}" for k, v in sorted(params.items())) + "]"


def load_sweep_registry(spec: str | None) -> Registries:
    """``None``: the installed plugins (:func:`get_registry`); ``"module:function"``: what that
    function returns (for tests and private plugin sets)."""
    from uncle_bench.core.loader import get_registry

    if spec is None:
        return get_registry()
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ConfigError(f"registry {spec!r}: expected module:function")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"registry {spec!r}: cannot be imported ({exc})") from None
    registry = factory()
    if not isinstance(registry, Registries):
        raise ConfigError(f"registry {spec!r} returned {type(registry).__name__}, not Registries")
    return registry


def cell_run_id(config: RunConfig, num_threads: int) -> str:
    """A run id that only this configuration (and thread count and device) maps to."""
    digest = stable_hash({"config": config.identity(), "num_threads": num_threads,
                          "device": config.device})
    return str(uuid.UUID(digest[:32]))


def custom_run(config: RunConfig) -> RunConfig:
    """``config`` without its preset label (a custom run: preset null), every value kept."""
    return RunConfig.model_validate({**config.model_dump(mode="json"), "preset": None})


def expand_grid(grid: GridSpec, registry: Registries) -> list[Cell]:
    """Every cell of ``grid`` as a validated :class:`RunConfig`, in grid order (models, then
    strategies and their settings, sequences, seeds). A cell whose base ``config``,
    ``config_file`` or ``set`` items change a setting of the grid's ``preset`` that can change a
    value (:func:`~uncle_bench.engine.config.preset_changes`) is a custom run, preset null, as
    the bundle rules have it (``leaderboard/selection.yaml``'s ``eval.validation``)."""
    cells: list[Cell] = []
    seen: set[str] = set()
    for model in grid.model_specs():
        for strategy in grid.strategy_specs():
            for params in strategy.settings():
                for sequence in grid.sequences:
                    for seed in grid.seeds:
                        overrides = deep_overrides(grid, model, strategy.name, params, sequence, seed)
                        config = build_config(preset=grid.preset, config_file=grid.config_file,
                                              overrides=overrides, set_items=grid.set)
                        if preset_changes(config):
                            config = custom_run(config)
                        datasets = list(registry.sequence(config.sequence))
                        registry.model(config.model.name)
                        registry.strategy(config.strategy.name)
                        run_id = cell_run_id(config, grid.num_threads)
                        if run_id in seen:
                            continue  # the same cell twice in the grid
                        seen.add(run_id)
                        cells.append(Cell(len(cells), config, datasets, run_id))
    return cells


def deep_overrides(grid: GridSpec, model: ModelSpec, strategy: str, params: Mapping[str, Any],
                   sequence: str, seed: int) -> dict[str, Any]:
    """The configuration mapping of one cell: the grid's base ``config`` with the cell's model,
    strategy, sequence, seed and thread count merged in."""
    cell = {"model": {"name": model.name, **({"options": model.options} if model.options else {})},
            "strategy": {"name": strategy, "params": dict(params)},
            "sequence": sequence, "seed": seed, "num_threads": grid.num_threads}
    return deep_merge(grid.config, cell)
