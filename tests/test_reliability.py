"""Runs never lie about their state, bad input gets one clear line, concurrent use is safe
(the reliability issue). Each test asserts the message and the state left behind."""

from __future__ import annotations

import datetime as dt
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import fake_datasets
from helpers import crash_in_stage
from uncle_bench.cli import app
from uncle_bench.core import atomic
from uncle_bench.engine.config import ConfigError, build_config, load_config_file
from uncle_bench.engine.runner import resume_run, run_sequence
from uncle_bench.plugins import PluginSource, load_registry
from uncle_bench.results.store import LeaseError, ResultRow, ResultStore, StoreError

REPO = Path(__file__).resolve().parents[1]
UB = [sys.executable, "-c", "from uncle_bench.cli import main; main()"]


@pytest.fixture
def registry():
    return load_registry(extra_plugins=[(fake_datasets, PluginSource("fake-datasets", "0.0", "fake"))])


def smoke(**extra):
    return build_config(preset="smoke", overrides={"model": "scaffold-unet", "sequence": "fake-abc", **extra})


def _crashed_run(tmp_path, registry, monkeypatch, workdir):
    db = str(tmp_path / "r.sqlite")
    with crash_in_stage(monkeypatch, 3), pytest.raises(RuntimeError, match="simulated crash"):
        run_sequence(smoke(), db_url=db, workdir=workdir, registry=registry)
    store = ResultStore(db)
    (run,) = store.runs()
    store.close()
    return db, run


# --------------------------------------------------------------------------------------------
# Run state
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_resuming_a_complete_run_whose_workdir_is_gone_changes_nothing(tmp_path, registry):
    db = str(tmp_path / "r.sqlite")
    done = run_sequence(smoke(), db_url=db, workdir=tmp_path / "w", registry=registry)
    before = ResultStore(db).run(done.run_id)
    import shutil

    shutil.rmtree(tmp_path / "w")
    again = resume_run(done.run_id, db_url=db, workdir=tmp_path / "elsewhere", registry=registry)
    after = ResultStore(db).run(done.run_id)
    assert after["status"] == "complete" and after["wall_time_s"] == before["wall_time_s"]
    np.testing.assert_array_equal(again.matrices["mae"], done.matrices["mae"])


@pytest.mark.slow
def test_a_failed_resume_leaves_the_status_as_it_was(tmp_path, registry, monkeypatch):
    db, run = _crashed_run(tmp_path, registry, monkeypatch, tmp_path / "w")
    assert run["status"] == "failed" and run["lease_owner"] is None
    with pytest.raises(FileNotFoundError, match=r"checkpoint of stage 2 not found.*--workdir"):
        resume_run(run["id"], db_url=db, workdir=tmp_path / "nowhere", registry=registry)
    assert ResultStore(db).run(run["id"])["status"] == "failed"


@pytest.mark.slow
def test_checkpoints_are_found_from_another_folder_through_workdir(tmp_path, registry, monkeypatch):
    reference = run_sequence(smoke(), db_url=str(tmp_path / "ref.sqlite"), workdir=tmp_path / "x",
                             registry=registry)
    os.makedirs(tmp_path / "a")
    monkeypatch.chdir(tmp_path / "a")
    db, run = _crashed_run(tmp_path, registry, monkeypatch, Path("work"))  # relative workdir
    stored = ResultStore(db).stages(run["id"])[-1]["checkpoint"]
    assert stored == f"runs/{run['id']}/stage-2.pt"
    monkeypatch.chdir(tmp_path)  # another folder: the same workdir by another path
    resumed = resume_run(run["id"], db_url=db, workdir=tmp_path / "a" / "work", registry=registry)
    for metric in reference.matrices:
        np.testing.assert_array_equal(resumed.matrices[metric], reference.matrices[metric])


@pytest.mark.slow
def test_wall_time_adds_up_over_resumes(tmp_path, registry, monkeypatch):
    db, run = _crashed_run(tmp_path, registry, monkeypatch, tmp_path / "w")
    first = run["wall_time_s"]
    assert first > 0
    resume_run(run["id"], db_url=db, workdir=tmp_path / "w", registry=registry)
    assert ResultStore(db).run(run["id"])["wall_time_s"] > first


def test_a_workdir_that_cannot_hold_checkpoints_fails_before_the_run_row(tmp_path, registry):
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("x")
    db = str(tmp_path / "r.sqlite")
    with pytest.raises(ValueError, match=r"--workdir .*file: is a file, expected a folder"):
        run_sequence(smoke(), db_url=db, workdir=not_a_folder, registry=registry)
    assert not Path(db).exists() or ResultStore(db).runs() == []


@pytest.mark.slow
def test_a_full_disk_fails_naming_the_bytes_leaves_no_tmp_and_resumes_identically(
    tmp_path, registry, monkeypatch
):
    reference = run_sequence(smoke(), db_url=str(tmp_path / "ref.sqlite"), workdir=tmp_path / "x",
                             registry=registry)
    calls = {"n": 0}
    real = atomic.shutil.disk_usage

    def full_after_two(path):
        calls["n"] += 1
        usage = real(path)
        return usage._replace(free=0) if calls["n"] > 2 else usage

    monkeypatch.setattr(atomic.shutil, "disk_usage", full_after_two)
    db = str(tmp_path / "r.sqlite")
    with pytest.raises(atomic.InsufficientSpaceError, match=r"stage-3\.pt: not enough free disk "
                                                            r"space: \d+ bytes needed, 0 free"):
        # stage-end checkpoints only, so the third write is stage 3's
        run_sequence(smoke(train={"checkpoint_every": None}), db_url=db, workdir=tmp_path / "w",
                     registry=registry)
    monkeypatch.setattr(atomic.shutil, "disk_usage", real)
    (run,) = ResultStore(db).runs()
    assert run["status"] == "failed"
    assert list((tmp_path / "w").rglob("*.tmp")) == []
    resumed = resume_run(run["id"], db_url=db, workdir=tmp_path / "w", registry=registry)
    np.testing.assert_array_equal(resumed.matrices["mae"], reference.matrices["mae"])


@pytest.mark.slow
def test_a_stale_tmp_file_from_a_killed_write_is_removed_on_resume(tmp_path, registry, monkeypatch):
    db, run = _crashed_run(tmp_path, registry, monkeypatch, tmp_path / "w")
    left = tmp_path / "w" / "runs" / run["id"] / ".stage-3.pt.abc123.tmp"
    left.write_bytes(b"half a checkpoint")
    resume_run(run["id"], db_url=db, workdir=tmp_path / "w", registry=registry)
    assert not left.exists()


# --------------------------------------------------------------------------------------------
# The lease
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_a_second_resume_of_a_live_run_is_refused_and_a_stale_lease_is_taken_over(
    tmp_path, registry, monkeypatch
):
    db, run = _crashed_run(tmp_path, registry, monkeypatch, tmp_path / "w")
    store = ResultStore(db)
    store.acquire_lease(run["id"], "otherhost:4242:feedbeef", stale_after_s=120)  # a live holder
    with pytest.raises(LeaseError, match=r"being executed by otherhost:4242:feedbeef \(last "
                                         r"heartbeat \d+ s ago\)"):
        resume_run(run["id"], db_url=db, workdir=tmp_path / "w", registry=registry)
    assert len(store.stages(run["id"])) == 3  # stage 0, 1, 2: nothing written by the refused one
    # the holder dies: its heartbeat grows old, and the next resume takes the run over
    old = dt.datetime.now(dt.timezone.utc) - dt.timedelta(seconds=600)
    with store.engine.begin() as conn:
        from sqlalchemy import update

        from uncle_bench.results.store import Run

        conn.execute(update(Run).where(Run.id == run["id"]).values(lease_heartbeat=old))
    resume_run(run["id"], db_url=db, workdir=tmp_path / "w", registry=registry)
    after = store.run(run["id"])
    assert after["status"] == "complete" and after["lease_owner"] is None


def test_a_process_that_lost_its_lease_writes_nothing(tmp_path):
    store = ResultStore(str(tmp_path / "r.sqlite"))
    run_id = store.create_run(model="m", strategy="s", sequence="q", datasets=["a"], seed=0,
                              preset=None, config={}, config_hash="h", harness_version="0",
                              torch_version="0", device="cpu", plugins=[])
    store.acquire_lease(run_id, "first:1:a", stale_after_s=0.0)
    store.acquire_lease(run_id, "second:2:b", stale_after_s=0.0)  # the first looked dead
    assert store.heartbeat(run_id, "first:1:a") is False
    row = ResultRow("a", 1, "mae", 1.0, "mm", 1)
    with pytest.raises(LeaseError, match="taken over by second:2:b"):
        store.write_stage(run_id, 1, "a", [row], stage_key="k", steps=1, wall_time_s=1.0,
                          lease_owner="first:1:a")
    with pytest.raises(LeaseError):
        store.finish_run(run_id, "failed", 1.0, lease_owner="first:1:a")
    assert store.stages(run_id) == [] and store.run(run_id)["status"] == "running"


# --------------------------------------------------------------------------------------------
# The database under concurrent first use
# --------------------------------------------------------------------------------------------

_WRITER = textwrap.dedent(
    """
    import sys, time
    from uncle_bench.results.store import ResultRow, ResultStore
    db, start, tag = sys.argv[1], float(sys.argv[2]), sys.argv[3]
    while time.time() < start:
        pass
    store = ResultStore(db)
    run_id = store.create_run(model="m", strategy=tag, sequence="q", datasets=["a", "b"], seed=0,
                              preset=None, config={}, config_hash="h", harness_version="0",
                              torch_version="0", device="cpu", plugins=[])
    store.acquire_lease(run_id, tag, 120)
    for k in range(3):
        rows = [ResultRow(d, j, m, float(k), "mm", 1) for j, d in enumerate("ab", 1)
                for m in ("mae", "rmse")]
        store.write_stage(run_id, k, None, rows, stage_key=str(k), steps=1, wall_time_s=0.0,
                          lease_owner=tag)
    store.finish_run(run_id, "complete", 0.0, lease_owner=tag)
    """
)


def test_opening_waits_while_another_connection_writes_to_a_rollback_journal_file(tmp_path):
    """SQLite refuses to switch to WAL at once, without its busy handler, while another
    connection holds a write lock (the race of two first openers): opening must wait, not fail."""
    import sqlite3
    import threading

    db = tmp_path / "fresh.sqlite"
    locked, release = threading.Event(), threading.Event()

    def writer():
        conn = sqlite3.connect(db, isolation_level=None)
        conn.execute("CREATE TABLE other (x INTEGER)")
        conn.execute("BEGIN IMMEDIATE")
        conn.execute("INSERT INTO other VALUES (1)")
        locked.set()
        release.wait(10)
        conn.execute("COMMIT")
        conn.close()

    thread = threading.Thread(target=writer)
    thread.start()
    assert locked.wait(10)
    threading.Timer(0.5, release.set).start()
    t0 = time.monotonic()
    store = ResultStore(str(db))
    waited = time.monotonic() - t0
    thread.join()
    with store.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
    assert store.runs() == []
    store.close()
    assert waited >= 0.4


@pytest.mark.slow
def test_four_runs_at_once_on_a_fresh_sqlite_file_lose_nothing(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for trial in range(5):
        db = str(tmp_path / f"t{trial}.sqlite")
        start = time.time() + 1.5
        procs = [subprocess.Popen([sys.executable, "-c", _WRITER, db, str(start), f"w{i}"], env=env,
                                  stderr=subprocess.PIPE, text=True) for i in range(4)]
        errors = [p.communicate(timeout=120)[1] for p in procs]
        assert [p.returncode for p in procs] == [0] * 4, errors
        store = ResultStore(db)
        runs = store.runs()
        assert sorted(r["strategy"] for r in runs) == ["w0", "w1", "w2", "w3"]
        assert all(r["status"] == "complete" for r in runs)
        rows = store.long_rows()
        assert len(rows) == 4 * 3 * 2 * 2
        keys = {(r["run_id"], r["stage"], r["eval_dataset"], r["metric"]) for r in rows}
        assert len(keys) == len(rows)
        store.close()


# --------------------------------------------------------------------------------------------
# One line instead of a traceback
# --------------------------------------------------------------------------------------------


def _cli(*args, **kw):
    out = subprocess.run([*UB, *args], capture_output=True, text=True, timeout=300, **kw)
    return out.returncode, out.stdout, out.stderr


@pytest.mark.parametrize(
    "make_db, message",
    [
        (lambda p: (p / "rand.sqlite").write_bytes(os.urandom(4096)) and str(p / "rand.sqlite"),
         "the file is not an SQLite database"),
        (lambda p: (p / "adir").mkdir() or str(p / "adir"), "is a directory"),
        (lambda p: "foo://bar", "unknown database type 'foo'"),
        (lambda p: "postgresql+psycopg2://u@127.0.0.1/x", "driver 'psycopg2' is not installed"),
    ],
)
def test_bad_databases_get_one_line(tmp_path, make_db, message):
    pytest.importorskip("sqlalchemy")
    db = make_db(tmp_path)
    if "psycopg2" in message and __import__("importlib").util.find_spec("psycopg2"):
        pytest.skip("psycopg2 is installed here")
    for args in (["report", "--db", db],
                 ["run", "--model", "scaffold-unet", "--sequence", "synthetic-nyu_v2-scannet-void",
                  "--preset", "smoke", "--db", db, "--workdir", str(tmp_path / "w"), "--quiet"]):
        rc, _out, err = _cli(*args)
        assert rc == 2, err
        lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("preparing")]
        assert lines[-1].startswith("error: --db") and message in lines[-1], err
        assert "Traceback" not in err


def test_store_errors_name_the_url(tmp_path):
    with pytest.raises(StoreError, match="--db foo://bar: unknown database type"):
        ResultStore("foo://bar")


def test_a_run_that_is_not_there_and_an_empty_database(tmp_path):
    runner = CliRunner()
    db = str(tmp_path / "empty.sqlite")
    ResultStore(db).close()
    result = runner.invoke(app, ["report", "--db", db])
    assert result.exit_code == 1 and "no runs in" in result.output
    result = runner.invoke(app, ["report", "--db", db, "--run", "nope"])
    assert result.exit_code == 2 and "run nope not found" in result.output


def test_report_shows_the_status_and_names_the_missing_cells(tmp_path, registry, monkeypatch):
    db, run = _crashed_run(tmp_path, registry, monkeypatch, tmp_path / "w")
    from uncle_bench.reporting.tables import long_table, summary_table

    store = ResultStore(db)
    rows, runs = store.long_rows(), [{**r, "run_id": r["id"]} for r in store.runs()]
    assert set(long_table(rows)["status"]) == {"failed"}
    mae = summary_table(rows, runs).query("metric == 'mae'").iloc[0]
    assert mae["status"] == "failed" and mae["missing"] == "a_1^3 a_2^3 a_3^3"
    assert np.isnan(mae["average_forgetting_pct"])


def test_config_files_that_are_not_text_or_not_files(tmp_path):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes("model: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin1\.yaml is not UTF-8 text"):
        load_config_file(bad)
    with pytest.raises(ConfigError, match=r"is a directory, expected a YAML or JSON file"):
        load_config_file(tmp_path)
    with pytest.raises(ConfigError, match=r"train\.batch_size: .*expected a number, got the boolean"):
        build_config(preset="smoke", overrides={"model": "m", "sequence": "q"},
                     set_items=["train.batch_size=true"])


def test_predict_with_a_file_that_is_not_a_checkpoint(tmp_path):
    fake = tmp_path / "model.pt"
    fake.write_bytes(b"not a checkpoint at all")
    for name in ("image.png", "sparse.png", "K.txt"):
        (tmp_path / name).write_bytes(b"")
    result = CliRunner().invoke(app, ["predict", "--model", "scaffold-unet", "--checkpoint",
                                      str(fake), "--image", str(tmp_path / "image.png"),
                                      "--sparse-depth", str(tmp_path / "sparse.png"),
                                      "--intrinsics", str(tmp_path / "K.txt")])
    assert result.exit_code == 2
    assert "model.pt: not a readable checkpoint" in result.output


# --------------------------------------------------------------------------------------------
# Interrupts
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_finishes_the_step_marks_the_run_interrupted_and_says_how_to_resume(
    tmp_path, signum, code
):
    db = str(tmp_path / "r.sqlite")
    args = ["run", "--model", "scaffold-unet", "--sequence", "synthetic-nyu_v2-scannet-void",
            "--preset", "smoke", "--set", "train.schedule=[{lr: 0.001, until: 100000}]",
            "--set", "num_threads=1", "--db", db, "--workdir", str(tmp_path / "w"), "--quiet"]
    proc = subprocess.Popen([*UB, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:  # wait for setup to end (the run row exists, training starts)
        if line.startswith("run ") and " on " in line:
            break
    time.sleep(2.0)
    proc.send_signal(signum)
    _out, err = proc.communicate(timeout=300)
    assert proc.returncode == code, err
    (run,) = ResultStore(db).runs()
    assert run["status"] == "interrupted" and run["lease_owner"] is None
    assert f"resume with: uncle-bench run --resume {run['id']} --db {db}" in err
    assert "Traceback" not in err


_RUNNER = textwrap.dedent(
    """
    import sys, time
    from uncle_bench.api import get_registry
    from uncle_bench.api.testing import contract_registry, tiny_config
    from uncle_bench.engine.runner import run_sequence
    db, start, seed, work = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    config = tiny_config("finetune", seed=seed, steps=2)
    registry = contract_registry(strategies={"finetune": get_registry().strategy("finetune")})
    while time.time() < start:
        pass
    run_sequence(config, db_url=db, workdir=work, registry=registry)
    """
)


@pytest.mark.slow
def test_four_real_runs_started_at_once_on_a_fresh_sqlite_file(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    db = str(tmp_path / "runs.sqlite")
    start = time.time() + 8.0  # every process has imported torch and built its config by then
    procs = [subprocess.Popen([sys.executable, "-c", _RUNNER, db, str(start), str(i),
                               str(tmp_path / f"w{i}")], env=env, stderr=subprocess.PIPE, text=True)
             for i in range(4)]
    errors = [p.communicate(timeout=600)[1] for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, errors
    store = ResultStore(db)
    runs = store.runs()
    assert sorted(r["seed"] for r in runs) == [0, 1, 2, 3]
    assert all(r["status"] == "complete" for r in runs)
    rows = store.long_rows()
    assert len(rows) == 4 * 4 * 3 * 4  # runs x stages (0-3) x datasets x metrics
    assert len({(r["run_id"], r["stage"], r["eval_dataset"], r["metric"]) for r in rows}) == len(rows)
