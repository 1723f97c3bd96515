"""The gallery store: SQLAlchemy 2 models, a repository API, Alembic migrations.

SQLite by default, PostgreSQL for several booths.

- :class:`Gallery`: the repository (enrol, read templates as one float32 matrix,
  calibrations, trained recognition models, identify/verify/failed-capture events,
  settings, erasure).
- :class:`CaptureData`, :class:`TemplateData`: what enrolment stores; the other
  dataclasses are what the repository returns.
- :func:`resolve_url`, :func:`make_engine`, :func:`upgrade`, :func:`current_revision`,
  :func:`head_revision`, :func:`check_schema`, :func:`open_schema` (and
  :class:`SchemaUpgradedWarning`, a gallery upgraded on opening): databases and schema
  revisions.
- :func:`describe_url`, :func:`redact`: URLs and texts for messages, passwords hidden.
- Encryption at rest (:mod:`gallery_db._keys`): :class:`MasterKey`,
  :class:`EncryptionStatus`, :class:`KeyFileCreatedWarning` (a new gallery's key file:
  where it is, back it up), :func:`key_file`, :func:`key_dir`, :func:`write_key_file`,
  :func:`env_master_key`, :func:`read_key_file`.
- The service's API keys and audit log: :data:`API_ROLES`, :class:`ApiKeyInfo`,
  :class:`CreatedApiKey`, :class:`AuditRecord`, :class:`ApiKeyError` (a key refused).
- Errors: :class:`GalleryError` and its subclasses; :class:`GalleryBusyError` (a write
  still blocked after its retries) and :class:`GalleryUnavailableError` (the database
  cannot be reached or written) carry one-line messages without SQL.
"""

from gallery_db._api_keys import API_ROLES, ApiKeyError, ApiKeyInfo, CreatedApiKey
from gallery_db._audit import AuditRecord
from gallery_db._encryption import EncryptionStatus
from gallery_db._engine import (
    DEFAULT_DB,
    SchemaUpgradedWarning,
    check_schema,
    current_revision,
    describe_url,
    downgrade,
    head_revision,
    make_engine,
    open_schema,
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
    KeyUnavailableError,
    NotFoundError,
    SchemaVersionError,
    StoredFileError,
    TemplateShapeError,
    UnknownSubjectError,
)
from gallery_db._events import EVENT_KINDS, IDENTIFY_DECISIONS, VERIFY_DECISIONS
from gallery_db._keys import (
    KeyFileCreatedWarning,
    MasterKey,
    env_master_key,
    key_dir,
    key_file,
    read_key_file,
    write_key_file,
)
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
    "API_ROLES",
    "ApiKeyError",
    "ApiKeyInfo",
    "AuditRecord",
    "CalibrationInfo",
    "CaptureData",
    "CaptureInfo",
    "CreatedApiKey",
    "DEFAULT_DB",
    "DuplicateCaptureError",
    "DuplicateSubjectError",
    "EVENT_KINDS",
    "EncryptionStatus",
    "Enrolment",
    "Erasure",
    "EventRecord",
    "Gallery",
    "GalleryBusyError",
    "GalleryError",
    "GalleryStats",
    "GalleryUnavailableError",
    "IDENTIFY_DECISIONS",
    "KeyFileCreatedWarning",
    "KeyUnavailableError",
    "MasterKey",
    "ModelInfo",
    "NotFoundError",
    "SchemaUpgradedWarning",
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
    "env_master_key",
    "head_revision",
    "key_dir",
    "key_file",
    "make_engine",
    "open_schema",
    "read_key_file",
    "redact",
    "resolve_url",
    "revision_history",
    "upgrade",
    "write_key_file",
]
