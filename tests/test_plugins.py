"""Plugin loading: built-ins through entry points, third-party plugins, failures, duplicates."""

from __future__ import annotations

import inspect
import re
import tomllib

import pytest

from uncle_bench.core import hookspecs
from uncle_bench.plugins import (
    HARNESS_DISTRIBUTION,
    DuplicateNameError,
    PluginLoadError,
    UnknownNameError,
    load_registry,
)

THIRD_PARTY = """
from uncle_bench import hookimpl
from uncle_bench.interfaces import CLStrategy, StrategyParams

class MyParams(StrategyParams):
    strength: float = 0.5

class MyMethod(CLStrategy):
    name = "my-method"
    Params = MyParams

@hookimpl
def uncle_bench_register_strategies(register):
    register("my-method", MyMethod, "a third-party strategy")
"""


def test_builtins_load_through_entry_points():
    registry = load_registry(strict=True)
    assert "scaffold-unet" in registry.names("models")
    assert "finetune" in registry.names("strategies")
    assert {"synthetic-nyu_v2", "synthetic-kitti"} <= set(registry.names("datasets"))
    assert registry.sequence("synthetic-nyu_v2-scannet-void") == [
        "synthetic-nyu_v2", "synthetic-scannet", "synthetic-void",
    ]
    builtin = {src for src in registry.plugins if src.distribution == HARNESS_DISTRIBUTION}
    assert {src.entry_point for src in builtin} >= {"builtin-models", "builtin-strategies",
                                                    "builtin-datasets", "builtin-sequences"}
    for kind in ("models", "datasets", "sequences"):
        for name in registry.names(kind):
            assert registry.entry(kind, name).source.distribution == HARNESS_DISTRIBUTION
    for name in ("finetune", "ewc", "lwf", "replay", "cmp", "ancl"):
        assert registry.entry("strategies", name).source.distribution == HARNESS_DISTRIBUTION
    assert not registry.failures


def test_third_party_plugin_is_found_like_a_pip_install(install_fake_plugin):
    install_fake_plugin("mymethod-plugin", "1.2.3", "mymethod_plugin", THIRD_PARTY)
    registry = load_registry(strict=True)
    entry = registry.entry("strategies", "my-method")
    assert entry.source.distribution == "mymethod-plugin"
    assert entry.source.version == "1.2.3"
    assert entry.obj.Params().strength == 0.5
    assert registry.registered_by(entry.source) == {"strategies": ["my-method"]}
    # built-ins come first and are still there
    assert registry.plugins[0].distribution == HARNESS_DISTRIBUTION
    assert "finetune" in registry.names("strategies")


def test_broken_plugin_is_reported_and_does_not_take_others_down(install_fake_plugin):
    install_fake_plugin("broken-plugin", "0.1", "broken_plugin", "raise ImportError('no numpy2')\n")
    install_fake_plugin("mymethod-plugin", "1.2.3", "mymethod_plugin", THIRD_PARTY)
    with pytest.warns(UserWarning, match="broken-plugin"):
        registry = load_registry()
    assert [f.source.distribution for f in registry.failures] == ["broken-plugin"]
    assert "no numpy2" in str(registry.failures[0])
    assert "my-method" in registry.names("strategies")
    assert "finetune" in registry.names("strategies")
    with pytest.raises(PluginLoadError, match="broken-plugin"):
        load_registry(strict=True)


def test_plugin_whose_hook_raises_leaves_no_partial_registration(install_fake_plugin):
    bad = """
from uncle_bench import hookimpl

@hookimpl
def uncle_bench_register_sequences(register):
    register("half-seq", ["synthetic-kitti", "synthetic-waymo"])
    raise RuntimeError("boom in register")
"""
    install_fake_plugin("half-plugin", "0.2", "half_plugin", bad)
    with pytest.warns(UserWarning, match="half-plugin"):
        registry = load_registry()
    assert "half-seq" not in registry.names("sequences")
    assert "boom in register" in str(registry.failures[0])


def test_registering_a_wrong_type_is_an_error_naming_the_plugin(install_fake_plugin):
    bad = """
from uncle_bench import hookimpl

@hookimpl
def uncle_bench_register_strategies(register):
    register("not-a-class", object())
"""
    install_fake_plugin("wrongtype-plugin", "0.3", "wrongtype_plugin", bad)
    with pytest.raises(PluginLoadError, match=r"wrongtype-plugin.*CLStrategy subclass"):
        load_registry(strict=True)


def test_duplicate_name_raises_in_strict_mode(install_fake_plugin):
    dup = THIRD_PARTY.replace('"my-method", MyMethod', '"finetune", MyMethod')
    install_fake_plugin("dup-plugin", "9.9", "dup_plugin", dup)
    with pytest.raises(DuplicateNameError, match="dup-plugin 9.9"):
        load_registry(strict=True)


def test_unknown_name_suggests_close_matches():
    registry = load_registry()
    with pytest.raises(UnknownNameError, match=r"Did you mean 'finetune'"):
        registry.strategy("finetun")
    with pytest.raises(UnknownNameError, match=r"unknown sequence 'synthetic-nyu_v2-scanet-void'.*Did you mean 'synthetic-nyu_v2-scannet-void'"):
        registry.sequence("synthetic-nyu_v2-scanet-void")
    with pytest.raises(UnknownNameError, match="unknown model 'zzz'. Known: "):
        registry.model("zzz")


def test_every_hookspec_is_documented_and_implemented_by_a_builtin():
    specs = [n for n, f in inspect.getmembers(hookspecs, inspect.isfunction) if n.startswith("uncle_bench_")]
    assert len(specs) == 5
    registry = load_registry(strict=True)
    for name in specs:
        doc = inspect.getdoc(getattr(hookspecs, name)) or ""
        assert ":param register:" in doc and ":return:" in doc, name
        kind = name.removeprefix("uncle_bench_register_")
        assert registry.names(kind), f"no built-in implements {name}"


def test_pyproject_lists_every_plugin_package(repo_root):
    data = tomllib.loads((repo_root / "pyproject.toml").read_text())
    listed = set(data["tool"]["setuptools"]["packages"])
    found = set()
    for init in (repo_root / "plugins").rglob("__init__.py"):
        if "examples" in init.relative_to(repo_root / "plugins").parts:
            continue  # plugins/examples/ holds separate pip packages with their own pyproject
        rel = init.parent.relative_to(repo_root / "plugins")
        found.add(".".join(["uncle_bench_plugins", *rel.parts]))
    for init in (repo_root / "uncle_bench").rglob("__init__.py"):
        rel = init.parent.relative_to(repo_root)
        found.add(".".join(rel.parts))
    assert found <= listed, f"packages missing from pyproject: {sorted(found - listed)}"
    eps = data["project"]["entry-points"]["uncle_bench"]
    assert all(re.match(r"uncle_bench_plugins\.", v) for v in eps.values())
