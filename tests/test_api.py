"""The public plugin API: what it exports, the promises it keeps to older plugins, and the typed
stage context."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import torch

import uncle_bench.api as api
from fake_datasets import FakeA, FakeB


def test_every_exported_name_exists():
    missing = [name for name in api.__all__ if not hasattr(api, name)]
    assert not missing
    assert api.API_VERSION.count(".") == 1


def test_documented_old_imports_keep_working():
    from uncle_bench import hookimpl
    from uncle_bench.interfaces import CLStrategy, DatasetAdapter, DepthModel, StrategyParams
    from uncle_bench.plugins import load_registry

    assert hookimpl is api.hookimpl
    assert (CLStrategy, DatasetAdapter, DepthModel, StrategyParams) == (
        api.CLStrategy, api.DatasetAdapter, api.DepthModel, api.StrategyParams)
    assert "finetune" in load_registry(strict=True).names("strategies")


def test_builtin_plugins_import_only_the_public_api(repo_root: Path):
    offenders = []
    for path in (repo_root / "plugins").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                if name.split(".")[0] == "uncle_bench" and not (
                    name == "uncle_bench.api" or name.startswith("uncle_bench.api.")
                ):
                    offenders.append(f"{path.relative_to(repo_root)}: {name}")
    assert not offenders, offenders


def _context(progress):
    return api.StageContext(
        stage=1, model=None, dataset=FakeA(None, {"num_train": 8}), previous=[],
        device=torch.device("cpu"), seed=0, batch_size=4, loss_fn=None,
        make_optimizer=None, make_batch=api.make_batch, progress=progress,
    )


def test_progress_takes_its_documented_positional_arguments():
    calls = []

    def tqdm_like(iterable=None, **kw):  # keyword-only, like tqdm's desc/total
        calls.append(kw)
        return iterable

    ctx = _context(tqdm_like)
    assert list(ctx.progress([1, 2], "fisher", 2)) == [1, 2]
    assert calls == [{"desc": "fisher", "total": 2}]
    quiet = _context(None)
    assert list(quiet.progress([3, 4], "fisher", 2)) == [3, 4]
    bar = quiet.progress(None, "steps", 5)
    bar.update(1), bar.set_postfix(loss="1"), bar.close()


def test_context_built_from_a_config_gets_typed_schedule_and_crop():
    from uncle_bench.engine.config import build_config

    config = build_config(preset="smoke", overrides={"model": "scaffold-unet",
                                                     "sequence": "synthetic-nyu_v2-scannet-void"})
    ctx = api.StageContext(
        stage=1, model=None, dataset=FakeB(None, {"num_train": 8}), previous=[],
        device=torch.device("cpu"), seed=0, batch_size=4, loss_fn=None, make_optimizer=None,
        make_batch=api.make_batch, config=config,
    )
    assert ctx.lr_at(0) == config.train.lr_at_step(0, 2)
    other = FakeA(None, {})
    assert ctx.train_crop(other) == api.resolve_crop(other, config.train.crop) == other.train_crop


def test_strategy_params_fail_field_by_field():
    class Mine(api.CLStrategy):
        name = "mine"

        class Params(api.StrategyParams):
            strength: float = 1.0

    with pytest.raises(api.OptionsError, match=r"strategy 'mine'.*\n  strategy\.params\.strength: "
                                               r"Input should be a valid number.*'abc'"):
        Mine({"strength": "abc"})
    assert Mine({"strength": 2}).params.strength == 2.0


def test_registries_from_objects_check_types_and_suggest_names():
    registry = api.Registries.from_objects(datasets={"fake-a": FakeA, "fake-b": FakeB},
                                           sequences={"ab": ["fake-a", "fake-b"]})
    assert registry.sequence("ab") == ["fake-a", "fake-b"]
    assert registry.datasets.names() == ["fake-a", "fake-b"]
    with pytest.raises(api.UnknownNameError, match=r"unknown dataset 'fake-c'\. Did you mean"):
        registry.dataset("fake-c")
    with pytest.raises(api.PluginError, match="strategy 'x' must be a CLStrategy subclass"):
        api.Registries.from_objects(strategies={"x": object})
    with pytest.raises(api.PluginError, match="at least two dataset names"):
        api.Registries.from_objects(sequences={"one": ["fake-a"]})
