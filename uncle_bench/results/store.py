"""The results database (SQLAlchemy 2; SQLite by default, any SQLAlchemy URL accepted).

Tables (the schema is built and upgraded by the Alembic migrations in ``migrations/``, shipped
with the package, from the first released schema on; :data:`SCHEMA_REVISION` is this version's):

* ``runs``: one row per ``uncle-bench run`` with its provenance (harness version, plugins and
  their versions, the resolved config and its hash, seed, torch version, device, wall time).
* ``stages``: one row per finished stage (its identity hash, steps, wall time, checkpoint).
* ``losses``: the logged loss terms of every stage (what ``train.log_every`` read out).
* ``results``: one row per a_j^k, metric and split. Unique on ``(run_id, stage, eval_dataset,
  metric, split)``: nothing is written twice. Stage 0 rows are the untrained model. ``split`` is
  ``eval`` (the evaluation split; rows before revision 0004 are all ``eval``) or ``val`` (the
  training samples ``eval.validation`` held out); :meth:`ResultStore.long_rows` reads ``eval``
  unless asked.

:class:`ResultStore` is the single writer: every stage's rows and its ``stages`` row go in one
transaction, so a crash leaves whole stages or nothing.
"""

from __future__ import annotations

import datetime as dt
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

from sqlalchemy import (
    JSON,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    UniqueConstraint,
    create_engine,
    event,
    inspect,
    or_,
    select,
    text,
    true,
    update,
)
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError, OperationalError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column

from uncle_bench.core.liveness import holder_gone, stale_after


def _aware(t: dt.datetime | None) -> dt.datetime:
    """SQLite returns naive datetimes for timezone-aware columns: they are UTC."""
    if t is None:
        return dt.datetime.fromtimestamp(0, dt.timezone.utc)
    return t if t.tzinfo is not None else t.replace(tzinfo=dt.timezone.utc)


def _reason(exc: DBAPIError) -> str:
    text_ = str(exc.orig)
    hints = {
        "file is not a database": "the file is not an SQLite database",
        "unable to open database file": "cannot open the database file (read-only or missing folder?)",
        "readonly database": "the database is read-only",
    }
    for key, hint in hints.items():
        if key in text_:
            return hint
    return text_.splitlines()[0] if text_ else type(exc.orig).__name__


class Base(DeclarativeBase):
    pass


def _now() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


class Run(Base):
    __tablename__ = "runs"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=_now)
    finished_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    status: Mapped[str] = mapped_column(String(16), default="running")
    model: Mapped[str] = mapped_column(String(128))
    strategy: Mapped[str] = mapped_column(String(128))
    sequence: Mapped[str] = mapped_column(String(256))
    datasets: Mapped[list] = mapped_column(JSON)
    seed: Mapped[int] = mapped_column(Integer)
    preset: Mapped[str | None] = mapped_column(String(32), nullable=True)
    config: Mapped[dict] = mapped_column(JSON)
    config_hash: Mapped[str] = mapped_column(String(64), index=True)
    harness_version: Mapped[str] = mapped_column(String(32))
    torch_version: Mapped[str] = mapped_column(String(64))
    device: Mapped[str] = mapped_column(String(64))
    plugins: Mapped[list] = mapped_column(JSON)
    wall_time_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    #: who executes the run now (``host:pid:token``) and when it last said so (see :class:`Lease`)
    #: torch threads, the evaluation protocol version and each dataset's content fingerprint
    #: (hash): part of a result's identity (results of other values are never mixed)
    num_threads: Mapped[int | None] = mapped_column(Integer, nullable=True)
    protocol_version: Mapped[str | None] = mapped_column(String(16), nullable=True)
    data_fingerprints: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    lease_owner: Mapped[str | None] = mapped_column(String(128), nullable=True)
    lease_heartbeat: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class StageRow(Base):
    __tablename__ = "stages"
    __table_args__ = (UniqueConstraint("run_id", "stage", name="uq_stage"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id"), index=True)
    stage: Mapped[int] = mapped_column(Integer)
    train_dataset: Mapped[str | None] = mapped_column(String(128), nullable=True)
    stage_key: Mapped[str] = mapped_column(String(64))
    steps: Mapped[int] = mapped_column(Integer)
    wall_time_s: Mapped[float] = mapped_column(Float)
    checkpoint: Mapped[str | None] = mapped_column(String(1024), nullable=True)
    finished_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=_now)


class LossRow(Base):
    """One logged loss term of one stage: the mean of ``name`` over the ``train.log_every``
    steps up to ``step`` (``total``, each term, a strategy's own terms, ``saturated``)."""

    __tablename__ = "losses"
    __table_args__ = (UniqueConstraint("run_id", "stage", "step", "name", name="uq_loss"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id"), index=True)
    stage: Mapped[int] = mapped_column(Integer)
    step: Mapped[int] = mapped_column(Integer)
    name: Mapped[str] = mapped_column(String(64))
    value: Mapped[float] = mapped_column(Float)


class Result(Base):
    __tablename__ = "results"
    __table_args__ = (
        UniqueConstraint("run_id", "stage", "eval_dataset", "metric", "split", name="uq_result"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id"), index=True)
    stage: Mapped[int] = mapped_column(Integer)
    train_dataset: Mapped[str | None] = mapped_column(String(128), nullable=True)
    eval_dataset: Mapped[str] = mapped_column(String(128))
    eval_index: Mapped[int] = mapped_column(Integer)
    metric: Mapped[str] = mapped_column(String(32))
    value: Mapped[float] = mapped_column(Float)
    unit: Mapped[str] = mapped_column(String(16))
    num_images: Mapped[int] = mapped_column(Integer)
    #: ``eval``: the dataset's evaluation split (every table, bundle and site reads these);
    #: ``val``: the training samples held out by ``eval.validation`` (hyper-parameter selection)
    split: Mapped[str] = mapped_column(String(8), default="eval", server_default="eval")


#: the splits a result row can be of (``results.split``)
SPLITS = ("eval", "val")


@dataclass
class ResultRow:
    """One value a_j^k of one metric, as the runner hands it to the store."""

    eval_dataset: str
    eval_index: int  # 1-based position j of the dataset in the sequence
    metric: str
    value: float
    unit: str
    num_images: int
    split: str = "eval"  # ``val``: scored on the validation samples held out of training


def normalize_url(url_or_path: str) -> str:
    """Accept a SQLAlchemy URL or a plain file path (-> ``sqlite:///path``)."""
    if "://" in url_or_path:
        return url_or_path
    return f"sqlite:///{Path(url_or_path).expanduser().resolve()}"


def shown_url(url_or_path: str) -> str:
    """``url_or_path`` as messages print it: a URL's password as ``***``."""
    if "://" not in url_or_path:
        return url_or_path
    try:
        url = make_url(url_or_path)
    except ArgumentError:
        return url_or_path
    return url_or_path if url.password is None else url.render_as_string(hide_password=True)


#: the schema revision this version writes (``uncle_bench/results/migrations/versions``)
SCHEMA_REVISION = "0004"
MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"
#: run states: a run is ``running`` while a process holds its lease
STATUSES = ("running", "complete", "failed", "interrupted")
#: what :func:`shown_status` calls a ``running`` run whose lease holder is gone or stale
ORPHANED = "orphaned"


class StoreError(ValueError):
    """The results database cannot be opened or used; the message names the URL and the cause."""


class LeaseError(StoreError):
    """Another process holds (or took over) the lease of a run."""


class DatabaseUnreachable(StoreError):
    """A run lost its database (a stage write or the heartbeat failed with a database error);
    the message names the URL (password hidden), the error and the last finished stage."""


def lease_gone(run: Mapping[str, Any], stale_after_s: float | None = None) -> bool:
    """Whether no live process holds ``run``'s lease: none is recorded, its holder is gone
    (:func:`uncle_bench.core.liveness.holder_gone`), or its heartbeat is older than
    ``stale_after_s`` (default :func:`~uncle_bench.core.liveness.stale_after`)."""
    owner = run.get("lease_owner")
    if not owner or holder_gone(owner):
        return True
    limit = stale_after() if stale_after_s is None else stale_after_s
    return (_now() - _aware(run.get("lease_heartbeat"))).total_seconds() > limit


def shown_status(run: Mapping[str, Any]) -> str:
    """The status ``report`` and the site show: the stored one, except :data:`ORPHANED` for a
    ``running`` run that no live process executes (:func:`lease_gone`; a run row without lease
    columns, as a bundle holds it, keeps its status)."""
    status = str(run.get("status") or "")
    if status == "running" and "lease_owner" in run and lease_gone(run):
        return ORPHANED
    return status


def _sqlite_path(url: str) -> Path | None:
    return Path(url[len("sqlite:///"):]) if url.startswith("sqlite:///") else None


def _check_sqlite_path(path: Path, shown: str, read_only: bool = False) -> None:
    if path.is_dir():
        raise StoreError(f"--db {shown}: is a directory, expected an SQLite file path")
    if read_only:
        if not path.is_file():
            raise StoreError(f"--db {shown}: results database does not exist")
        if not os.access(path, os.R_OK):
            raise StoreError(f"--db {shown}: the file is not readable")
        return
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"--db {shown}: cannot create folder {parent} ({exc.strerror})") from None
    if not path.exists() and not os.access(parent, os.W_OK):
        raise StoreError(f"--db {shown}: folder {parent} is not writable")
    if path.exists() and not os.access(path, os.R_OK | os.W_OK):
        raise StoreError(f"--db {shown}: the file is not readable and writable")


def _read_only_url(path: Path) -> str:
    """An SQLite URI that opens ``path`` read-only (``mode=ro``); as immutable where that cannot
    open it (a WAL database in a read-only folder without its shared-memory file)."""
    import sqlite3
    from urllib.parse import quote

    uri = f"file:{quote(str(path.resolve()))}?mode=ro"
    try:
        conn = sqlite3.connect(uri, uri=True)
        try:
            conn.execute("PRAGMA schema_version")
        finally:
            conn.close()
    except sqlite3.OperationalError as exc:
        if "unable to open" in str(exc):
            uri += "&immutable=1"
    except sqlite3.DatabaseError:
        pass  # not a database: opening it through the engine names that
    return f"sqlite:///{uri}&uri=true"


def _engine(url: str, shown: str):
    try:
        make_url(url)
    except ArgumentError:
        raise StoreError(
            f"--db {shown}: not a database URL (expected a file path, sqlite:///PATH or "
            "dialect+driver://user@host/name)"
        ) from None
    connect_args = {"timeout": 60} if url.startswith("sqlite") else {}
    try:
        return create_engine(url, future=True, connect_args=connect_args)
    except NoSuchModuleError:
        raise StoreError(
            f"--db {shown}: unknown database type {make_url(url).drivername!r} (expected sqlite, "
            "postgresql, mysql, ... as SQLAlchemy names them)"
        ) from None
    except ModuleNotFoundError as exc:
        raise StoreError(
            f"--db {shown}: the database driver {exc.name!r} is not installed "
            f"(pip install {exc.name})"
        ) from None


def _enable_wal(cursor, timeout_s: float = 60.0) -> None:
    """Switch an SQLite database to WAL mode (persistent: a no-op once done).

    Changing the journal mode needs an exclusive lock, and SQLite answers "database is locked"
    at once, without calling the busy handler, when another connection opens the fresh file at
    the same moment; so this retries, with a short back-off, for up to ``timeout_s``.
    """
    import sqlite3

    deadline = time.monotonic() + timeout_s
    delay = 0.01
    while True:
        try:
            if cursor.execute("PRAGMA journal_mode").fetchone()[0].lower() != "wal":
                cursor.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(delay)
            delay = min(delay * 2, 0.5)


class ResultStore:
    """Single, transactional writer (and reader) of the results database.

    Opening is safe under concurrent first use: SQLite runs in WAL mode with a 60 s busy timeout,
    and creating the schema tolerates another process creating it at the same moment. A
    database of an older schema is migrated on open (Alembic, :data:`MIGRATIONS_DIR`).

    ``read_only=True`` (``report``) writes nothing: an SQLite file opens with ``mode=ro`` (a
    read-only file or folder is fine), and a schema that needs a migration is an error.
    """

    def __init__(self, url: str, *, read_only: bool = False):
        self.shown = shown_url(url)
        self.url = normalize_url(url)
        self.read_only = read_only
        path = _sqlite_path(self.url)
        if path is not None:
            _check_sqlite_path(path, self.shown, read_only)
        if read_only and path is not None:
            self.engine = _engine(_read_only_url(path), self.shown)

            @event.listens_for(self.engine, "connect")
            def _wait(dbapi_conn, _record):  # pragma: no cover - trivial
                dbapi_conn.execute("PRAGMA busy_timeout=60000")

        else:
            self.engine = _engine(self.url, self.shown)
        if self.engine.dialect.name == "sqlite" and not read_only:

            @event.listens_for(self.engine, "connect")
            def _pragmas(dbapi_conn, _record):  # pragma: no cover - trivial
                # transactions start with BEGIN IMMEDIATE (below): a read that later writes
                # would otherwise fail with "database is locked" instead of waiting its turn
                dbapi_conn.isolation_level = None
                cur = dbapi_conn.cursor()
                cur.execute("PRAGMA busy_timeout=60000")
                cur.execute("PRAGMA foreign_keys=ON")
                _enable_wal(cur)
                cur.close()

            @event.listens_for(self.engine, "begin")
            def _begin(conn):  # pragma: no cover - trivial
                conn.exec_driver_sql("BEGIN IMMEDIATE")

        try:
            self._check_schema() if read_only else self._create_schema()
        except DBAPIError as exc:
            self.engine.dispose()
            raise StoreError(f"--db {self.shown}: {_reason(exc)}") from None
        except BaseException:
            self.engine.dispose()
            raise

    def _check_schema(self) -> None:
        """A read-only open: the schema must be :data:`SCHEMA_REVISION` already."""
        revision = self.schema_revision()
        if revision == SCHEMA_REVISION:
            return
        what = ("has no recorded schema revision" if revision is None
                else f"has schema revision {revision!r}")
        raise StoreError(
            f"--db {self.shown}: the database {what}, this uncle-bench reads {SCHEMA_REVISION!r}; "
            "a read-only command does not migrate it: open it once with a writing command "
            "(uncle-bench run, sweep) or upgrade uncle-bench if it is newer"
        )

    def _create_schema(self, attempts: int = 5) -> None:
        """Bring the schema to :data:`SCHEMA_REVISION` with the Alembic migrations (a new
        database from nothing, an older one from its revision; one made before the migrations
        existed from the first released schema, whose tables it has)."""
        for attempt in range(attempts):
            try:
                revision = self.schema_revision()
                if revision == SCHEMA_REVISION:
                    return
                known = {p.name.split("_")[0] for p in (MIGRATIONS_DIR / "versions").glob("*.py")}
                if revision is not None and revision not in known:
                    raise StoreError(
                        f"--db {self.shown}: the database has schema revision {revision!r}, "
                        f"which this uncle-bench ({SCHEMA_REVISION}) does not know; it was "
                        "written by a newer version: upgrade uncle-bench"
                    )
                self._upgrade()
                return
            except OperationalError as exc:  # SQLite: another opener created a table in between
                if "already exists" not in str(exc.orig) or attempt == attempts - 1:
                    raise
                time.sleep(0.05 * (attempt + 1))

    def schema_revision(self) -> str | None:
        """The database's Alembic revision (``None``: none recorded)."""
        with self.engine.connect() as conn:
            if not inspect(conn).has_table("alembic_version"):
                return None
            return conn.execute(text("SELECT version_num FROM alembic_version")).scalar()

    def _upgrade(self) -> None:
        from alembic import command
        from alembic.config import Config

        config = Config()
        config.set_main_option("script_location", str(MIGRATIONS_DIR))
        with self.engine.begin() as conn:
            if conn.dialect.name == "postgresql":
                # one migrating process at a time; the others wait, then find the new revision
                conn.execute(text("SELECT pg_advisory_xact_lock(7510436101)"))
            config.attributes["connection"] = conn
            command.upgrade(config, "head")
        if self.schema_revision() != SCHEMA_REVISION:
            raise StoreError(f"--db {self.shown}: schema revision {self.schema_revision()!r} after "
                             f"the migrations, expected {SCHEMA_REVISION!r}")

    def close(self) -> None:
        self.engine.dispose()

    # -- writing ------------------------------------------------------------------------------

    def create_run(self, **fields: Any) -> str:
        run_id = fields.pop("id", None) or str(uuid.uuid4())
        with Session(self.engine) as session, session.begin():
            session.add(Run(id=run_id, **fields))
        return run_id

    def write_stage(
        self,
        run_id: str,
        stage: int,
        train_dataset: str | None,
        rows: Iterable[ResultRow],
        *,
        stage_key: str,
        steps: int,
        wall_time_s: float,
        checkpoint: str | None = None,
        lease_owner: str | None = None,
        losses: Iterable[tuple[int, Mapping[str, float]]] = (),
    ) -> None:
        """Write one stage's result rows and its stage record in one transaction; with
        ``lease_owner``, only while that owner holds the run's lease (else :class:`LeaseError`)."""
        with Session(self.engine) as session, session.begin():
            if lease_owner is not None:
                run = session.get(Run, run_id)
                if run is None or run.lease_owner != lease_owner:
                    holder = None if run is None else run.lease_owner
                    raise LeaseError(
                        f"run {run_id}: the lease was taken over by {holder}; stage {stage} of "
                        "this process is not written"
                    )
            session.add(
                StageRow(
                    run_id=run_id,
                    stage=stage,
                    train_dataset=train_dataset,
                    stage_key=stage_key,
                    steps=steps,
                    wall_time_s=wall_time_s,
                    checkpoint=checkpoint,
                )
            )
            for step, values in losses:
                for name, value in values.items():
                    session.add(LossRow(run_id=run_id, stage=stage, step=int(step), name=name,
                                        value=float(value)))
            for row in rows:
                session.add(
                    Result(
                        run_id=run_id,
                        stage=stage,
                        train_dataset=train_dataset,
                        eval_dataset=row.eval_dataset,
                        eval_index=row.eval_index,
                        metric=row.metric,
                        value=float(row.value),
                        unit=row.unit,
                        num_images=row.num_images,
                        split=row.split,
                    )
                )

    def finish_run(self, run_id: str, status: str, wall_time_s: float,
                   lease_owner: str | None = None) -> None:
        """Record ``status`` and add ``wall_time_s`` (this session's) to the run's wall time; with
        ``lease_owner``, only while that owner holds the lease, which is then released."""
        if status not in STATUSES:
            raise ValueError(f"unknown run status {status!r}; expected one of {STATUSES}")
        with Session(self.engine) as session, session.begin():
            run = session.get(Run, run_id)
            if run is None:
                raise KeyError(f"no run {run_id!r} in {self.shown}")
            if lease_owner is not None and run.lease_owner != lease_owner:
                raise LeaseError(
                    f"run {run_id}: the lease was taken over by {run.lease_owner}; this process "
                    "leaves the run as that process records it"
                )
            run.status = status
            run.wall_time_s = (run.wall_time_s or 0.0) + wall_time_s
            run.finished_at = _now()
            run.lease_owner, run.lease_heartbeat = None, None

    def claim_run(self, run_id: str, owner: str, stale_after_s: float,
                  **fields: Any) -> tuple[str, list[dict[str, Any]]]:
        """Create run ``run_id`` already leased to ``owner``, or take over an existing one that
        is not complete and whose lease is free or stale (a sweep's cells; see
        :mod:`uncle_bench.engine.sweep`). Returns ``(state, finished stages)`` with state
        ``"new"``, ``"resumed"`` (taken over: continue after its stages), ``"complete"`` or
        ``"held"`` (a live process executes it). Atomic: of several processes claiming one run
        at once, exactly one gets it."""
        from sqlalchemy.exc import IntegrityError

        try:
            with Session(self.engine) as session, session.begin():
                session.add(Run(id=run_id, status="running", lease_owner=owner,
                                lease_heartbeat=_now(), **fields))
            return "new", []
        except IntegrityError:
            pass
        try:
            # never a complete run: its holder may complete and release it between a read of
            # its status and this claim (the lease is then free), which must not resurrect it
            self.acquire_lease(run_id, owner, stale_after_s, unless_complete=True)
        except LeaseError:
            run = self.run(run_id)
            if run is not None and run["status"] == "complete":
                return "complete", self.stages(run_id)
            return "held", []
        return "resumed", self.stages(run_id)

    def set_run_fields(self, run_id: str, **fields: Any) -> None:
        """Update provenance columns of a run (what a sweep learns from its first task)."""
        unknown = set(fields) - set(Run.__table__.columns.keys())
        if unknown:
            raise ValueError(f"runs has no columns {sorted(unknown)}")
        with self.engine.begin() as conn:
            conn.execute(update(Run).where(Run.id == run_id).values(**fields))

    # -- leases -------------------------------------------------------------------------------

    def acquire_lease(self, run_id: str, owner: str, stale_after_s: float, *,
                      unless_complete: bool = False) -> None:
        """Take the lease of ``run_id`` for ``owner`` and mark it ``running``, atomically: only
        if no one holds it, its holder's heartbeat is older than ``stale_after_s`` (a crashed
        process elsewhere), or its holder is a process of this host that is gone
        (:func:`~uncle_bench.core.liveness.holder_gone`: taken over at once). Raises
        :class:`LeaseError` naming the holder otherwise. With ``unless_complete``, a run whose
        status is ``complete`` is never taken (checked in the same statement; LeaseError)."""
        now = _now()
        stale = now - dt.timedelta(seconds=stale_after_s)
        open_run = (Run.status != "complete") if unless_complete else true()
        with self.engine.begin() as conn:
            done = conn.execute(
                update(Run)
                .where(Run.id == run_id, open_run)
                .where(or_(Run.lease_owner.is_(None), Run.lease_owner == owner,
                           Run.lease_heartbeat.is_(None), Run.lease_heartbeat < stale))
                .values(lease_owner=owner, lease_heartbeat=now, status="running")
            ).rowcount
        if done == 1:
            return
        run = self.run(run_id)
        if run is None:
            raise KeyError(f"no run {run_id!r} in {self.shown}")
        if unless_complete and run["status"] == "complete":
            raise LeaseError(f"run {run_id} is complete")
        holder = run["lease_owner"]
        if holder_gone(holder):
            with self.engine.begin() as conn:  # only while that dead holder still has it
                done = conn.execute(
                    update(Run).where(Run.id == run_id, open_run).where(Run.lease_owner == holder)
                    .values(lease_owner=owner, lease_heartbeat=now, status="running")
                ).rowcount
            if done == 1:
                return
            run = self.run(run_id) or run
        age = (now - _aware(run["lease_heartbeat"])).total_seconds()
        raise LeaseError(
            f"run {run_id} is being executed by {run['lease_owner']} (last heartbeat {age:.0f} s "
            f"ago); wait for it to finish or stop it. A lease without a heartbeat for "
            f"{stale_after_s:.0f} s, or whose process on this host is gone, is taken over."
        )

    def heartbeat(self, run_id: str, owner: str) -> bool:
        """Renew ``owner``'s lease; ``False`` when another process has taken it over."""
        with self.engine.begin() as conn:
            done = conn.execute(
                update(Run).where(Run.id == run_id).where(Run.lease_owner == owner)
                .values(lease_heartbeat=_now())
            ).rowcount
        return done == 1

    def release_lease(self, run_id: str, owner: str) -> None:
        with self.engine.begin() as conn:
            conn.execute(update(Run).where(Run.id == run_id).where(Run.lease_owner == owner)
                         .values(lease_owner=None, lease_heartbeat=None))

    def loss_history(self, run_id: str | None = None) -> list[dict[str, Any]]:
        """Logged loss terms: ``run_id, stage, step, name, value`` rows, in order."""
        stmt = select(LossRow).order_by(LossRow.run_id, LossRow.stage, LossRow.step, LossRow.name)
        if run_id is not None:
            stmt = stmt.where(LossRow.run_id == run_id)
        with Session(self.engine) as session:
            return [{"run_id": r.run_id, "stage": r.stage, "step": r.step, "name": r.name,
                     "value": r.value} for r in session.scalars(stmt)]

    def run(self, run_id: str) -> dict[str, Any] | None:
        """One run's row, or ``None``."""
        with Session(self.engine) as session:
            r = session.get(Run, run_id)
            return None if r is None else {c.name: getattr(r, c.name) for c in Run.__table__.columns}

    # -- reading ------------------------------------------------------------------------------

    def stages(self, run_id: str) -> list[dict[str, Any]]:
        with Session(self.engine) as session:
            stmt = select(StageRow).where(StageRow.run_id == run_id).order_by(StageRow.stage)
            return [
                {c.name: getattr(r, c.name) for c in StageRow.__table__.columns}
                for r in session.scalars(stmt)
            ]

    def image_counts(self, run_id: str, *, split: str = "eval") -> dict[tuple[int, str, str], int]:
        """How many images each of run ``run_id``'s results of ``split`` was scored on:
        ``(stage, eval_dataset, metric) -> num_images``."""
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        stmt = select(Result).where(Result.run_id == run_id).where(Result.split == split)
        with Session(self.engine) as session:
            return {(r.stage, r.eval_dataset, r.metric): int(r.num_images)
                    for r in session.scalars(stmt)}

    def runs(self) -> list[dict[str, Any]]:
        with Session(self.engine) as session:
            return [
                {c.name: getattr(r, c.name) for c in Run.__table__.columns}
                for r in session.scalars(select(Run).order_by(Run.created_at))
            ]

    def long_rows(self, run_id: str | None = None, *, split: str = "eval") -> list[dict[str, Any]]:
        """Tidy rows: run_id, model, strategy, sequence, seed, stage, train_dataset, eval_dataset,
        metric, value, unit, status (plus eval_index), of one split: ``"eval"`` (the default,
        what every table reads) or ``"val"`` (the validation samples held out of training,
        ``eval.validation``); the rows have the same keys either way."""
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        stmt = (
            select(Result, Run)
            .join(Run, Run.id == Result.run_id)
            .where(Result.split == split)
            .order_by(Run.created_at, Result.run_id, Result.stage, Result.eval_index, Result.metric)
        )
        if run_id is not None:
            stmt = stmt.where(Result.run_id == run_id)
        out = []
        with Session(self.engine) as session:
            for res, run in session.execute(stmt):
                out.append(
                    {
                        "run_id": res.run_id,
                        "model": run.model,
                        "strategy": run.strategy,
                        "sequence": run.sequence,
                        "seed": run.seed,
                        "stage": res.stage,
                        "train_dataset": res.train_dataset,
                        "eval_dataset": res.eval_dataset,
                        "eval_index": res.eval_index,
                        "metric": res.metric,
                        "value": res.value,
                        "unit": res.unit,
                        "status": run.status,
                    }
                )
        return out
