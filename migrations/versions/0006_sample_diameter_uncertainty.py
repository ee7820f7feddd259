"""a sample's diameter uncertainty and how the diameter was measured

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-18 18:10:00.000000
"""

from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None


# `samples` is referenced by runs and queue items: altered in place (ADD/DROP COLUMN), never through a batch copy.
# Existing samples keep no uncertainty and no method (unknown, not zero).


def upgrade() -> None:
    op.add_column('samples', sa.Column('diameter_uncertainty_m', sa.Float(), nullable=True))
    op.add_column('samples', sa.Column('diameter_method', sa.String(length=20), nullable=True))


def downgrade() -> None:
    op.drop_column('samples', 'diameter_method')
    op.drop_column('samples', 'diameter_uncertainty_m')
