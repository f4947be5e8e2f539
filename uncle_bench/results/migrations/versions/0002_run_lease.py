"""The run lease: runs.lease_owner, runs.lease_heartbeat.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-16
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

COLUMNS = [
    sa.Column("lease_owner", sa.String(128), nullable=True),
    sa.Column("lease_heartbeat", sa.DateTime(timezone=True), nullable=True),
]


def upgrade() -> None:
    have = {c["name"] for c in sa.inspect(op.get_bind()).get_columns("runs")}
    for column in COLUMNS:
        if column.name not in have:  # an older version's hand-made migration may have added it
            op.add_column("runs", column)


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        for column in COLUMNS:
            batch.drop_column(column.name)
