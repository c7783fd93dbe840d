"""re-analyses: analyses and records made by bench reanalyze, beside the run's own

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-22 03:35:00
"""

import sqlalchemy as sa
from alembic import op

revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('reanalyses',
    sa.Column('reanalysis', sa.String(length=64), nullable=False),
    sa.Column('created_utc', sa.String(length=32), nullable=False),
    sa.Column('software_version', sa.String(length=32), nullable=False),
    sa.Column('limits', sa.Text(), nullable=False),
    sa.Column('folder', sa.Text(), nullable=False),
    sa.PrimaryKeyConstraint('reanalysis')
    )
    # every row already there is a run's own: None
    with op.batch_alter_table('analyses', schema=None) as batch_op:
        batch_op.add_column(sa.Column('reanalysis', sa.String(length=64), nullable=True))
    with op.batch_alter_table('records', schema=None) as batch_op:
        batch_op.add_column(sa.Column('reanalysis', sa.String(length=64), nullable=True))
        batch_op.create_index('records_reanalysis', ['reanalysis', 'run_id'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('records', schema=None) as batch_op:
        batch_op.drop_index('records_reanalysis')
        batch_op.drop_column('reanalysis')
    with op.batch_alter_table('analyses', schema=None) as batch_op:
        batch_op.drop_column('reanalysis')
    op.drop_table('reanalyses')
