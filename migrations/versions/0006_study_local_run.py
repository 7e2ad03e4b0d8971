"""a study records the local run that owns its cases (NULL: the server), with that run's lease

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-24 10:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None

COLUMNS = ('local_run', 'local_run_heartbeat_at')


def upgrade() -> None:
    # Plain ADD COLUMN on both stores (nullable, no default): SQLite adds it in place, without the table rebuild of a
    # batch operation (dropping the old studies table would cascade to every case).
    op.add_column('studies', sa.Column('local_run', sa.String(length=300), nullable=True))
    op.add_column('studies', sa.Column('local_run_heartbeat_at', sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    for column in reversed(COLUMNS):
        if op.get_bind().dialect.name == "sqlite":
            op.execute(f"ALTER TABLE studies DROP COLUMN {column}")  # SQLite >= 3.35, in place (no rebuild)
        else:
            op.drop_column('studies', column)
