"""Files stored for a capture (reconstructions, images), deleted with their subject.

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "capture_file",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("capture_id", sa.Integer(), nullable=False),
        sa.Column("role", sa.String(64), nullable=False),
        sa.Column("path", sa.String(4096), nullable=False),
        sa.ForeignKeyConstraint(
            ["capture_id"],
            ["capture.id"],
            name="fk_capture_file_capture_id_capture",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_capture_file"),
        sa.UniqueConstraint("capture_id", "role", name="uq_capture_file_capture_id_role"),
    )
    op.create_index("ix_capture_file_capture_id", "capture_file", ["capture_id"])


def downgrade() -> None:
    op.drop_table("capture_file")
