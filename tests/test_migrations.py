"""Schema migrations (Alembic): older results files open, the models match the migrations."""

from __future__ import annotations

import datetime as dt
import multiprocessing

import pytest
import sqlalchemy as sa

from uncle_bench.results.store import SCHEMA_REVISION, Base, ResultRow, ResultStore, StoreError


def first_released_schema(url: str, *, extra_run_columns: dict | None = None) -> None:
    """Write the first released schema (commit f714671's tables, written out again here) and
    one run with one stage into ``url``; ``extra_run_columns`` adds columns an older version's
    hand-made migration added."""
    meta = sa.MetaData()
    runs = sa.Table(
        "runs", meta,
        sa.Column("id", sa.String(36), primary_key=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True)),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("model", sa.String(128), nullable=False),
        sa.Column("strategy", sa.String(128), nullable=False),
        sa.Column("sequence", sa.String(256), nullable=False),
        sa.Column("datasets", sa.JSON, nullable=False),
        sa.Column("seed", sa.Integer, nullable=False),
        sa.Column("preset", sa.String(32)),
        sa.Column("config", sa.JSON, nullable=False),
        sa.Column("config_hash", sa.String(64), nullable=False, index=True),
        sa.Column("harness_version", sa.String(32), nullable=False),
        sa.Column("torch_version", sa.String(64), nullable=False),
        sa.Column("device", sa.String(64), nullable=False),
        sa.Column("plugins", sa.JSON, nullable=False),
        sa.Column("wall_time_s", sa.Float),
        *[sa.Column(name, type_) for name, type_ in (extra_run_columns or {}).items()],
    )
    stages = sa.Table(
        "stages", meta,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.String(36), sa.ForeignKey("runs.id"), nullable=False, index=True),
        sa.Column("stage", sa.Integer, nullable=False),
        sa.Column("train_dataset", sa.String(128)),
        sa.Column("stage_key", sa.String(64), nullable=False),
        sa.Column("steps", sa.Integer, nullable=False),
        sa.Column("wall_time_s", sa.Float, nullable=False),
        sa.Column("checkpoint", sa.String(1024)),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("run_id", "stage", name="uq_stage"),
    )
    results = sa.Table(
        "results", meta,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.String(36), sa.ForeignKey("runs.id"), nullable=False, index=True),
        sa.Column("stage", sa.Integer, nullable=False),
        sa.Column("train_dataset", sa.String(128)),
        sa.Column("eval_dataset", sa.String(128), nullable=False),
        sa.Column("eval_index", sa.Integer, nullable=False),
        sa.Column("metric", sa.String(32), nullable=False),
        sa.Column("value", sa.Float, nullable=False),
        sa.Column("unit", sa.String(16), nullable=False),
        sa.Column("num_images", sa.Integer, nullable=False),
        sa.UniqueConstraint("run_id", "stage", "eval_dataset", "metric", name="uq_result"),
    )
    engine = sa.create_engine(url)
    now = dt.datetime(2026, 12, 1, tzinfo=dt.timezone.utc)
    with engine.begin() as conn:
        meta.create_all(conn)
        conn.execute(runs.insert().values(
            id="old-run", created_at=now, finished_at=now, status="complete", model="m",
            strategy="finetune", sequence="q", datasets=["a", "b"], seed=0, preset="smoke",
            config={"x": 1}, config_hash="h" * 64, harness_version="0.0.1", torch_version="t",
            device="cpu", plugins=[], wall_time_s=3.0))
        conn.execute(stages.insert().values(run_id="old-run", stage=1, train_dataset="a",
                                            stage_key="k1", steps=6, wall_time_s=1.0,
                                            finished_at=now))
        conn.execute(results.insert().values(run_id="old-run", stage=1, train_dataset="a",
                                             eval_dataset="a", eval_index=1, metric="mae",
                                             value=123.5, unit="mm", num_images=4))
    engine.dispose()


def check_opens_and_writes(url: str) -> None:
    store = ResultStore(url)
    try:
        assert store.schema_revision() == SCHEMA_REVISION
        old = store.long_rows("old-run")
        assert [(r["stage"], r["metric"], r["value"]) for r in old] == [(1, "mae", 123.5)]
        assert store.run("old-run")["num_threads"] is None  # added, empty for the old run
        run = store.create_run(model="m", strategy="s", sequence="q", datasets=["a"], seed=0,
                               preset=None, config={}, config_hash="h" * 64,
                               harness_version="1", torch_version="t", device="cpu", plugins=[],
                               num_threads=2, protocol_version="1", data_fingerprints={"a": "f"})
        store.write_stage(run, 1, "a", [ResultRow("a", 1, "mae", 1.0, "mm", 1)], stage_key="k",
                          steps=1, wall_time_s=0.1, losses=[(1, {"total": 0.5})])
        assert store.run(run)["num_threads"] == 2
        assert store.loss_history(run)[0]["value"] == 0.5
    finally:
        store.close()


def test_a_database_of_the_first_released_schema_opens_and_takes_new_rows(tmp_path):
    url = f"sqlite:///{tmp_path / 'first.sqlite'}"
    first_released_schema(url)
    check_opens_and_writes(url)
    ResultStore(url).close()  # opening again changes nothing


def test_a_database_an_older_version_half_migrated_by_hand_opens(tmp_path):
    # the hand-made migrations before Alembic added columns one by one: any subset can be there
    url = f"sqlite:///{tmp_path / 'half.sqlite'}"
    first_released_schema(url, extra_run_columns={"lease_owner": sa.String(128),
                                                  "num_threads": sa.Integer()})
    check_opens_and_writes(url)


def models_match_the_migrations(url: str) -> list:
    """What Alembic's autogenerate finds between the migrated database and the models."""
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    ResultStore(url).close()
    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            return compare_metadata(MigrationContext.configure(conn), Base.metadata)
    finally:
        engine.dispose()


def test_the_migrations_build_exactly_the_models_schema(tmp_path):
    assert models_match_the_migrations(f"sqlite:///{tmp_path / 'new.sqlite'}") == []


def _open(path: str) -> str:
    store = ResultStore(path)
    try:
        return store.schema_revision()
    finally:
        store.close()


def test_several_processes_creating_one_new_file_at_once(tmp_path):
    path = str(tmp_path / "race.sqlite")
    with multiprocessing.get_context("spawn").Pool(4) as pool:
        assert pool.map(_open, [path] * 4) == [SCHEMA_REVISION] * 4
    engine = sa.create_engine(f"sqlite:///{path}")
    with engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM alembic_version")).scalar() == 1
    engine.dispose()


def test_a_newer_schema_than_this_version_knows_is_refused(tmp_path):
    url = f"sqlite:///{tmp_path / 'future.sqlite'}"
    ResultStore(url).close()
    engine = sa.create_engine(url)
    with engine.begin() as conn:
        conn.execute(sa.text("UPDATE alembic_version SET version_num = '9999'"))
    engine.dispose()
    with pytest.raises(StoreError, match="9999.*newer version"):
        ResultStore(url)
