"""The suite's selection: every marker is registered and documented, the default selection is the
fast suite (no ``slow`` test), and CI (``.ci/run``) selects every marker and runs the example
plugin's own tests.

The selection checks run pytest in a fresh process on a probe file under the repository's own
configuration (``-c pyproject.toml``), so they see exactly what ``python -m pytest -q`` does.
"""

from __future__ import annotations

import ast
import os
import shlex
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTEST = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
DECLARED = dict(line.split(":", 1) for line in PYTEST["markers"])
CI = ROOT / ".ci" / "run"
PLUGIN_TESTS = "plugins/examples/uncle-bench-mas/tests"


def _collect(tmp_path: Path, source: str, *args: str) -> tuple[subprocess.CompletedProcess, list]:
    """Collect ``source`` (a test module) under the repository's pytest configuration; the node
    ids it selects. ``PYTEST_ADDOPTS`` of the calling shell is left out."""
    probe = tmp_path / "test_probe.py"
    probe.write_text(textwrap.dedent(source))
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-c", str(ROOT / "pyproject.toml"), "--rootdir",
         str(tmp_path), "-p", "no:cacheprovider", "--collect-only", "-q", *args, str(probe)],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
        env={k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"})
    selected = [line.split("::", 1)[1] for line in done.stdout.splitlines()
                if line.startswith("test_probe.py::")]
    return done, selected


def _probe_per_marker() -> str:
    """One test per declared marker, and one without a marker."""
    tests = [f"@pytest.mark.{name}\ndef test_{name}():\n    pass\n" for name in DECLARED]
    return "import pytest\n\n\ndef test_unmarked():\n    pass\n\n\n" + "\n\n".join(tests)


def _markers_used() -> dict[str, list[str]]:
    """``pytest.mark.NAME`` in the suite's files and the example plugin's: name -> where."""
    used: dict[str, list[str]] = {}
    for path in sorted([*(ROOT / "tests").glob("*.py"), *(ROOT / PLUGIN_TESTS).glob("*.py")]):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute)
                    and node.value.attr == "mark" and isinstance(node.value.value, ast.Name)
                    and node.value.value.id == "pytest"):
                used.setdefault(node.attr, []).append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return used


def test_markers_are_registered_and_documented_and_an_unknown_one_is_an_error(request, tmp_path):
    registered = {line.split(":", 1)[0].split("(", 1)[0].strip()
                  for line in request.config.getini("markers")}
    used = _markers_used()
    unknown = {name: where for name, where in used.items() if name not in registered}
    assert unknown == {}, f"markers not registered in pyproject.toml [tool.pytest.ini_options]: {unknown}"
    assert "slow" in DECLARED and set(DECLARED) <= set(used), f"unused: {set(DECLARED) - set(used)}"
    for name, description in DECLARED.items():
        assert name.isidentifier() and description.strip(), f"pyproject.toml marker {name!r}"
    done, selected = _collect(tmp_path, """
        import pytest

        @pytest.mark.not_a_registered_marker
        def test_marked():
            pass
    """)
    assert done.returncode != 0 and selected == []
    assert "'not_a_registered_marker' not found in `markers` configuration option" in (
        done.stdout + done.stderr)


def test_the_default_selection_leaves_out_the_slow_tests(tmp_path):
    done, selected = _collect(tmp_path, _probe_per_marker())
    assert done.returncode == 0, done.stdout + done.stderr
    assert "test_unmarked" in selected and "test_slow" not in selected
    assert f"({len(DECLARED) + 1 - len(selected)} deselected)" in done.stdout


def _ci_pytest_commands() -> list[list[str]]:
    commands = []
    for line in CI.read_text().splitlines():
        if line.startswith(".venv/bin/python -m pytest"):
            commands.append(shlex.split(line, comments=True)[3:])
    return commands


def test_ci_runs_every_marker_and_the_example_plugins_tests(tmp_path):
    commands = _ci_pytest_commands()
    suites = [args for args in commands if PLUGIN_TESTS not in args]
    assert len(suites) == 1, f"{CI}: expected one pytest run of the main suite, got {commands}"
    assert any(PLUGIN_TESTS in args for args in commands), f"{CI} does not run {PLUGIN_TESTS}"
    (args,) = suites
    assert "-m" in args, f"{CI}: the main suite's pytest run has no -m (the default leaves out slow)"
    expression = args[args.index("-m") + 1]
    done, selected = _collect(tmp_path, _probe_per_marker(), "-m", expression)
    assert done.returncode == 0, done.stdout + done.stderr
    assert sorted(selected) == sorted(["test_unmarked", *(f"test_{m}" for m in DECLARED)])


def test_no_test_skips_on_a_failed_import_of_the_project():
    """``pytest.importorskip`` of the project's own modules would turn a broken import into a
    skip; third-party extras (h5py, pyarrow, ray, scipy) may be skipped that way."""
    own = ("uncle_bench", "uncle_bench_plugins", "uncle_bench_leaderboard", "uncle_bench_mas")
    found = []
    for file in sorted([*(ROOT / "tests").glob("*.py"), *(ROOT / PLUGIN_TESTS).glob("*.py")]):
        for node in ast.walk(ast.parse(file.read_text(), str(file))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr == "importorskip" and node.args
                    and isinstance(node.args[0], ast.Constant)
                    and str(node.args[0].value).split(".")[0] in own):
                found.append(f"{file.relative_to(ROOT)}:{node.lineno} {node.args[0].value}")
    assert found == []
