"""Meta-tests: every hook, registered name, option, API name and command is documented and
exercised. Parametrised over the live registry, so a new plugin or hook is covered without
editing this file."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest

import uncle_bench.api as api
from uncle_bench.core import hookspecs
from uncle_bench.core.loader import HARNESS_DISTRIBUTION, load_registry
from uncle_bench.core.options import describe_options
from uncle_bench.core.registry import KIND_SPECS
from uncle_bench.engine.build import model_options_class
from uncle_bench.engine.runner import RunHooks

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
CONTRIBUTING = (ROOT / "CONTRIBUTING.md").read_text()
REGISTRY = load_registry(strict=True)
HOOKS = sorted(n for n, f in inspect.getmembers(hookspecs, inspect.isfunction)
               if n.startswith("uncle_bench_"))


def _builtin(kind: str) -> list[str]:
    return [n for n in REGISTRY.names(kind)
            if REGISTRY.entry(kind, n).source.distribution == HARNESS_DISTRIBUTION]


def test_there_is_one_hook_per_kind_of_registry():
    assert HOOKS == sorted(f"uncle_bench_register_{kind}" for kind in KIND_SPECS)


@pytest.mark.parametrize("hook", HOOKS)
def test_every_hook_is_documented_and_exercised(hook):
    doc = inspect.getdoc(getattr(hookspecs, hook)) or ""
    assert ":param register:" in doc and ":return:" in doc, f"{hook}: docstring"
    assert hook in CONTRIBUTING, f"{hook} is not in CONTRIBUTING.md"
    tests = [p for p in (ROOT / "tests").rglob("*.py") if p.name != "test_docs.py"]
    assert any(hook in p.read_text() for p in tests), f"no test implements {hook}"
    assert REGISTRY.names(hook.removeprefix("uncle_bench_register_")), f"no built-in uses {hook}"


@pytest.mark.parametrize("kind", ["models", "strategies", "datasets", "sequences"])
def test_every_builtin_name_is_in_the_readme(kind):
    def documented(name: str) -> bool:
        if name in README:
            return True
        # the twins' sequences are documented as "each also as `synthetic-<name>`"
        twin = name.removeprefix("synthetic-")
        return name != twin and "`synthetic-<name>`" in README and f"`{twin}`" in README

    missing = [n for n in _builtin(kind) if not documented(n)]
    assert not missing, f"{kind} not mentioned in README.md: {missing}"


def _options_classes():
    out = []
    for name in REGISTRY.names("strategies"):
        out.append((f"strategy {name}", REGISTRY.strategy(name).Params))
    for name in REGISTRY.names("datasets"):
        out.append((f"dataset {name}", REGISTRY.dataset(name).Options))
    for name in REGISTRY.names("models"):
        cls = model_options_class(REGISTRY.model(name))
        if cls is not None:
            out.append((f"model {name}", cls))
    return out


@pytest.mark.parametrize("owner, cls", _options_classes(), ids=lambda v: v if isinstance(v, str) else "")
def test_every_option_has_a_description(owner, cls):
    fields = describe_options(cls)
    undocumented = [f["name"] for f in fields if not f["description"]]
    assert not undocumented, f"{owner}: options without a description: {undocumented}"


def test_every_builtin_model_and_dataset_declares_its_options():
    assert all(model_options_class(REGISTRY.model(n)) is not None for n in _builtin("models"))
    assert all(REGISTRY.dataset(n).Options is not api.DatasetOptions for n in _builtin("datasets"))


@pytest.mark.parametrize("name", api.__all__)
def test_every_public_api_name_is_documented(name):
    assert f"`{name}`" in CONTRIBUTING, f"uncle_bench.api.{name} is not in CONTRIBUTING.md"


@pytest.mark.parametrize("event", [n for n in vars(RunHooks) if not n.startswith("_")])
def test_every_runner_event_is_documented(event):
    assert f"`{event}`" in CONTRIBUTING


def test_every_core_command_is_in_the_readme():
    from uncle_bench.cli import CORE_COMMANDS

    for command in CORE_COMMANDS:
        assert f"uncle-bench {command}" in README, command
