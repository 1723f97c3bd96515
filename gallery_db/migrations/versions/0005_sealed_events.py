"""Sealed failed-capture events: the events key, ``event.sealed`` and ``event.sealed_under``.

Adds the two columns, gives the gallery its events key and seals every stored reason and
source path (:mod:`gallery_db._event_pass`): under the linked subject's data key, else
under the events key. Needs the master key. Downgrading opens them again and drops what
this added.

Revision ID: 0005
Revises: 0004
"""

import sqlalchemy as sa
from alembic import op

from gallery_db import _encryption_pass, _event_pass

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("event", sa.Column("sealed", sa.LargeBinary(), nullable=True))
    op.add_column("event", sa.Column("sealed_under", sa.String(16), nullable=True))
    hooks = _encryption_pass.hooks_of(op.get_context().config)
    _event_pass.seal_events(op.get_bind(), hooks)


def downgrade() -> None:
    _event_pass.open_events(op.get_bind())
    op.execute("ALTER TABLE event DROP COLUMN sealed_under")  # SQLite >= 3.35 and PostgreSQL
    op.execute("ALTER TABLE event DROP COLUMN sealed")
