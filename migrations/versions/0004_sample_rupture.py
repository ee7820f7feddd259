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


def upgrade() -> None:
    with op.batch_alter_table('samples', schema=None) as batch_op:
        batch_op.add_column(sa.Column('ruptured_at', sa.DateTime(timezone=True), nullable=True))
        batch_op.add_column(sa.Column('ruptured_run_id', sa.Integer(), nullable=True))
    # Existing items were validated without an override: they keep none.
    with op.batch_alter_table('queue_items', schema=None) as batch_op:
        batch_op.add_column(sa.Column('allow_ruptured', sa.Boolean(), nullable=True))
    items = sa.table('queue_items', sa.column('allow_ruptured', sa.Boolean()))
    op.execute(items.update().values(allow_ruptured=False))
    with op.batch_alter_table('queue_items', schema=None) as batch_op:
        batch_op.alter_column('allow_ruptured', existing_type=sa.Boolean(), nullable=False)


def downgrade() -> None:
    with op.batch_alter_table('queue_items', schema=None) as batch_op:
        batch_op.drop_column('allow_ruptured')
    with op.batch_alter_table('samples', schema=None) as batch_op:
        batch_op.drop_column('ruptured_run_id')
        batch_op.drop_column('ruptured_at')
