"""SQLAlchemy 2 models of the gallery: subjects, captures, templates, calibrations, models, events.

The tables (Alembic revisions in :mod:`gallery_db.migrations` create them):

- ``subject``: a person, by the operator's external id, with consent time.
- ``capture``: one reconstructed frame set of a subject (session, booth, rig, the
  calibration used, time, quality figures, source path and content hash).
- ``capture_file``: files the gallery stores for a capture (reconstructions, images);
  erasure deletes them.
- ``template``: a float32 vector or matrix made from a capture (kind, version, shape,
  little-endian bytes).
- ``calibration`` and ``calibration_array``: a rig's calibrations, their named arrays,
  and which one is active (at most one per rig).
- ``model`` and ``model_array``: trained recognition models (descriptor projections,
  matcher transforms) with their named arrays, and which one is active (at most one per
  kind), so that every booth of a shared gallery uses the same.
- ``event`` and ``event_candidate``: identify, verify and failed-capture events with
  their ranked candidates.
- ``setting``: JSON values by key (thresholds, descriptor versions, the gallery id and
  the master key's id).
- ``data_key``: each subject's data key (and the gallery's index key, of no subject),
  wrapped under the master key (see :mod:`gallery_db._keys`). Erasure deletes it.
- ``api_key``: the service's API keys (:mod:`gallery_db._api_keys`): a public key id for
  look-up, the argon2id hash of the secret, a role, a name, revocation.
- ``audit``: who read which biometric data (or erased whom), when (:mod:`gallery_db._audit`);
  the subject by its external id, so that the record outlives an erasure.

Biometric and personal values are stored sealed (AES-GCM under the subject's data key):
``template.data``, ``subject.sealed_name`` (``display_name`` stays NULL) and
``capture.sealed`` (the content hash and source path; ``capture.content_hash`` holds a
keyed token for look-ups, ``capture.source_path`` stays NULL) and ``event.sealed`` (a
failed capture's reason and source path, under the linked subject's data key or the
gallery's events key, as ``event.sealed_under`` says; ``"erased"`` once that subject was
erased; ``event.reason`` and ``event.source_path`` stay NULL). The external id stays
plain: it is the operator's look-up key.

Times are stored in UTC and come back timezone-aware.
"""

from __future__ import annotations

import datetime as dt
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Double,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, declared_attr, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class UTCDateTime(TypeDecorator):
    """A timezone-aware datetime stored in UTC (SQLite keeps no zone; this restores it)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"times must be timezone-aware; got naive {value.isoformat()}")
        value = value.astimezone(dt.UTC)
        if dialect.name == "sqlite":
            value = value.replace(tzinfo=None)
        return value

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=dt.UTC)
        return value.astimezone(dt.UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Subject(Base):
    __tablename__ = "subject"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    external_id: Mapped[str] = mapped_column(String(128), unique=True)
    display_name: Mapped[str | None] = mapped_column(String(256))  # NULL: see sealed_name
    sealed_name: Mapped[bytes | None] = mapped_column(LargeBinary)
    consent_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())

    captures: Mapped[list[Capture]] = relationship(
        back_populates="subject", cascade="all, delete-orphan", passive_deletes=True
    )


class Capture(Base):
    __tablename__ = "capture"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(
        ForeignKey("subject.id", ondelete="CASCADE"), index=True
    )
    session: Mapped[str | None] = mapped_column(String(64))
    booth_id: Mapped[str | None] = mapped_column(String(64))
    rig: Mapped[str] = mapped_column(String(64))
    calibration_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibration.id", ondelete="SET NULL"), index=True
    )
    captured_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    quality: Mapped[dict[str, Any]] = mapped_column(JSON)
    source_path: Mapped[str | None] = mapped_column(String(4096))
    content_hash: Mapped[str] = mapped_column(String(128), unique=True)  # a keyed token
    sealed: Mapped[bytes | None] = mapped_column(LargeBinary)  # content hash, source path

    subject: Mapped[Subject] = relationship(back_populates="captures")
    templates: Mapped[list[Template]] = relationship(
        back_populates="capture", cascade="all, delete-orphan", passive_deletes=True
    )
    files: Mapped[list[CaptureFile]] = relationship(
        back_populates="capture", cascade="all, delete-orphan", passive_deletes=True
    )


class CaptureFile(Base):
    __tablename__ = "capture_file"
    __table_args__ = (UniqueConstraint("capture_id", "role"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    capture_id: Mapped[int] = mapped_column(
        ForeignKey("capture.id", ondelete="CASCADE"), index=True
    )
    role: Mapped[str] = mapped_column(String(64))
    path: Mapped[str] = mapped_column(String(4096))

    capture: Mapped[Capture] = relationship(back_populates="files")


class Template(Base):
    __tablename__ = "template"
    __table_args__ = (Index("ix_template_kind_version", "kind", "version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    capture_id: Mapped[int] = mapped_column(
        ForeignKey("capture.id", ondelete="CASCADE"), index=True
    )
    kind: Mapped[str] = mapped_column(String(32))
    version: Mapped[str] = mapped_column(String(64))
    dims: Mapped[int] = mapped_column(Integer)
    shape: Mapped[list[int]] = mapped_column(JSON)
    data: Mapped[bytes] = mapped_column(LargeBinary)

    capture: Mapped[Capture] = relationship(back_populates="templates")


class _ActiveOwner:
    """Columns of a row that owns named arrays, at most one of them active per key.

    A subclass names its key column in ``_active_key`` (``rig`` for calibrations,
    ``kind`` for models); the partial unique index on it allows one active row per key.
    """

    _active_key: ClassVar[str]

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    meta: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    active: Mapped[bool] = mapped_column(Boolean)

    @declared_attr.directive
    def __table_args__(cls):
        return (
            Index(
                f"uq_{cls.__tablename__}_active_{cls._active_key}",
                cls._active_key,
                unique=True,
                sqlite_where=text("active"),
                postgresql_where=text("active"),
            ),
        )


class _NamedArray:
    """Columns of one named array of an owner row: dtype string, shape and bytes.

    A subclass gives the owner's table (``_owner``, whose id column is ``<owner>_id``) and
    the widths of the name and dtype columns; names are unique per owner.
    """

    _owner: ClassVar[str]
    _name_length: ClassVar[int]
    _dtype_length: ClassVar[int]

    id: Mapped[int] = mapped_column(Integer, primary_key=True)

    @declared_attr
    def name(cls) -> Mapped[str]:
        return mapped_column(String(cls._name_length))

    @declared_attr
    def dtype(cls) -> Mapped[str]:
        return mapped_column(String(cls._dtype_length))

    shape: Mapped[list[int]] = mapped_column(JSON)
    data: Mapped[bytes] = mapped_column(LargeBinary)

    @declared_attr.directive
    def __table_args__(cls):
        return (UniqueConstraint(f"{cls._owner}_id", "name"),)


class Calibration(_ActiveOwner, Base):
    __tablename__ = "calibration"
    _active_key = "rig"

    rig: Mapped[str] = mapped_column(String(64), index=True)
    degree: Mapped[int] = mapped_column(Integer)

    arrays: Mapped[list[CalibrationArray]] = relationship(
        back_populates="calibration", cascade="all, delete-orphan", passive_deletes=True
    )


class CalibrationArray(_NamedArray, Base):
    __tablename__ = "calibration_array"
    _owner, _name_length, _dtype_length = "calibration", 64, 16

    calibration_id: Mapped[int] = mapped_column(
        ForeignKey("calibration.id", ondelete="CASCADE"), index=True
    )

    calibration: Mapped[Calibration] = relationship(back_populates="arrays")


class Model(_ActiveOwner, Base):
    __tablename__ = "model"
    _active_key = "kind"

    kind: Mapped[str] = mapped_column(String(32), index=True)
    name: Mapped[str] = mapped_column(String(64))
    version: Mapped[str] = mapped_column(String(64))

    arrays: Mapped[list[ModelArray]] = relationship(
        back_populates="model", cascade="all, delete-orphan", passive_deletes=True
    )


class ModelArray(_NamedArray, Base):
    __tablename__ = "model_array"
    _owner, _name_length, _dtype_length = "model", 128, 32

    model_id: Mapped[int] = mapped_column(ForeignKey("model.id", ondelete="CASCADE"), index=True)

    model: Mapped[Model] = relationship(back_populates="arrays")


class Event(Base):
    __tablename__ = "event"
    __table_args__ = (
        Index("ix_event_kind_occurred_at", "kind", "occurred_at"),
        # a frame set's events since a time, newest first (see migration 0006)
        Index("ix_event_capture_hash_occurred_at", "capture_hash", "occurred_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(16))
    occurred_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    booth_id: Mapped[str | None] = mapped_column(String(64))
    rig: Mapped[str | None] = mapped_column(String(64))
    template_kind: Mapped[str | None] = mapped_column(String(32))
    template_version: Mapped[str | None] = mapped_column(String(64))
    decision: Mapped[str] = mapped_column(String(16))
    threshold: Mapped[float | None] = mapped_column(Double)
    score: Mapped[float | None] = mapped_column(Double)
    capture_hash: Mapped[str | None] = mapped_column(String(128))
    subject_id: Mapped[int | None] = mapped_column(
        ForeignKey("subject.id", ondelete="SET NULL"), index=True
    )
    stage: Mapped[str | None] = mapped_column(String(32))
    reason: Mapped[str | None] = mapped_column(Text)  # NULL: see sealed
    source_path: Mapped[str | None] = mapped_column(String(4096))  # NULL: see sealed
    sealed: Mapped[bytes | None] = mapped_column(LargeBinary)  # reason, source path
    sealed_under: Mapped[str | None] = mapped_column(String(16))  # subject, events, erased

    candidates: Mapped[list[EventCandidate]] = relationship(
        back_populates="event",
        cascade="all, delete-orphan",
        passive_deletes=True,
        order_by="EventCandidate.rank",
    )


class EventCandidate(Base):
    __tablename__ = "event_candidate"
    __table_args__ = (UniqueConstraint("event_id", "rank"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    event_id: Mapped[int] = mapped_column(ForeignKey("event.id", ondelete="CASCADE"), index=True)
    rank: Mapped[int] = mapped_column(Integer)
    subject_id: Mapped[int] = mapped_column(
        ForeignKey("subject.id", ondelete="CASCADE"), index=True
    )
    score: Mapped[float] = mapped_column(Double)

    event: Mapped[Event] = relationship(back_populates="candidates")


class Setting(Base):
    __tablename__ = "setting"

    key: Mapped[str] = mapped_column(String(128), primary_key=True)
    value: Mapped[Any] = mapped_column(JSON)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())


class DataKey(Base):
    """A data key wrapped under the master key: a subject's, or the gallery's index key."""

    __tablename__ = "data_key"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int | None] = mapped_column(
        ForeignKey("subject.id", ondelete="CASCADE"), unique=True
    )
    purpose: Mapped[str] = mapped_column(String(16))
    master_key_id: Mapped[str] = mapped_column(String(32))
    wrapped: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())


class ApiKey(Base):
    """An API key of the service: the secret only as its argon2id hash."""

    __tablename__ = "api_key"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    key_id: Mapped[str] = mapped_column(String(32), unique=True)
    name: Mapped[str] = mapped_column(String(64))
    role: Mapped[str] = mapped_column(String(16))
    secret_hash: Mapped[str] = mapped_column(String(256))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    revoked_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())


class AuditEntry(Base):
    """One read of biometric data (or one erasure) by an API key."""

    __tablename__ = "audit"
    __table_args__ = (Index("ix_audit_occurred_at", "occurred_at"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    occurred_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    key_id: Mapped[str | None] = mapped_column(String(32), index=True)
    subject_id: Mapped[str | None] = mapped_column(String(128), index=True)
    capture_id: Mapped[int | None] = mapped_column(Integer)
    what: Mapped[str] = mapped_column(String(64))
