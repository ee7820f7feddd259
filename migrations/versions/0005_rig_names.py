"""runs and queues name the rig they belong to (several consoles on one database)

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18 18:40:00.000000
"""

from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None


# Rows from before this revision keep no rig name (NULL): they belong to whichever console used the database
# alone then. `runs` is referenced by chunks, events and queue items, so it is altered in place (ADD COLUMN),
# never through a batch copy.


def upgrade() -> None:
    op.add_column('runs', sa.Column('rig_name', sa.String(length=100), nullable=True))
    op.create_index('ix_runs_rig_name', 'runs', ['rig_name'])
    op.add_column('queues', sa.Column('rig_name', sa.String(length=100), nullable=True))
    op.create_index('ix_queues_rig_name', 'queues', ['rig_name'])


def downgrade() -> None:
    op.drop_index('ix_queues_rig_name', table_name='queues')
    op.drop_column('queues', 'rig_name')
    op.drop_index('ix_runs_rig_name', table_name='runs')
    op.drop_column('runs', 'rig_name')
