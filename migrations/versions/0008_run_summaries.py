"""multi-resolution summaries of each run's ticks

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-18 18:30:00.000000
"""

from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0008'
down_revision = '0007'
branch_labels = None
depends_on = None


# A new table only: existing runs keep their chunks and have no summary (their views read the chunks).


def upgrade() -> None:
    op.create_table('run_summaries',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('run_id', sa.Integer(), nullable=False),
    sa.Column('block', sa.Integer(), nullable=False),
    sa.Column('block0', sa.Integer(), nullable=False),
    sa.Column('n', sa.Integer(), nullable=False),
    sa.Column('data', sa.LargeBinary(), nullable=False),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_run_summaries_run_id_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_run_summaries')),
    sa.UniqueConstraint('run_id', 'block', 'block0', name='uq_run_summaries_run_id_block_block0')
    )


def downgrade() -> None:
    op.drop_table('run_summaries')
