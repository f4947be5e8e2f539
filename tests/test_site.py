"""The static leaderboard (``uncle-bench leaderboard build``): built from a database of real tiny
runs (the runner at smoke size on ``uncle_bench.api.testing``'s tiny datasets and model), then
read back as files and, when a Chromium is installed, opened in headless Chromium: the index
lists the sequences, a run page shows its heatmaps and plots, and clicking a header re-orders the
rows (driven through the DevTools protocol over a pipe, stdlib only; ``?sort=KEY`` is also
checked with ``--dump-dom``)."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
import types
from html import unescape
from html.parser import HTMLParser
from pathlib import Path

import cv2
import pytest
import torch
from sqlalchemy import text
from typer.testing import CliRunner

import uncle_bench
from uncle_bench import hookimpl
from uncle_bench.api import CLStrategy
from uncle_bench.api.testing import TINY_DATASETS, TINY_SEQUENCE, TinyModel, tiny_config
from uncle_bench.cli import app
from uncle_bench.core.loader import get_registry, load_registry
from uncle_bench.core.registry import PluginSource
from uncle_bench.engine.runner import RunHooks, run_sequence
from uncle_bench.evaluation.ranking import bootstrap_interval
from uncle_bench.evaluation.specs import PROTOCOL_VERSION
from uncle_bench.reporting.site import (
    IDENTITY_TRACK,
    STANDARD_TRACK,
    DepthMapOptions,
    LeaderboardError,
    SiteRun,
    build_leaderboard,
    comparability_key,
    track_of,
)
from uncle_bench.reporting.site.setups import setup_of
from uncle_bench.reporting.tables import long_table, seed_table, summary_table
from uncle_bench.results.store import ResultStore

# --------------------------------------------------------------------------------------------
# A registry with the tiny datasets, model and sequence, and a strategy that uses the dataset
# identity at test time (registered as a plugin, like a third party's)
# --------------------------------------------------------------------------------------------


class OracleIdentity(CLStrategy):
    """Finetuning that declares it picks a head by the evaluated dataset's name."""

    name = "oracle-id"
    uses_dataset_identity = True


class _SitePlugin:
    @hookimpl
    def uncle_bench_register_models(self, register):
        register("tiny", TinyModel, "the contract suite's tiny model")

    @hookimpl
    def uncle_bench_register_datasets(self, register):
        for cls in TINY_DATASETS:
            register(cls.name, cls)

    @hookimpl
    def uncle_bench_register_sequences(self, register):
        register("tiny-3", list(TINY_SEQUENCE))

    @hookimpl
    def uncle_bench_register_strategies(self, register):
        register("oracle-id", OracleIdentity, "uses the dataset identity")


def _registry():
    return load_registry(strict=True, extra_plugins=[
        (_SitePlugin(), PluginSource("uncle-bench-site-test", "0.0", "tests.test_site"))])


class _CrashBeforeStage3(RunHooks):
    def before_stage(self, run, stage):
        if stage == 3:
            raise RuntimeError("simulated crash")


#: the runs: (strategy, seed, num_threads, crash). The 2-thread run is run on one thread and
#: recorded as 2 threads (a real 2-thread tiny run takes ~20 s on a busy 2-core machine).
RUNS = [("finetune", 0, 1, False), ("finetune", 1, 1, False), ("finetune", 0, 2, False),
        ("replay", 0, 1, False), ("oracle-id", 0, 1, False), ("finetune", 2, 1, True)]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A database with the tiny runs of :data:`RUNS` and the site built from it (with depth
    maps)."""
    root = tmp_path_factory.mktemp("site")
    db, workdir, out = root / "results.sqlite", root / "work", root / "site"
    registry = _registry()
    threads = torch.get_num_threads()
    two_threads = []
    try:
        for strategy, seed, num_threads, crash in RUNS:
            hooks = _CrashBeforeStage3() if crash else None
            try:
                result = run_sequence(tiny_config(strategy, seed=seed), db_url=str(db),
                                      workdir=workdir, registry=registry, hooks=hooks)
            except RuntimeError as exc:
                assert crash and "simulated crash" in str(exc)
                continue
            if num_threads != 1:
                two_threads.append((result.run_id, num_threads))
    finally:
        torch.set_num_threads(threads)
    store = ResultStore(str(db))
    try:
        with store.engine.begin() as conn:
            for run_id, num_threads in two_threads:
                conn.execute(text("UPDATE runs SET num_threads = :n WHERE id = :id"),
                             {"n": num_threads, "id": run_id})
    finally:
        store.close()
    summary = build_leaderboard(out, db=str(db), registry=registry,
                                depth_maps=DepthMapOptions(workdir, samples=2))
    store = ResultStore(str(db))
    try:
        runs, rows = store.runs(), store.long_rows()
    finally:
        store.close()
    return types.SimpleNamespace(root=root, db=db, workdir=workdir, out=out, summary=summary,
                                 runs=runs, rows=rows, registry=registry)


# --------------------------------------------------------------------------------------------
# Reading the pages back
# --------------------------------------------------------------------------------------------


class _Tables(HTMLParser):
    """``{table id: {"columns": [data-key...], "rows": [[(text, data-sort, class)...]...]}}``,
    plus every ``src``/``href`` and the ``svg`` elements (class, id)."""

    def __init__(self):
        super().__init__()
        self.tables: dict[str, dict] = {}
        self.links: list[str] = []
        self.svgs: list[tuple[str, str]] = []
        self._table = None
        self._cell = None
        self._row = None
        self.counts: dict[str, int] = {}

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.counts[tag] = self.counts.get(tag, 0) + 1
        for key in ("src", "href"):
            if a.get(key):
                self.links.append(a[key])
        if tag == "svg":
            self.svgs.append((a.get("class", ""), a.get("id", "")))
        if tag == "table" and "sortable" in (a.get("class") or ""):
            self._table = self.tables.setdefault(a["id"], {"columns": [], "rows": []})
        elif tag == "table" and "uncle-table" in (a.get("class") or ""):  # the paper tables
            name = f"uncle-{sum(1 for t in self.tables if t.startswith('uncle-'))}"
            self._table = self.tables.setdefault(name, {"columns": [], "rows": []})
        elif self._table is not None and tag == "th" and a.get("data-key"):
            self._table["columns"].append(a["data-key"])
        elif self._table is not None and tag == "tr":
            self._row = []
        elif self._table is not None and tag == "td":
            self._cell = ["", a.get("data-sort", a.get("data-value")), a.get("class") or ""]

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[0] += data

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None and self._row is not None:
            self._row.append((self._cell[0].strip(), self._cell[1], self._cell[2]))
            self._cell = None
        elif tag == "tr" and self._row is not None and self._table is not None:
            if self._row:
                self._table["rows"].append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None


def _parse(html: str) -> _Tables:
    parser = _Tables()
    parser.feed(html)
    return parser


def _records(table: dict) -> list[dict[str, tuple[str, str | None]]]:
    return [dict(zip(table["columns"], row)) for row in table["rows"]]


#: the setup of the tiny runs (no preset): the prefix of their tables' ids
SETUP = setup_of({"preset": None, "protocol_version": PROTOCOL_VERSION,
                  "harness_version": uncle_bench.__version__}).id


def _table(track: str, metric: str = "mae") -> str:
    """The id of a ranking table of the tiny runs' setup."""
    return f"{SETUP}-{track}-{metric}"


def _run_id(site, strategy: str, seed: int, threads: int = 1) -> str:
    (run,) = [r for r in site.runs if r["strategy"] == strategy and r["seed"] == seed
              and r["num_threads"] == threads]
    return run["id"]


# --------------------------------------------------------------------------------------------
# The files
# --------------------------------------------------------------------------------------------


def test_the_index_lists_every_registered_sequence_with_its_complete_runs(site):
    html = (site.out / "index.html").read_text()
    page = _parse(html)
    rows = {r["sequence"][0]: r for r in _records(page.tables["sequences"])}
    empty = {r["sequence"][0]: r for r in _records(page.tables["empty-sequences"])}
    live = get_registry().names("sequences")
    paper = ["nyu_v2-scannet-void", "nyu_v2-void-scannet", "kitti-waymo-vkitti",
             "kitti-vkitti-waymo", "kitti-nyu_v2-waymo"]
    assert set(paper) | {f"synthetic-{p}" for p in paper} <= set(live)
    # only sequences with runs are in the table; the registered ones without are folded away
    assert set(rows) == {"tiny-3"} and set(empty) == set(live)
    assert html.index('<details class="empty-sequences">') < html.index('id="empty-sequences"')
    for name in live:
        assert (site.out / "sequences" / f"{name}.html").is_file()
        assert f"sequences/{name}.html" in page.links
    # 5 complete runs (one of them on the identity track) and a crashed one, of 3 methods
    assert rows["tiny-3"]["complete"][0] == "5" and rows["tiny-3"]["all"][0] == "6"
    assert rows["tiny-3"]["identity"][0] == "1" and rows["tiny-3"]["methods"][0] == "3"
    # tiny-3 is not a twin: its reference setup is the paper preset, of which it has no run
    assert rows["tiny-3"]["leader"][0] == "no paper-preset results yet"
    assert empty["synthetic-nyu_v2-scannet-void"]["kind"][0] == "synthetic twin"
    assert empty["nyu_v2-scannet-void"]["reported"][0] == "tab:indoor1"
    assert empty["synthetic-nyu_v2-scannet-void"]["reported"][0] == "–"


def test_seeds_are_averaged_only_within_one_harness_protocol_preset_and_thread_count(site):
    page = _parse((site.out / "sequences" / "tiny-3.html").read_text())
    standard = _records(page.tables[_table(STANDARD_TRACK)])
    entries = sorted((r["method"][1], r["n"][0]) for r in standard)
    # finetune on 1 and on 2 threads are two rows, labelled; the crashed seed 2 is in none
    assert entries == [("tiny + finetune (1 thread)", "2"), ("tiny + finetune (2 threads)", "1"),
                       ("tiny + replay (1 thread)", "1")]
    identity = _records(page.tables[_table(IDENTITY_TRACK)])
    assert [r["method"][1] for r in identity] == ["tiny + oracle-id"]
    # every metric has its table on both tracks
    for track in (STANDARD_TRACK, IDENTITY_TRACK):
        for metric in ("mae", "rmse", "imae", "irmse"):
            assert _table(track, metric) in page.tables
    # fewer than 3 seeds: listed, not ranked
    assert {r["rank"][0] for r in standard} == {"needs >= 3 seeds"}

    # the cell is the mean and 95 % bootstrap interval over exactly the two 1-thread finetune
    # runs, in seed order; the mean is seed_table's
    ids = [_run_id(site, "finetune", 0), _run_id(site, "finetune", 1)]
    rows = [r for r in site.rows if r["run_id"] in ids]
    runs = [{**r, "run_id": r["id"]} for r in site.runs if r["id"] in ids]
    expected = seed_table(rows, runs).set_index("metric").loc["mae"]
    per_seed = summary_table(rows, runs).set_index(["run_id", "metric"])
    aps = [per_seed.loc[(i, "mae"), "average_performance"] for i in ids]
    low, high = bootstrap_interval(aps)
    (cell,) = [r for r in standard if r["method"][1] == "tiny + finetune (1 thread)"]
    assert cell["ap"][0] == f"{expected['average_performance']:.2f} [{low:.2f}, {high:.2f}]"
    assert float(cell["ap"][1]) == pytest.approx(expected["average_performance"])
    assert float(cell["af"][1]) == pytest.approx(expected["average_forgetting_pct"])
    # all runs, the crashed one included, are listed with links to their pages
    listed = _records(page.tables["runs"])
    assert len(listed) == len(RUNS)
    assert {r["status"][0] for r in listed} == {"complete", "failed"}


def test_a_run_page_shows_matrix_plots_losses_provenance_csv_and_depth_maps(site):
    run_id = _run_id(site, "finetune", 0)
    html = (site.out / "runs" / f"{run_id}.html").read_text()
    page = _parse(html)
    assert {i for c, i in page.svgs if "heatmap" in c} == {
        f"heatmap-{m}" for m in ("mae", "rmse", "imae", "irmse")}
    assert {i for c, i in page.svgs if "progression" in c} == {
        f"progression-{m}" for m in ("mae", "rmse", "imae", "irmse")}
    assert ("plot losses", "losses") in page.svgs and ("plot saturation", "saturation") in page.svgs
    # the heatmap has a cell per (dataset, model incl. untrained) with its value printed
    heat = html[html.index('id="heatmap-mae"'):]
    heat = heat[: heat.index("</svg>")]
    assert heat.count('class="cell"') == 3 * 4
    rows = [r for r in site.rows if r["run_id"] == run_id]
    for stage in (0, 1, 3):
        value = next(r["value"] for r in rows if r["metric"] == "mae" and r["stage"] == stage
                     and r["eval_dataset"] == "tiny-a")
        assert f">{value:.2f}<" in heat
    progression = html[html.index('id="progression-mae"'):]
    assert progression[: progression.index("</svg>")].count("<polyline") == 3  # one per dataset
    losses = html[html.index('id="losses"'):]
    losses = losses[: losses.index("</svg>")]
    for term in ("total", "sparse_depth", "smoothness"):
        assert f'data-label="{term}"' in losses
    # provenance
    run = next(r for r in site.runs if r["id"] == run_id)
    for expected in (run["torch_version"], run["harness_version"], "uncle-bench-site-test",
                 run["data_fingerprints"]["tiny-a"], '"batch_size": 4',
                 f"{run['wall_time_s'] * run['num_threads']:.1f} CPU-seconds"):
        assert expected in unescape(html), expected
    # the rows as CSV, linked from the page
    assert f"{run_id}.csv" in page.links
    with open(site.out / "runs" / f"{run_id}.csv", newline="") as fh:
        got = list(csv.DictReader(fh))
    assert len(got) == len(rows) and list(got[0]) == list(long_table(rows).columns)
    stored = {(r["stage"], r["eval_dataset"], r["metric"]): r["value"] for r in rows}
    assert {(int(r["stage"]), r["eval_dataset"], r["metric"]): float(r["value"]) for r in got} \
        == pytest.approx(stored)
    # depth maps: input, ground truth and untrained + 3 stages for 2 frames of 3 datasets
    pngs = [link for link in page.links if link.endswith(".png")]
    assert len(pngs) == 3 * 2 * (2 + 4)
    for link in pngs:
        image = cv2.imread(str(site.out / "runs" / link))
        assert image is not None and image.shape[:2] == (24, 32), link


def test_every_link_is_local_and_nothing_comes_from_the_network(site):
    files = [p for p in site.out.rglob("*") if p.suffix in (".html", ".css", ".js")]
    assert len(files) > 10
    for path in files:
        text = path.read_text()
        stripped = text.replace('xmlns="http://www.w3.org/2000/svg"', "")
        assert not re.search(r"https?://|//[a-z0-9.-]+\.[a-z]{2,}/|@import|url\(", stripped), path
        if path.suffix == ".html":
            for link in _parse(text).links:
                target = (path.parent / link.split("?")[0].split("#")[0]).resolve()
                assert target.exists(), f"{path.name}: {link}"


def test_an_incomplete_run_has_a_page_and_names_what_it_lacks(site):
    run_id = _run_id(site, "finetune", 2)
    html = (site.out / "runs" / f"{run_id}.html").read_text()
    assert "failed" in html and "Incomplete: missing a_1^3 a_2^3 a_3^3" in html


def test_a_site_without_depth_maps_says_they_need_the_workdir(site, tmp_path):
    summary = build_leaderboard(tmp_path / "plain", db=str(site.db), registry=site.registry)
    page = (tmp_path / "plain" / "runs" / f"{_run_id(site, 'replay', 0)}.html").read_text()
    assert "--depth-maps --workdir DIR" in page
    assert not list((tmp_path / "plain").rglob("*.png"))
    assert summary.runs == len(RUNS)


# --------------------------------------------------------------------------------------------
# Comparability and tracks
# --------------------------------------------------------------------------------------------


def _fake_run(**changes) -> SiteRun:
    run = {"id": "r", "model": "m", "strategy": "s", "sequence": "q", "seed": 0,
           "harness_version": "0.1.0", "protocol_version": "1", "preset": "quick",
           "num_threads": 2, "data_fingerprints": {"a": "x"}, "device": "cpu",
           "config": {"seed": 0, "device": "cpu", "num_threads": 2, "train": {"batch_size": 8},
                      "data": {"datasets": {"a": {"root": "/data", "options": {}}}}}}
    config = changes.pop("config", {})
    run.update(changes)
    run["config"] = {**run["config"], **config}
    return SiteRun(run=run, rows=[])


def test_runs_differing_only_in_seed_or_data_root_are_seeds_of_one_entry():
    base = comparability_key(_fake_run())
    assert comparability_key(_fake_run(id="other", seed=3, config={"seed": 3})) == base
    moved = {"data": {"datasets": {"a": {"root": "/elsewhere", "options": {}}}}}
    assert comparability_key(_fake_run(config=moved)) == base


@pytest.mark.parametrize("change", [
    {"harness_version": "0.2.0"}, {"protocol_version": "2"}, {"preset": "paper"},
    {"num_threads": 4}, {"data_fingerprints": {"a": "y"}},
    {"config": {"train": {"batch_size": 4}}}, {"device": "cuda", "config": {"device": "cuda"}},
])
def test_runs_differing_in_version_preset_threads_device_data_or_setup_are_never_averaged(change):
    assert comparability_key(_fake_run(**change)) != comparability_key(_fake_run())


def test_the_track_comes_from_the_strategy_class_or_else_from_the_run_row():
    registry = _registry()
    assert track_of({"strategy": "oracle-id"}, registry) == IDENTITY_TRACK
    assert track_of({"strategy": "finetune"}, registry) == STANDARD_TRACK
    # a strategy not installed here: the bundle's own flag decides
    assert track_of({"strategy": "elsewhere", "uses_dataset_identity": True}, registry) == IDENTITY_TRACK
    assert track_of({"strategy": "elsewhere"}, registry) == STANDARD_TRACK
    # either the class or the row is enough
    assert track_of({"strategy": "finetune", "uses_dataset_identity": True}, registry) == IDENTITY_TRACK
    assert CLStrategy.uses_dataset_identity is False
    assert not any(get_registry().strategy(n).uses_dataset_identity
                   for n in get_registry().names("strategies"))


# --------------------------------------------------------------------------------------------
# Bundles (through uncle_bench.results.bundle.load_bundles)
# --------------------------------------------------------------------------------------------


def test_bundles_are_merged_with_the_database_and_duplicates_shown_once(site, tmp_path,
                                                                          monkeypatch):
    """The submissions module's ``load_bundles`` is replaced by a stand-in of the agreed shape
    (``[(rows, run), ...]``), so this holds with or without it installed."""
    copied = next(r for r in site.runs if r["strategy"] == "replay")
    rows = [r for r in site.rows if r["run_id"] == copied["id"]]
    foreign = {**copied, "id": "bundle-run-1", "strategy": "their-method", "seed": 7,
               "uses_dataset_identity": True}
    foreign_rows = [{**r, "run_id": "bundle-run-1", "strategy": "their-method"} for r in rows]
    folder = tmp_path / "bundles"
    folder.mkdir()
    (folder / "a.json").write_text("{}")
    seen = []

    def load_bundles(path, check=None):
        seen.append(Path(path))
        return [(rows, dict(copied)), (foreign_rows, foreign)]

    monkeypatch.setitem(sys.modules, "uncle_bench.results.bundle",
                        types.SimpleNamespace(load_bundles=load_bundles))
    summary = build_leaderboard(tmp_path / "out", db=str(site.db), bundles=folder,
                                registry=site.registry)
    assert seen == [folder]
    assert summary.runs == len(RUNS) + 1
    assert any(copied["id"] in note for note in summary.notes)
    page = _parse((tmp_path / "out" / "sequences" / "tiny-3.html").read_text())
    identity = {r["method"][1] for r in _records(page.tables[_table(IDENTITY_TRACK)])}
    assert identity == {"tiny + oracle-id", "tiny + their-method"}
    assert (tmp_path / "out" / "runs" / "bundle-run-1.html").is_file()
    # bundles alone, no database
    only = build_leaderboard(tmp_path / "only", bundles=folder, registry=site.registry)
    assert only.runs == 2


def test_a_bundle_written_by_the_submissions_module_builds_the_same_pages(site, tmp_path):
    from uncle_bench.results import bundle
    run_id = _run_id(site, "oracle-id", 0)
    store = ResultStore(str(site.db))
    try:
        entries = bundle.bundle_runs(store, [run_id])
    finally:
        store.close()
    folder = tmp_path / "submissions"
    folder.mkdir()
    bundle.write_bundle(
        folder / "oracle.json",
        plugin={"distribution": "uncle-bench-site-test", "version": "0.0",
                "strategies": [{"name": "oracle-id", "uses_dataset_identity": True}]},
        requested={"models": ["tiny"], "strategies": ["oracle-id"], "sequences": ["tiny-3"],
                   "seeds": [0], "preset": None},
        runs=entries)
    summary = build_leaderboard(tmp_path / "out", bundles=folder, registry=site.registry)
    assert summary.runs == 1 and not summary.notes
    html = (tmp_path / "out" / "runs" / f"{run_id}.html").read_text()
    page = _parse(html)
    assert len([c for c, _ in page.svgs if "heatmap" in c]) == 4
    assert ("plot losses", "losses") in page.svgs  # the bundle carries the loss history
    assert "bundle oracle.json" in html
    sequence = _parse((tmp_path / "out" / "sequences" / "tiny-3.html").read_text())
    assert [r["method"][1] for r in _records(sequence.tables[_table(IDENTITY_TRACK)])] == [
        "tiny + oracle-id"]
    # the same run from the database and from the bundle is shown once, the database's
    both = build_leaderboard(tmp_path / "both", db=str(site.db), bundles=folder,
                             registry=site.registry)
    assert both.runs == len(RUNS) and len(both.notes) == 1 and run_id in both.notes[0]
    # a rejected bundle is one error naming the file
    (folder / "broken.json").write_text('{"format": "uncle-bench-bundle"}')
    with pytest.raises(LeaderboardError, match="broken.json"):
        build_leaderboard(tmp_path / "bad", bundles=folder, registry=site.registry)


def test_bundles_without_the_bundle_module_fail_with_one_line(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "uncle_bench.results.bundle", None)  # import fails
    with pytest.raises(LeaderboardError, match="load_bundles is missing"):
        build_leaderboard(tmp_path / "out", bundles=tmp_path)


def _track_html(html: str, track: str) -> str:
    start = html.index(f'id="{SETUP}-track-{track}"')
    ends = [html.find(mark, start + 1) for mark in ('<div class="track"', "</section>")]
    return html[start: min(e for e in ends if e >= 0)]


def test_the_paper_tables_can_replace_the_site_tables_per_track(site, tmp_path):
    import uncle_bench.reporting.paper_table  # noqa: F401 (the site would fall back without it)
    build_leaderboard(tmp_path / "paper", db=str(site.db), registry=site.registry,
                      tables="paper")
    html = (tmp_path / "paper" / "sequences" / "tiny-3.html").read_text()
    standard, identity = _track_html(html, STANDARD_TRACK), _track_html(html, IDENTITY_TRACK)
    assert 'class="uncle-table"' in standard and 'class="sortable"' not in standard
    assert "oracle-id" not in standard and "replay" in standard
    assert 'class="uncle-table"' in identity and "oracle-id" in identity
    with pytest.raises(LeaderboardError, match="--tables"):
        build_leaderboard(tmp_path / "x", db=str(site.db), registry=site.registry,
                          tables="fancy")


# --------------------------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------------------------

runner = CliRunner()


def test_the_command_builds_the_site_and_refuses_bad_arguments(site, tmp_path):
    out = tmp_path / "cli-site"
    done = runner.invoke(app, ["leaderboard", "build", "--db", str(site.db), "--out", str(out)])
    assert done.exit_code == 0, done.output
    assert "index.html" in done.stdout and (out / "index.html").is_file()
    # a rebuild into its own folder works; a foreign non-empty folder is refused
    again = runner.invoke(app, ["leaderboard", "build", "--db", str(site.db), "--out", str(out)])
    assert again.exit_code == 0, again.output
    for args, message in [
        (["--db", str(tmp_path / "none.sqlite")], "does not exist"),
        (["--db", str(site.db), "--depth-maps"], "--depth-maps needs --workdir"),
        (["--db", str(site.db), "--workdir", str(site.workdir)], "only used with --depth-maps"),
    ]:
        bad = runner.invoke(app, ["leaderboard", "build", "--out", str(tmp_path / "x"), *args])
        assert bad.exit_code == 2 and message in bad.stderr, (args, bad.output)
    foreign = runner.invoke(app, ["leaderboard", "build", "--db", str(site.db), "--out",
                                  str(site.workdir)])
    assert foreign.exit_code == 2 and "not an uncle-bench site" in foreign.stderr
    assert list(site.workdir.rglob("stage-*.pt"))  # the checkpoints are untouched


# --------------------------------------------------------------------------------------------
# In a browser
# --------------------------------------------------------------------------------------------

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome",
                                           "google-chrome-stable") if shutil.which(n)), None)
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium binary on PATH (Debian: apt-get install -y chromium)")
_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
          "--disable-extensions", "--hide-scrollbars"]


def _chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, *_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", *args],
                          capture_output=True, text=True, timeout=120)


def _dom(tmp_path: Path, url: str) -> str:
    done = _chromium(tmp_path, "--dump-dom", url)
    assert done.returncode == 0 and "</html>" in done.stdout, done.stderr[-2000:]
    return done.stdout


@needs_chromium
def test_in_chromium_the_index_lists_the_sequences_and_a_screenshot_is_taken(site, tmp_path):
    dom = _parse(_dom(tmp_path, (site.out / "index.html").as_uri()))
    names = [r["sequence"][0] for table in ("sequences", "empty-sequences")
             for r in _records(dom.tables[table])]
    assert set(get_registry().names("sequences")) <= set(names) and "tiny-3" in names
    shot = tmp_path / "index.png"
    done = _chromium(tmp_path, f"--screenshot={shot}", "--window-size=1200,900",
                     (site.out / "index.html").as_uri())
    assert done.returncode == 0, done.stderr[-2000:]
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (900, 1200)
    assert image.std() > 10  # not a blank page


@needs_chromium
def test_in_chromium_a_run_page_shows_its_heatmaps_and_plots(site, tmp_path):
    run_id = _run_id(site, "oracle-id", 0)
    url = (site.out / "runs" / f"{run_id}.html").as_uri()
    dom = _dom(tmp_path, url)
    page = _parse(dom)
    assert len([c for c, _ in page.svgs if "heatmap" in c]) == 4
    assert len([c for c, _ in page.svgs if "progression" in c]) == 4
    assert ("plot losses", "losses") in page.svgs
    assert "dataset-identity track" in dom
    shot = tmp_path / "run.png"
    done = _chromium(tmp_path, f"--screenshot={shot}", "--window-size=1200,900", url)
    assert done.returncode == 0, done.stderr[-2000:]
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (900, 1200)
    # the heatmap's viridis cells are on screen: some clearly coloured pixels
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    assert (hsv[..., 1] > 120).mean() > 0.01


def _ap_order(dom: str, table: str = _table(STANDARD_TRACK)) -> list[float]:
    return [float(r["ap"][1]) for r in _records(_parse(dom).tables[table])]


@needs_chromium
def test_in_chromium_sort_on_load_from_the_address(site, tmp_path):
    url = (site.out / "sequences" / "tiny-3.html").as_uri()
    built = _ap_order(_dom(tmp_path, url))
    assert len(built) == 3 and built == sorted(built)  # built ascending by AP
    desc = _ap_order(_dom(tmp_path, url + "?sort=ap:desc"))
    assert desc == sorted(built, reverse=True)
    dom = _dom(tmp_path, url + "?sort=n:desc")
    seeds = [r["n"][0] for r in _records(_parse(dom).tables[_table(STANDARD_TRACK)])]
    assert seeds[0] == "2" and 'aria-sort="descending"' in dom


@needs_chromium
def test_in_chromium_the_paper_tables_sort_too(site, tmp_path):
    import uncle_bench.reporting.paper_table  # noqa: F401 (the site would fall back without it)
    build_leaderboard(tmp_path / "paper", db=str(site.db), registry=site.registry,
                      tables="paper")
    url = (tmp_path / "paper" / "sequences" / "tiny-3.html").as_uri()
    key = "average_performance.mae"
    tables = [t for t in _parse(_dom(tmp_path, url + f"?sort={key}:desc")).tables.items()
              if t[0].startswith("uncle-")]
    values = [float(r[key][1]) for r in _records(tables[0][1])]
    assert len(values) >= 2 and values == sorted(values, reverse=True)


class _DevTools:
    """Chromium's DevTools protocol over ``--remote-debugging-pipe`` (fd 3: commands in, fd 4:
    replies out, NUL-separated JSON): no websocket library needed."""

    def __init__(self, tmp_path: Path):
        to_child_r, self._to_child_w = os.pipe()
        self._from_child_r, from_child_w = os.pipe()

        def at_3_and_4():  # in the child, before exec
            a, b = os.dup(to_child_r), os.dup(from_child_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.process = subprocess.Popen(
            [CHROMIUM, *_FLAGS, "--remote-debugging-pipe", "--window-size=1200,900",
             f"--user-data-dir={tmp_path / 'cdp-profile'}", "about:blank"],
            preexec_fn=at_3_and_4, close_fds=False, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        os.close(to_child_r)
        os.close(from_child_w)
        self._buffer, self._id, self.session = b"", 0, None
        #: the protocol's events received so far (console messages, exceptions, log entries)
        self.events: list[dict] = []

    def send(self, method: str, params: dict | None = None, timeout: float = 60) -> dict:
        self._id += 1
        message = {"id": self._id, "method": method, "params": params or {}}
        if self.session and not method.startswith(("Target.", "Browser.")):
            message["sessionId"] = self.session
        os.write(self._to_child_w, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" not in self._buffer:
                assert time.monotonic() < deadline, f"no reply to {method}"
                chunk = os.read(self._from_child_r, 1 << 16)
                assert chunk, "chromium closed the pipe"
                self._buffer += chunk
            raw, self._buffer = self._buffer.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                assert "error" not in reply, reply
                return reply.get("result", {})
            if "method" in reply:
                self.events.append(reply)

    def open(self, url: str) -> None:
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.send("Target.attachToTarget",
                                 {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log"):  # Runtime, Log: console errors as events
            self.send(f"{domain}.enable")
        self.send("Page.navigate", {"url": url})
        for _ in range(200):
            if self.eval("document.readyState") == "complete":
                return
            time.sleep(0.05)
        raise AssertionError(f"{url} did not load")

    def errors(self) -> list[str]:
        """The console errors, uncaught exceptions and error log entries (e.g. a file that did
        not load) received so far."""
        out = []
        for event in self.events:
            params = event.get("params", {})
            if event["method"] == "Runtime.exceptionThrown":
                out.append(str(params.get("exceptionDetails", {}).get("exception", params)))
            elif event["method"] == "Runtime.consoleAPICalled" and params.get("type") == "error":
                out.append(" ".join(str(a.get("value", a)) for a in params.get("args", [])))
            elif event["method"] == "Log.entryAdded" and params["entry"].get("level") == "error":
                out.append(f"{params['entry'].get('text')} {params['entry'].get('url', '')}")
        return out

    def eval(self, expression: str):
        result = self.send("Runtime.evaluate", {"expression": expression,
                                                "returnByValue": True})
        assert "exceptionDetails" not in result, result
        return result["result"].get("value")

    def click(self, selector: str) -> None:
        """A real mouse click (press and release) at the middle of the element."""
        box = self.eval(f"(() => {{ const e = document.querySelector({json.dumps(selector)});"
                        "e.scrollIntoView({block: 'center'}); const r = e.getBoundingClientRect();"
                        "return [r.x + r.width / 2, r.y + r.height / 2]; })()")
        for kind in ("mousePressed", "mouseReleased"):
            self.send("Input.dispatchMouseEvent", {"type": kind, "x": box[0], "y": box[1],
                                                   "button": "left", "clickCount": 1})

    def close(self) -> None:
        try:
            self.send("Browser.close", timeout=10)
        except (AssertionError, OSError):
            pass
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=20)
        os.close(self._to_child_w)
        os.close(self._from_child_r)


@needs_chromium
def test_in_chromium_clicking_a_header_reorders_the_rows(site, tmp_path):
    browser = _DevTools(tmp_path)
    try:
        browser.open((site.out / "sequences" / "tiny-3.html").as_uri())
        table = f"#{_table(STANDARD_TRACK)}"
        read = ("[...document.querySelectorAll('" + table + " tbody tr')].map(r => "
                "[r.cells[1].dataset.sort, r.cells[3].textContent.trim(), "
                "parseFloat(r.cells[4].dataset.sort)])")
        built = browser.eval(read)
        assert [ap for _, _, ap in built] == sorted(ap for _, _, ap in built)
        browser.click(f"{table} th[data-key='ap']")  # first click: ascending
        browser.click(f"{table} th[data-key='ap']")  # second click: descending
        after = browser.eval(read)
        assert [ap for _, _, ap in after] == sorted((ap for _, _, ap in built), reverse=True)
        assert browser.eval(f"document.querySelector(\"{table} th[data-key='ap']\")"
                            ".getAttribute('aria-sort')") == "descending"
        browser.click(f"{table} th[data-key='method']")
        methods = [s for s, _, _ in browser.eval(read)]
        assert methods == sorted(methods)
        # the Forgetting column sorts numerically, not as text ("-20.5" vs "-3.1")
        browser.click(f"{table} th[data-key='af']")
        af = browser.eval("[...document.querySelectorAll('" + table + " tbody tr')]"
                          ".map(r => parseFloat(r.cells[3].dataset.sort))")
        assert af == sorted(af) and all(math.isfinite(v) for v in af)
        shot = browser.send("Page.captureScreenshot", {"format": "png"})["data"]
        import base64

        (tmp_path / "sorted.png").write_bytes(base64.b64decode(shot))
        assert cv2.imread(str(tmp_path / "sorted.png")) is not None
    finally:
        browser.close()
