"""A result's identity and the loss history: runs.num_threads, runs.protocol_version,
runs.data_fingerprints; the losses table.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

COLUMNS = [
    sa.Column("num_threads", sa.Integer(), nullable=True),
    sa.Column("protocol_version", sa.String(16), nullable=True),
    sa.Column("data_fingerprints", sa.JSON(), nullable=True),
]


def upgrade() -> None:
    inspector = sa.inspect(op.get_bind())
    have = {c["name"] for c in inspector.get_columns("runs")}
    for column in COLUMNS:
        if column.name not in have:
            op.add_column("runs", column)
    if "losses" not in inspector.get_table_names():
        op.create_table(
            "losses",
            sa.Column("id", sa.Integer(), primary_key=True, autoincrement=True),
            sa.Column("run_id", sa.String(36), sa.ForeignKey("runs.id"), nullable=False),
            sa.Column("stage", sa.Integer(), nullable=False),
            sa.Column("step", sa.Integer(), nullable=False),
            sa.Column("name", sa.String(64), nullable=False),
            sa.Column("value", sa.Float(), nullable=False),
            sa.UniqueConstraint("run_id", "stage", "step", "name", name="uq_loss"),
        )
        op.create_index("ix_losses_run_id", "losses", ["run_id"])


def downgrade() -> None:
    op.drop_table("losses")
    with op.batch_alter_table("runs") as batch:
        for column in COLUMNS:
            batch.drop_column(column.name)
