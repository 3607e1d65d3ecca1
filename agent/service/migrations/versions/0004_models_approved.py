"""models approved for use: who approved a model and when, who withdrew it and when, and
the pair's digest while it is the pair's current model (unique: one current model per
pair, kept by the database whatever two engineers do at once)

Revision ID: 0004
Revises: 0003
Created: 2026-12-24 01:40:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("models") as batch:
        batch.add_column(sa.Column("approved_by", sa.String(length=80), nullable=True))
        batch.add_column(sa.Column("approved_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("withdrawn_by", sa.String(length=80), nullable=True))
        batch.add_column(sa.Column("withdrawn_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("current_pair", sa.String(length=64), nullable=True))
        batch.create_index("ux_models_current_pair", ["current_pair"], unique=True)


def downgrade() -> None:
    with op.batch_alter_table("models") as batch:
        batch.drop_index("ux_models_current_pair")
        for column in ("current_pair", "withdrawn_at", "withdrawn_by", "approved_at"):
            batch.drop_column(column)
        batch.drop_column("approved_by")
