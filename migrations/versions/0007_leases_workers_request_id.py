"""the reaper's lease, the worker fleet, and the request id and worker of a case

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-24 13:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None

CASE_COLUMNS = ('request_id', 'worker')


def upgrade() -> None:
    op.create_table(
        'leases',
        sa.Column('name', sa.String(length=64), primary_key=True),
        sa.Column('holder', sa.String(length=300), nullable=False),
        sa.Column('expires_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('acquired_at', sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        'workers',
        sa.Column('name', sa.String(length=200), primary_key=True),
        sa.Column('host', sa.String(length=300), nullable=False),
        sa.Column('pid', sa.Integer(), nullable=False),
        sa.Column('version', sa.String(length=100), nullable=False),
        sa.Column('solver_fingerprint', sa.String(length=64), nullable=True),
        sa.Column('concurrency', sa.Integer(), nullable=False),
        sa.Column('state', sa.String(length=16), nullable=False),
        sa.Column('started_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('heartbeat_at', sa.DateTime(timezone=True), nullable=False),
    )
    # Plain ADD COLUMN (nullable, no default): in place on SQLite too, no rebuild of the cases table.
    op.add_column('cases', sa.Column('request_id', sa.String(length=128), nullable=True))
    op.add_column('cases', sa.Column('worker', sa.String(length=200), nullable=True))


def downgrade() -> None:
    for column in reversed(CASE_COLUMNS):
        if op.get_bind().dialect.name == "sqlite":
            op.execute(f"ALTER TABLE cases DROP COLUMN {column}")  # SQLite >= 3.35, in place (no rebuild)
        else:
            op.drop_column('cases', column)
    op.drop_table('workers')
    op.drop_table('leases')
