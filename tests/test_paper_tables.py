"""The paper's tables from a database of known rows: numbers (mean, sd, n, interval), ranks and
bold per column by the metric's direction, units, never mixing setups, and each format (LaTeX
against a golden file).

The database (:func:`_database`), sequence ``toy_seq-abc`` over ``toy_a -> toy_b -> toy_c``; a
run's MAE matrix has ``d`` on the diagonal a_j^j and ``later`` below it (a_j^k, j < k), RMSE is
2x, iMAE 0.1x, iRMSE 0.2x (kbnet's iRMSE 0.01x); stage 0 holds 999 (never read by the metrics):

| run | model, strategy, seed | d, later | AF % | AP (MAE) | SPTO (MAE) |
|---|---|---|---|---|---|
| r1 | voiced finetune 0 | 100, 110 | 10 | 105 | 2*S*P/(S+P), S=320/3, P=100 |
| r2 | voiced finetune 1 | 100, 130 | 30 | 115 | S=120, P=100 |
| r3 | voiced ewc 0 | 120, 108 | -10 | 114 | S=112, P=120 |
| r4 | kbnet finetune 0 | 200, 200 | 0 | 200 | 200 |
| r5 | voiced finetune 2, **1 thread** | 100, 100 | 0 | 100 | 100 |
| r6 | voiced ewc 1, **failed** after stage 1 | | | | |
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from uncle_bench.cli import app
from uncle_bench.reporting.paper_table import (
    TIDY_COLUMNS,
    Setup,
    TableError,
    build_tables,
    config_digest,
)
from uncle_bench.reporting.render import (
    latex_escape,
    markdown_escape,
    render_html_table,
    render_tables,
)
from uncle_bench.results.store import ResultRow, ResultStore

GOLDEN = Path(__file__).parent / "golden" / "paper_table.tex"
SEQUENCE = "toy_seq-abc"
DATASETS = ["toy_a", "toy_b", "toy_c"]
SCALE = {"mae": 1.0, "rmse": 2.0, "imae": 0.1, "irmse": 0.2}
UNIT = {"mae": "mm", "rmse": "mm", "imae": "1/km", "irmse": "1/km"}


def _spto(s: float, p: float) -> float:
    return 2 * s * p / (s + p)


def _add_run(store, model, strategy, seed, diag, later, *, threads=2, status="complete",
             stages=3, scale=None, params=None, **fields):
    scale = {**SCALE, **(scale or {})}
    run = dict(model=model, strategy=strategy, sequence=SEQUENCE, datasets=DATASETS, seed=seed,
               preset="smoke",
               config={"model": {"name": model}, "strategy": {"name": strategy,
                                                             "params": params or {}},
                       "sequence": SEQUENCE, "preset": "smoke", "seed": seed,
                       "data": {"num_workers": seed}},
               config_hash=f"h{seed}", harness_version="0.1.0", torch_version="2.13.0",
               device="cpu", plugins=[], num_threads=threads, protocol_version="1",
               data_fingerprints={d: f"fp-{d}" for d in DATASETS})
    run.update(fields)
    run_id = store.create_run(**run)
    for k in range(stages + 1):
        rows = []
        for j, name in enumerate(DATASETS, start=1):
            value = 999.0 if k == 0 else (diag if j == k else later)
            if k and j > k:
                value = 500.0  # forward transfer, never read
            for metric, factor in scale.items():
                rows.append(ResultRow(name, j, metric, factor * value, UNIT[metric], 4))
        store.write_stage(run_id, k, DATASETS[k - 1] if k else None, rows, stage_key=f"k{k}",
                          steps=6, wall_time_s=1.0)
    store.finish_run(run_id, status, 1.0)
    return run_id


def _database(path: Path) -> str:
    store = ResultStore(str(path))
    _add_run(store, "voiced", "finetune", 0, 100, 110)
    _add_run(store, "voiced", "finetune", 1, 100, 130)
    _add_run(store, "voiced", "ewc", 0, 120, 108)
    _add_run(store, "kbnet", "finetune", 0, 200, 200, scale={"irmse": 0.01})
    _add_run(store, "voiced", "finetune", 2, 100, 100, threads=1)
    _add_run(store, "voiced", "ewc", 1, 50, 50, status="failed", stages=1)
    store.close()
    return str(path)


def _ranked_database(path: Path) -> str:
    """Three seeds per row, so that rows are ranked (AF %, AP MAE per seed):

    | row | seed 0 | seed 1 | seed 2 |
    |---|---|---|---|
    | voiced finetune (d 100; later 110, 130, 120) | 10, 105 | 30, 115 | 20, 110 |
    | voiced ewc (d 120; later 108, 109, 110) | -10, 114 | -9.17, 114.5 | -8.33, 115 |
    | kbnet finetune (d 200, later 200; iRMSE 0.01x) | 0, 200 | 0, 200 | 0, 200 |

    AF: ewc is below both others at every seed, kbnet below finetune -> 1, 2, 3. AP MAE:
    finetune beats ewc at seeds 0 and 2, ewc finetune at seed 1 -> both "1-2", kbnet 3.
    """
    store = ResultStore(str(path))
    for seed, later in enumerate((110, 130, 120)):
        _add_run(store, "voiced", "finetune", seed, 100, later)
    for seed, later in enumerate((108, 109, 110)):
        _add_run(store, "voiced", "ewc", seed, 120, later)
    for seed in range(3):
        _add_run(store, "kbnet", "finetune", seed, 200, 200, scale={"irmse": 0.01})
    store.close()
    return str(path)


@pytest.fixture
def db(tmp_path) -> str:
    return _database(tmp_path / "r.sqlite")


def _read(db):
    store = ResultStore(db)
    try:
        return store.long_rows(), store.runs()
    finally:
        store.close()


@pytest.fixture
def tables(db):
    return build_tables(*_read(db))


def _row(table, model, strategy):
    (row,) = [r for r in table.rows if (r.model, r.strategy) == (model, strategy)]
    return row


# -- the model --------------------------------------------------------------------------------


def test_seeds_give_mean_sample_sd_and_n(tables):
    two = [t for t in tables if t.setup.num_threads == 2]
    assert len(two) == 1
    row = _row(two[0], "voiced", "finetune")
    assert row.n == 2 and row.seeds == (0, 1)
    af = row.cell("average_forgetting_pct.mae")
    assert af.mean == pytest.approx(20.0) and af.sd == pytest.approx(math.sqrt(200)) and af.n == 2
    ap = row.cell("average_performance.mae")
    assert ap.mean == pytest.approx(110.0) and ap.sd == pytest.approx(math.sqrt(50))
    spto = [_spto(320 / 3, 100), _spto(120, 100)]
    cell = row.cell("spto.mae")
    assert cell.mean == pytest.approx(sum(spto) / 2)
    assert cell.sd == pytest.approx(abs(spto[0] - spto[1]) / math.sqrt(2))
    for metric, factor in SCALE.items():  # AF is scale-free; AP and SPTO scale with the metric
        assert row.cell(f"average_forgetting_pct.{metric}").mean == pytest.approx(20.0)
        assert row.cell(f"average_performance.{metric}").mean == pytest.approx(110.0 * factor)
    one = _row(two[0], "voiced", "ewc")
    assert one.n == 1 and math.isnan(one.cell("spto.mae").sd) and one.cell("spto.mae").sd_text == ""
    assert one.cell("average_forgetting_pct.mae").mean == pytest.approx(-10.0)
    assert one.cell("spto.mae").mean == pytest.approx(_spto(112, 120))


def test_other_thread_counts_are_not_mixed_and_incomplete_runs_are_left_out(tables):
    assert [(t.sequence, t.setup.num_threads) for t in tables] == [(SEQUENCE, 1), (SEQUENCE, 2)]
    single = tables[0]
    assert [(r.model, r.strategy, r.seeds) for r in single.rows] == [("voiced", "finetune", (2,))]
    assert single.rows[0].cell("average_performance.mae").mean == pytest.approx(100.0)
    # the failed ewc seed 1 is not in the ewc row
    assert _row(tables[1], "voiced", "ewc").seeds == (0,)
    assert "1 thread" in single.caption() and "2 threads" in tables[1].caption()


@pytest.mark.parametrize("field, value", [
    ("harness_version", "0.2.0"), ("protocol_version", "2"), ("preset", "quick"),
    ("num_threads", 4), ("data_fingerprints", {"toy_a": "other"}),
])
def test_runs_of_another_setup_go_into_another_table(db, field, value):
    rows, runs = _read(db)
    runs = [{**r, field: value} if (r["strategy"], r["seed"]) == ("finetune", 1) else r
            for r in runs]
    tables = build_tables(rows, runs)
    finetune = [(t.setup, r.seeds) for t in tables for r in t.rows
                if (r.model, r.strategy) == ("voiced", "finetune")]
    assert len(finetune) == 3 and all(len(seeds) == 1 for _s, seeds in finetune)
    assert len({s for s, _ in finetune}) == 3


def test_runs_of_another_config_become_their_own_row_with_what_differs(db):
    rows, runs = _read(db)
    for run in runs:
        if (run["strategy"], run["seed"]) == ("finetune", 1):
            run["config"] = {**run["config"], "strategy": {"name": "finetune",
                                                          "params": {"lr_scale": 2}}}
    (table,) = [t for t in build_tables(rows, runs) if t.setup.num_threads == 2]
    variants = [(r.variant, r.seeds) for r in table.rows
                if (r.model, r.strategy) == ("voiced", "finetune")]
    assert variants == [("strategy.params.lr_scale=2", (1,)), ("strategy.params.lr_scale=default", (0,))]
    assert table.show_variants and _row(table, "voiced", "ewc").variant == ""
    assert "Config" in render_tables([table], "latex")
    # the seed, device, threads and data section are not part of the config's identity
    assert config_digest({"a": 1, "seed": 0, "data": {"x": 1}}) == config_digest({"a": 1, "seed": 5})


def test_a_repeated_seed_counts_once(db):
    store = ResultStore(db)
    repeat = _add_run(store, "voiced", "finetune", 1, 100, 400)
    store.close()
    (table,) = [t for t in build_tables(*_read(db)) if t.setup.num_threads == 2]
    row = _row(table, "voiced", "finetune")
    assert row.seeds == (0, 1) and row.repeats == (repeat,)
    assert row.cell("average_performance.mae").mean == pytest.approx(110.0)


def test_fewer_than_three_seeds_are_listed_unranked_and_never_bold(tables):
    for table in tables:
        for row in table.rows:
            for cell in row.cells.values():
                assert not cell.best and cell.rank_text == ""
                assert cell.rank.ranked is False and cell.rank.reason == "needs >= 3 seeds"
    # two seeds still have an interval: AP MAE 105, 115 -> resample means 105, 110, 115
    ap = _row(tables[1], "voiced", "finetune").cell("average_performance.mae")
    assert (ap.low, ap.high) == (105.0, 115.0) and ap.interval_text == "[105.00, 115.00]"
    assert _row(tables[1], "voiced", "ewc").cell("average_performance.mae").interval_text == ""


def test_ranks_and_bold_per_column_by_direction(tmp_path):
    (table,) = build_tables(*_read(_ranked_database(tmp_path / "ranked.sqlite")))
    rows = [(r.model, r.strategy) for r in table.rows]
    ranks = {c.key: [r.cell(c).rank_text for r in table.rows] for c in table.columns}
    best = {c.key: [(r.model, r.strategy) for r in table.best(c)] for c in table.columns}
    assert rows == [("voiced", "finetune"), ("voiced", "ewc"), ("kbnet", "finetune")]
    for metric in SCALE:
        # forgetting: negative (the earlier errors fell) beats 0 % and 10-30 % at every seed
        assert ranks[f"average_forgetting_pct.{metric}"] == ["3", "1", "2"]
        assert best[f"average_forgetting_pct.{metric}"] == [("voiced", "ewc")]
    for metric in ("mae", "rmse", "imae"):
        # finetune's AP is lower on average (110 < 114.5) but not at every seed: no bold
        assert ranks[f"average_performance.{metric}"] == ["1-2", "1-2", "3"]
        assert best[f"average_performance.{metric}"] == []
    assert ranks["average_performance.irmse"] == ["2-3", "2-3", "1"]  # kbnet's tiny iRMSE
    assert best["average_performance.irmse"] == [("kbnet", "finetune")]
    assert table.rank_by == "average_performance.mae"
    assert [table.rank(r).rank_text for r in table.rows] == ["1-2", "1-2", "3"]
    # the formats bold what the ranking names and show the rank column
    latex = render_tables([table], "latex").splitlines()
    ewc = next(ln for ln in latex if ln.startswith(" & ewc & 3"))
    assert ewc.split(" & ")[3:5] == ["1--2", r"\textbf{-9.17 [-10.00, -8.33]}"]
    finetune = next(ln for ln in latex if ln.startswith("voiced & finetune & 3"))
    assert finetune.split(" & ")[8] == "110.00 [105.00, 115.00]"  # the lower AP mean, tied
    html = render_html_table(table)
    assert re.search(r'<td class="num first best" [^>]*data-rank="1"><strong>-9.17 ', html)
    assert re.search(r'<td class="num first" [^>]*data-rank="1-2">110.00 ', html)
    assert html.count('<td class="num rank" data-value="1">1-2</td>') == 2
    with pytest.raises(TableError, match="rank_by 'ap.mae': expected a column key"):
        build_tables(*_read(_ranked_database(tmp_path / "r2.sqlite")), rank_by="ap.mae")


def test_columns_groups_and_units(tables):
    table = tables[1]
    assert [(g.label, g.unit) for g in table.groups] == [
        ("Average Forgetting", "%"), ("Average Performance", None), ("SPTO", None)]
    assert [c.label for c in table.columns[:4]] == ["MAE", "RMSE", "iMAE", "iRMSE"]
    assert [c.unit for c in table.columns[4:8]] == ["mm", "mm", "1/km", "1/km"]
    assert all(c.lower_is_better for c in table.columns)
    assert [(r.model, r.strategy) for r in table.rows] == [
        ("voiced", "finetune"), ("voiced", "ewc"), ("kbnet", "finetune")]  # the paper's order


def test_sequences_filter_and_errors(db):
    rows, runs = _read(db)
    assert build_tables(rows, runs, sequences=[SEQUENCE])
    with pytest.raises(TableError, match="'nope' has no complete run"):
        build_tables(rows, runs, sequences=["nope"])
    failed = [{**r, "status": "failed"} for r in runs]
    assert build_tables(rows, failed) == []
    with pytest.raises(TableError, match="its runs are failed"):
        build_tables(rows, failed, sequences=[SEQUENCE])


def test_setup_of_an_older_database_is_unknown_not_guessed():
    setup = Setup.of({"harness_version": "0.1.0"})
    assert setup.num_threads is None and setup.data is None
    assert "? threads" in setup.label() and "preset ?" in setup.label()


# -- the formats --------------------------------------------------------------------------------


def test_latex_matches_the_golden_file(tables):
    text = render_tables(tables, "latex")
    if os.environ.get("UNCLE_BENCH_UPDATE_GOLDEN"):
        GOLDEN.write_text(text)
    assert text == GOLDEN.read_text()


def test_latex_booktabs_bold_units_and_escaping(tables):
    text = render_tables(tables, "latex")
    assert text.count(r"\toprule") == text.count(r"\bottomrule") == 2
    assert r"\cmidrule(lr){5-8} \cmidrule(lr){9-12} \cmidrule(lr){13-16}" in text
    assert r"\multicolumn{4}{c}{Average Forgetting (\%)}" in text
    assert r"MAE (mm) & RMSE (mm) & iMAE (1/km) & iRMSE (1/km)" in text
    assert r"toy\_seq-abc" in text and "toy_seq" not in text.replace(r"toy\_seq", "")
    lines = [ln for ln in text.splitlines() if ln.startswith("voiced & finetune & 2")]
    assert len(lines) == 1
    cells = [c.strip() for c in lines[0].removesuffix(r"\\").split("&")]
    assert cells[3] == "--"  # the rank: two seeds are not ranked
    assert cells[4] == "20.00 [10.00, 30.00]"  # AF MAE, mean [95 % interval]
    assert cells[8] == "110.00 [105.00, 115.00]"  # AP MAE: lowest mean, but not ranked: not bold
    ewc = [ln for ln in text.splitlines() if ln.startswith(" & ewc & 1")][0]
    assert ewc.split(" & ")[4] == "-10.00"  # one seed: no interval, no bold
    assert latex_escape("a_b&c%d$e#f{g}~^\\") == (
        r"a\_b\&c\%d\$e\#f\{g\}\textasciitilde{}\textasciicircum{}\textbackslash{}")


def test_markdown_has_units_bold_and_the_seed_count(tables):
    text = render_tables(tables, "md")
    assert text.count(f"### {SEQUENCE}") == 2
    header = [ln for ln in text.splitlines() if ln.startswith("| Model")][0]
    assert "| n | Rank (AP MAE) |" in header and "AF MAE (%)" in header
    assert "AP iRMSE (1/km)" in header
    assert "SPTO RMSE (mm)" in header
    row = [ln for ln in text.splitlines() if ln.startswith("| voiced | finetune | 2 |")][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == "needs >= 3 seeds"
    assert cells[4] == "20.00 [10.00, 30.00]" and cells[8] == "110.00 [105.00, 115.00]"
    body = [ln for ln in text.splitlines() if ln.startswith(("| voiced", "| kbnet"))]
    assert len(body) == 4 and not any("**" in ln for ln in body)  # no row has 3 seeds: no bold
    assert "| kbnet | finetune | 1 |" in text
    assert markdown_escape("a|b*c _d") == r"a\|b\*c \_d" and markdown_escape("nyu_v2") == "nyu_v2"


def test_tidy_csv_has_one_line_per_cell(tables):
    records = list(csv.DictReader(io.StringIO(render_tables(tables, "csv"))))
    assert list(records[0]) == TIDY_COLUMNS
    assert len(records) == (1 + 3) * 12  # rows over both tables x (3 CL metrics x 4 metrics)
    (ap,) = [r for r in records if r["model"] == "voiced" and r["strategy"] == "finetune"
             and r["num_threads"] == "2" and r["cl_metric"] == "average_performance"
             and r["metric"] == "irmse"]
    assert float(ap["mean"]) == pytest.approx(22.0) and float(ap["sd"]) == pytest.approx(
        math.sqrt(50) * 0.2)
    assert ap["n"] == "2" and ap["unit"] == "1/km" and ap["best"] == "false"
    assert (float(ap["low"]), float(ap["high"])) == pytest.approx((21.0, 23.0))
    assert ap["rank"] == "" and ap["rank_note"] == "needs >= 3 seeds"
    assert ap["seeds"] == "0 1" and ap["preset"] == "smoke" and ap["harness_version"] == "0.1.0"
    single = [r for r in records if r["num_threads"] == "1"]
    assert {r["sd"] for r in single} == {""} and {r["n"] for r in single} == {"1"}


def test_html_is_self_contained_with_bold_and_sort_values(tables):
    text = render_tables(tables, "html")
    assert text.startswith("<!DOCTYPE html>") and "<style>" in text
    assert "http" not in text and "<script" not in text and "<link" not in text
    assert text.count("<table") == 2
    cell = re.search(r'<td class="num first" data-value="([^"]+)" data-low="([^"]+)" '
                     r'data-high="([^"]+)" data-rank="">20.00 <small>\[10.00, 30.00\]</small></td>',
                     text)  # AF MAE of voiced finetune: unrounded mean and interval
    assert cell and [float(x) for x in cell.groups()] == pytest.approx([20.0, 10.0, 30.0])
    assert '<td class="num rank" data-value="">needs &gt;= 3 seeds</td>' in text
    assert "<tbody>" in text and not re.search(r"<td[^>]*><strong>", text)  # < 3 seeds: no bold
    assert "Average Forgetting (%)" in text and "iRMSE (1/km)" in text
    fragment = render_html_table(tables[1])
    assert fragment.startswith("<table") and fragment.rstrip().endswith("</table>")
    assert 'data-key="spto.mae" data-lower-is-better="true"' in fragment
    assert fragment in text


def test_names_are_escaped_in_html():
    from uncle_bench.reporting.paper_table import SequenceTable

    table = SequenceTable("<b>&x", ("a", "b"), Setup.of({}), [])
    assert "<b>&x" not in render_html_table(table) and "&lt;b&gt;&amp;x" in render_html_table(table)


def test_an_unknown_format_is_refused(tables):
    with pytest.raises(ValueError, match="unknown table format 'docx'"):
        render_tables(tables, "docx")


# -- the command line -------------------------------------------------------------------------

runner = CliRunner()


def test_report_writes_each_format_and_latex_implies_the_paper_table(db, tmp_path, tables):
    out = tmp_path / "t.tex"
    result = runner.invoke(app, ["report", "--db", db, "--format", "latex", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert result.stdout == "" and out.read_text() == GOLDEN.read_text()
    assert "is failed; left out of the paper tables" in result.stderr
    md = runner.invoke(app, ["report", "--db", db, "--format", "md", "--sequence", SEQUENCE])
    assert md.exit_code == 0 and md.stdout == render_tables(tables, "md")
    for fmt in ("csv", "html", "md", "latex"):
        result = runner.invoke(app, ["report", "--db", db, "--table", "paper", "--format", fmt])
        assert result.exit_code == 0 and result.stdout == render_tables(tables, fmt), fmt
    long = runner.invoke(app, ["report", "--db", db, "--format", "csv"])
    assert long.stdout.startswith("run_id,model,strategy,sequence,seed,stage")


@pytest.mark.parametrize("args, message", [
    (["--format", "latex", "--sequence", "nope"], "sequence 'nope' has no complete run"),
    (["--table", "paper", "--format", "json"], "--table paper: unknown --format 'json'"),
    (["--table", "summary", "--format", "latex"], "--format latex is a paper-table format"),
    (["--table", "wide"], "unknown --table 'wide'"),
    (["--format", "docx"], "unknown --format 'docx'"),
    (["--table", "seeds", "--sequence", "nope"], "no runs of sequence nope"),
])
def test_report_errors_are_one_line(db, args, message):
    result = runner.invoke(app, ["report", "--db", db, *args])
    assert result.exit_code == 2, result.output
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and message in errors[0], result.stderr
    assert "Traceback" not in result.output


def test_report_out_into_a_folder_fails_and_leaves_nothing(db, tmp_path):
    result = runner.invoke(app, ["report", "--db", db, "--format", "md", "--out", str(tmp_path)])
    assert result.exit_code == 2 and re.search(r"error: --out .*: is a directory", result.stderr)
    target = tmp_path / "sub" / "t.md"
    result = runner.invoke(app, ["report", "--db", db, "--format", "md", "--out", str(target)])
    assert result.exit_code == 0 and target.read_text().startswith(f"### {SEQUENCE}")
    assert not list(target.parent.glob(".*.tmp"))


def test_the_templates_ship_as_package_data():
    import uncle_bench_leaderboard

    for name in ("table.tex.j2", "table.md.j2", "table.html.j2", "table.fragment.html.j2"):
        assert uncle_bench_leaderboard.resource("templates", name).is_file(), name


def test_markdown_table_is_a_markdown_table_with_empty_nan_and_escaped_cells():
    import pandas as pd

    from uncle_bench.reporting.render import markdown_table

    df = pd.DataFrame({"strategy": ["ewc|x", "lwf"], "seeds": [2, 1],
                       "mae": [442.971873, float("nan")], "ok": [True, False]})
    lines = markdown_table(df).splitlines()
    assert lines[0] == "| strategy | seeds | mae | ok |"
    assert lines[1] == "|---|---:|---:|---|"
    assert lines[2] == r"| ewc\|x | 2 | 442.972 | True |"
    assert lines[3] == "| lwf | 1 |  | False |"
    assert len(lines) == 4
