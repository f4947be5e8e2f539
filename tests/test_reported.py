"""The paper's reported numbers as shipped data: cells against the .tex, harness names, the full
grid of each table, a distinct type that measured-row code rejects, and named load errors.

The .tex is ``shared/paper/uncle_paper.tex`` beside the repository (CI checks ``shared/`` out
beside the clone); tests that read it skip when it is absent.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import math
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from uncle_bench.core.loader import get_registry
from uncle_bench.reporting.paper_table import build_tables
from uncle_bench.reporting.reported import (
    REPORTED_LABEL,
    ReportedError,
    ReportedResult,
    load_reported,
    reported_for,
    reported_sources,
    reported_tables,
)

ROOT = Path(__file__).resolve().parents[1]
TEX = ROOT.parent / "shared" / "paper" / "uncle_paper.tex"
SHIPPED = ROOT / "leaderboard" / "reported" / "uncle_paper.json"
needs_tex = pytest.mark.skipif(not TEX.is_file(), reason=f"the paper's .tex is not at {TEX}")

SEQUENCES = {"tab:indoor1": "nyu_v2-scannet-void", "tab:indoor2": "nyu_v2-void-scannet",
             "tab:outdoor1": "kitti-waymo-vkitti", "tab:outdoor2": "kitti-vkitti-waymo"}
# the twelve number columns of every sequence table, in the paper's order
COLUMNS = [f"{cl}.{m}" for cl in ("average_forgetting_pct", "average_performance", "spto")
           for m in ("mae", "rmse", "imae", "irmse")]
MODELS = {"VOICED": "voiced", "FusionNet": "fusionnet", "KBNet": "kbnet"}
METHODS = {"Finetuned": "finetune", "EWC": "ewc", "LwF": "lwf", "Replay": "replay",
           "ANCL": "ancl", "CMP": "cmp"}

# (table, model, method, column, the number as printed): every table, model and method, each
# CL metric and error metric, signed and 2-decimal cells, rows split over lines, a tab-separated row
CELLS = [
    ("tab:indoor1", "VOICED", "CMP", "average_forgetting_pct.mae", "-0.365"),
    ("tab:indoor1", "KBNet", "ANCL", "average_performance.rmse", "120.30"),
    ("tab:indoor1", "FusionNet", "ANCL", "spto.irmse", "41.724"),
    ("tab:indoor1", "KBNet", "Finetuned", "average_forgetting_pct.irmse", "9.170"),
    ("tab:indoor2", "FusionNet", "LwF", "average_forgetting_pct.irmse", "-13.945"),
    ("tab:indoor2", "KBNet", "Finetuned", "spto.mae", "44.986"),
    ("tab:outdoor1", "VOICED", "Replay", "average_forgetting_pct.mae", "17.241"),
    ("tab:outdoor1", "KBNet", "EWC", "average_performance.imae", "1.221"),
    ("tab:outdoor2", "FusionNet", "EWC", "average_performance.rmse", "93.598"),
    ("tab:outdoor2", "VOICED", "ANCL", "spto.imae", "1.799"),
]


def _tex_cell(tex: str, label: str, model: str, method: str, column: str) -> str:
    """The printed cell, read from the .tex: the tabular that ends just before ``\\label{label}``,
    the block after ``\\multirow{..}*{model}`` up to the next ``\\midrule``, the row whose second
    cell is ``method``."""
    end = tex.index(f"\\label{{{label}}}")
    tabular = tex[tex.rindex("\\begin{tabular}", 0, end):end]
    start = tabular.index(f"*{{{model}}}")
    block = tabular[start:tabular.index("\\midrule", start)]
    row = re.search(rf"&\s*{method}\s*((?:&\s*-?[\d.]+\s*)+)\\\\", block)
    assert row, f"{label}: no row {model} {method} in the .tex"
    numbers = re.findall(r"-?[\d.]+", row[1])
    assert len(numbers) == len(COLUMNS)
    return numbers[COLUMNS.index(column)]


def _cell(label: str, model: str, method: str, column: str) -> ReportedResult:
    (table,) = [t for t in reported_tables() if t.label == label]
    return table.cell(MODELS[model], METHODS[method], column)


@pytest.mark.parametrize("label, model, method, column, printed", CELLS)
def test_chosen_cells_hold_the_printed_numbers(label, model, method, column, printed):
    cell = _cell(label, model, method, column)
    assert (cell.text, cell.value) == (printed, float(printed))
    assert (cell.paper_model, cell.paper_method, cell.sequence) == (model, method, SEQUENCES[label])


@needs_tex
@pytest.mark.parametrize("label, model, method, column, printed", CELLS)
def test_chosen_cells_match_the_tex_source(label, model, method, column, printed):
    tex = TEX.read_text(encoding="utf-8")
    assert _tex_cell(tex, label, model, method, column) == printed
    assert _cell(label, model, method, column).text == printed


@needs_tex
def test_every_results_table_of_the_tex_is_shipped():
    tex = TEX.read_text(encoding="utf-8")
    labels = set()
    for block in tex.split("\\end{table")[:-1]:
        if "{Average Forgetting (\\%)}" in block:
            labels.add(re.findall(r"\\label\{([^}]*)\}", block)[-1])
    assert labels == set(SEQUENCES)
    assert {t.label for t in reported_tables()} == labels


@needs_tex
def test_the_transcription_script_reproduces_the_shipped_file():
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "transcribe_paper.py"),
                           "--check", "--tex", str(TEX), "--out", str(SHIPPED)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip() == f"{SHIPPED}: up to date"


def test_each_table_has_the_full_model_by_method_grid():
    tables = reported_tables()
    assert [t.label for t in tables] == list(SEQUENCES)
    for table in tables:
        assert table.sequence == SEQUENCES[table.label]
        assert [(r.model, r.strategy) for r in table.rows] == [
            (m, s) for m in MODELS.values() for s in METHODS.values()]
        assert list(table.columns) == COLUMNS
        assert all(list(row.cells) == COLUMNS for row in table.rows)
    assert len(load_reported()) == 4 * 3 * 6 * 12 == 864


def test_names_are_registered_harness_names_and_values_finite():
    registry = get_registry()
    for r in load_reported():
        assert r.model in registry.names("models"), r
        assert r.strategy in registry.names("strategies"), r
        assert r.sequence in registry.names("sequences") and not r.sequence.startswith("synthetic")
        assert math.isfinite(r.value) and r.text.lstrip("-").replace(".", "", 1).isdigit()
        assert r.unit == ("%" if r.cl_metric == "average_forgetting_pct" else
                          {"mae": "mm", "rmse": "mm", "imae": "1/km", "irmse": "1/km"}[r.metric])


def test_the_one_impossible_printed_cell_carries_a_note():
    noted = [r for r in load_reported() if r.note]
    assert [(r.table, r.model, r.strategy, r.column, r.text) for r in noted] == [
        ("tab:outdoor2", "fusionnet", "ewc", "average_performance.rmse", "93.598")]
    assert "below the same row's MAE (459.507)" in noted[0].note


def test_reported_for_a_sequence():
    (table,) = reported_for("nyu_v2-void-scannet")
    assert table.label == "tab:indoor2" and table.title.startswith("UnCLe: Benchmarking")
    assert table.caption.startswith("Results on indoor. Models are trained on NYUv2")
    assert table.header_units == {"average_forgetting_pct": "%", "average_performance": "mm",
                                  "spto": "mm"}
    assert table.cell("kbnet", "cmp", "spto.irmse").text == "41.576"
    assert table.label_text == REPORTED_LABEL == "reported in the paper"
    assert reported_for("kitti-nyu_v2-waymo") == []
    assert reported_for("synthetic-nyu_v2-scannet-void") == []
    with pytest.raises(KeyError, match="tab:indoor2: no column 'spto.mse'.*'spto.mae'"):
        table.cell("kbnet", "cmp", "spto.mse")


def test_a_reported_result_is_not_a_measured_row():
    results = load_reported()
    fields = {f.name for f in dataclasses.fields(ReportedResult)}
    assert not fields & {"run_id", "seed", "sd", "n", "config", "stage"}
    with pytest.raises(TypeError, match=r"ReportedResult\['run_id'\]: a number reported in "
                                        r"uncle_paper \(tab:indoor1: VOICED Finetuned"):
        build_tables(results, [])
    with pytest.raises(AttributeError, match="has no 'seed': .*not a measured result"):
        results[0].seed  # noqa: B018
    assert not hasattr(results[0], "eval_dataset")
    with pytest.raises(dataclasses.FrozenInstanceError):
        results[0].value = 1.0
    with pytest.raises(TypeError):
        sorted(results[:2])


def _corrupt(tmp_path, change):
    data = json.loads(SHIPPED.read_text(encoding="utf-8"))
    change(data)
    path = tmp_path / "uncle_paper.json"
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


def _set(i, key, value):
    return lambda d: d["results"][i].__setitem__(key, value)


CORRUPTIONS = [
    (_set(5, "value", float("nan")),
     r"results\[5\] \(tab:indoor1 voiced finetune average_performance.rmse\)\.value: "
     r"expected a finite number, got nan"),
    (_set(0, "value", "8.828"), r"results\[0\] \(tab:indoor1 voiced finetune average_forgetting_pct\.mae\)\.value: expected a finite number, got '8.828'"),
    (_set(3, "model", "voiced2"),
     r"results\[3\] .*\.model: expected one of voiced, fusionnet, kbnet, got 'voiced2'\. "
     r"Did you mean 'voiced'\?"),
    (_set(2, "cl_metric", "af"), r"results\[2\] .*\.cl_metric: expected one of "
                                 r"average_forgetting_pct, average_performance, spto, got 'af'"),
    (_set(6, "unit", "mm"), r"results\[6\] .*average_performance\.imae\)\.unit: expected "
                            r"'1/km', got 'mm'"),
    (_set(1, "text", "6.13"), r"results\[1\] .*\.text: expected the printed decimal of value "
                              r"6\.131, got '6\.13'"),
    (_set(4, "run_id", "r1"), r"results\[4\] \(.*\)\.run_id: unexpected field; expected table, sequence"),
    (_set(7, "sequence", "synthetic-nyu_v2-scannet-void"),
     r"results\[7\] .*\.sequence: expected 'nyu_v2-scannet-void' \(its table's\)"),
    (lambda d: d["results"].pop(0),
     r"table tab:indoor1: no value for voiced finetune average_forgetting_pct\.mae"),
    (lambda d: d["results"].append(dict(d["results"][0])),
     r"results\[864\]: a second value for tab:indoor1 voiced finetune average_forgetting_pct\.mae"),
    (lambda d: d["tables"][1].pop("sequence"), r"tables\[1\]\.sequence: missing"),
    (lambda d: d["source"].__setitem__("id", "other"), None),
    (lambda d: d.__setitem__("schema", 2), r"schema: expected 1, got 2"),
]


@pytest.mark.parametrize("change, message", CORRUPTIONS)
def test_a_corrupted_copy_fails_naming_the_file_and_field(tmp_path, change, message):
    path = _corrupt(tmp_path, change)
    if message is None:  # a copy of another id loads from a path (only a shipped name must match)
        assert len(load_reported(path)) == 864
        return
    with pytest.raises(ReportedError) as info:
        load_reported(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ") and "\n" not in text
    assert re.search(message, text), text


def test_unreadable_files_and_unknown_sources_are_named(tmp_path):
    broken = tmp_path / "broken.json"
    broken.write_text('{"schema": 1,', encoding="utf-8")
    with pytest.raises(ReportedError, match=rf"^{re.escape(str(broken))}: not valid JSON: .* "
                                            r"at line 1 column 14$"):
        load_reported(broken)
    with pytest.raises(ReportedError, match=rf"^{re.escape(str(tmp_path / 'none.json'))}: "
                                            r"cannot read: No such file"):
        load_reported(tmp_path / "none.json")
    with pytest.raises(ReportedError, match=r"unknown reported source 'uncle_papr'\. Did you mean "
                                            r"'uncle_paper'\? Known: uncle_paper"):
        load_reported("uncle_papr")
    assert reported_sources() == ["uncle_paper"]


def test_the_data_file_ships_as_package_data():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    globs = config["tool"]["setuptools"]["package-data"]["uncle_bench_leaderboard"]
    assert any(fnmatch.fnmatch("reported/uncle_paper.json", g) for g in globs), globs
