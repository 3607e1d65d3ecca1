"""model-quality monitoring: each window's judgement of a model in use (the figures and
the pair's verdict after it), and the re-tests the monitoring proposed

Revision ID: 0005
Revises: 0004
Created: 2026-12-24 04:50:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "monitor_verdicts",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("instance", sa.String(length=80), nullable=False),
        sa.Column(
            "model_id", sa.Integer(), sa.ForeignKey("models.id", ondelete="CASCADE"), nullable=False
        ),
        sa.Column("window_start", sa.DateTime(timezone=True), nullable=False),
        sa.Column("window_end", sa.DateTime(timezone=True), nullable=False),
        sa.Column("checked_by", sa.String(length=80), nullable=False),
        sa.Column("verdict", sa.String(length=16), nullable=False),
        sa.Column("check", sa.JSON(), nullable=False),
        sa.Column("state", sa.JSON(), nullable=False),
    )
    op.create_index("ix_monitor_model", "monitor_verdicts", ["model_id", "window_end"])
    op.create_table(
        "retests",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("instance", sa.String(length=80), nullable=False),
        sa.Column("plan_id", sa.String(length=200), nullable=False),
        sa.Column("source_plan", sa.String(length=200), nullable=False),
        sa.Column("model_ids", sa.JSON(), nullable=False),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("proposed_at", sa.DateTime(timezone=True), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("retests")
    op.drop_index("ix_monitor_model", table_name="monitor_verdicts")
    op.drop_table("monitor_verdicts")
