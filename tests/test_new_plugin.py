"""``uncle-bench new-plugin``: the package it writes (files, pyproject, README order, imports), its
refusals, and, end to end in a clean virtual environment, install then test as the README says."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

import uncle_bench
from uncle_bench.api.new_plugin import NewPluginError, new_plugin, plugin_names
from uncle_bench.cli import app

runner = CliRunner()

FILES = ["README.md", "pyproject.toml", "src/uncle_bench_si/__init__.py", "tests/conftest.py",
         "tests/test_si.py"]


def _tree(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def test_the_package_has_its_files_and_a_pyproject_with_build_system_layout_and_entry_point(
        tmp_path):
    folder = new_plugin("si", "strategy", tmp_path)
    assert folder == tmp_path / "si" and _tree(folder) == FILES
    project = tomllib.loads((folder / "pyproject.toml").read_text())
    assert project["build-system"] == {"requires": ["setuptools>=68", "wheel"],
                                       "build-backend": "setuptools.build_meta"}
    meta = project["project"]
    assert meta["name"] == "uncle-bench-si"
    assert meta["dependencies"] == [f"uncle-bench>={uncle_bench.__version__}"]
    assert meta["entry-points"] == {"uncle_bench": {"si": "uncle_bench_si"}}
    assert meta["optional-dependencies"]["test"] == ["pytest>=7.4"]
    assert project["tool"]["setuptools"]["packages"]["find"] == {"where": ["src"]}
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "uncle_bench_si.__version__"}
    # how to satisfy the dependency before a release is said next to it
    assert "pip install -e /path/to/uncle-bench" in (folder / "pyproject.toml").read_text()


def test_the_module_registers_a_strategy_named_si_and_imports_only_the_public_api(tmp_path):
    folder = new_plugin("si", "strategy", tmp_path)
    module = ast.parse((folder / "src/uncle_bench_si/__init__.py").read_text())
    classes = {n.name: n for n in module.body if isinstance(n, ast.ClassDef)}
    assert set(classes) == {"Si", "SiParams"}
    assigned = {t.id: n.value for n in classes["Si"].body if isinstance(n, ast.Assign)
                for t in n.targets if isinstance(t, ast.Name)}
    assert ast.literal_eval(assigned["name"]) == "si"
    assert [f.name for f in module.body if isinstance(f, ast.FunctionDef)] == [
        "uncle_bench_register_strategies"]
    for path in ("src/uncle_bench_si/__init__.py", "tests/test_si.py", "tests/conftest.py"):
        tree = ast.parse((folder / path).read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        ours = {m for m in imported if m.split(".")[0] == "uncle_bench"}
        assert ours <= {"uncle_bench.api", "uncle_bench.api.testing"}, (path, ours)
    tests = ast.parse((folder / "tests/test_si.py").read_text())
    called = {n.func.id for n in ast.walk(tests)
              if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    assert {"check_strategy", "run_tiny", "make_context"} <= called


def test_the_readme_says_install_uncle_bench_then_the_plugin_then_test(tmp_path):
    readme = (new_plugin("si", "strategy", tmp_path) / "README.md").read_text()
    order = [readme.index(s) for s in ("pip install -e /path/to/uncle-bench", "python -m build",
                                       'pip install -e "./si[test]"', "python -m pytest si")]
    assert order == sorted(order)
    assert "uncle-bench>=" in readme and "download.pytorch.org/whl/cpu" in readme


def test_names_are_normalised_to_distribution_module_and_class():
    names = plugin_names("My-Method")
    assert (names.name, names.distribution, names.module, names.class_name) == (
        "my_method", "uncle-bench-my-method", "uncle_bench_my_method", "MyMethod")
    assert plugin_names("uncle-bench-si").name == "si"
    assert plugin_names(" SI ").module == "uncle_bench_si"


@pytest.mark.parametrize("bad", ["2si", "si!", "", "-", "class", "uncle_bench_", "sí"])
def test_a_name_that_is_no_identifier_is_refused_naming_it(tmp_path, bad):
    with pytest.raises(NewPluginError, match="^" + re.escape(f"NAME {bad!r} is not a plugin name: ")
                       + r".*e\.g\. si or my_method"):
        new_plugin(bad, "strategy", tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_an_existing_folder_is_refused_and_left_as_it_was(tmp_path):
    (tmp_path / "si").mkdir()
    (tmp_path / "si" / "notes.txt").write_text("mine")
    with pytest.raises(NewPluginError, match=r"folder '.*/si' already exists; new-plugin does not "
                       "overwrite"):
        new_plugin("si", "strategy", tmp_path)
    assert _tree(tmp_path) == ["si/notes.txt"] and (tmp_path / "si/notes.txt").read_text() == "mine"


def test_an_unknown_kind_a_taken_name_and_a_missing_out_folder_are_refused(tmp_path):
    with pytest.raises(NewPluginError, match=r"^--kind 'optimizer' is not a kind of plugin "
                       "new-plugin writes; expected one of: strategy"):
        new_plugin("si", "optimizer", tmp_path)
    with pytest.raises(NewPluginError, match=r"^NAME 'EWC': a strategy named 'ewc' is already "
                       r"registered \(`uncle-bench ls strategies`\)"):
        new_plugin("EWC", "strategy", tmp_path, taken=["ewc", "lwf"])
    with pytest.raises(NewPluginError, match=r"^--out '.*/nowhere' is not an existing folder"):
        new_plugin("si", "strategy", tmp_path / "nowhere")
    assert list(tmp_path.iterdir()) == []


def test_a_failed_write_leaves_no_folder_behind(tmp_path, monkeypatch):
    write_text = Path.write_text

    def failing(self, *args, **kwargs):
        if self.name == "conftest.py":
            raise OSError("No space left on device")
        return write_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", failing)
    with pytest.raises(OSError, match="No space left"):
        new_plugin("si", "strategy", tmp_path)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    assert _tree(new_plugin("si", "strategy", tmp_path)) == FILES


def test_the_command_writes_the_package_and_prints_install_then_test(tmp_path):
    out = runner.invoke(app, ["new-plugin", "si", "--kind", "strategy", "--out", str(tmp_path)])
    assert out.exit_code == 0, out.output
    assert _tree(tmp_path / "si") == FILES
    lines = out.stdout.splitlines()
    assert lines[0] == (f"wrote {tmp_path}/si/: distribution uncle-bench-si, module "
                        "uncle_bench_si, strategy 'si'")
    assert lines[-2:] == [f"  pip install -e '{tmp_path}/si[test]'",
                          f"  python -m pytest {tmp_path}/si"]


def test_the_command_refuses_with_one_error_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    taken = runner.invoke(app, ["new-plugin", "ewc"])  # the built-in has the name
    assert taken.exit_code == 2
    assert taken.stderr == ("error: NAME 'ewc': a strategy named 'ewc' is already registered "
                            "(`uncle-bench ls strategies`); a plugin's 'ewc' would be dropped or "
                            "clash, so choose another NAME\n")
    kind = runner.invoke(app, ["new-plugin", "si", "--kind", "optimizer"])
    assert kind.exit_code == 2 and kind.stderr.count("\n") == 1
    assert "--kind 'optimizer'" in kind.stderr and "expected one of: strategy" in kind.stderr
    assert runner.invoke(app, ["new-plugin", "si"]).exit_code == 0
    assert "pip install -e './s2[test]'" in runner.invoke(app, ["new-plugin", "s2"]).stdout
    again = runner.invoke(app, ["new-plugin", "si"])
    assert again.exit_code == 2 and "folder 'si' already exists" in again.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s2", "si"]


def _run(command: list[str], cwd: Path, env: dict[str, str], what: str) -> str:
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=1800)
    output = done.stdout + done.stderr
    assert done.returncode == 0, f"{what} failed (exit {done.returncode}):\n{output[-4000:]}"
    return output


@pytest.mark.slow
def test_new_plugin_then_pip_install_then_pytest_passes_in_a_clean_venv(tmp_path, repo_root):
    """What a researcher does: a fresh venv, torch, uncle-bench (a non-editable install of a copy
    of this checkout, so the templates must ship as package data), ``uncle-bench new-plugin si``,
    ``pip install ./si[test]``, ``pytest si``. torch is the running environment's version (here
    the CPU wheel the machine's pip configuration serves); ``UNCLE_BENCH_TORCH_INDEX`` names
    another index, as for scripts/setup.sh. ``--no-compile`` only saves time."""
    import torch

    start = time.perf_counter()
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    source = tmp_path / "uncle-bench"
    source.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "*.pyc")
    shutil.copy2(repo_root / "pyproject.toml", source)
    shutil.copy2(repo_root / "README.md", source)
    for package in ("uncle_bench", "plugins", "leaderboard"):
        shutil.copytree(repo_root / package, source / package, ignore=ignore)
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], tmp_path, env, "python -m venv")
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", "--no-compile"]
    index = os.environ.get("UNCLE_BENCH_TORCH_INDEX")
    _run(pip + (["--index-url", index] if index else []) + [f"torch=={torch.__version__}"],
         tmp_path, env, "pip install torch")
    _run(pip + [str(source)], tmp_path, env, "pip install uncle-bench")
    _run([str(venv / "bin" / "uncle-bench"), "new-plugin", "si", "--kind", "strategy"], tmp_path,
         env, "uncle-bench new-plugin")
    _run(pip + ["./si[test]"], tmp_path, env, "pip install ./si[test]")
    listed = _run([str(venv / "bin" / "uncle-bench"), "plugins"], tmp_path, env, "plugins")
    assert "uncle-bench-si 0.1.0" in listed and "strategies: si" in listed
    tested = _run([str(venv / "bin" / "python"), "-m", "pytest", "-q", "-p", "no:cacheprovider",
                   "si"], tmp_path, env, "pytest si")
    assert "5 passed" in tested, tested[-2000:]
    print(f"clean venv, install, new-plugin, pytest: {time.perf_counter() - start:.0f} s")
