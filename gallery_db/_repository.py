"""The gallery repository: every read and write of the store, in plain values.

:class:`Gallery` takes and returns ids, numpy arrays and the frozen dataclasses of
:mod:`gallery_db._records`. Each public method is one transaction: it either does all
of its work or none of it.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType

import numpy as np
import sqlalchemy as sa
from sqlalchemy import delete, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from _checks import check_option
from gallery_db._engine import (
    check_schema,
    describe_url,
    is_empty,
    make_engine,
    resolve_url,
    sqlite_path,
    upgrade,
)
from gallery_db._errors import (
    DuplicateCaptureError,
    DuplicateSubjectError,
    GalleryError,
    NotFoundError,
    StoredFileError,
    TemplateShapeError,
    UnknownSubjectError,
)
from gallery_db._models import (
    Calibration,
    CalibrationArray,
    Capture,
    CaptureFile,
    Event,
    EventCandidate,
    Model,
    ModelArray,
    Setting,
    Subject,
    Template,
)
from gallery_db._records import (
    CalibrationInfo,
    Candidate,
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
    array_bytes,
    check_name,
    check_score,
    check_text,
    check_time,
    stored_array,
    template_array,
    template_bytes,
)

EVENT_KINDS = ("identify", "verify", "failed_capture")
IDENTIFY_DECISIONS = ("known", "unknown")
VERIFY_DECISIONS = ("accept", "reject")
_ARRAY_KINDS = "fiub"
_NO_DEFAULT = object()


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _check_subject_id(value) -> str:
    return check_text("subject_id", value, max_len=128)


def _json_value(name: str, value):
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be JSON-serialisable without NaN; {exc}") from exc
    return value


def _safe_folder(subject_id: str) -> str:
    if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}", subject_id):
        return subject_id
    return "s-" + hashlib.sha256(subject_id.encode()).hexdigest()[:24]


class Gallery:
    """The gallery store: subjects, captures, templates, calibrations, models, events, settings.

    Parameters
    ----------
    url : str or sqlalchemy.engine.URL, optional
        The database: a SQLite file path or ``sqlite:///PATH`` (default ``FACEBOOTH_DB``,
        else ``./facebooth.sqlite``) or ``postgresql+psycopg://user@host:port/db``.
    create : bool
        Give an empty database (or a SQLite file that does not exist yet) the current
        schema. A database at an older schema revision is never migrated here: that
        raises :class:`SchemaVersionError` telling to run ``facebooth db upgrade``.
    data_dir : str or Path, optional
        Folder for files the gallery keeps (reconstructions, images). Default
        ``FACEBOOTH_GALLERY_DIR``, else, for a SQLite file ``X.sqlite``, the folder
        ``X_files`` beside it; for PostgreSQL there is no default.

    Raises
    ------
    SchemaVersionError
        The database has no facebooth schema (and ``create`` is false) or is at another
        revision than this code's.

    Notes
    -----
    Every method is one transaction. Enrolment stores a subject with all of its captures
    and templates or nothing; erasure removes a subject's captures, templates, stored
    files and every candidate entry naming it, and unlinks the events that claimed it.
    """

    def __init__(self, url=None, *, create: bool = False, data_dir=None):
        self.url = resolve_url(url)
        self.engine = make_engine(self.url, must_exist=not create)
        try:
            if create and is_empty(self.engine):
                upgrade(self.engine)
            self.schema_revision = check_schema(self.engine)
        except BaseException:
            self.engine.dispose()
            raise
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        if data_dir is None:
            env = os.environ.get("FACEBOOTH_GALLERY_DIR")
            path = sqlite_path(self.url)
            if env:
                data_dir = env
            elif path is not None:
                data_dir = path.with_name(path.stem + "_files")
        self.data_dir = None if data_dir is None else Path(data_dir).expanduser().resolve()

    # -- plumbing --------------------------------------------------------------------------

    @property
    def backend(self) -> str:
        """``"sqlite"`` or ``"postgresql"``."""
        return self.url.get_backend_name()

    def describe(self) -> str:
        """The database URL with any password hidden."""
        return describe_url(self.url)

    def close(self) -> None:
        """Release the database connections."""
        self.engine.dispose()

    def __enter__(self) -> Gallery:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Gallery({self.describe()!r})"

    def _session(self) -> Session:
        return self._sessions()

    @staticmethod
    def _subject_row(s: Session, subject_id: str) -> Subject:
        row = s.scalars(select(Subject).where(Subject.external_id == subject_id)).one_or_none()
        if row is None:
            raise UnknownSubjectError(f"no subject {subject_id!r} in the gallery")
        return row

    def file_path(self, subject_id: str, name: str) -> Path:
        """Where to write a file kept for ``subject_id``: ``data_dir/<subject folder>/name``.

        The folder is created. Record the file in :attr:`CaptureData.files` so that
        erasing the subject deletes it.
        """
        _check_subject_id(subject_id)
        check_name("name", name, max_len=128)
        if self.data_dir is None:
            raise GalleryError(
                "this gallery has no data folder; pass data_dir= or set FACEBOOTH_GALLERY_DIR"
            )
        folder = self.data_dir / _safe_folder(subject_id)
        folder.mkdir(parents=True, exist_ok=True)
        return folder / name

    # -- enrolment ---------------------------------------------------------------------------

    def enroll(
        self,
        subject_id: str,
        captures: Iterable[CaptureData],
        *,
        name: str | None = None,
        consent_at: dt.datetime | None = None,
    ) -> Enrolment:
        """Enrol a new subject with its captures and templates, in one transaction.

        Parameters
        ----------
        subject_id : str
            The operator's external id of the person; unique.
        captures : iterable of CaptureData
            At least one capture, each with its templates.
        name : str, optional
            Display name.
        consent_at : datetime, optional
            Timezone-aware time the person consented; default: now (consent given at
            the booth when enrolling).

        Returns
        -------
        Enrolment
            The ids of what was stored.

        Raises
        ------
        DuplicateSubjectError
            ``subject_id`` is already enrolled (add sessions with :meth:`add_captures`).
        DuplicateCaptureError, TemplateShapeError, NotFoundError
            A capture is stored already, a template's shape differs from the stored ones
            of its kind and version, or a calibration id does not exist. Nothing is stored.
        """
        _check_subject_id(subject_id)
        check_text("name", name, max_len=256, optional=True)
        consent_at = check_time("consent_at", consent_at)
        captures = self._check_captures(captures)
        with self._session() as s, s.begin():
            exists = s.scalar(select(Subject.id).where(Subject.external_id == subject_id))
            if exists is not None:
                raise DuplicateSubjectError(
                    f"subject {subject_id!r} is already enrolled; add sessions with "
                    "add_captures or delete the subject first"
                )
            now = _now()
            subject = Subject(
                external_id=subject_id,
                display_name=name,
                consent_at=consent_at or now,
                created_at=now,
            )
            s.add(subject)
            try:
                s.flush()
            except IntegrityError as exc:  # enrolled meanwhile by another booth
                raise DuplicateSubjectError(f"subject {subject_id!r} is already enrolled") from exc
            capture_ids, template_ids = self._insert_captures(s, subject, captures)
        return Enrolment(subject_id, capture_ids, template_ids)

    def add_captures(self, subject_id: str, captures: Iterable[CaptureData]) -> Enrolment:
        """Add captures (e.g. a later session) to an enrolled subject, in one transaction."""
        _check_subject_id(subject_id)
        captures = self._check_captures(captures)
        with self._session() as s, s.begin():
            subject = self._subject_row(s, subject_id)
            capture_ids, template_ids = self._insert_captures(s, subject, captures)
        return Enrolment(subject_id, capture_ids, template_ids)

    def add_templates(self, capture_id: int, templates: Iterable[TemplateData]) -> tuple[int, ...]:
        """Add templates (e.g. of a new descriptor version) to a stored capture."""
        templates = tuple(templates)
        for t in templates:
            if not isinstance(t, TemplateData):
                raise ValueError(f"templates must hold TemplateData; got {type(t).__name__}")
        with self._session() as s, s.begin():
            capture = s.get(Capture, capture_id)
            if capture is None:
                raise NotFoundError(f"no capture {capture_id} in the gallery")
            ids = tuple(self._insert_templates(s, capture, templates))
        return ids

    def delete_templates(self, kind: str, version: str) -> int:
        """Delete every template of ``kind`` and ``version``; return how many there were."""
        check_name("kind", kind, max_len=32)
        check_name("version", version)
        with self._session() as s, s.begin():
            result = s.execute(
                delete(Template).where(Template.kind == kind, Template.version == version)
            )
        return int(result.rowcount)

    @staticmethod
    def _check_captures(captures) -> tuple[CaptureData, ...]:
        captures = tuple(captures)
        if not captures:
            raise ValueError("captures must hold at least one CaptureData; got none")
        for c in captures:
            if not isinstance(c, CaptureData):
                raise ValueError(f"captures must hold CaptureData; got {type(c).__name__}")
        hashes = [c.content_hash for c in captures]
        if len(set(hashes)) != len(hashes):
            raise ValueError("captures must have distinct content hashes; two are the same")
        return captures

    def _insert_captures(self, s: Session, subject: Subject, captures):
        capture_ids, template_ids = [], []
        for c in captures:
            if c.calibration_id is not None:
                cal = s.get(Calibration, c.calibration_id)
                if cal is None:
                    raise NotFoundError(f"no calibration {c.calibration_id} in the gallery")
                if cal.rig != c.rig:
                    raise GalleryError(
                        f"calibration {c.calibration_id} is for rig {cal.rig!r}, "
                        f"not for the capture's rig {c.rig!r}"
                    )
            owner = s.scalar(
                select(Subject.external_id)
                .join(Capture, Capture.subject_id == Subject.id)
                .where(Capture.content_hash == c.content_hash)
            )
            if owner is not None:
                raise DuplicateCaptureError(
                    f"a capture with content hash {c.content_hash} is already stored "
                    f"(subject {owner!r})"
                )
            capture = Capture(
                subject_id=subject.id,
                session=c.session,
                booth_id=c.booth_id,
                rig=c.rig,
                calibration_id=c.calibration_id,
                captured_at=c.captured_at or _now(),
                quality=dict(c.quality),
                source_path=c.source_path,
                content_hash=c.content_hash,
            )
            s.add(capture)
            try:
                s.flush()
            except IntegrityError as exc:  # stored meanwhile by another booth
                raise DuplicateCaptureError(
                    f"a capture with content hash {c.content_hash} is already stored"
                ) from exc
            for role, path in c.files.items():
                s.add(CaptureFile(capture_id=capture.id, role=role, path=path))
            capture_ids.append(capture.id)
            template_ids.extend(self._insert_templates(s, capture, c.templates))
        return tuple(capture_ids), tuple(template_ids)

    @staticmethod
    def _insert_templates(s: Session, capture: Capture, templates) -> list[int]:
        ids = []
        for t in templates:
            shape = [int(n) for n in t.data.shape]
            stored = s.scalar(
                select(Template.shape)
                .where(Template.kind == t.kind, Template.version == t.version)
                .limit(1)
            )
            if stored is not None and list(stored) != shape:
                raise TemplateShapeError(
                    f"templates of kind {t.kind!r} version {t.version!r} have shape "
                    f"{tuple(stored)}; got {tuple(shape)}"
                )
            row = Template(
                capture_id=capture.id,
                kind=t.kind,
                version=t.version,
                dims=int(t.data.size),
                shape=shape,
                data=template_bytes(t.data),
            )
            s.add(row)
            s.flush()
            ids.append(row.id)
        return ids

    # -- reading subjects and templates ----------------------------------------------------

    def has_subject(self, subject_id: str) -> bool:
        """True when ``subject_id`` is enrolled."""
        _check_subject_id(subject_id)
        with self._session() as s:
            return s.scalar(select(Subject.id).where(Subject.external_id == subject_id)) is not None

    def subjects(self, *, limit: int | None = None, offset: int = 0) -> list[SubjectInfo]:
        """Enrolled subjects, ordered by external id, with their capture and template counts."""
        n_captures = (
            select(Capture.subject_id, func.count(Capture.id).label("n"))
            .group_by(Capture.subject_id)
            .subquery()
        )
        n_templates = (
            select(Capture.subject_id, func.count(Template.id).label("n"))
            .join(Template, Template.capture_id == Capture.id)
            .group_by(Capture.subject_id)
            .subquery()
        )
        query = (
            select(
                Subject,
                func.coalesce(n_captures.c.n, 0),
                func.coalesce(n_templates.c.n, 0),
            )
            .outerjoin(n_captures, n_captures.c.subject_id == Subject.id)
            .outerjoin(n_templates, n_templates.c.subject_id == Subject.id)
            .order_by(Subject.external_id)
            .offset(offset)
        )
        if limit is not None:
            query = query.limit(limit)
        with self._session() as s:
            return [
                SubjectInfo(
                    subj.external_id,
                    subj.display_name,
                    subj.consent_at,
                    subj.created_at,
                    int(nc),
                    int(nt),
                )
                for subj, nc, nt in s.execute(query)
            ]

    def subject(self, subject_id: str) -> SubjectInfo:
        """One enrolled subject; :class:`UnknownSubjectError` when there is none."""
        _check_subject_id(subject_id)
        with self._session() as s:
            subj = self._subject_row(s, subject_id)
            nc = s.scalar(select(func.count(Capture.id)).where(Capture.subject_id == subj.id))
            nt = s.scalar(
                select(func.count(Template.id))
                .join(Capture, Template.capture_id == Capture.id)
                .where(Capture.subject_id == subj.id)
            )
            return SubjectInfo(
                subj.external_id,
                subj.display_name,
                subj.consent_at,
                subj.created_at,
                int(nc),
                int(nt),
            )

    def count_subjects(self) -> int:
        """How many subjects are enrolled."""
        with self._session() as s:
            return int(s.scalar(select(func.count(Subject.id))))

    @staticmethod
    def _capture_info(capture: Capture, subject_id: str) -> CaptureInfo:
        return CaptureInfo(
            id=capture.id,
            subject_id=subject_id,
            session=capture.session,
            booth_id=capture.booth_id,
            rig=capture.rig,
            calibration_id=capture.calibration_id,
            captured_at=capture.captured_at,
            quality=MappingProxyType(dict(capture.quality)),
            source_path=capture.source_path,
            content_hash=capture.content_hash,
            files=MappingProxyType({f.role: f.path for f in capture.files}),
            templates=tuple(
                TemplateInfo(t.id, t.kind, t.version, tuple(t.shape))
                for t in sorted(capture.templates, key=lambda t: t.id)
            ),
        )

    def captures(self, subject_id: str) -> list[CaptureInfo]:
        """A subject's captures, oldest first, with template summaries and files."""
        _check_subject_id(subject_id)
        with self._session() as s:
            subj = self._subject_row(s, subject_id)
            rows = s.scalars(
                select(Capture)
                .where(Capture.subject_id == subj.id)
                .order_by(Capture.captured_at, Capture.id)
            ).all()
            return [self._capture_info(c, subject_id) for c in rows]

    def capture(self, capture_id: int) -> CaptureInfo:
        """One stored capture; :class:`NotFoundError` when there is none."""
        with self._session() as s:
            c = s.get(Capture, capture_id)
            if c is None:
                raise NotFoundError(f"no capture {capture_id} in the gallery")
            return self._capture_info(c, c.subject.external_id)

    def find_capture(self, content_hash: str) -> CaptureInfo | None:
        """The stored capture with ``content_hash``, or None."""
        check_text("content_hash", content_hash, max_len=128)
        with self._session() as s:
            c = s.scalars(select(Capture).where(Capture.content_hash == content_hash)).one_or_none()
            return None if c is None else self._capture_info(c, c.subject.external_id)

    def template_matrix(
        self, kind: str, version: str, *, subject_ids: Sequence[str] | None = None
    ) -> TemplateMatrix:
        """Every vector template of ``kind`` and ``version`` as one float32 matrix.

        This is what 1:N identification loads: one query, rows in template-id order.

        Parameters
        ----------
        kind, version : str
            The templates to load.
        subject_ids : sequence of str, optional
            Load only these subjects' templates (unknown ids are an error).

        Returns
        -------
        TemplateMatrix
            ``matrix`` of shape (n, d) float32 and the subject, capture and template id of
            each row; ``n == 0`` (shape (0, 0)) when there are none.
        """
        check_name("kind", kind, max_len=32)
        check_name("version", version)
        query = (
            select(Subject.external_id, Template.capture_id, Template.id, Template.data)
            .join(Capture, Template.capture_id == Capture.id)
            .join(Subject, Capture.subject_id == Subject.id)
            .where(Template.kind == kind, Template.version == version)
            .order_by(Template.id)
        )
        with self._session() as s:
            if subject_ids is not None:
                wanted = [_check_subject_id(i) for i in subject_ids]
                found = set(
                    s.scalars(select(Subject.external_id).where(Subject.external_id.in_(wanted)))
                )
                missing = [i for i in wanted if i not in found]
                if missing:
                    raise UnknownSubjectError(f"no subject {missing[0]!r} in the gallery")
                query = query.where(Subject.external_id.in_(wanted))
            rows = s.execute(query).all()
            # every template of a kind and version has the same shape (checked on insert)
            shape = (
                s.scalar(select(Template.shape).where(Template.id == rows[0][2])) if rows else None
            )
        if not rows:
            return TemplateMatrix(
                kind,
                version,
                np.zeros((0, 0), np.float32),
                np.array([], dtype=str),
                np.zeros(0, np.int64),
                np.zeros(0, np.int64),
            )
        shape = tuple(shape)
        if len(shape) != 1:
            raise TemplateShapeError(
                f"templates of kind {kind!r} version {version!r} are matrices of shape {shape}; "
                "load them with templates()"
            )
        matrix = template_array(bytearray().join(r[3] for r in rows), (len(rows), shape[0]))
        return TemplateMatrix(
            kind,
            version,
            matrix,
            np.array([r[0] for r in rows], dtype=str),
            np.array([r[1] for r in rows], dtype=np.int64),
            np.array([r[2] for r in rows], dtype=np.int64),
        )

    def templates(
        self, kind: str, version: str, *, subject_id: str | None = None
    ) -> list[StoredTemplate]:
        """Templates of ``kind`` and ``version`` (vectors or matrices), one per entry.

        With ``subject_id``, only that subject's (for 1:1 verification).
        """
        check_name("kind", kind, max_len=32)
        check_name("version", version)
        query = (
            select(Template, Subject.external_id)
            .join(Capture, Template.capture_id == Capture.id)
            .join(Subject, Capture.subject_id == Subject.id)
            .where(Template.kind == kind, Template.version == version)
            .order_by(Template.id)
        )
        with self._session() as s:
            if subject_id is not None:
                _check_subject_id(subject_id)
                subj = self._subject_row(s, subject_id)
                query = query.where(Subject.id == subj.id)
            return [
                StoredTemplate(
                    t.id, t.capture_id, ext, t.kind, t.version, template_array(t.data, t.shape)
                )
                for t, ext in s.execute(query)
            ]

    def template_kinds(self) -> list[tuple[str, str, tuple[int, ...], int]]:
        """``(kind, version, shape, count)`` of every stored kind and version of template."""
        with self._session() as s:
            rows = s.execute(
                select(
                    Template.kind, Template.version, func.count(Template.id), func.min(Template.id)
                )
                .group_by(Template.kind, Template.version)
                .order_by(Template.kind, Template.version)
            ).all()
            out = []
            for kind, version, count, first in rows:
                shape = tuple(s.scalar(select(Template.shape).where(Template.id == first)))
                out.append((kind, version, shape, int(count)))
            return out

    # -- erasure -------------------------------------------------------------------------------

    def delete_subject(self, subject_id: str) -> Erasure:
        """Erase a subject: captures, templates, stored files, candidate entries naming it.

        Verify and failed-capture events that named the subject stay as anonymous records
        (their subject link and any capture hash of the erased captures are cleared).
        The database transaction commits first; the files are deleted after it. On SQLite
        the deleted rows are overwritten (``secure_delete``) and the write-ahead log is
        checkpointed and truncated, so the bytes of the file no longer hold the subject.
        On PostgreSQL the rows are deleted; their space is reclaimed by (auto)vacuum.

        Raises
        ------
        UnknownSubjectError
            No such subject.
        StoredFileError
            The database is erased but some stored files could not be deleted (named).
        """
        _check_subject_id(subject_id)
        with self._session() as s, s.begin():
            subj = self._subject_row(s, subject_id)
            capture_ids = select(Capture.id).where(Capture.subject_id == subj.id)
            hashes = list(
                s.scalars(select(Capture.content_hash).where(Capture.subject_id == subj.id))
            )
            n_captures = len(hashes)
            n_templates = s.scalar(
                select(func.count(Template.id)).where(Template.capture_id.in_(capture_ids))
            )
            paths = list(
                s.scalars(select(CaptureFile.path).where(CaptureFile.capture_id.in_(capture_ids)))
            )
            n_candidates = s.execute(
                delete(EventCandidate).where(EventCandidate.subject_id == subj.id)
            ).rowcount
            unlinked = s.execute(
                update(Event).where(Event.subject_id == subj.id).values(subject_id=None)
            ).rowcount
            if hashes:
                s.execute(
                    update(Event).where(Event.capture_hash.in_(hashes)).values(capture_hash=None)
                )
            # Explicit deletes (children first), so erasure does not rely on ON DELETE alone.
            s.execute(delete(Template).where(Template.capture_id.in_(capture_ids)))
            s.execute(delete(CaptureFile).where(CaptureFile.capture_id.in_(capture_ids)))
            s.execute(delete(Capture).where(Capture.subject_id == subj.id))
            s.execute(delete(Subject).where(Subject.id == subj.id))
        if self.backend == "sqlite":
            # Move the log into the (securely deleted) file and empty it: no old page of
            # the subject stays in the write-ahead log.
            with self.engine.connect() as connection:
                connection.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
        deleted, missing, failed = [], [], []
        for path in paths:
            try:
                Path(path).unlink()
            except FileNotFoundError:
                missing.append(path)
            except OSError as exc:
                failed.append(f"{path} ({exc.strerror or exc})")
            else:
                deleted.append(path)
                self._prune_empty_parents(Path(path))
        if failed:
            raise StoredFileError(
                f"subject {subject_id!r} is erased from the database but {len(failed)} stored "
                f"file(s) could not be deleted: {'; '.join(failed)}"
            )
        return Erasure(
            subject_id,
            n_captures,
            int(n_templates),
            int(n_candidates),
            int(unlinked),
            tuple(deleted),
            tuple(missing),
        )

    def _prune_empty_parents(self, path: Path) -> None:
        if self.data_dir is None:
            return
        parent = path.parent
        while parent != self.data_dir and self.data_dir in parent.parents:
            try:
                parent.rmdir()
            except OSError:  # not empty (or not ours): stop pruning here
                return
            parent = parent.parent

    # -- calibrations ------------------------------------------------------------------------

    def store_calibration(
        self,
        rig: str,
        degree: int,
        arrays: Mapping[str, np.ndarray],
        *,
        meta: Mapping | None = None,
        activate: bool = True,
        created_at: dt.datetime | None = None,
    ) -> int:
        """Store a rig's calibration and (by default) make it the rig's active one.

        Parameters
        ----------
        rig : str
            The rig's name.
        degree : int
            Degree of the shading basis.
        arrays : mapping of str to ndarray
            Named arrays (e.g. ``coefficients`` (n_lights, n_basis), ``table_normals``
            (N, 3), ``table_signatures`` (N, n_lights)); float, int or bool dtypes, read
            back bit for bit with their dtype and shape.
        meta : mapping, optional
            JSON-serialisable metadata (light ids, fit residual figures, ...).
        activate : bool
            Make it the active calibration of ``rig`` (the previous one is deactivated).

        Returns
        -------
        int
            The calibration's id.
        """
        check_name("rig", rig)
        if isinstance(degree, bool) or not isinstance(degree, int | np.integer) or degree < 0:
            raise ValueError(f"degree must be a non-negative int; got {degree!r}")
        if not isinstance(arrays, Mapping) or not arrays:
            raise ValueError("arrays must be a non-empty mapping of name to ndarray")
        rows = []
        for name, value in arrays.items():
            check_name("arrays name", name)
            if not isinstance(value, np.ndarray) or value.dtype.kind not in _ARRAY_KINDS:
                raise ValueError(
                    f"arrays[{name!r}] must be a numpy array of float, int or bool; got "
                    f"{getattr(value, 'dtype', type(value).__name__)}"
                )
            dtype, shape, data = array_bytes(f"arrays[{name!r}]", value)
            rows.append(CalibrationArray(name=name, dtype=dtype, shape=shape, data=data))
        meta = dict(_json_value("meta", dict(meta or {})))
        created_at = check_time("created_at", created_at) or _now()
        with self._session() as s, s.begin():
            if activate:
                s.execute(
                    update(Calibration)
                    .where(Calibration.rig == rig, Calibration.active.is_(True))
                    .values(active=False)
                )
            cal = Calibration(
                rig=rig, degree=int(degree), meta=meta, created_at=created_at, active=activate
            )
            cal.arrays = rows
            s.add(cal)
            try:
                s.flush()
            except IntegrityError as exc:
                raise GalleryError(
                    f"another calibration of rig {rig!r} was activated at the same time; retry"
                ) from exc
            return cal.id

    def activate_calibration(self, calibration_id: int) -> None:
        """Make a stored calibration the active one of its rig."""
        with self._session() as s, s.begin():
            cal = s.get(Calibration, calibration_id)
            if cal is None:
                raise NotFoundError(f"no calibration {calibration_id} in the gallery")
            s.execute(
                update(Calibration)
                .where(Calibration.rig == cal.rig, Calibration.active.is_(True))
                .values(active=False)
            )
            s.execute(update(Calibration).where(Calibration.id == cal.id).values(active=True))

    @staticmethod
    def _stored_calibration(cal: Calibration) -> StoredCalibration:
        arrays = {}
        for a in sorted(cal.arrays, key=lambda a: a.id):
            arrays[a.name] = stored_array(a.dtype, a.shape, a.data)
        return StoredCalibration(
            cal.id,
            cal.rig,
            cal.degree,
            MappingProxyType(arrays),
            MappingProxyType(dict(cal.meta)),
            cal.created_at,
            bool(cal.active),
        )

    def calibration(self, calibration_id: int) -> StoredCalibration:
        """A stored calibration with its arrays."""
        with self._session() as s:
            cal = s.get(Calibration, calibration_id)
            if cal is None:
                raise NotFoundError(f"no calibration {calibration_id} in the gallery")
            return self._stored_calibration(cal)

    def active_calibration(self, rig: str) -> StoredCalibration:
        """The active calibration of ``rig``; :class:`NotFoundError` when it has none."""
        check_name("rig", rig)
        with self._session() as s:
            cal = s.scalars(
                select(Calibration).where(Calibration.rig == rig, Calibration.active.is_(True))
            ).one_or_none()
            if cal is None:
                raise NotFoundError(
                    f"rig {rig!r} has no active calibration; run `facebooth calibrate "
                    f"SPHERE_FRAMESET --rig {rig}`"
                )
            return self._stored_calibration(cal)

    def calibrations(self, rig: str | None = None) -> list[CalibrationInfo]:
        """Stored calibrations (newest first), optionally of one rig, without their arrays."""
        query = select(Calibration).order_by(Calibration.created_at.desc(), Calibration.id.desc())
        if rig is not None:
            check_name("rig", rig)
            query = query.where(Calibration.rig == rig)
        with self._session() as s:
            return [
                CalibrationInfo(
                    c.id,
                    c.rig,
                    c.degree,
                    c.created_at,
                    bool(c.active),
                    MappingProxyType({a.name: tuple(a.shape) for a in c.arrays}),
                )
                for c in s.scalars(query)
            ]

    # -- trained models ----------------------------------------------------------------------

    def store_model(
        self,
        kind: str,
        name: str,
        version: str,
        arrays: Mapping[str, np.ndarray],
        *,
        meta: Mapping | None = None,
        activate: bool = True,
        created_at: dt.datetime | None = None,
    ) -> int:
        """Store a trained recognition model and (by default) make it the active one of its kind.

        One transaction: the model and all of its arrays are stored, and the previous
        active model of ``kind`` deactivated, or nothing changes.

        Parameters
        ----------
        kind : str
            What the model does, e.g. ``"descriptor"`` (turns a capture into a template)
            or ``"matcher"`` (compares templates). At most one model per kind is active.
        name : str
            Which model, e.g. ``"normals-pca-lda"`` or ``"within_scatter"``.
        version : str
            The version of the model's definition, e.g. ``NormalMapDescriptor.version``
            (``"facebooth.normal-map-pca-lda/1"``); up to 64 printable characters.
        arrays : mapping of str to ndarray
            Named arrays (may be empty), e.g. ``"normals.components"`` of shape (k, D)
            float64 or ``"classes"`` of shape (n_people,) ``<U..``. Any dtype a dtype
            string describes (bool, int, float, complex, datetime, ``S``, ``U``, ``V``);
            read back bit for bit with dtype and shape. Object and structured arrays are
            refused.
        meta : mapping, optional
            JSON-serialisable metadata (parameters, groups, training figures); no NaN.
        activate : bool
            Make it the active model of ``kind``.
        created_at : datetime, optional
            Timezone-aware time it was made; default: now.

        Returns
        -------
        int
            The model's id.

        Raises
        ------
        ValueError
            A bad name, array or meta (nothing is stored).
        GalleryError
            Another booth activated a model of ``kind`` at the same moment and the
            database could not order the two (retry). On PostgreSQL concurrent
            activations of one kind wait for each other instead (an advisory lock).
        """
        check_name("kind", kind, max_len=32)
        check_name("name", name)
        check_text("version", version, max_len=64)
        if not isinstance(arrays, Mapping):
            raise ValueError(
                f"arrays must be a mapping of name to ndarray; got {type(arrays).__name__}"
            )
        if isinstance(activate, np.bool_):
            activate = bool(activate)
        if not isinstance(activate, bool):
            raise ValueError(f"activate must be a bool; got {activate!r}")
        rows = []
        for array_name, value in arrays.items():
            check_name("arrays name", array_name, max_len=128)
            dtype, shape, data = array_bytes(f"arrays[{array_name!r}]", value)
            rows.append(ModelArray(name=array_name, dtype=dtype, shape=shape, data=data))
        if meta is not None and not isinstance(meta, Mapping):
            raise ValueError(f"meta must be a mapping; got {type(meta).__name__}")
        meta = dict(_json_value("meta", dict(meta or {})))
        created_at = check_time("created_at", created_at) or _now()
        with self._session() as s, s.begin():
            self._begin_write(s)
            if activate:
                self._lock_model_kind(s, kind)
                s.execute(
                    update(Model)
                    .where(Model.kind == kind, Model.active.is_(True))
                    .values(active=False)
                )
            model = Model(
                kind=kind,
                name=name,
                version=version,
                meta=meta,
                created_at=created_at,
                active=activate,
            )
            model.arrays = rows
            s.add(model)
            try:
                s.flush()
            except IntegrityError as exc:
                raise GalleryError(
                    f"another {kind} model was activated at the same time; retry"
                ) from exc
            return model.id

    def activate_model(self, model_id: int) -> None:
        """Make a stored model the active one of its kind (the previous one is deactivated)."""
        with self._session() as s, s.begin():
            self._begin_write(s)
            model = s.get(Model, model_id)
            if model is None:
                raise NotFoundError(f"no model {model_id} in the gallery")
            self._lock_model_kind(s, model.kind)
            s.execute(
                update(Model)
                .where(Model.kind == model.kind, Model.active.is_(True), Model.id != model.id)
                .values(active=False)
            )
            try:
                s.execute(update(Model).where(Model.id == model.id).values(active=True))
            except IntegrityError as exc:
                raise GalleryError(
                    f"another {model.kind} model was activated at the same time; retry"
                ) from exc

    def delete_model(self, model_id: int) -> None:
        """Delete a stored model that is not active, with its arrays.

        Raises
        ------
        NotFoundError
            No such model.
        GalleryError
            It is the active model of its kind (activate another one first).
        """
        with self._session() as s, s.begin():
            self._begin_write(s)
            model = s.get(Model, model_id)
            if model is None:
                raise NotFoundError(f"no model {model_id} in the gallery")
            if model.active:
                raise GalleryError(
                    f"model {model_id} is the active {model.kind} model; activate another "
                    f"{model.kind} model before deleting it"
                )
            s.execute(delete(ModelArray).where(ModelArray.model_id == model.id))
            s.execute(delete(Model).where(Model.id == model.id))

    @staticmethod
    def _begin_write(s: Session) -> None:
        """Start ``s``'s transaction as a writer (SQLite: ``BEGIN IMMEDIATE``, see _engine)."""
        s.connection(execution_options={"sqlite_immediate": True})

    @staticmethod
    def _lock_model_kind(s: Session, kind: str) -> None:
        """Serialise activations of ``kind`` by several booths until the transaction ends.

        On PostgreSQL a transaction-level advisory lock keyed by the kind: a second booth
        activating a model of the same kind waits instead of failing on the unique index.
        SQLite needs none: its writers are serialised by the database lock.
        """
        if s.get_bind().dialect.name != "postgresql":
            return
        digest = hashlib.sha256(f"facebooth.model.active:{kind}".encode()).digest()
        key = int.from_bytes(digest[:8], "big", signed=True)
        s.execute(sa.text("SELECT pg_advisory_xact_lock(:key)"), {"key": key})

    @staticmethod
    def _stored_model(model: Model) -> StoredModel:
        arrays = {
            a.name: stored_array(a.dtype, a.shape, a.data)
            for a in sorted(model.arrays, key=lambda a: a.id)
        }
        return StoredModel(
            id=model.id,
            kind=model.kind,
            name=model.name,
            version=model.version,
            meta=MappingProxyType(dict(model.meta)),
            arrays=MappingProxyType(arrays),
            created_at=model.created_at,
            active=bool(model.active),
        )

    def model(self, model_id: int) -> StoredModel:
        """A stored model with its arrays; :class:`NotFoundError` when there is none."""
        with self._session() as s:
            model = s.get(Model, model_id)
            if model is None:
                raise NotFoundError(f"no model {model_id} in the gallery")
            return self._stored_model(model)

    def active_model(self, kind: str) -> StoredModel:
        """The active model of ``kind`` with its arrays.

        Raises
        ------
        NotFoundError
            The gallery has no active model of ``kind`` (the message says what to do).
        """
        check_name("kind", kind, max_len=32)
        with self._session() as s:
            model = s.scalars(
                select(Model).where(Model.kind == kind, Model.active.is_(True))
            ).one_or_none()
            if model is None:
                stored = s.scalar(select(func.count(Model.id)).where(Model.kind == kind))
                todo = "run `facebooth train` or enrol with --train"
                if stored:
                    todo = (
                        f"activate one of the {stored} stored (`facebooth gallery models`, "
                        "`facebooth gallery activate-model ID`), or " + todo
                    )
                raise NotFoundError(f"no active {kind} model in the gallery: {todo}")
            return self._stored_model(model)

    def models(self, kind: str | None = None) -> list[ModelInfo]:
        """Stored models (newest first), optionally of one kind, without loading their arrays."""
        query = select(Model).order_by(Model.created_at.desc(), Model.id.desc())
        if kind is not None:
            check_name("kind", kind, max_len=32)
            query = query.where(Model.kind == kind)
        with self._session() as s:
            models = list(s.scalars(query))
            arrays: dict[int, list] = {m.id: [] for m in models}
            if models:
                rows = s.execute(
                    select(
                        ModelArray.model_id,
                        ModelArray.name,
                        ModelArray.dtype,
                        ModelArray.shape,
                        func.length(ModelArray.data),
                    )
                    .where(ModelArray.model_id.in_(list(arrays)))
                    .order_by(ModelArray.id)
                ).all()
                for row in rows:
                    arrays[row[0]].append(row[1:])
            return [
                ModelInfo(
                    id=m.id,
                    kind=m.kind,
                    name=m.name,
                    version=m.version,
                    meta=MappingProxyType(dict(m.meta)),
                    created_at=m.created_at,
                    active=bool(m.active),
                    array_shapes=MappingProxyType({a[0]: tuple(a[2]) for a in arrays[m.id]}),
                    array_dtypes=MappingProxyType({a[0]: a[1] for a in arrays[m.id]}),
                    nbytes=int(sum(a[3] for a in arrays[m.id])),
                )
                for m in models
            ]

    # -- events ----------------------------------------------------------------------------------

    def _add_event(self, s: Session, **values) -> Event:
        event = Event(**values)
        s.add(event)
        s.flush()
        return event

    def record_identification(
        self,
        candidates: Iterable,
        *,
        decision: str,
        threshold: float | None,
        capture_hash: str | None = None,
        booth_id: str | None = None,
        rig: str | None = None,
        template_kind: str | None = None,
        template_version: str | None = None,
        occurred_at: dt.datetime | None = None,
    ) -> int:
        """Store an identify event: the ranked candidates, the decision and the threshold.

        Parameters
        ----------
        candidates : iterable of (subject_id, score)
            Best first (rank 1); every subject must be enrolled.
        decision : {"known", "unknown"}
            The outcome at ``threshold``.
        threshold : float or None
            The threshold the decision used.
        capture_hash : str, optional
            Content hash of the probe frame set.

        Returns
        -------
        int
            The event's id.
        """
        check_option("decision", decision, IDENTIFY_DECISIONS)
        threshold = check_score("threshold", threshold, optional=True)
        pairs = []
        for item in candidates:
            if isinstance(item, Candidate):
                sid, score = item.subject_id, item.score
            else:
                try:
                    sid, score = item
                except (TypeError, ValueError) as exc:
                    raise ValueError(
                        f"candidates must hold (subject_id, score) pairs; got {item!r}"
                    ) from exc
            pairs.append((_check_subject_id(sid), check_score("candidate score", score)))
        common = self._event_common(capture_hash, booth_id, rig, template_kind, template_version)
        with self._session() as s, s.begin():
            ids = {}
            if pairs:
                wanted = {p[0] for p in pairs}
                ids = dict(
                    s.execute(
                        select(Subject.external_id, Subject.id).where(
                            Subject.external_id.in_(wanted)
                        )
                    ).all()
                )
                missing = [p[0] for p in pairs if p[0] not in ids]
                if missing:
                    raise UnknownSubjectError(f"no subject {missing[0]!r} in the gallery")
            event = self._add_event(
                s,
                kind="identify",
                occurred_at=check_time("occurred_at", occurred_at) or _now(),
                decision=decision,
                threshold=threshold,
                **common,
            )
            for rank, (sid, score) in enumerate(pairs, start=1):
                s.add(
                    EventCandidate(event_id=event.id, rank=rank, subject_id=ids[sid], score=score)
                )
            return event.id

    def record_verification(
        self,
        subject_id: str,
        score: float,
        *,
        decision: str,
        threshold: float | None,
        capture_hash: str | None = None,
        booth_id: str | None = None,
        rig: str | None = None,
        template_kind: str | None = None,
        template_version: str | None = None,
        occurred_at: dt.datetime | None = None,
    ) -> int:
        """Store a verify event: the claimed subject, the score and the decision.

        ``decision`` is ``"accept"`` or ``"reject"``; the claimed subject must be enrolled.
        """
        _check_subject_id(subject_id)
        score = check_score("score", score)
        check_option("decision", decision, VERIFY_DECISIONS)
        threshold = check_score("threshold", threshold, optional=True)
        common = self._event_common(capture_hash, booth_id, rig, template_kind, template_version)
        with self._session() as s, s.begin():
            subj = self._subject_row(s, subject_id)
            return self._add_event(
                s,
                kind="verify",
                occurred_at=check_time("occurred_at", occurred_at) or _now(),
                decision=decision,
                threshold=threshold,
                score=score,
                subject_id=subj.id,
                **common,
            ).id

    def record_failed_capture(
        self,
        reason: str,
        *,
        stage: str | None = None,
        capture_hash: str | None = None,
        source_path: str | None = None,
        booth_id: str | None = None,
        rig: str | None = None,
        subject_id: str | None = None,
        occurred_at: dt.datetime | None = None,
    ) -> int:
        """Store a failed-capture event: a frame set refused, with its reason.

        Parameters
        ----------
        reason : str
            Why it was refused (one line, e.g. "too dark: median 0.8% of full scale").
        stage : str, optional
            Where it failed, e.g. ``"ambient"``, ``"face"``, ``"calibration"``.
        subject_id : str, optional
            The subject it was meant for. Linked only when that subject is enrolled; the id
            of a person who is not enrolled is not stored.
        """
        check_text("reason", reason, max_len=4000)
        check_name("stage", stage, max_len=32) if stage is not None else None
        common = self._event_common(capture_hash, booth_id, rig, None, None)
        with self._session() as s, s.begin():
            link = None
            if subject_id is not None:
                _check_subject_id(subject_id)
                link = s.scalar(select(Subject.id).where(Subject.external_id == subject_id))
            return self._add_event(
                s,
                kind="failed_capture",
                occurred_at=check_time("occurred_at", occurred_at) or _now(),
                decision="refused",
                stage=stage,
                reason=reason,
                source_path=None if source_path is None else str(source_path),
                subject_id=link,
                **common,
            ).id

    @staticmethod
    def _event_common(capture_hash, booth_id, rig, template_kind, template_version) -> dict:
        check_text("capture_hash", capture_hash, max_len=128, optional=True)
        check_text("booth_id", booth_id, max_len=64, optional=True)
        if rig is not None:
            check_name("rig", rig)
        if template_kind is not None:
            check_name("template_kind", template_kind, max_len=32)
        if template_version is not None:
            check_name("template_version", template_version)
        return {
            "capture_hash": capture_hash,
            "booth_id": booth_id,
            "rig": rig,
            "template_kind": template_kind,
            "template_version": template_version,
        }

    def _event_records(self, s: Session, events) -> list[EventRecord]:
        subject_ids = {e.subject_id for e in events if e.subject_id is not None}
        for e in events:
            subject_ids.update(c.subject_id for c in e.candidates)
        names = {}
        if subject_ids:
            names = dict(
                s.execute(
                    select(Subject.id, Subject.external_id).where(Subject.id.in_(subject_ids))
                ).all()
            )
        return [
            EventRecord(
                id=e.id,
                kind=e.kind,
                occurred_at=e.occurred_at,
                decision=e.decision,
                booth_id=e.booth_id,
                rig=e.rig,
                template_kind=e.template_kind,
                template_version=e.template_version,
                threshold=e.threshold,
                score=e.score,
                capture_hash=e.capture_hash,
                subject_id=None if e.subject_id is None else names[e.subject_id],
                stage=e.stage,
                reason=e.reason,
                source_path=e.source_path,
                candidates=tuple(
                    Candidate(c.rank, names[c.subject_id], c.score) for c in e.candidates
                ),
            )
            for e in events
        ]

    def event(self, event_id: int) -> EventRecord:
        """One stored event; :class:`NotFoundError` when there is none."""
        with self._session() as s:
            e = s.get(Event, event_id)
            if e is None:
                raise NotFoundError(f"no event {event_id} in the gallery")
            return self._event_records(s, [e])[0]

    def events(
        self,
        *,
        kind: str | None = None,
        subject_id: str | None = None,
        limit: int | None = 100,
    ) -> list[EventRecord]:
        """Stored events, newest first.

        Parameters
        ----------
        kind : {"identify", "verify", "failed_capture"}, optional
            Only events of this kind.
        subject_id : str, optional
            Only events naming this subject (claimed, or among the candidates).
        limit : int or None
            At most this many (None: all).
        """
        query = select(Event).order_by(Event.occurred_at.desc(), Event.id.desc())
        if kind is not None:
            check_option("kind", kind, EVENT_KINDS)
            query = query.where(Event.kind == kind)
        if limit is not None:
            query = query.limit(int(limit))
        with self._session() as s:
            if subject_id is not None:
                _check_subject_id(subject_id)
                subj = self._subject_row(s, subject_id)
                named = select(EventCandidate.event_id).where(EventCandidate.subject_id == subj.id)
                query = query.where(sa.or_(Event.subject_id == subj.id, Event.id.in_(named)))
            return self._event_records(s, list(s.scalars(query)))

    # -- settings ----------------------------------------------------------------------------

    def set_setting(self, key: str, value) -> None:
        """Store a JSON-serialisable setting under ``key`` (replacing any previous value)."""
        check_name("key", key, max_len=128)
        _json_value(f"setting {key!r}", value)
        with self._session() as s, s.begin():
            row = s.get(Setting, key)
            if row is None:
                s.add(Setting(key=key, value=value, updated_at=_now()))
            else:
                row.value = value
                row.updated_at = _now()

    def setting(self, key: str, default=_NO_DEFAULT):
        """The setting stored under ``key``; ``default`` (or :class:`NotFoundError`) if none."""
        check_name("key", key, max_len=128)
        with self._session() as s:
            row = s.get(Setting, key)
        if row is None:
            if default is _NO_DEFAULT:
                raise NotFoundError(f"no setting {key!r} in the gallery")
            return default
        return row.value

    def settings(self) -> dict:
        """Every stored setting, by key."""
        with self._session() as s:
            return {r.key: r.value for r in s.scalars(select(Setting).order_by(Setting.key))}

    def set_threshold(
        self, kind: str, version: str, value: float, *, target_fmr: float | None = None
    ) -> None:
        """Store the decision threshold for scores of templates ``kind``/``version``.

        ``target_fmr`` is the false-match rate the threshold was chosen for on a labelled
        gallery (recorded with it).
        """
        check_name("kind", kind, max_len=32)
        check_name("version", version)
        value = check_score("value", value)
        target_fmr = check_score("target_fmr", target_fmr, optional=True)
        if target_fmr is not None and not 0.0 <= target_fmr <= 1.0:
            raise ValueError(f"target_fmr must be in [0, 1]; got {target_fmr}")
        self.set_setting(f"threshold:{kind}:{version}", {"value": value, "target_fmr": target_fmr})

    def threshold(self, kind: str, version: str) -> Threshold:
        """The stored threshold for ``kind``/``version``; :class:`NotFoundError` if none."""
        check_name("kind", kind, max_len=32)
        check_name("version", version)
        key = f"threshold:{kind}:{version}"
        with self._session() as s:
            row = s.get(Setting, key)
        if row is None:
            raise NotFoundError(
                f"no threshold stored for templates of kind {kind!r} version {version!r}"
            )
        return Threshold(
            kind, version, float(row.value["value"]), row.value.get("target_fmr"), row.updated_at
        )

    def set_descriptor_version(self, kind: str, version: str) -> None:
        """Record which version of templates of ``kind`` the booth uses."""
        check_name("kind", kind, max_len=32)
        check_name("version", version)
        self.set_setting(f"descriptor_version:{kind}", version)

    def descriptor_version(self, kind: str) -> str:
        """The version of templates of ``kind`` the booth uses; :class:`NotFoundError` if unset."""
        check_name("kind", kind, max_len=32)
        try:
            return self.setting(f"descriptor_version:{kind}")
        except NotFoundError:
            raise NotFoundError(
                f"no descriptor version set for templates of kind {kind!r}"
            ) from None

    # -- statistics ------------------------------------------------------------------------------

    def stats(self) -> GalleryStats:
        """Counts of subjects, captures, templates (by kind/version), calibrations, models, events."""
        with self._session() as s:
            subjects = s.scalar(select(func.count(Subject.id)))
            captures = s.scalar(select(func.count(Capture.id)))
            calibrations = s.scalar(select(func.count(Calibration.id)))
            active = dict(
                s.execute(
                    select(Calibration.rig, Calibration.id)
                    .where(Calibration.active.is_(True))
                    .order_by(Calibration.rig)
                ).all()
            )
            models = s.scalar(select(func.count(Model.id)))
            active_models = dict(
                s.execute(
                    select(Model.kind, Model.id).where(Model.active.is_(True)).order_by(Model.kind)
                ).all()
            )
            events = dict(
                s.execute(
                    select(Event.kind, func.count(Event.id))
                    .group_by(Event.kind)
                    .order_by(Event.kind)
                ).all()
            )
        templates = {
            f"{k}:{v}": {"shape": list(shape), "count": n}
            for k, v, shape, n in self.template_kinds()
        }
        return GalleryStats(
            backend=self.backend,
            url=self.describe(),
            schema_revision=self.schema_revision,
            subjects=int(subjects),
            captures=int(captures),
            templates=MappingProxyType(templates),
            calibrations=int(calibrations),
            active_calibrations=MappingProxyType(active),
            events=MappingProxyType({k: int(n) for k, n in events.items()}),
            models=int(models),
            active_models=MappingProxyType(active_models),
            data_dir=None if self.data_dir is None else str(self.data_dir),
        )
