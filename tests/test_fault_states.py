"""Truthful run and sweep states after faults: a same-host lease whose process is gone, a
database that goes away during a run, SIGKILL of a run or of a sweep driver, restarts, URLs
with passwords, read-only databases. The subprocess tests run the real command line (with a
timeout) and end every process they started."""

from __future__ import annotations

import contextlib
import csv
import io
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import yaml
from sqlalchemy.exc import OperationalError
from test_postgres import pg_url  # noqa: F401 - the fixture: a database of its own
from typer.testing import CliRunner

from uncle_bench.api.testing import contract_registry, tiny_config
from uncle_bench.cli.app import app
from uncle_bench.core.liveness import owner_tag, process_alive, process_start, this_host
from uncle_bench.engine.runner import RunHooks, resume_run, run_sequence
from uncle_bench.results.store import (
    DatabaseUnreachable,
    LeaseError,
    ResultRow,
    ResultStore,
    shown_status,
)

REPO = Path(__file__).resolve().parents[1]
UB = [sys.executable, "-c", "from uncle_bench.cli import main; main()"]

# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _registry():
    from uncle_bench_plugins.strategies.finetune import Finetune

    return contract_registry(strategies={"finetune": Finetune})


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "run_id"} for r in rows]


def _rows(db: str, run_id: str | None = None):
    store = ResultStore(db)
    try:
        return store.long_rows(run_id)
    finally:
        store.close()


def _dead_owner() -> str:
    """The owner tag of a process of this host that has ended (and been reaped)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait(timeout=60)
    return f"{this_host()}:{proc.pid}:0badc0de"


def _bare_run(store: ResultStore) -> str:
    return store.create_run(model="m", strategy="s", sequence="q", datasets=["a"], seed=0,
                            preset=None, config={}, config_hash="h", harness_version="0",
                            torch_version="0", device="cpu", plugins=[])


def _end(*procs: subprocess.Popen) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


def _end_pids(pids) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


_GATE_PLUGIN = textwrap.dedent(
    '''
    """Tiny model and datasets for the command line. ``gate-b`` (stage 2 of ``gate-abc``) blocks
    its training samples once a stage-1 checkpoint exists under $FAULT_GATE, after writing
    ``reached-PID`` there: the test then knows that stage 1 is written and which process is
    blocked inside stage 2 when it kills it."""
    import glob, os, time
    from pathlib import Path
    from uncle_bench.api import hookimpl
    from uncle_bench.api.testing import TinyA, TinyB, TinyC, TinyModel, contract_registry

    class GateB(TinyB):
        name = "gate-b"

        def train_sample(self, index):
            gate = os.environ.get("FAULT_GATE")
            if gate and glob.glob(os.path.join(gate, "runs", "*", "stage-1.pt")):
                Path(gate, f"reached-{os.getpid()}").write_text("")
                time.sleep(600)
            return super().train_sample(index)

    @hookimpl
    def uncle_bench_register_models(register):
        register("tiny", TinyModel)

    @hookimpl
    def uncle_bench_register_datasets(register):
        for cls in (TinyA, GateB, TinyC):
            register(cls.name, cls)

    @hookimpl
    def uncle_bench_register_sequences(register):
        register("gate-abc", ["tiny-a", "gate-b", "tiny-c"])

    def registry():
        """For sweep grids (``registry: fault_gate_plugin:registry``)."""
        from uncle_bench_plugins.strategies.finetune import Finetune
        return contract_registry(strategies={"finetune": Finetune}, datasets={"gate-b": GateB},
                                 sequences={"gate-ab": ["tiny-a", "gate-b"]})
    '''
)


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """The subprocesses' environment: the gate plugin installed (a module and its dist-info on
    PYTHONPATH), the default lease staleness (120 s), no stage cache."""
    site = tmp_path / "site"
    if not site.exists():
        info = site / "fault_gate-0.0.dist-info"
        info.mkdir(parents=True)
        (site / "fault_gate_plugin.py").write_text(_GATE_PLUGIN)
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fault-gate\nVersion: 0.0\n")
        (info / "entry_points.txt").write_text("[uncle_bench]\nfault_gate_plugin = fault_gate_plugin\n")
    env = {k: v for k, v in os.environ.items()
           if k not in ("UNCLE_BENCH_STAGE_CACHE", "UNCLE_BENCH_LEASE_STALE_S", "FAULT_GATE")}
    env.update(PYTHONPATH=os.pathsep.join([str(site), str(REPO)]), **extra)
    return env


def _wait_for_gate(gate: Path, proc: subprocess.Popen, timeout: float = 240) -> int:
    """The PID of the process that reached the gate (blocked inside stage 2)."""
    deadline = time.time() + timeout
    while not list(gate.glob("reached-*")):
        assert proc.poll() is None, proc.communicate()[0]
        assert time.time() < deadline, "no process reached stage 2's gate"
        time.sleep(0.05)
    return int(next(gate.glob("reached-*")).name.split("-")[1])


def _csv(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


# --------------------------------------------------------------------------------------------
# 1. Lease liveness: a same-host lease whose process is gone is dead at once
# --------------------------------------------------------------------------------------------


def test_a_same_host_lease_whose_process_is_gone_or_reused_is_taken_over_at_once(tmp_path):
    store = ResultStore(str(tmp_path / "r.sqlite"))
    try:
        gone = _bare_run(store)
        store.acquire_lease(gone, _dead_owner(), stale_after_s=120)
        store.acquire_lease(gone, "me:1:a", stale_after_s=120)  # no 120 s wait
        assert store.run(gone)["lease_owner"] == "me:1:a"
        # a live PID that is another process than the one that took the lease (a reused PID)
        reused = _bare_run(store)
        start = int(process_start(os.getpid()) or 0)
        store.acquire_lease(reused, f"{this_host()}:{os.getpid()}:feed.{start + 1}", 120)
        store.acquire_lease(reused, "me:1:a", stale_after_s=120)
        assert store.run(reused)["lease_owner"] == "me:1:a"
        # a live holder of this host, and one of another host, keep their leases
        for holder in (owner_tag(), "otherhost:4242:feedbeef"):
            live = _bare_run(store)
            store.acquire_lease(live, holder, stale_after_s=120)
            with pytest.raises(LeaseError, match=r"being executed by .*whose process on this "
                                                 r"host is gone, is taken over"):
                store.acquire_lease(live, "me:1:a", stale_after_s=120)
            assert store.run(live)["lease_owner"] == holder
        # the sweep's claim follows the same rule
        cell = _bare_run(store)
        store.acquire_lease(cell, _dead_owner(), stale_after_s=120)
        assert store.claim_run(cell, "driver:2:b", 120)[0] == "resumed"
    finally:
        store.close()


def test_a_claim_never_resurrects_a_run_completed_under_it(tmp_path):
    """A claim of a run that its holder has completed and released answers ``complete`` and
    leaves the run complete: the lease update checks the status in the same statement, so a
    claimer that read ``running`` just before cannot set a finished run back to running."""
    store = ResultStore(str(tmp_path / "r.sqlite"))
    try:
        run = _bare_run(store)
        store.acquire_lease(run, "holder:1:a", stale_after_s=120)
        store.finish_run(run, "complete", 1.0, lease_owner="holder:1:a")
        with pytest.raises(LeaseError, match="is complete"):
            store.acquire_lease(run, "claimer:2:b", 120, unless_complete=True)
        assert store.run(run)["status"] == "complete" and store.run(run)["lease_owner"] is None
        assert store.claim_run(run, "claimer:2:b", 120)[0] == "complete"
        assert store.run(run)["status"] == "complete"
        # a resume (no unless_complete) still leases a complete run, as before
        store.acquire_lease(run, "resumer:3:c", 120)
        assert store.run(run)["lease_owner"] == "resumer:3:c"
    finally:
        store.close()


# --------------------------------------------------------------------------------------------
# 2. The database goes away during a run
# --------------------------------------------------------------------------------------------


def _outage() -> OperationalError:
    import sqlite3

    return OperationalError("INSERT INTO stages ...", {}, sqlite3.OperationalError("disk I/O error"))


def test_a_run_whose_stage_write_fails_stops_with_one_line_and_ends_failed(tmp_path, monkeypatch):
    db, work = str(tmp_path / "r.sqlite"), tmp_path / "w"
    write = ResultStore.write_stage

    def failing(self, run_id, stage, *args, **kwargs):
        if stage >= 2:
            raise _outage()
        return write(self, run_id, stage, *args, **kwargs)

    monkeypatch.setattr(ResultStore, "write_stage", failing)
    with pytest.raises(DatabaseUnreachable) as info:
        run_sequence(tiny_config(steps=2), db_url=db, workdir=work, registry=_registry())
    store = ResultStore(db)
    (run,) = store.runs()
    message = str(info.value)
    assert message == (
        f"the results database {db} is unreachable (OperationalError: disk I/O error); the run "
        "stopped after stage 1; finished stages are kept, it is marked failed; resume with "
        f"uncle-bench run --resume {run['id']}")
    assert "\n" not in message
    assert run["status"] == "failed" and run["lease_owner"] is None  # the database came back
    assert [s["stage"] for s in store.stages(run["id"])] == [0, 1]
    store.close()
    monkeypatch.setattr(ResultStore, "write_stage", write)
    resume_run(run["id"], db_url=db, workdir=work, registry=_registry())
    straight = str(tmp_path / "straight.sqlite")
    run_sequence(tiny_config(steps=2), db_url=straight, workdir=tmp_path / "s", registry=_registry())
    assert _strip(_rows(db)) == _strip(_rows(straight))


def test_a_heartbeat_that_keeps_failing_stops_the_run(tmp_path, monkeypatch):
    monkeypatch.setenv("UNCLE_BENCH_LEASE_STALE_S", "0.4")  # a beat every 0.1 s
    db = str(tmp_path / "r.sqlite")

    class Outage(RunHooks):
        def before_stage(self, run, stage):
            if stage == 1:
                monkeypatch.setattr(ResultStore, "heartbeat",
                                    lambda *_a, **_k: (_ for _ in ()).throw(_outage()))
                time.sleep(1.0)  # the beats fail for longer than stale / 2

    with pytest.raises(DatabaseUnreachable, match=r"unreachable \(OperationalError: disk I/O "
                                                  r"error\); the run stopped after stage 0;"):
        run_sequence(tiny_config(steps=2), db_url=db, workdir=tmp_path / "w",
                     registry=_registry(), hooks=Outage())
    store = ResultStore(db)
    (run,) = store.runs()
    assert run["status"] == "failed" and [s["stage"] for s in store.stages(run["id"])] == [0]
    store.close()


_DOWN_AFTER_STAGE_1 = textwrap.dedent(
    """
    import sqlite3, sys
    from sqlalchemy.exc import OperationalError
    from uncle_bench.results.store import ResultStore

    def down(*_args, **_kwargs):
        raise OperationalError("UPDATE runs ...", {}, sqlite3.OperationalError("disk I/O error"))

    write = ResultStore.write_stage

    def write_stage(self, run_id, stage, *args, **kwargs):
        if stage >= 2:  # from now on the database never answers
            for name in ("write_stage", "finish_run", "heartbeat", "release_lease"):
                setattr(ResultStore, name, down)
            down()
        return write(self, run_id, stage, *args, **kwargs)

    ResultStore.write_stage = write_stage
    from uncle_bench.cli import main
    main(sys.argv[1:])
    """
)


@pytest.mark.slow
def test_a_run_that_cannot_reach_its_database_again_shows_as_orphaned(tmp_path):
    db, work = str(tmp_path / "r.sqlite"), tmp_path / "w"
    args = ["run", "--model", "tiny", "--strategy", "finetune", "--sequence", "gate-abc",
            "--preset", "smoke", "--set", "num_threads=1", "--quiet", "--db", db,
            "--workdir", str(work)]
    proc = subprocess.run([sys.executable, "-c", _DOWN_AFTER_STAGE_1, *args], capture_output=True,
                          text=True, timeout=300, env=_env(tmp_path, UNCLE_BENCH_DB_RETRY_S="0.5"))
    assert proc.returncode == 2, proc.stderr
    store = ResultStore(db)
    (run,) = store.runs()
    store.close()
    assert proc.stderr.strip().splitlines()[-1] == (
        f"error: the results database {db} is unreachable (OperationalError: disk I/O error); "
        "the run stopped after stage 1; finished stages are kept, it could not be marked failed: "
        f"uncle-bench report shows it as orphaned; resume with uncle-bench run --resume {run['id']}")
    assert run["status"] == "running" and shown_status(run) == "orphaned"
    runner = CliRunner()
    long = runner.invoke(app, ["report", "--db", db, "--format", "csv"])
    assert long.exit_code == 0, long.output
    assert {r["status"] for r in _csv(long.stdout)} == {"orphaned"}
    runs = runner.invoke(app, ["report", "--db", db, "--table", "runs"])
    assert [r["status"] for r in _csv(runs.stdout)] == ["orphaned"]
    assert f"note: run {run['id']} is orphaned" in runs.stderr
    from uncle_bench.reporting.site import collect_runs

    (site_run,), _, _ = collect_runs(db, registry=contract_registry())
    assert site_run.status == "orphaned"
    # the process is gone: a resume takes the run over at once and completes it
    resumed = subprocess.run([*UB, "run", "--resume", run["id"], "--db", db, "--workdir",
                              str(work), "--quiet"], capture_output=True, text=True, timeout=300,
                             env=_env(tmp_path))
    assert resumed.returncode == 0, resumed.stderr
    assert ResultStore(db).run(run["id"])["status"] == "complete"


def test_a_postgres_server_that_goes_away_after_stage_1_ends_the_run_failed(
    pg_url, tmp_path, monkeypatch  # noqa: F811 - the fixture imported from test_postgres
):
    import sqlalchemy as sa

    url, name = pg_url, sa.engine.make_url(pg_url).database
    admin = sa.create_engine(sa.engine.make_url(pg_url).set(database="postgres"),
                             isolation_level="AUTOCOMMIT")
    monkeypatch.setenv("UNCLE_BENCH_DB_RETRY_S", "60")

    def connections(allowed: bool) -> None:
        with admin.connect() as conn:
            conn.execute(sa.text(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS {str(allowed).lower()}'))
            if not allowed:  # and drop the run's open connections
                conn.execute(sa.text("SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                                     "WHERE datname = :name"), {"name": name})

    class Outage(RunHooks):
        def after_evaluate(self, run, stage, rows):
            if stage == 1:
                connections(False)
                threading.Timer(3.0, connections, (True,)).start()  # back while it retries

    with pytest.raises(DatabaseUnreachable, match=r"is unreachable \(OperationalError: .*\); "
                                                  r"the run stopped after stage 1; finished "
                                                  r"stages are kept, it is marked failed;"):
        run_sequence(tiny_config(steps=2), db_url=url, workdir=tmp_path / "w",
                     registry=_registry(), hooks=Outage())
    store = ResultStore(url)
    (run,) = store.runs()
    assert run["status"] == "failed" and run["lease_owner"] is None
    assert [s["stage"] for s in store.stages(run["id"])] == [0, 1]
    store.close()
    resume_run(run["id"], db_url=url, workdir=tmp_path / "w", registry=_registry())
    straight = str(tmp_path / "straight.sqlite")
    run_sequence(tiny_config(steps=2), db_url=straight, workdir=tmp_path / "s", registry=_registry())
    assert _strip(_rows(url)) == _strip(_rows(straight))
    admin.dispose()


# --------------------------------------------------------------------------------------------
# 3. A sweep whose driver was killed, started again
# --------------------------------------------------------------------------------------------

GRID = {
    "registry": "fault_gate_plugin:registry",
    "models": ["tiny"],
    "strategies": ["finetune"],
    "sequences": ["gate-ab"],
    "seeds": [0, 1],
    "num_threads": 1,
    "workers": 1,
    "retries": 0,
    "config": {
        "train": {"unit": "steps", "schedule": [{"lr": 1.0e-3, "until": 2}], "batch_size": 4,
                  "crop": "dataset", "log_every": 2, "pose": "dataset"},
        "loss": {"w_smoothness": 0.1},
        "device": "cpu",
    },
}


@pytest.mark.slow
def test_a_restarted_sweep_ends_the_dead_drivers_workers_and_finishes_every_run(tmp_path):
    grid, db, work = tmp_path / "grid.yaml", str(tmp_path / "r.sqlite"), tmp_path / "w"
    grid.write_text(yaml.safe_dump(GRID))
    work.mkdir()
    args = [*UB, "sweep", str(grid), "--db", db, "--workdir", str(work), "--executor", "local"]
    driver = subprocess.Popen(args, env=_env(tmp_path, FAULT_GATE=str(work)),
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    worker = None
    try:
        worker = _wait_for_gate(work, driver)
        driver.kill()  # SIGKILL: the driver cleans nothing up
        driver.wait(timeout=60)
        assert process_alive(worker)  # its worker, blocked in a task, outlives it
        again = subprocess.run(args, env=_env(tmp_path), capture_output=True, text=True,
                               timeout=300)
        assert again.returncode == 0, again.stdout + again.stderr
        assert f"ended 1 orphaned worker process(es) (pid {worker}) of sweep driver" in again.stdout
        assert "0 tasks failed or not run, 0 of 2 runs unfinished" in again.stdout.splitlines()[-1]
        deadline = time.time() + 10
        while process_alive(worker) and time.time() < deadline:
            time.sleep(0.05)
        assert not process_alive(worker)
        store = ResultStore(db)
        runs = store.runs()
        assert len(runs) == 2 and {r["status"] for r in runs} == {"complete"}
        assert sorted(s["stage"] for r in runs for s in store.stages(r["id"])) == [0, 0, 1, 1, 2, 2]
        store.close()
        assert not list((work / "sweeps").iterdir())  # the drivers' records are gone
    finally:
        _end(driver)
        if worker is not None:
            _end_pids([worker])


@pytest.mark.slow
def test_a_sweep_waits_for_a_live_holder_and_takes_the_run_over_when_it_stops(tmp_path):
    from uncle_bench.engine import sweep
    from uncle_bench.engine.executors import LocalExecutor

    grid = {**GRID, "registry": "sweep_registry:registry", "sequences": ["tiny-ab"], "seeds": [0]}
    (tmp_path / "grid.yaml").write_text(yaml.safe_dump(grid))
    plan = sweep.plan_sweep(sweep.load_grid(tmp_path / "grid.yaml"))
    (cell,) = plan.cells
    db = str(tmp_path / "r.sqlite")
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        store = ResultStore(db)
        owner = f"{this_host()}:{holder.pid}:c0ffee00.{process_start(holder.pid)}"
        fields = sweep._run_fields(cell, sweep.load_sweep_registry(grid["registry"]), plan.grid)
        assert store.claim_run(cell.run_id, owner, 120, **fields)[0] == "new"
        store.close()
        threading.Timer(3.0, holder.kill).start()  # the holder stops without finishing
        lines: list[str] = []
        result = sweep.run_sweep(plan, executor=LocalExecutor(workers=1), db_url=db,
                                 workdir=tmp_path / "w", echo=lines.append)
    finally:
        _end(holder)
    assert f"{cell.label}: run {cell.run_id} is being executed by {owner}; waiting for it" in lines
    assert f"{cell.label}: {owner} stopped before completing it; taking it over" in lines
    assert result.ok and [c.status for c in result.cells] == ["complete"]
    assert ResultStore(db).run(cell.run_id)["status"] == "complete"


# --------------------------------------------------------------------------------------------
# 4. run --resume right after a SIGKILL
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_resume_right_after_sigkill_is_accepted_at_once_and_gives_a_straight_runs_rows(tmp_path):
    args = ["run", "--model", "tiny", "--strategy", "finetune", "--sequence", "gate-abc",
            "--preset", "smoke", "--set", "num_threads=1", "--quiet"]
    db, work = str(tmp_path / "r.sqlite"), tmp_path / "w"
    work.mkdir()
    proc = subprocess.Popen([*UB, *args, "--db", db, "--workdir", str(work)],
                            env=_env(tmp_path, FAULT_GATE=str(work)), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        _wait_for_gate(work, proc)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        _end(proc)
    store = ResultStore(db)
    (run,) = store.runs()
    assert run["status"] == "running" and [s["stage"] for s in store.stages(run["id"])] == [0, 1]
    store.close()
    resumed = subprocess.run([*UB, "run", "--resume", run["id"], "--db", db, "--workdir",
                              str(work), "--quiet"], capture_output=True, text=True, timeout=300,
                             env=_env(tmp_path))
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming after stage 1" in resumed.stdout
    straight = str(tmp_path / "straight.sqlite")
    ref = subprocess.run([*UB, *args, "--db", straight, "--workdir", str(tmp_path / "s")],
                         capture_output=True, text=True, timeout=300, env=_env(tmp_path))
    assert ref.returncode == 0, ref.stderr
    assert _strip(_rows(db)) == _strip(_rows(straight))


# --------------------------------------------------------------------------------------------
# 5. Passwords in database URLs are never printed
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", [["report"], ["run", "--resume", "some-run"], ["sweep", "GRID"]])
def test_a_database_url_is_printed_without_its_password(tmp_path, command, capsys):
    from uncle_bench.cli import main

    url = "postgresql+psycopg://bench:s3cret-pw@127.0.0.1:9/results"
    (tmp_path / "grid.yaml").write_text(yaml.safe_dump({**GRID, "registry": None,
                                                        "sequences": ["synthetic-nyu_v2-scannet-void"],
                                                        "models": ["scaffold-unet"], "seeds": [0]}))
    command = [str(tmp_path / "grid.yaml") if c == "GRID" else c for c in command]
    with pytest.raises(SystemExit) as info:
        main([*command, "--db", url, "--workdir", str(tmp_path / "w")] if command[0] != "report"
             else [*command, "--db", url])
    err = capsys.readouterr().err
    assert info.value.code == 2, err
    assert "s3cret-pw" not in err and "bench:***@127.0.0.1:9/results" in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("error: ")


# --------------------------------------------------------------------------------------------
# 6. report on a read-only database
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _read_only(*paths: Path):
    """Make ``paths`` read-only for this process: chmod, or the immutable attribute for root
    (who writes through any mode)."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in paths}
        for p in paths:
            p.chmod(0o555 if p.is_dir() else 0o444)
        try:
            yield
        finally:
            for p, mode in modes.items():
                p.chmod(mode)
        return
    done = []
    try:
        for p in paths:
            if subprocess.run(["chattr", "+i", str(p)], capture_output=True).returncode != 0:
                pytest.skip("root, and the file system has no immutable attribute (chattr +i)")
            done.append(p)
        yield
    finally:
        for p in done:
            subprocess.run(["chattr", "-i", str(p)], capture_output=True)


def _small_db(path: Path) -> None:
    store = ResultStore(str(path))
    run_id = store.create_run(model="m", strategy="s", sequence="q", datasets=["a", "b"], seed=0,
                              preset="smoke", config={}, config_hash="h", harness_version="0",
                              torch_version="0", device="cpu", plugins=[])
    store.acquire_lease(run_id, "me:1:a", 120)
    for k in range(3):
        rows = [ResultRow(d, j, m, float(k + j), "mm", 1) for j, d in enumerate("ab", 1)
                for m in ("mae", "rmse", "imae", "irmse")]
        store.write_stage(run_id, k, None if k == 0 else "ab"[k - 1], rows, stage_key=str(k),
                          steps=1, wall_time_s=0.0, lease_owner="me:1:a",
                          losses=[(1, {"total": 1.0})] if k else ())
    store.finish_run(run_id, "complete", 0.0, lease_owner="me:1:a")
    store.close()


@pytest.mark.parametrize("folder_read_only", [False, True])
def test_report_reads_a_read_only_database_without_writing(tmp_path, folder_read_only):
    folder = tmp_path / "db"
    folder.mkdir()
    db = folder / "r.sqlite"
    _small_db(db)
    before = db.read_bytes()
    runner = CliRunner()
    with _read_only(db, *([folder] if folder_read_only else [])):
        for table in ("long", "summary", "seeds", "runs", "losses", "selection", "ranks"):
            result = runner.invoke(app, ["report", "--db", str(db), "--table", table])
            assert result.exit_code == 0, (table, result.output)
        long = _csv(runner.invoke(app, ["report", "--db", str(db)]).stdout)
        assert len(long) == 3 * 2 * 4 and {r["status"] for r in long} == {"complete"}
    assert db.read_bytes() == before


def test_report_names_a_needed_migration_instead_of_writing(tmp_path):
    from test_migrations import first_released_schema

    db = tmp_path / "old.sqlite"
    first_released_schema(f"sqlite:///{db}")
    before = db.read_bytes()
    result = CliRunner().invoke(app, ["report", "--db", str(db)])
    assert result.exit_code == 2
    assert result.output.strip() == (
        f"error: --db {db}: the database has no recorded schema revision, this uncle-bench reads "
        "'0004'; a read-only command does not migrate it: open it once with a writing command "
        "(uncle-bench run, sweep) or upgrade uncle-bench if it is newer")
    assert db.read_bytes() == before
