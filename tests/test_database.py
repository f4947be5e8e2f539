"""The results database: one transaction per stage, unique key, tidy rows."""

import pytest
from sqlalchemy.exc import IntegrityError

from uncle_bench.core.loader import load_registry
from uncle_bench.results.store import ResultRow, ResultStore, normalize_url


def make_run(store, **kw):
    fields = dict(
        model="m", strategy="s", sequence="q", datasets=["a", "b"], seed=0, preset="smoke",
        config={"x": 1}, config_hash="h" * 64, harness_version="0", torch_version="t",
        device="cpu", plugins=[],
    )
    fields.update(kw)
    return store.create_run(**fields)


def rows(value=1.0):
    return [
        ResultRow("a", 1, "mae", value, "mm", 3),
        ResultRow("b", 2, "mae", value + 1, "mm", 3),
    ]


def test_stage_rows_roundtrip(tmp_path):
    store = ResultStore(str(tmp_path / "r.sqlite"))
    run = make_run(store)
    store.write_stage(run, 1, "a", rows(), stage_key="k1", steps=5, wall_time_s=0.1)
    store.finish_run(run, "complete", 1.0)
    out = store.long_rows(run)
    assert [(r["stage"], r["eval_dataset"], r["metric"], r["value"], r["unit"]) for r in out] == [
        (1, "a", "mae", 1.0, "mm"), (1, "b", "mae", 2.0, "mm"),
    ]
    assert store.runs()[0]["status"] == "complete"


def test_unique_key_rejects_a_second_write_and_keeps_the_first(tmp_path):
    store = ResultStore(str(tmp_path / "r.sqlite"))
    run = make_run(store)
    store.write_stage(run, 1, "a", rows(1.0), stage_key="k1", steps=5, wall_time_s=0.1)
    with pytest.raises(IntegrityError):
        store.write_stage(run, 1, "a", rows(5.0), stage_key="k1", steps=5, wall_time_s=0.1)
    # the failed transaction wrote nothing: values are the first ones, no extra rows
    assert [r["value"] for r in store.long_rows(run)] == [1.0, 2.0]


def test_duplicate_inside_one_stage_rolls_back_the_whole_stage(tmp_path):
    store = ResultStore(str(tmp_path / "r.sqlite"))
    run = make_run(store)
    dup = rows() + [ResultRow("a", 1, "mae", 9.0, "mm", 3)]
    with pytest.raises(IntegrityError):
        store.write_stage(run, 2, "b", dup, stage_key="k2", steps=5, wall_time_s=0.1)
    assert store.long_rows(run) == []


def test_url_normalisation(tmp_path):
    assert normalize_url("sqlite:///:memory:") == "sqlite:///:memory:"
    assert normalize_url(str(tmp_path / "x.db")).startswith("sqlite:////")


def test_a_run_records_threads_protocol_fingerprints_and_its_loss_history(tmp_path):
    import torch

    from uncle_bench.api.testing import contract_registry, tiny_config
    from uncle_bench.engine.runner import run_sequence
    from uncle_bench.evaluation.specs import PROTOCOL_VERSION

    registry = contract_registry(strategies={"finetune": load_registry().strategy("finetune")})
    db = str(tmp_path / "r.sqlite")
    threads = torch.get_num_threads()
    try:
        result = run_sequence(tiny_config("finetune", steps=4), db_url=db,
                              workdir=tmp_path / "w", registry=registry)
    finally:
        torch.set_num_threads(threads)  # the runner sets the process's thread count
    store = ResultStore(db)
    run = store.run(result.run_id)
    assert run["num_threads"] == 1 and run["protocol_version"] == PROTOCOL_VERSION
    assert sorted(run["data_fingerprints"]) == ["tiny-a", "tiny-b", "tiny-c"]
    losses = store.loss_history(result.run_id)
    assert {r["stage"] for r in losses} == {1, 2, 3}
    assert {"total", "saturated"} <= {r["name"] for r in losses}
    assert sorted({r["step"] for r in losses if r["stage"] == 1}) == [2, 4]  # log_every 2


def test_report_shows_runs_with_provenance_and_the_loss_history(tmp_path):
    import csv
    import io

    import torch
    from typer.testing import CliRunner

    from uncle_bench.api.testing import contract_registry, tiny_config
    from uncle_bench.cli import app
    from uncle_bench.engine.runner import run_sequence

    registry = contract_registry(strategies={"ewc": load_registry().strategy("ewc")})
    db = str(tmp_path / "r.sqlite")
    threads = torch.get_num_threads()
    try:
        run = run_sequence(tiny_config("ewc", steps=4), db_url=db, workdir=tmp_path / "w",
                           registry=registry)
    finally:
        torch.set_num_threads(threads)
    runner = CliRunner()
    runs = list(csv.DictReader(io.StringIO(
        runner.invoke(app, ["report", "--db", db, "--table", "runs"]).stdout)))
    assert [r["run_id"] for r in runs] == [run.run_id]
    assert runs[0]["num_threads"] == "1" and runs[0]["protocol_version"] == "1"
    assert "strategies:ewc=uncle-bench-testing" in runs[0]["plugins"]
    losses = list(csv.DictReader(io.StringIO(
        runner.invoke(app, ["report", "--db", db, "--table", "losses"]).stdout)))
    names = {r["name"] for r in losses}
    assert {"total", "saturated", "ewc"} <= names  # the strategy's own term is there too
    assert {r["stage"] for r in losses} == {"1", "2", "3"}
