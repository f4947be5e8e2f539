"""The split of a result row: results.split ('eval' | 'val'), part of the unique key.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-21

``eval.validation`` scores every stage on training samples held out of the run too; those rows
are of split ``val``, next to the ``eval`` rows of the same (run, stage, dataset, metric). Every
row written before is an evaluation row: the column's server default ``'eval'`` fills them in.
On SQLite the table is copied (Alembic's batch mode: SQLite cannot change a constraint in place),
from the table as revision 0001 made it, so the unique constraint is replaced whatever name a
database made before the migrations gave it.
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

OLD_KEY = ("run_id", "stage", "eval_dataset", "metric")


def _old_results() -> sa.Table:
    """``results`` as revisions 0001-0003 leave it (what the copy starts from on SQLite)."""
    return sa.Table(
        "results", sa.MetaData(),
        sa.Column("id", sa.Integer(), primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.String(36), sa.ForeignKey("runs.id"), nullable=False),
        sa.Column("stage", sa.Integer(), nullable=False),
        sa.Column("train_dataset", sa.String(128), nullable=True),
        sa.Column("eval_dataset", sa.String(128), nullable=False),
        sa.Column("eval_index", sa.Integer(), nullable=False),
        sa.Column("metric", sa.String(32), nullable=False),
        sa.Column("value", sa.Float(), nullable=False),
        sa.Column("unit", sa.String(16), nullable=False),
        sa.Column("num_images", sa.Integer(), nullable=False),
        sa.UniqueConstraint(*OLD_KEY, name="uq_result"),
        sa.Index("ix_results_run_id", "run_id"),
    )


def upgrade() -> None:
    bind = op.get_bind()
    have = {c["name"] for c in sa.inspect(bind).get_columns("results")}
    if "split" in have:
        return
    split = sa.Column("split", sa.String(8), nullable=False, server_default="eval")
    if bind.dialect.name == "sqlite":
        with op.batch_alter_table("results", copy_from=_old_results(), recreate="always") as batch:
            batch.add_column(split)
            batch.drop_constraint("uq_result", type_="unique")
            batch.create_unique_constraint("uq_result", [*OLD_KEY, "split"])
    else:
        op.add_column("results", split)
        op.drop_constraint("uq_result", "results", type_="unique")
        op.create_unique_constraint("uq_result", "results", [*OLD_KEY, "split"])


def downgrade() -> None:
    op.execute("DELETE FROM results WHERE split <> 'eval'")
    with op.batch_alter_table("results") as batch:
        batch.drop_constraint("uq_result", type_="unique")
        batch.create_unique_constraint("uq_result", list(OLD_KEY))
        batch.drop_column("split")
