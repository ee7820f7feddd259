"""the sample's measured slack (position, length, uncertainty) and the rig's own events (tares)

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-18 18:10:00.000000
"""

from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None


# `samples` is referenced by runs and queue items: altered in place (see 0004), never through a batch copy.


def upgrade() -> None:
    op.add_column('samples', sa.Column('slack_x_p_m', sa.Float(), nullable=True))
    op.add_column('samples', sa.Column('slack_length_m', sa.Float(), nullable=True))
    op.add_column('samples', sa.Column('slack_length_sd_m', sa.Float(), nullable=True))
    op.add_column('samples', sa.Column('slack_found_at', sa.DateTime(timezone=True), nullable=True))
    op.create_table('rig_events',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('rig_name', sa.String(length=100), nullable=False),
    sa.Column('kind', sa.String(length=40), nullable=False),
    sa.Column('message', sa.Text(), nullable=False),
    sa.Column('data', sa.JSON(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_rig_events'))
    )
    with op.batch_alter_table('rig_events', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_rig_events_kind'), ['kind'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('rig_events', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_rig_events_kind'))
    op.drop_table('rig_events')
    op.drop_column('samples', 'slack_found_at')
    op.drop_column('samples', 'slack_length_sd_m')
    op.drop_column('samples', 'slack_length_m')
    op.drop_column('samples', 'slack_x_p_m')
