"""``uncle-bench demo``: every built-in strategy on one sequence in parallel, then the site."""

from __future__ import annotations

import pytest

from uncle_bench.cli.demo_cmd import builtin_strategies, run_demo
from uncle_bench.core.loader import get_registry
from uncle_bench.engine.config import build_config
from uncle_bench.engine.runner import run_sequence
from uncle_bench.results.store import ResultStore

SEQUENCE = "synthetic-nyu_v2-scannet-void"


def test_the_demo_runs_the_harness_strategies_by_default():
    assert builtin_strategies(get_registry()) == ["ancl", "cmp", "ewc", "finetune", "lwf",
                                                  "replay"]


def test_unknown_names_are_named_with_a_suggestion(tmp_path):
    with pytest.raises(ValueError, match="unknown strategy 'finetun'.*finetune"):
        run_demo(preset="smoke", strategies=["finetun"], db=str(tmp_path / "d.sqlite"),
                 workdir=tmp_path / "w", site=tmp_path / "s")
    with pytest.raises(ValueError, match="unknown sequence"):
        run_demo(preset="smoke", sequence="synthetic-nyu", db=str(tmp_path / "d.sqlite"),
                 workdir=tmp_path / "w", site=tmp_path / "s")


@pytest.mark.slow
def test_two_strategies_in_parallel_equal_single_runs_and_are_reused(tmp_path):
    db, workdir, site = str(tmp_path / "demo.sqlite"), tmp_path / "runs", tmp_path / "site"
    lines: list[str] = []
    result = run_demo(preset="smoke", strategies=["finetune", "lwf"], jobs=2, db=db,
                      workdir=workdir, site=site, echo=lines.append)
    assert result.failed == {} and result.reused == []
    assert sorted(result.run_ids) == ["finetune", "lwf"]
    index = result.site_index.read_text()
    assert result.site_index == (site / "index.html").resolve()
    assert SEQUENCE in index
    store = ResultStore(db)
    runs = {r["strategy"]: r for r in store.runs()}
    assert {r["status"] for r in runs.values()} == {"complete"}
    threads = runs["lwf"]["num_threads"]
    assert threads >= 1 and runs["finetune"]["num_threads"] == threads
    demo_rows = store.long_rows(result.run_ids["lwf"])
    # 4 stages (untrained included) x 3 datasets x 4 metrics
    assert len(demo_rows) == 4 * 3 * 4
    # the same cell run on its own, at the same thread count, gives the same numbers
    config = build_config(preset="smoke", overrides={
        "model": {"name": "scaffold-unet"}, "strategy": {"name": "lwf"}, "sequence": SEQUENCE,
        "seed": 0, "num_threads": threads})
    alone = run_sequence(config, db_url=str(tmp_path / "alone.sqlite"), workdir=tmp_path / "w2")
    alone_rows = ResultStore(str(tmp_path / "alone.sqlite")).long_rows(alone.run_id)
    key = lambda r: (r["stage"], r["eval_dataset"], r["metric"])  # noqa: E731
    assert ({key(r): r["value"] for r in demo_rows}
            == {key(r): r["value"] for r in alone_rows})
    # a run page per run, with its depth maps rendered from the checkpoints
    pages = sorted(p.stem for p in (site / "runs").glob("*.html"))
    assert pages == sorted(result.run_ids.values())
    for run_id in result.run_ids.values():
        assert list((site / "runs" / run_id).glob("depth/*-stage3.png"))
    # a second demo reuses both complete runs and only rebuilds the site
    again = run_demo(preset="smoke", strategies=["finetune", "lwf"], jobs=2, db=db,
                     workdir=workdir, site=site)
    assert sorted(again.reused) == ["finetune", "lwf"]
    assert again.run_ids == result.run_ids
    assert len(ResultStore(db).runs()) == 2
