"""Errors of the gallery store, each with a one-line message.

They derive from :class:`RuntimeError` (the store could not do what was asked), so the
``facebooth`` command line prints them as one line with exit code 1. Bad arguments
(a template that is not float32, an unknown decision) raise :class:`ValueError`.
"""

from __future__ import annotations


class GalleryError(RuntimeError):
    """Base class of the gallery's errors."""


class SchemaVersionError(GalleryError):
    """The database has no facebooth schema, or one at another revision than the code's."""


class UnknownSubjectError(GalleryError):
    """No subject with the given external id is enrolled."""


class DuplicateSubjectError(GalleryError):
    """A subject with the given external id is already enrolled."""


class DuplicateCaptureError(GalleryError):
    """A capture with the same content hash is already stored."""


class NotFoundError(GalleryError):
    """A calibration, event, capture or setting that was asked for does not exist."""


class TemplateShapeError(GalleryError):
    """A template's shape differs from the stored templates of the same kind and version."""


class StoredFileError(GalleryError):
    """Stored files of an erased subject could not be deleted (the database is erased)."""


class GalleryUnavailableError(GalleryError):
    """The database could not be reached or used (no server, not a database file, read-only).

    The message names the gallery (password hidden) and what failed; the driver's
    exception is its ``__cause__`` (``--debug`` shows it).
    """


class GalleryBusyError(GalleryUnavailableError):
    """A write stayed blocked by other booths through every try (lock, deadlock, serialization).

    The whole transaction was retried with backoff and nothing of it is stored; the
    message names the gallery and the operation, not the SQL or its parameters.
    """


class KeyUnavailableError(GalleryError):
    """Biometric data cannot be read or written: the master key is missing, wrong or unreadable.

    Also raised when a sealed value does not open (altered, moved to another row, or its
    data key was destroyed by an erasure). The message is one line; it never shows a key.
    """
