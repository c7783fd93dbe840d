"""live runs: a run's row written while it runs, with the time of its last sign;
a step's times and measurement window NULL where they are not known (a step
cut off by a kill, or stopped before its table settled)

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-22 06:00:00
"""

import sqlalchemy as sa
from alembic import op

revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None


def upgrade() -> None:
    # every row already there was indexed from its run's file: None
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('heard_utc', sa.String(length=32), nullable=True))
    with op.batch_alter_table('steps', schema=None) as batch_op:
        for column in ('t_start_s', 't_end_s', 'record_start_s', 'record_end_s'):
            batch_op.alter_column(column, existing_type=sa.Float(), nullable=True)


def downgrade() -> None:
    op.execute("DELETE FROM steps WHERE t_start_s IS NULL OR t_end_s IS NULL OR record_start_s IS NULL "
               "OR record_end_s IS NULL")
    with op.batch_alter_table('steps', schema=None) as batch_op:
        for column in ('t_start_s', 't_end_s', 'record_start_s', 'record_end_s'):
            batch_op.alter_column(column, existing_type=sa.Float(), nullable=False)
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.drop_column('heard_utc')
