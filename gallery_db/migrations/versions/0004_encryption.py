"""Encryption at rest: wrapped data keys, sealed names and captures, and the encryption pass.

Adds the ``data_key`` table (each subject's data key wrapped under the master key),
``subject.sealed_name`` and ``capture.sealed``, then seals every existing template,
name, content hash, source path and stored file (:mod:`gallery_db._encryption_pass`).
Downgrading opens them again (it needs the master key) and drops what this added.

Revision ID: 0004
Revises: 0003
"""

import sqlalchemy as sa
from alembic import op

from gallery_db import _encryption_pass

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "data_key",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=True),
        sa.Column("purpose", sa.String(16), nullable=False),
        sa.Column("master_key_id", sa.String(32), nullable=False),
        sa.Column("wrapped", sa.LargeBinary(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["subject_id"],
            ["subject.id"],
            name="fk_data_key_subject_id_subject",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_data_key"),
        sa.UniqueConstraint("subject_id", name="uq_data_key_subject_id"),
    )
    # Plain ALTER TABLE on both backends (no batch copy: on SQLite a copy of ``subject``
    # would cascade-delete its captures while foreign keys are on).
    op.add_column("subject", sa.Column("sealed_name", sa.LargeBinary(), nullable=True))
    op.add_column("capture", sa.Column("sealed", sa.LargeBinary(), nullable=True))
    context = op.get_context()
    hooks = _encryption_pass.hooks_of(context.config)
    _encryption_pass.encrypt_gallery(op.get_bind(), hooks)


def downgrade() -> None:
    context = op.get_context()
    hooks = _encryption_pass.hooks_of(context.config)
    _encryption_pass.decrypt_gallery(op.get_bind(), hooks)
    op.execute("ALTER TABLE capture DROP COLUMN sealed")  # SQLite >= 3.35 and PostgreSQL
    op.execute("ALTER TABLE subject DROP COLUMN sealed_name")
    op.drop_table("data_key")
