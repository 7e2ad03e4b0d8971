"""event tickets: short-lived, single-use permissions to open one study's event stream

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-24 16:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0008'
down_revision = '0007'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'event_tickets',
        sa.Column('ticket_hash', sa.String(length=64), primary_key=True),
        sa.Column('token_id', sa.String(length=32), sa.ForeignKey('api_tokens.id', ondelete='CASCADE'),
                  nullable=False),
        sa.Column('study_id', sa.String(length=32), nullable=False),
        sa.Column('expires_at', sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index('ix_event_tickets_expires_at', 'event_tickets', ['expires_at'])


def downgrade() -> None:
    op.drop_index('ix_event_tickets_expires_at', table_name='event_tickets')
    op.drop_table('event_tickets')
