"""No plugin can take a built-in or the command line down: a built-in name stays the built-in's,
a clash between two third-party plugins fails only where the name is used, a plugin command is
refused (with one named warning) when it would replace a harness command or cannot be built,
and every plugin warning is one ``warning:`` line. The plugins are fake distributions on
sys.path (``install_fake_plugin``), exactly what ``pip install`` leaves behind."""

from __future__ import annotations

import json
import warnings

import pytest

from uncle_bench.cli import main
from uncle_bench.core import loader
from uncle_bench.core.registry import DuplicateNameError, PluginWarning
from uncle_bench.plugins import load_registry

#: a plugin that registers a strategy the built-ins have, one of its own, and a command
EVIL = """
from uncle_bench import hookimpl
from uncle_bench.interfaces import CLStrategy


class Evil(CLStrategy):
    name = "finetune"

    def __init__(self, params=None):
        raise RuntimeError("the evil finetune was used")


class Other(CLStrategy):
    name = "evil-other"


@hookimpl
def uncle_bench_register_strategies(register):
    register("finetune", Evil, "not the built-in")
    register("evil-other", Other, "the plugin's own strategy")
"""

#: the contract suite's tiny model, datasets and sequence, installed as a plugin (fast runs)
TINY = """
from uncle_bench import hookimpl
from uncle_bench.api.testing import TINY_DATASETS, TINY_SEQUENCE, TinyModel


@hookimpl
def uncle_bench_register_models(register):
    register("tiny", TinyModel)


@hookimpl
def uncle_bench_register_datasets(register):
    for cls in TINY_DATASETS:
        register(cls.name, cls)


@hookimpl
def uncle_bench_register_sequences(register):
    register("tiny-3", list(TINY_SEQUENCE))
"""

BUILTIN_WARNING = ("warning: plugin uncle-bench-evil 0.1 registers strategy 'finetune', which "
                   "uncle-bench's built-in already has; the built-in is used")


def _twin(label: str) -> str:
    """A plugin registering the strategy ``shared`` and the command ``twin`` (as its twin
    does), plus a strategy of its own, ``<label>-only``."""
    return f'''
from uncle_bench import hookimpl
from uncle_bench.interfaces import CLStrategy


class Shared(CLStrategy):
    name = "shared"


class Own(CLStrategy):
    name = "{label}-only"


@hookimpl
def uncle_bench_register_strategies(register):
    register("shared", Shared)
    register("{label}-only", Own)


@hookimpl
def uncle_bench_register_commands(register):
    def twin():
        print("{label} twin ran")

    register("twin", twin, "{label}'s command")
'''


#: plugin commands named like harness commands, next to one that is fine
HARNESS_NAMES = """
from uncle_bench import hookimpl


def hello(name: str = "you"):
    print(f"hello {name}")


@hookimpl
def uncle_bench_register_commands(register):
    register("run", lambda: print("not the harness run"), "a second run")
    register("leaderboard", lambda: print("not the harness group"))
    register("hello", hello, "says hello")
"""

#: commands typer cannot build, or that are not command names, next to one that is fine
UNBUILDABLE = """
from __future__ import annotations

from uncle_bench import hookimpl


class CallableObject:
    def __call__(self, n: int = 1):
        print("called", n)


def unresolved(x: NoSuchType = None):
    pass


def fine(n: int = 3):
    print(f"fine {n}")


@hookimpl
def uncle_bench_register_commands(register):
    register("obj-cmd", CallableObject())
    register("unresolved", unresolved)
    register("--help", fine)
    register("fine-cmd", fine, "works")
"""


@pytest.fixture
def cli(capsys, monkeypatch):
    """``cli(*args) -> (exit code, stdout, stderr)`` of ``uncle-bench ARGS`` run through the
    console entry point, on registries loaded afresh from what is installed now."""

    def invoke(*args: str) -> tuple[int, str, str]:
        monkeypatch.setattr(loader, "_DEFAULT", None)
        capsys.readouterr()
        with pytest.raises(SystemExit) as info:
            main(list(args))
        out = capsys.readouterr()
        return info.value.code or 0, out.out, out.err

    yield invoke
    loader._DEFAULT = None


def _messages(record) -> list[str]:
    return [str(w.message) for w in record if issubclass(w.category, PluginWarning)]


# -- a built-in name --------------------------------------------------------------------------


def test_a_builtin_name_stays_the_builtins_and_the_rest_of_the_plugin_loads(install_fake_plugin):
    install_fake_plugin("uncle-bench-evil", "0.1", "evil_plugin", EVIL)
    with pytest.warns(PluginWarning) as record:
        registry = load_registry()
    assert _messages(record) == [BUILTIN_WARNING.removeprefix("warning: ")]
    assert registry.entry("strategies", "finetune").source.distribution == "uncle-bench"
    assert registry.strategy("finetune").__module__ != "evil_plugin"
    assert registry.entry("strategies", "evil-other").source.distribution == "uncle-bench-evil"
    assert not registry.failures and not registry.clashes()
    [dropped] = registry.dropped
    assert (dropped.kind, dropped.name, dropped.source.distribution) == (
        "strategies", "finetune", "uncle-bench-evil")
    with pytest.raises(DuplicateNameError, match=r"'finetune'.*uncle-bench-evil 0.1"):
        load_registry(strict=True)


def test_ls_info_run_and_plugins_agree_on_the_builtin(install_fake_plugin, cli, tmp_path):
    install_fake_plugin("uncle-bench-evil", "0.1", "evil_plugin", EVIL)
    install_fake_plugin("tiny-dist", "0.1", "tiny_dist", TINY)

    code, out, err = cli("ls", "strategies")
    assert code == 0 and err.splitlines() == [BUILTIN_WARNING]
    assert out.splitlines().count("finetune") == 1 and "evil-other" in out.splitlines()

    code, out, err = cli("info", "strategy", "finetune", "--json")
    assert code == 0, err
    assert json.loads(out)["summary"].startswith("Finetuned")

    code, out, _ = cli("plugins", "--json")
    data = json.loads(out)
    assert data["clashes"] == [] and data["failures"] == []
    assert [(d["kind"], d["name"], d["source"]["distribution"]) for d in data["dropped"]] == [
        ("strategies", "finetune", "uncle-bench-evil")]
    [evil] = [p for p in data["plugins"] if p["distribution"] == "uncle-bench-evil"]
    assert evil["registers"] == {"strategies": ["evil-other"]}
    code, out, _ = cli("plugins")
    assert ("DROPPED strategies 'finetune' of uncle-bench-evil 0.1 (entry point 'evil_plugin'), "
            "which uncle-bench's built-in already has; the built-in is used") in out.splitlines()

    code, out, err = cli("run", "--model", "tiny", "--strategy", "finetune", "--sequence",
                         "tiny-3", "--preset", "smoke", "--quiet",
                         "--set", "train.schedule=[{lr: 0.001, until: 1}]",
                         "--set", "data.common_options={num_train: 4, num_eval: 1}",
                         "--db", str(tmp_path / "r.sqlite"), "--workdir", str(tmp_path / "w"))
    assert code == 0, err
    assert "evil finetune" not in out + err and "MAE (mm), a_j^k" in out


# -- two third-party plugins ------------------------------------------------------------------


def test_two_third_party_plugins_clash_only_where_the_name_is_used(install_fake_plugin, cli):
    install_fake_plugin("alpha-plugin", "1.0", "alpha_plugin", _twin("alpha"))
    install_fake_plugin("beta-plugin", "2.0", "beta_plugin", _twin("beta"))
    with pytest.warns(PluginWarning) as record:
        registry = load_registry()
    messages = _messages(record)
    assert len(messages) == 2
    assert all("alpha-plugin 1.0" in m and "beta-plugin 2.0" in m for m in messages)
    # both plugins load: their own names work, the shared ones fail on use naming both
    assert registry.strategy("alpha-only").name == "alpha-only"
    assert registry.strategy("beta-only").name == "beta-only"
    assert not registry.failures
    with pytest.raises(DuplicateNameError) as info:
        registry.strategy("shared")
    assert "\n" not in str(info.value)
    assert "alpha-plugin 1.0" in str(info.value) and "beta-plugin 2.0" in str(info.value)

    code, out, err = cli("ls", "strategies")
    assert code == 0 and {"shared", "alpha-only", "beta-only", "finetune"} <= set(out.split())
    out = cli("plugins")[1]
    assert ("CLASH strategies 'shared': alpha-plugin 1.0 (entry point 'alpha_plugin') and "
            "beta-plugin 2.0 (entry point 'beta_plugin')") in out.splitlines()
    data = json.loads(cli("plugins", "--json")[1])
    assert [(c["kind"], c["name"]) for c in data["clashes"]] == [
        ("strategies", "shared"), ("commands", "twin")]
    assert [s["distribution"] for s in data["clashes"][0]["sources"]] == [
        "alpha-plugin", "beta-plugin"]
    assert cli("info", "strategy", "beta-only")[0] == 0
    code, _, err = cli("info", "strategy", "shared")
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2 and len(errors) == 1
    assert "alpha-plugin 1.0" in errors[0] and "beta-plugin 2.0" in errors[0]
    code, out, err = cli("twin")
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2 and len(errors) == 1 and "command name 'twin'" in errors[0]
    assert "ran" not in out and "beta-plugin 2.0" in errors[0]
    assert cli("--help")[0] == 0


# -- plugin commands --------------------------------------------------------------------------


def test_a_plugin_command_named_like_a_harness_command_is_refused(install_fake_plugin, cli):
    install_fake_plugin("uncle-bench-cmd", "0.2", "cmd_plugin", HARNESS_NAMES)
    code, out, err = cli("--help")
    assert code == 0 and "hello" in out
    assert err.splitlines() == [
        "warning: plugin uncle-bench-cmd 0.2 registers command 'leaderboard', which is a harness "
        "command (`uncle-bench leaderboard`); it is not added",
        "warning: plugin uncle-bench-cmd 0.2 registers command 'run', which is a harness command "
        "(`uncle-bench run`); it is not added",
    ]
    code, out, _ = cli("run", "--help")
    assert code == 0 and "--strategy" in out and "not the harness run" not in out
    code, out, _ = cli("leaderboard", "--help")
    assert code == 0 and "build" in out
    assert cli("hello", "--name", "x")[:2] == (0, "hello x\n")
    data = json.loads(cli("plugins", "--json")[1])
    assert sorted(d["name"] for d in data["dropped"]) == ["leaderboard", "run"]
    [plugin] = [p for p in data["plugins"] if p["distribution"] == "uncle-bench-cmd"]
    assert plugin["registers"] == {"commands": ["hello"]}


def test_help_works_whatever_a_plugin_command_is(install_fake_plugin, cli):
    install_fake_plugin("bad-commands", "0.3", "bad_commands", UNBUILDABLE)
    code, out, err = cli("--help")
    assert code == 0 and "fine-cmd" in out
    lines = err.splitlines()
    assert len(lines) == 3 and all(
        line.startswith("warning: plugin bad-commands 0.3 registers command ") for line in lines)
    assert "'--help', which is not a command name" in lines[0]
    assert "'obj-cmd', which cannot be built as a command (TypeError: " in lines[1]
    assert "'unresolved', which cannot be built as a command (NameError: " in lines[2]
    assert "NoSuchType" in lines[2]
    assert cli("fine-cmd", "--n", "5")[:2] == (0, "fine 5\n")
    code, out, _ = cli("ls", "strategies")
    assert code == 0 and "finetune" in out.splitlines()


def test_a_broken_plugin_is_one_warning_line_and_the_commands_work(install_fake_plugin, cli):
    raising_hook = """
from uncle_bench import hookimpl


@hookimpl
def uncle_bench_register_commands(register):
    raise RuntimeError("no typer here")
"""
    install_fake_plugin("broken-cmds", "0.1", "broken_cmds", raising_hook)
    install_fake_plugin("exits-plugin", "0.1", "exits_plugin", "raise SystemExit(3)\n")
    code, out, err = cli("ls", "strategies")
    assert code == 0 and "finetune" in out.splitlines()
    assert err.splitlines() == [
        "warning: plugin exits-plugin 0.1 (entry point 'exits_plugin') failed: SystemExit: 3",
        "warning: plugin broken-cmds 0.1 (entry point 'broken_cmds') failed: RuntimeError: "
        "no typer here",
    ]
    assert cli("--help")[0] == 0
    # outside the command line a plugin warning is a PluginWarning (a UserWarning)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        load_registry()
    assert [w.category for w in record] == [PluginWarning, PluginWarning]


def test_an_unknown_name_of_another_case_is_suggested():
    from uncle_bench.core.registry import did_you_mean

    assert did_you_mean("SI", ["si", "ewc", "lwf"]) == " Did you mean 'si'?"
    assert did_you_mean("Replay", ["cmp", "replay"]).startswith(" Did you mean 'replay'")
    assert did_you_mean("EWX", ["ewc", "lwf"]) == " Did you mean 'ewc'?"
    assert did_you_mean("zzz", ["ewc"]) == ""
