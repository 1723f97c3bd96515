"""Initial schema: subjects, captures, templates, calibrations, events, settings.

Revision ID: 0001
Revises:
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

_TIME = sa.DateTime(timezone=True)


def upgrade() -> None:
    # Parents before children (foreign keys); each helper creates one table and its indexes.
    _subject()
    _calibration()
    _calibration_array()
    _capture()
    _template()
    _event()
    _event_candidate()
    _setting()


def _foreign_key(table: str, column: str, parent: str, ondelete: str) -> sa.ForeignKeyConstraint:
    """``table.column`` references ``parent.id``, named by the models' naming convention."""
    return sa.ForeignKeyConstraint(
        [column], [f"{parent}.id"], name=f"fk_{table}_{column}_{parent}", ondelete=ondelete
    )


def _subject() -> None:
    op.create_table(
        "subject",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("external_id", sa.String(128), nullable=False),
        sa.Column("display_name", sa.String(256), nullable=True),
        sa.Column("consent_at", _TIME, nullable=False),
        sa.Column("created_at", _TIME, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_subject"),
        sa.UniqueConstraint("external_id", name="uq_subject_external_id"),
    )


def _calibration() -> None:
    op.create_table(
        "calibration",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("rig", sa.String(64), nullable=False),
        sa.Column("degree", sa.Integer(), nullable=False),
        sa.Column("meta", sa.JSON(), nullable=False),
        sa.Column("created_at", _TIME, nullable=False),
        sa.Column("active", sa.Boolean(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_calibration"),
    )
    op.create_index("ix_calibration_rig", "calibration", ["rig"])
    op.create_index(
        "uq_calibration_active_rig",
        "calibration",
        ["rig"],
        unique=True,
        sqlite_where=sa.text("active"),
        postgresql_where=sa.text("active"),
    )


def _calibration_array() -> None:
    op.create_table(
        "calibration_array",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("calibration_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("dtype", sa.String(16), nullable=False),
        sa.Column("shape", sa.JSON(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        _foreign_key("calibration_array", "calibration_id", "calibration", "CASCADE"),
        sa.PrimaryKeyConstraint("id", name="pk_calibration_array"),
        sa.UniqueConstraint(
            "calibration_id", "name", name="uq_calibration_array_calibration_id_name"
        ),
    )
    op.create_index("ix_calibration_array_calibration_id", "calibration_array", ["calibration_id"])


def _capture() -> None:
    op.create_table(
        "capture",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("session", sa.String(64), nullable=True),
        sa.Column("booth_id", sa.String(64), nullable=True),
        sa.Column("rig", sa.String(64), nullable=False),
        sa.Column("calibration_id", sa.Integer(), nullable=True),
        sa.Column("captured_at", _TIME, nullable=False),
        sa.Column("quality", sa.JSON(), nullable=False),
        sa.Column("source_path", sa.String(4096), nullable=True),
        sa.Column("content_hash", sa.String(128), nullable=False),
        _foreign_key("capture", "subject_id", "subject", "CASCADE"),
        _foreign_key("capture", "calibration_id", "calibration", "SET NULL"),
        sa.PrimaryKeyConstraint("id", name="pk_capture"),
        sa.UniqueConstraint("content_hash", name="uq_capture_content_hash"),
    )
    op.create_index("ix_capture_subject_id", "capture", ["subject_id"])
    op.create_index("ix_capture_calibration_id", "capture", ["calibration_id"])


def _template() -> None:
    op.create_table(
        "template",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("capture_id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("version", sa.String(64), nullable=False),
        sa.Column("dims", sa.Integer(), nullable=False),
        sa.Column("shape", sa.JSON(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        _foreign_key("template", "capture_id", "capture", "CASCADE"),
        sa.PrimaryKeyConstraint("id", name="pk_template"),
    )
    op.create_index("ix_template_capture_id", "template", ["capture_id"])
    op.create_index("ix_template_kind_version", "template", ["kind", "version"])


def _event() -> None:
    op.create_table(
        "event",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("occurred_at", _TIME, nullable=False),
        sa.Column("booth_id", sa.String(64), nullable=True),
        sa.Column("rig", sa.String(64), nullable=True),
        sa.Column("template_kind", sa.String(32), nullable=True),
        sa.Column("template_version", sa.String(64), nullable=True),
        sa.Column("decision", sa.String(16), nullable=False),
        sa.Column("threshold", sa.Double(), nullable=True),
        sa.Column("score", sa.Double(), nullable=True),
        sa.Column("capture_hash", sa.String(128), nullable=True),
        sa.Column("subject_id", sa.Integer(), nullable=True),
        sa.Column("stage", sa.String(32), nullable=True),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("source_path", sa.String(4096), nullable=True),
        _foreign_key("event", "subject_id", "subject", "SET NULL"),
        sa.PrimaryKeyConstraint("id", name="pk_event"),
    )
    op.create_index("ix_event_kind_occurred_at", "event", ["kind", "occurred_at"])
    op.create_index("ix_event_capture_hash", "event", ["capture_hash"])
    op.create_index("ix_event_subject_id", "event", ["subject_id"])


def _event_candidate() -> None:
    op.create_table(
        "event_candidate",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("event_id", sa.Integer(), nullable=False),
        sa.Column("rank", sa.Integer(), nullable=False),
        sa.Column("subject_id", sa.Integer(), nullable=False),
        sa.Column("score", sa.Double(), nullable=False),
        _foreign_key("event_candidate", "event_id", "event", "CASCADE"),
        _foreign_key("event_candidate", "subject_id", "subject", "CASCADE"),
        sa.PrimaryKeyConstraint("id", name="pk_event_candidate"),
        sa.UniqueConstraint("event_id", "rank", name="uq_event_candidate_event_id_rank"),
    )
    op.create_index("ix_event_candidate_event_id", "event_candidate", ["event_id"])
    op.create_index("ix_event_candidate_subject_id", "event_candidate", ["subject_id"])


def _setting() -> None:
    op.create_table(
        "setting",
        sa.Column("key", sa.String(128), nullable=False),
        sa.Column("value", sa.JSON(), nullable=False),
        sa.Column("updated_at", _TIME, nullable=False),
        sa.PrimaryKeyConstraint("key", name="pk_setting"),
    )


def downgrade() -> None:
    op.drop_table("setting")
    op.drop_table("event_candidate")
    op.drop_table("event")
    op.drop_table("template")
    op.drop_table("capture")
    op.drop_table("calibration_array")
    op.drop_table("calibration")
    op.drop_table("subject")
