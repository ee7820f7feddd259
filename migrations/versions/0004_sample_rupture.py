"""sample rupture state and the queue items' override

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16 19:50:00.000000
"""

from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None


# `samples` is referenced by runs and queue items: it is altered in place (ALTER TABLE ADD/DROP COLUMN, SQLite
# 3.35 and later), never through a batch copy, whose DROP TABLE the foreign keys refuse once a run names a sample.


def upgrade() -> None:
    op.add_column('samples', sa.Column('ruptured_at', sa.DateTime(timezone=True), nullable=True))
    op.add_column('samples', sa.Column('ruptured_run_id', sa.Integer(), nullable=True))
    # Existing items were validated without an override: they keep none.
    with op.batch_alter_table('queue_items', schema=None) as batch_op:
        batch_op.add_column(sa.Column('allow_ruptured', sa.Boolean(), nullable=True))
    items = sa.table('queue_items', sa.column('allow_ruptured', sa.Boolean()))
    op.execute(items.update().values(allow_ruptured=False))
    with op.batch_alter_table('queue_items', schema=None) as batch_op:
        batch_op.alter_column('allow_ruptured', existing_type=sa.Boolean(), nullable=False)


def downgrade() -> None:
    op.drop_column('queue_items', 'allow_ruptured')
    op.drop_column('samples', 'ruptured_run_id')
    op.drop_column('samples', 'ruptured_at')
