"""The first released schema: runs, stages, results.

Revision ID: 0001
Revises:
Create Date: 2026-12-16

A database made before the migrations existed (``create_all``) already has these tables; they
are then left as they are, and the later revisions add what that version lacked.
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    have = set(sa.inspect(op.get_bind()).get_table_names())
    if "runs" not in have:
        op.create_table(
            "runs",
            sa.Column("id", sa.String(36), primary_key=True),
            sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
            sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
            sa.Column("status", sa.String(16), nullable=False),
            sa.Column("model", sa.String(128), nullable=False),
            sa.Column("strategy", sa.String(128), nullable=False),
            sa.Column("sequence", sa.String(256), nullable=False),
            sa.Column("datasets", sa.JSON(), nullable=False),
            sa.Column("seed", sa.Integer(), nullable=False),
            sa.Column("preset", sa.String(32), nullable=True),
            sa.Column("config", sa.JSON(), nullable=False),
            sa.Column("config_hash", sa.String(64), nullable=False),
            sa.Column("harness_version", sa.String(32), nullable=False),
            sa.Column("torch_version", sa.String(64), nullable=False),
            sa.Column("device", sa.String(64), nullable=False),
            sa.Column("plugins", sa.JSON(), nullable=False),
            sa.Column("wall_time_s", sa.Float(), nullable=True),
        )
        op.create_index("ix_runs_config_hash", "runs", ["config_hash"])
    if "stages" not in have:
        op.create_table(
            "stages",
            sa.Column("id", sa.Integer(), primary_key=True, autoincrement=True),
            sa.Column("run_id", sa.String(36), sa.ForeignKey("runs.id"), nullable=False),
            sa.Column("stage", sa.Integer(), nullable=False),
            sa.Column("train_dataset", sa.String(128), nullable=True),
            sa.Column("stage_key", sa.String(64), nullable=False),
            sa.Column("steps", sa.Integer(), nullable=False),
            sa.Column("wall_time_s", sa.Float(), nullable=False),
            sa.Column("checkpoint", sa.String(1024), nullable=True),
            sa.Column("finished_at", sa.DateTime(timezone=True), nullable=False),
            sa.UniqueConstraint("run_id", "stage", name="uq_stage"),
        )
        op.create_index("ix_stages_run_id", "stages", ["run_id"])
    if "results" not in have:
        op.create_table(
            "results",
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
            sa.UniqueConstraint("run_id", "stage", "eval_dataset", "metric", name="uq_result"),
        )
        op.create_index("ix_results_run_id", "results", ["run_id"])


def downgrade() -> None:
    op.drop_table("results")
    op.drop_table("stages")
    op.drop_table("runs")
