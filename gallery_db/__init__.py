"""The gallery store: SQLAlchemy 2 models, a repository API, Alembic migrations.

SQLite by default, PostgreSQL for several booths.

- :class:`Gallery`: the repository (enrol, read templates as one float32 matrix,
  calibrations, trained recognition models, identify/verify/failed-capture events,
  settings, erasure).
- :class:`CaptureData`, :class:`TemplateData`: what enrolment stores; the other
  dataclasses are what the repository returns.
- :func:`resolve_url`, :func:`make_engine`, :func:`upgrade`, :func:`current_revision`,
  :func:`head_revision`, :func:`check_schema`: databases and schema revisions.
- :func:`describe_url`, :func:`redact`: URLs and texts for messages, passwords hidden.
- Errors: :class:`GalleryError` and its subclasses; :class:`GalleryBusyError` (a write
  still blocked after its retries) and :class:`GalleryUnavailableError` (the database
  cannot be reached or written) carry one-line messages without SQL.
"""

from gallery_db._engine import (
    DEFAULT_DB,
    check_schema,
    current_revision,
    describe_url,
    downgrade,
    head_revision,
    make_engine,
    redact,
    resolve_url,
    revision_history,
    upgrade,
)
from gallery_db._errors import (
    DuplicateCaptureError,
    DuplicateSubjectError,
    GalleryBusyError,
    GalleryError,
    GalleryUnavailableError,
    NotFoundError,
    SchemaVersionError,
    StoredFileError,
    TemplateShapeError,
    UnknownSubjectError,
)
from gallery_db._events import EVENT_KINDS, IDENTIFY_DECISIONS, VERIFY_DECISIONS
from gallery_db._records import (
    CalibrationInfo,
    CaptureData,
    CaptureInfo,
    Enrolment,
    Erasure,
    EventRecord,
    GalleryStats,
    ModelInfo,
    StoredCalibration,
    StoredModel,
    StoredTemplate,
    SubjectInfo,
    TemplateData,
    TemplateInfo,
    TemplateMatrix,
    Threshold,
)
from gallery_db._repository import Gallery

__all__ = [
    "CalibrationInfo",
    "CaptureData",
    "CaptureInfo",
    "DEFAULT_DB",
    "DuplicateCaptureError",
    "DuplicateSubjectError",
    "EVENT_KINDS",
    "Enrolment",
    "Erasure",
    "EventRecord",
    "Gallery",
    "GalleryBusyError",
    "GalleryError",
    "GalleryStats",
    "GalleryUnavailableError",
    "IDENTIFY_DECISIONS",
    "ModelInfo",
    "NotFoundError",
    "SchemaVersionError",
    "StoredCalibration",
    "StoredFileError",
    "StoredModel",
    "StoredTemplate",
    "SubjectInfo",
    "TemplateData",
    "TemplateInfo",
    "TemplateMatrix",
    "TemplateShapeError",
    "Threshold",
    "UnknownSubjectError",
    "VERIFY_DECISIONS",
    "check_schema",
    "current_revision",
    "describe_url",
    "downgrade",
    "head_revision",
    "make_engine",
    "redact",
    "resolve_url",
    "revision_history",
    "upgrade",
]
