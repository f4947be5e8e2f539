"""The results database (SQLAlchemy 2; SQLite by default, any SQLAlchemy URL accepted).

Tables:

* ``runs``: one row per ``uncle-bench run`` with its provenance (harness version, plugins and
  their versions, the resolved config and its hash, seed, torch version, device, wall time).
* ``stages``: one row per finished stage (its identity hash, steps, wall time, checkpoint).
* ``results``: one row per a_j^k and metric. Unique on ``(run_id, stage, eval_dataset, metric)``:
  nothing is written twice. Stage 0 rows are the untrained model.

:class:`ResultStore` is the single writer: every stage's rows and its ``stages`` row go in one
transaction, so a crash leaves whole stages or nothing.
"""

from __future__ import annotations

import datetime as dt
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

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
    select,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column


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


class Result(Base):
    __tablename__ = "results"
    __table_args__ = (
        UniqueConstraint("run_id", "stage", "eval_dataset", "metric", name="uq_result"),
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


@dataclass
class ResultRow:
    """One value a_j^k of one metric, as the runner hands it to the store."""

    eval_dataset: str
    eval_index: int  # 1-based position j of the dataset in the sequence
    metric: str
    value: float
    unit: str
    num_images: int


def normalize_url(url_or_path: str) -> str:
    """Accept a SQLAlchemy URL or a plain file path (-> ``sqlite:///path``)."""
    if "://" in url_or_path:
        return url_or_path
    return f"sqlite:///{Path(url_or_path).expanduser().resolve()}"


class ResultStore:
    """Single, transactional writer (and reader) of the results database."""

    def __init__(self, url: str):
        self.url = normalize_url(url)
        if self.url.startswith("sqlite:///"):
            Path(self.url[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
        self.engine = create_engine(self.url, future=True)
        if self.engine.dialect.name == "sqlite":

            @event.listens_for(self.engine, "connect")
            def _pragmas(dbapi_conn, _record):  # pragma: no cover - trivial
                cur = dbapi_conn.cursor()
                cur.execute("PRAGMA foreign_keys=ON")
                cur.execute("PRAGMA journal_mode=WAL")
                cur.close()

        Base.metadata.create_all(self.engine)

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
    ) -> None:
        """Write one stage's result rows and its stage record in one transaction."""
        with Session(self.engine) as session, session.begin():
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
                    )
                )

    def finish_run(self, run_id: str, status: str, wall_time_s: float) -> None:
        with Session(self.engine) as session, session.begin():
            run = session.get(Run, run_id)
            if run is None:
                raise KeyError(f"no run {run_id!r} in {self.url}")
            run.status = status
            run.wall_time_s = wall_time_s
            run.finished_at = _now()

    def mark_running(self, run_id: str) -> None:
        """Set a run back to ``running`` (on resume)."""
        with Session(self.engine) as session, session.begin():
            run = session.get(Run, run_id)
            if run is None:
                raise KeyError(f"no run {run_id!r} in {self.url}")
            run.status = "running"

    # -- reading ------------------------------------------------------------------------------

    def stages(self, run_id: str) -> list[dict[str, Any]]:
        with Session(self.engine) as session:
            stmt = select(StageRow).where(StageRow.run_id == run_id).order_by(StageRow.stage)
            return [
                {c.name: getattr(r, c.name) for c in StageRow.__table__.columns}
                for r in session.scalars(stmt)
            ]

    def runs(self) -> list[dict[str, Any]]:
        with Session(self.engine) as session:
            return [
                {c.name: getattr(r, c.name) for c in Run.__table__.columns}
                for r in session.scalars(select(Run).order_by(Run.created_at))
            ]

    def long_rows(self, run_id: str | None = None) -> list[dict[str, Any]]:
        """Tidy rows: run_id, model, strategy, sequence, seed, stage, train_dataset, eval_dataset,
        metric, value, unit (plus eval_index)."""
        stmt = (
            select(Result, Run)
            .join(Run, Run.id == Result.run_id)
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
                    }
                )
        return out
