"""Results in a real PostgreSQL server: migrations, and one sweep written by several processes
at once.

The server is named by ``UNCLE_BENCH_TEST_POSTGRES_URL`` (a SQLAlchemy URL whose user may create
databases), which ``.ci/run`` sets after starting Debian's PostgreSQL on localhost. Each test
works in a database of its own, created and dropped here. Without the variable the tests are
skipped locally and fail under CI.
"""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
import sqlalchemy as sa
import yaml

ENV = "UNCLE_BENCH_TEST_POSTGRES_URL"
TESTS = Path(__file__).resolve().parent


def _server_url() -> str:
    url = os.environ.get(ENV)
    if not url:
        message = (f"no PostgreSQL server: set {ENV}=postgresql+psycopg://USER:PASSWORD@HOST:PORT/DB "
                   "(.ci/run starts Debian's postgresql and sets it)")
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    try:
        import psycopg  # noqa: F401
    except ImportError:
        if os.environ.get("CI"):
            raise
        pytest.skip("the PostgreSQL driver is the extra uncle-bench[postgres] (psycopg)")
    return url


@pytest.fixture
def pg_url():
    """A new, empty database on the test server; dropped afterwards."""
    server = sa.engine.make_url(_server_url())
    name = f"uncle_test_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(server, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    try:
        yield server.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def test_migrations_on_postgres_build_the_models_and_open_the_first_schema(pg_url):
    from test_migrations import (
        check_opens_and_writes,
        first_released_schema,
        models_match_the_migrations,
    )

    first_released_schema(pg_url)
    check_opens_and_writes(pg_url)
    assert models_match_the_migrations(pg_url) == []


GRID = {
    "registry": "sweep_registry:registry",
    "models": ["tiny"],
    "strategies": ["finetune", "ewc", "replay"],
    "sequences": ["tiny-ab"],
    "seeds": [0],
    "num_threads": 1,
    "workers": 1,
    "config": {
        "train": {"unit": "steps", "schedule": [{"lr": 1.0e-3, "until": 3}], "batch_size": 4,
                  "crop": "dataset", "log_every": 3, "pose": "dataset"},
        "loss": {"w_smoothness": 0.1},
        "device": "cpu",
    },
}


def _sweep(grid: Path, db: str, workdir: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen(
        [sys.executable, "-c", "from uncle_bench.cli import main; main()", "sweep", str(grid),
         "--db", db, "--workdir", str(workdir), "--executor", "local", "--quiet"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _table(url: str, sql: str) -> list[tuple]:
    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            return [tuple(r) for r in conn.execute(sa.text(sql))]
    finally:
        engine.dispose()


@pytest.mark.slow
def test_one_sweep_from_three_processes_at_once_writes_every_row_exactly_once(pg_url, tmp_path):
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump(GRID))
    # three drivers on a new database at once: they create the schema together, claim the
    # runs between them and write their stages concurrently
    drivers = [_sweep(grid, pg_url, tmp_path / "work") for _ in range(3)]
    outputs = [p.communicate(timeout=600)[0] for p in drivers]
    assert all(p.returncode == 0 for p in drivers), "\n\n".join(outputs)
    runs = _table(pg_url, "SELECT id, status FROM runs")
    assert len(runs) == 3 and {s for _, s in runs} == {"complete"}
    stages = _table(pg_url, "SELECT run_id, stage FROM stages")
    assert sorted(stages) == sorted({(r, s) for r, _ in runs for s in (0, 1, 2)})
    cells = _table(pg_url, "SELECT run_id, stage, eval_dataset, metric, value FROM results "
                           "ORDER BY run_id, stage, eval_dataset, metric")
    assert len(cells) == 3 * 3 * 2 * 4  # runs x stages 0-2 x datasets x metrics
    assert len({c[:4] for c in cells}) == len(cells)  # none twice
    # the same sweep by one process into SQLite, on its own workdir, gives the same values
    sqlite = f"sqlite:///{tmp_path / 'one.sqlite'}"
    single = _sweep(grid, sqlite, tmp_path / "work-sqlite")
    output = single.communicate(timeout=600)[0]
    assert single.returncode == 0, output
    assert _table(sqlite, "SELECT run_id, stage, eval_dataset, metric, value FROM results "
                          "ORDER BY run_id, stage, eval_dataset, metric") == cells
    # each run was executed by one of the drivers; the others skipped it
    skipped = sum(o.count("skipped") for o in outputs)
    assert skipped >= 6, "\n\n".join(outputs)
