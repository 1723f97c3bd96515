"""Plain values that go into and come out of the gallery: frozen dataclasses, arrays.

Inputs (:class:`TemplateData`, :class:`CaptureData`) check themselves at construction;
outputs are built by :class:`gallery_db.Gallery` from stored rows.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from recognition import Candidate

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._:+-]*$")


def check_text(name: str, value, *, max_len: int, optional: bool = False) -> str | None:
    """Check a short text field: a str of 1..max_len printable characters (or None)."""
    if value is None and optional:
        return None
    if not isinstance(value, str):
        raise ValueError(f"{name} must be a str; got {type(value).__name__}")
    if not value.strip() or len(value) > max_len or not value.isprintable():
        raise ValueError(
            f"{name} must be 1 to {max_len} printable characters, not blank; got {value!r}"
        )
    return value


def check_name(name: str, value, *, max_len: int = 64) -> str:
    """Check an identifier such as a template kind, version or rig name."""
    check_text(name, value, max_len=max_len)
    if not _NAME.match(value):
        raise ValueError(
            f"{name} must start with a letter or digit and hold only letters, digits and "
            f"._:+- ; got {value!r}"
        )
    return value


def check_time(name: str, value) -> dt.datetime | None:
    """Check an optional timezone-aware datetime and return it in UTC."""
    if value is None:
        return None
    if not isinstance(value, dt.datetime):
        raise ValueError(f"{name} must be a datetime; got {type(value).__name__}")
    if value.tzinfo is None or value.utcoffset() is None:
        raise ValueError(
            f"{name} must be timezone-aware (e.g. datetime.now(timezone.utc)); got naive "
            f"{value.isoformat()}"
        )
    return value.astimezone(dt.UTC)


def check_score(name: str, value, *, optional: bool = False) -> float | None:
    """Check a finite real number (a score or threshold) and return it as float."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a real number; got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite; got {value}")
    return value


def plain_quality(name: str, quality) -> dict:
    """Quality figures as a JSON-able dict: str keys; numbers, str, bool or None values.

    NaN and infinite figures become None (JSON has no NaN; None says "not measured").
    """
    if quality is None:
        return {}
    if not isinstance(quality, Mapping):
        raise ValueError(
            f"{name} must be a mapping of str to numbers; got {type(quality).__name__}"
        )
    out = {}
    for key, value in quality.items():
        if not isinstance(key, str):
            raise ValueError(f"{name} keys must be str; got {key!r}")
        if isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        if value is not None and not isinstance(value, bool | int | float | str):
            raise ValueError(
                f"{name}[{key!r}] must be a number, str, bool or None; got {type(value).__name__}"
            )
        out[key] = value
    return out


def template_bytes(array: np.ndarray) -> bytes:
    """Little-endian float32 bytes of a template, bit for bit (C order)."""
    return np.ascontiguousarray(array).astype("<f4", copy=False).tobytes(order="C")


def template_array(data, shape) -> np.ndarray:
    """The float32 array (native byte order, writable) stored as ``data``.

    A ``bytearray`` is used in place (no copy on little-endian machines); ``bytes`` are
    copied.
    """
    arr = np.frombuffer(data, dtype="<f4").reshape(tuple(shape))
    if not arr.flags.writeable or arr.dtype != np.dtype(np.float32):
        arr = arr.astype(np.float32)
    return arr


def array_bytes(name: str, value) -> tuple[str, list[int], bytes]:
    """How a named array is stored: ``(dtype str, shape, bytes)``, bit for bit.

    Any dtype that numpy describes completely by its ``dtype.str`` is accepted: bool,
    integers, floats (incl. float16 and long double), complex, datetime/timedelta,
    fixed-width bytes ``S`` and unicode ``U`` strings, raw void ``V``. Multi-byte dtypes
    are stored little-endian (a big-endian input is byte-swapped, values unchanged);
    the bytes are in C order.

    Raises
    ------
    ValueError
        ``value`` is not an ndarray, or has an object or structured dtype (which a dtype
        string cannot describe).
    """
    if not isinstance(value, np.ndarray):
        raise ValueError(f"{name} must be a numpy array; got {type(value).__name__}")
    dtype = value.dtype
    if dtype.hasobject:
        raise ValueError(
            f"{name} must not be an object array (store strings as a fixed-width unicode "
            f"array, e.g. .astype(str) gives <U..); got dtype {dtype}"
        )
    if dtype.fields is not None or dtype.subdtype is not None:
        raise ValueError(
            f"{name} must have a plain dtype (bool, int, float, complex, datetime, S, U, V); "
            f"got the structured dtype {dtype}"
        )
    if dtype.itemsize == 0:
        raise ValueError(f"{name} must have a dtype of non-zero size; got {dtype}")
    if dtype.byteorder not in ("|", "<"):
        dtype = dtype.newbyteorder("<")
    if np.dtype(dtype.str) != dtype:  # pragma: no cover - every plain dtype has a str
        raise ValueError(f"{name} has dtype {dtype}, which its str {dtype.str!r} does not describe")
    data = np.ascontiguousarray(value).astype(dtype, copy=False).tobytes(order="C")
    return dtype.str, [int(n) for n in value.shape], data


def stored_array(dtype: str, shape, data) -> np.ndarray:
    """The array stored by :func:`array_bytes`: a fresh, writable array in native byte order."""
    stored = np.dtype(dtype)
    arr = np.frombuffer(data, dtype=stored).reshape(tuple(shape))
    return arr.astype(stored.newbyteorder("="), copy=True)


@dataclass(frozen=True)
class TemplateData:
    """A template to store: a float32 vector (d,) or matrix (d, k) of one kind and version.

    Parameters
    ----------
    kind : str
        What the template is, e.g. ``"normals"`` (a descriptor vector) or ``"cone"`` (a
        basis matrix).
    version : str
        The version string of the code that made it; readers check it.
    data : ndarray of shape (d,) or (d, k), float32
        Finite values. Stored as little-endian float32 bytes and read back bit for bit.
    """

    kind: str
    version: str
    data: np.ndarray

    def __post_init__(self):
        check_name("kind", self.kind, max_len=32)
        check_name("version", self.version, max_len=64)
        data = self.data
        if not isinstance(data, np.ndarray):
            raise ValueError(f"template data must be a numpy array; got {type(data).__name__}")
        if data.dtype.kind != "f" or data.dtype.itemsize != 4:
            raise ValueError(
                f"template data must be float32 (convert with .astype(np.float32)); got {data.dtype}"
            )
        if data.ndim not in (1, 2) or data.size == 0:
            raise ValueError(
                f"template data must be a non-empty 1-D or 2-D array; got shape {data.shape}"
            )
        if not np.all(np.isfinite(data)):
            raise ValueError(
                f"template data must be finite; it holds {int(np.sum(~np.isfinite(data)))} "
                "NaN or infinite values"
            )


@dataclass(frozen=True)
class CaptureData:
    """One capture to store with its templates (see :meth:`Gallery.enroll`).

    Parameters
    ----------
    content_hash : str
        Hash of the frame set's content (e.g. SHA-256 hex); unique in the gallery.
    rig : str
        The rig that took the frames.
    templates : sequence of TemplateData
        Templates made from this capture.
    session : str, optional
        The session label (e.g. ``"0"`` or a date).
    booth_id : str, optional
        The booth that took the frames.
    calibration_id : int, optional
        The stored calibration used to reconstruct it (must be for ``rig``).
    captured_at : datetime, optional
        Timezone-aware time of the capture; default: when it is stored.
    quality : mapping of str to float, optional
        Quality figures (NaN becomes None).
    source_path : str or Path, optional
        Where the frame set came from (recorded, never deleted by the gallery).
    files : mapping of str to path, optional
        Files the gallery keeps for this capture, by role (e.g. ``{"normals_png": ...}``),
        typically written under :attr:`Gallery.data_dir`; erasing the subject deletes them.
    """

    content_hash: str
    rig: str
    templates: tuple[TemplateData, ...] = ()
    session: str | None = None
    booth_id: str | None = None
    calibration_id: int | None = None
    captured_at: dt.datetime | None = None
    quality: Mapping = field(default_factory=dict)
    source_path: str | None = None
    files: Mapping = field(default_factory=dict)

    def __post_init__(self):
        check_text("content_hash", self.content_hash, max_len=128)
        check_name("rig", self.rig)
        check_text("session", self.session, max_len=64, optional=True)
        check_text("booth_id", self.booth_id, max_len=64, optional=True)
        templates = tuple(self.templates)
        for t in templates:
            if not isinstance(t, TemplateData):
                raise ValueError(f"templates must hold TemplateData; got {type(t).__name__}")
        object.__setattr__(self, "templates", templates)
        if self.calibration_id is not None and (
            isinstance(self.calibration_id, bool) or not isinstance(self.calibration_id, int)
        ):
            raise ValueError(f"calibration_id must be an int or None; got {self.calibration_id!r}")
        object.__setattr__(self, "captured_at", check_time("captured_at", self.captured_at))
        object.__setattr__(self, "quality", plain_quality("quality", self.quality))
        if self.source_path is not None:
            object.__setattr__(self, "source_path", str(self.source_path))
        if not isinstance(self.files, Mapping):
            raise ValueError(
                f"files must be a mapping of role to path; got {type(self.files).__name__}"
            )
        files = {}
        for role, path in self.files.items():
            check_name("files role", role)
            files[role] = str(Path(path).expanduser().resolve())
        object.__setattr__(self, "files", MappingProxyType(files))


@dataclass(frozen=True)
class Enrolment:
    """What :meth:`Gallery.enroll` (or ``add_captures``) stored."""

    subject_id: str
    capture_ids: tuple[int, ...]
    template_ids: tuple[int, ...]


@dataclass(frozen=True)
class SubjectInfo:
    """An enrolled subject, with how many captures and templates it has."""

    subject_id: str
    name: str | None
    consent_at: dt.datetime
    created_at: dt.datetime
    n_captures: int
    n_templates: int


@dataclass(frozen=True)
class TemplateInfo:
    """A stored template without its values."""

    id: int
    kind: str
    version: str
    shape: tuple[int, ...]


@dataclass(frozen=True)
class CaptureInfo:
    """A stored capture, its templates (without values) and its files."""

    id: int
    subject_id: str
    session: str | None
    booth_id: str | None
    rig: str
    calibration_id: int | None
    captured_at: dt.datetime
    quality: Mapping
    source_path: str | None
    content_hash: str
    files: Mapping
    templates: tuple[TemplateInfo, ...]


@dataclass(frozen=True)
class StoredTemplate:
    """A template read back from the gallery (``data`` is a fresh float32 array)."""

    id: int
    capture_id: int
    subject_id: str
    kind: str
    version: str
    data: np.ndarray


@dataclass(frozen=True)
class TemplateMatrix:
    """Every vector template of one kind and version, as 1:N matching loads them.

    Attributes
    ----------
    kind, version : str
        What was loaded.
    matrix : ndarray of shape (n, d), float32
        One row per template.
    subject_ids : ndarray of shape (n,), str
        The subject of each row (a subject with several captures has several rows).
    capture_ids, template_ids : ndarray of shape (n,), int64
        Where each row came from.
    """

    kind: str
    version: str
    matrix: np.ndarray
    subject_ids: np.ndarray
    capture_ids: np.ndarray
    template_ids: np.ndarray

    def __len__(self) -> int:
        return int(self.matrix.shape[0])


@dataclass(frozen=True)
class StoredCalibration:
    """A rig's calibration: its named arrays (read back bit for bit) and metadata."""

    id: int
    rig: str
    degree: int
    arrays: Mapping
    meta: Mapping
    created_at: dt.datetime
    active: bool


@dataclass(frozen=True)
class CalibrationInfo:
    """A stored calibration without its arrays (names and shapes only)."""

    id: int
    rig: str
    degree: int
    created_at: dt.datetime
    active: bool
    array_shapes: Mapping


@dataclass(frozen=True)
class StoredModel:
    """A trained recognition model read back from the gallery.

    Attributes
    ----------
    id : int
    kind : str
        What it does, e.g. ``"descriptor"`` or ``"matcher"``.
    name : str
        Which model, e.g. ``"normals-pca-lda"`` or ``"within_scatter"``.
    version : str
        The version of its definition (e.g. ``NormalMapDescriptor.version``).
    meta : mapping
        Its JSON metadata (parameters, groups, training figures).
    arrays : mapping of str to ndarray
        Its named arrays, bit for bit with their dtype (native byte order) and shape;
        fresh, writable arrays.
    created_at : datetime
        When it was stored (UTC).
    active : bool
        Whether it is the active model of its kind.
    """

    id: int
    kind: str
    name: str
    version: str
    meta: Mapping
    arrays: Mapping
    created_at: dt.datetime
    active: bool

    def state(self) -> dict:
        """``{"version", "meta", "arrays"}`` as ``NormalMapDescriptor.from_state`` reads it."""
        return {"version": self.version, "meta": dict(self.meta), "arrays": dict(self.arrays)}


@dataclass(frozen=True)
class ModelInfo:
    """A stored model without its arrays: their shapes and dtypes, and the total bytes."""

    id: int
    kind: str
    name: str
    version: str
    meta: Mapping
    created_at: dt.datetime
    active: bool
    array_shapes: Mapping
    array_dtypes: Mapping
    nbytes: int


@dataclass(frozen=True)
class EventRecord:
    """A stored identify, verify or failed-capture event.

    ``subject_id`` is the claimed subject of a verify event (or the subject a failed
    capture was for); None when there is none or the subject was erased. ``erased``: the
    failed capture was linked to a subject since erased, whose data key sealed its
    ``reason`` and ``source_path`` (both None now).
    """

    id: int
    kind: str
    occurred_at: dt.datetime
    decision: str
    booth_id: str | None
    rig: str | None
    template_kind: str | None
    template_version: str | None
    threshold: float | None
    score: float | None
    capture_hash: str | None
    subject_id: str | None
    stage: str | None
    reason: str | None
    source_path: str | None
    candidates: tuple[Candidate, ...]  # recognition.Candidate, best first (rank 1)
    erased: bool = False


@dataclass(frozen=True)
class Threshold:
    """A decision threshold for scores of one template kind and version."""

    kind: str
    version: str
    value: float
    target_fmr: float | None
    updated_at: dt.datetime
    support: dict | None = None
    """What the threshold rests on (JSON: comparisons, bootstrap interval, score
    calibration), where it was stored with it."""


@dataclass(frozen=True)
class Erasure:
    """What :meth:`Gallery.delete_subject` destroyed, and what it leaves pending.

    Attributes
    ----------
    data_keys_destroyed : int
        1 when the subject's data key was destroyed (what any copy still holds of its
        templates, name, hashes, paths and files cannot be opened any more).
    event_paths_cleared : int
        Failed captures of the subject whose sealed reason and source path were
        destroyed (they read back as ``erased``).
    models_with_label : tuple of str
        Stored models whose ``classes`` array keeps the subject's id (retrain them).
    pending : tuple of str
        What erasure could not do itself, one sentence each.
    master_key_replaced : bool
        The master key (a key file) was replaced and every other data key re-wrapped, so
        the erased subject's wrapped data key that old pages or copies may keep opens
        under no key left (a backup of the old key file would still open it).
    log_checkpointed : bool or None
        SQLite: whether the write-ahead log was checkpointed and emptied (False while
        another reader held it; the log then keeps only sealed bytes). None elsewhere.
    """

    subject_id: str
    captures: int
    templates: int
    candidate_entries: int
    events_unlinked: int
    files_deleted: tuple[str, ...]
    files_missing: tuple[str, ...]
    data_keys_destroyed: int = 0
    event_paths_cleared: int = 0
    models_with_label: tuple[str, ...] = ()
    pending: tuple[str, ...] = ()
    log_checkpointed: bool | None = None
    master_key_replaced: bool = False


@dataclass(frozen=True)
class GalleryStats:
    """Counts of what the gallery holds."""

    backend: str
    url: str
    schema_revision: str
    subjects: int
    captures: int
    templates: Mapping
    calibrations: int
    active_calibrations: Mapping
    events: Mapping
    models: int
    active_models: Mapping
    data_dir: str | None
