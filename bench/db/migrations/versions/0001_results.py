"""the results database: runs, steps, DUTs, analyses and parameters, records and measurements

Revision ID: 0001
Revises: (none: the first)
Create Date: 2026-12-22 02:52:44.736620
"""

import sqlalchemy as sa
from alembic import op

revision = '0001'
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('runs',
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('path', sa.Text(), nullable=False),
    sa.Column('file_sha256', sa.String(length=64), nullable=True),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('reason', sa.Text(), nullable=False),
    sa.Column('stopped_by', sa.String(length=16), nullable=False),
    sa.Column('mode', sa.String(length=16), nullable=False),
    sa.Column('station_name', sa.Text(), nullable=False),
    sa.Column('station_sha256', sa.String(length=64), nullable=False),
    sa.Column('procedure_name', sa.Text(), nullable=False),
    sa.Column('procedure_sha256', sa.String(length=64), nullable=False),
    sa.Column('operator', sa.Text(), nullable=False),
    sa.Column('software_version', sa.String(length=32), nullable=False),
    sa.Column('seed', sa.String(length=24), nullable=True),
    sa.Column('started_utc', sa.String(length=32), nullable=False),
    sa.Column('ended_utc', sa.String(length=32), nullable=True),
    sa.Column('steps_planned', sa.Integer(), nullable=False),
    sa.Column('steps_completed', sa.Integer(), nullable=False),
    sa.PrimaryKeyConstraint('run_id')
    )
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.create_index('runs_started', ['started_utc'], unique=False)
        batch_op.create_index('runs_station', ['station_name', 'started_utc'], unique=False)

    op.create_table('analyses',
    sa.Column('analysis_id', sa.String(length=64), nullable=False),
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('name', sa.String(length=32), nullable=False),
    sa.Column('imu', sa.String(length=64), nullable=False),
    sa.Column('serial', sa.Text(), nullable=False),
    sa.Column('analysed_utc', sa.String(length=32), nullable=False),
    sa.Column('software_version', sa.String(length=32), nullable=False),
    sa.Column('document', sa.Text(), nullable=False),
    sa.ForeignKeyConstraint(['run_id'], ['runs.run_id'], ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('analysis_id'),
    sa.UniqueConstraint('run_id', 'name', 'imu', 'analysed_utc', name='analyses_once')
    )
    with op.batch_alter_table('analyses', schema=None) as batch_op:
        batch_op.create_index('analyses_serial', ['serial', 'name'], unique=False)

    op.create_table('records',
    sa.Column('record_id', sa.String(length=64), nullable=False),
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('previous_record_id', sa.String(length=64), nullable=True),
    sa.Column('outcome', sa.String(length=16), nullable=False),
    sa.Column('rule', sa.String(length=16), nullable=False),
    sa.Column('k', sa.Float(), nullable=False),
    sa.Column('limits_name', sa.Text(), nullable=False),
    sa.Column('limits_sha256', sa.String(length=64), nullable=False),
    sa.Column('run_file_sha256', sa.String(length=64), nullable=False),
    sa.Column('analyses_sha256', sa.String(length=64), nullable=False),
    sa.Column('record_sha256', sa.String(length=64), nullable=False),
    sa.Column('operator', sa.Text(), nullable=False),
    sa.Column('software_version', sa.String(length=32), nullable=False),
    sa.Column('evaluated_utc', sa.String(length=32), nullable=False),
    sa.Column('path', sa.Text(), nullable=False),
    sa.Column('document', sa.Text(), nullable=False),
    sa.ForeignKeyConstraint(['run_id'], ['runs.run_id'], ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('record_id')
    )
    with op.batch_alter_table('records', schema=None) as batch_op:
        batch_op.create_index('records_run', ['run_id', 'evaluated_utc'], unique=False)

    op.create_table('run_duts',
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('imu', sa.String(length=64), nullable=False),
    sa.Column('serial', sa.Text(), nullable=False),
    sa.Column('model', sa.Text(), nullable=False),
    sa.Column('sample_rate_hz', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['run_id'], ['runs.run_id'], ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('run_id', 'imu')
    )
    with op.batch_alter_table('run_duts', schema=None) as batch_op:
        batch_op.create_index('run_duts_serial', ['serial'], unique=False)

    op.create_table('steps',
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('step_index', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=16), nullable=False),
    sa.Column('name', sa.Text(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('t_start_s', sa.Float(), nullable=False),
    sa.Column('t_end_s', sa.Float(), nullable=False),
    sa.Column('record_start_s', sa.Float(), nullable=False),
    sa.Column('record_end_s', sa.Float(), nullable=False),
    sa.Column('samples', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['run_id'], ['runs.run_id'], ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('run_id', 'step_index')
    )
    op.create_table('parameters',
    sa.Column('analysis_id', sa.String(length=64), nullable=False),
    sa.Column('name', sa.String(length=64), nullable=False),
    sa.Column('value', sa.Float(), nullable=True),
    sa.Column('sigma', sa.Float(), nullable=True),
    sa.Column('note', sa.Text(), nullable=False),
    sa.ForeignKeyConstraint(['analysis_id'], ['analyses.analysis_id'], ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('analysis_id', 'name')
    )
    op.create_table('record_duts',
    sa.Column('record_id', sa.String(length=64), nullable=False),
    sa.Column('imu', sa.String(length=64), nullable=False),
    sa.Column('serial', sa.Text(), nullable=False),
    sa.Column('outcome', sa.String(length=16), nullable=False),
    sa.ForeignKeyConstraint(['record_id'], ['records.record_id'], ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('record_id', 'imu')
    )
    with op.batch_alter_table('record_duts', schema=None) as batch_op:
        batch_op.create_index('record_duts_serial', ['serial'], unique=False)

    op.create_table('measurements',
    sa.Column('record_id', sa.String(length=64), nullable=False),
    sa.Column('imu', sa.String(length=64), nullable=False),
    sa.Column('name', sa.String(length=64), nullable=False),
    sa.Column('value', sa.Float(), nullable=True),
    sa.Column('sigma', sa.Float(), nullable=True),
    sa.Column('unit', sa.String(length=32), nullable=False),
    sa.Column('low', sa.Float(), nullable=True),
    sa.Column('high', sa.Float(), nullable=True),
    sa.Column('outcome', sa.String(length=16), nullable=False),
    sa.Column('marginal', sa.Boolean(), nullable=False),
    sa.Column('tur', sa.Float(), nullable=True),
    sa.Column('note', sa.Text(), nullable=False),
    sa.ForeignKeyConstraint(['record_id', 'imu'], ['record_duts.record_id', 'record_duts.imu'], ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('record_id', 'imu', 'name')
    )


def downgrade() -> None:
    op.drop_table('measurements')
    with op.batch_alter_table('record_duts', schema=None) as batch_op:
        batch_op.drop_index('record_duts_serial')

    op.drop_table('record_duts')
    op.drop_table('parameters')
    op.drop_table('steps')
    with op.batch_alter_table('run_duts', schema=None) as batch_op:
        batch_op.drop_index('run_duts_serial')

    op.drop_table('run_duts')
    with op.batch_alter_table('records', schema=None) as batch_op:
        batch_op.drop_index('records_run')

    op.drop_table('records')
    with op.batch_alter_table('analyses', schema=None) as batch_op:
        batch_op.drop_index('analyses_serial')

    op.drop_table('analyses')
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.drop_index('runs_station')
        batch_op.drop_index('runs_started')

    op.drop_table('runs')
