"""calibration records

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13 09:12:01.862582
"""

from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('calibrations',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('rig_name', sa.String(length=100), nullable=False),
    sa.Column('calibrated_on', sa.Date(), nullable=False),
    sa.Column('kc_n_per_m', sa.Float(), nullable=False),
    sa.Column('document', sa.JSON(), nullable=False),
    sa.Column('selected', sa.Boolean(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_calibrations'))
    )
    with op.batch_alter_table('calibrations', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_calibrations_rig_name'), ['rig_name'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('calibrations', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_calibrations_rig_name'))

    op.drop_table('calibrations')
