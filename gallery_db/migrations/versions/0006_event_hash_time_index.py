"""Events looked up by capture hash and time: index ``(capture_hash, occurred_at)``.

Replaces the index on ``capture_hash`` alone (a prefix of the new one). With it, finding
a frame set's events since a time (the watcher's resume, the outbox's replay) is one
index range, newest first, however many other events the gallery holds; with the old
one SQLite chose the ``(kind, occurred_at)`` index and read every event since that time.

Revision ID: 0006
Revises: 0005
"""

from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_event_capture_hash_occurred_at", "event", ["capture_hash", "occurred_at"])
    op.drop_index("ix_event_capture_hash", table_name="event")


def downgrade() -> None:
    op.create_index("ix_event_capture_hash", "event", ["capture_hash"])
    op.drop_index("ix_event_capture_hash_occurred_at", table_name="event")
