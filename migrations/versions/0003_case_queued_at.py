"""case queued_at (lost-message recovery)

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-12 22:10:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('cases') as batch:
        batch.add_column(sa.Column('queued_at', sa.DateTime(timezone=True), nullable=True))
        batch.create_index('ix_cases_state_queued_at', ['state', 'queued_at'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('cases') as batch:
        batch.drop_index('ix_cases_state_queued_at')
        batch.drop_column('queued_at')
