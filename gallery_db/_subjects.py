"""Subjects and their captures, templates and stored files; enrolment and erasure.

Part of :class:`gallery_db.Gallery` (see :mod:`gallery_db._repository`).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import MappingProxyType

import numpy as np
from sqlalchemy import delete, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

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
    Capture,
    CaptureFile,
    Event,
    EventCandidate,
    Subject,
    Template,
)
from gallery_db._records import (
    CaptureData,
    CaptureInfo,
    Enrolment,
    Erasure,
    StoredTemplate,
    SubjectInfo,
    TemplateData,
    TemplateInfo,
    TemplateMatrix,
    check_name,
    check_text,
    check_time,
    template_array,
    template_bytes,
)
from gallery_db._store import Store, check_subject_id, now


def _safe_folder(subject_id: str) -> str:
    if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}", subject_id):
        return subject_id
    return "s-" + hashlib.sha256(subject_id.encode()).hexdigest()[:24]


def _subject_info(subject: Subject, n_captures, n_templates) -> SubjectInfo:
    return SubjectInfo(
        subject.external_id,
        subject.display_name,
        subject.consent_at,
        subject.created_at,
        int(n_captures),
        int(n_templates),
    )


class Subjects(Store):
    """Enrol, read and erase subjects with their captures, templates and files."""

    def file_path(self, subject_id: str, name: str) -> Path:
        """Where to write a file kept for ``subject_id``: ``data_dir/<subject folder>/name``.

        The folder is created. Record the file in :attr:`CaptureData.files` so that
        erasing the subject deletes it.
        """
        check_subject_id(subject_id)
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
        check_subject_id(subject_id)
        check_text("name", name, max_len=256, optional=True)
        consent_at = check_time("consent_at", consent_at)
        captures = self._check_captures(captures)

        def work(s: Session) -> Enrolment:
            exists = s.scalar(select(Subject.id).where(Subject.external_id == subject_id))
            if exists is not None:
                raise DuplicateSubjectError(
                    f"subject {subject_id!r} is already enrolled; add sessions with "
                    "add_captures or delete the subject first"
                )
            enrolled_at = now()
            subject = Subject(
                external_id=subject_id,
                display_name=name,
                consent_at=consent_at or enrolled_at,
                created_at=enrolled_at,
            )
            s.add(subject)
            try:
                s.flush()
            except IntegrityError as exc:  # enrolled meanwhile by another booth
                raise DuplicateSubjectError(f"subject {subject_id!r} is already enrolled") from exc
            capture_ids, template_ids = self._insert_captures(s, subject, captures)
            return Enrolment(subject_id, capture_ids, template_ids)

        return self._write("enrolling a subject", work)

    def add_captures(self, subject_id: str, captures: Iterable[CaptureData]) -> Enrolment:
        """Add captures (e.g. a later session) to an enrolled subject, in one transaction."""
        check_subject_id(subject_id)
        captures = self._check_captures(captures)

        def work(s: Session) -> Enrolment:
            subject = self._subject_row(s, subject_id, lock=True)
            capture_ids, template_ids = self._insert_captures(s, subject, captures)
            return Enrolment(subject_id, capture_ids, template_ids)

        return self._write("adding captures to a subject", work)

    def add_templates(self, capture_id: int, templates: Iterable[TemplateData]) -> tuple[int, ...]:
        """Add templates (e.g. of a new descriptor version) to a stored capture."""
        templates = tuple(templates)
        for t in templates:
            if not isinstance(t, TemplateData):
                raise ValueError(f"templates must hold TemplateData; got {type(t).__name__}")

        def work(s: Session) -> tuple[int, ...]:
            capture = s.get(Capture, capture_id, with_for_update={"read": True})
            if capture is None:
                raise NotFoundError(f"no capture {capture_id} in the gallery")
            return tuple(self._insert_templates(s, capture, templates))

        return self._write("adding templates to a capture", work)

    def delete_templates(self, kind: str, version: str) -> int:
        """Delete every template of ``kind`` and ``version``; return how many there were."""
        check_name("kind", kind, max_len=32)
        check_name("version", version)

        def work(s: Session) -> int:
            result = s.execute(
                delete(Template).where(Template.kind == kind, Template.version == version)
            )
            return int(result.rowcount)

        return self._write("deleting templates", work)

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
                captured_at=c.captured_at or now(),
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
        check_subject_id(subject_id)
        with self._read("looking up a subject") as s:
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
        with self._read("listing subjects") as s:
            return [_subject_info(subj, nc, nt) for subj, nc, nt in s.execute(query)]

    def subject(self, subject_id: str) -> SubjectInfo:
        """One enrolled subject; :class:`UnknownSubjectError` when there is none."""
        check_subject_id(subject_id)
        with self._read("reading a subject") as s:
            subj = self._subject_row(s, subject_id)
            nc = s.scalar(select(func.count(Capture.id)).where(Capture.subject_id == subj.id))
            nt = s.scalar(
                select(func.count(Template.id))
                .join(Capture, Template.capture_id == Capture.id)
                .where(Capture.subject_id == subj.id)
            )
            return _subject_info(subj, nc, nt)

    def count_subjects(self) -> int:
        """How many subjects are enrolled."""
        with self._read("counting subjects") as s:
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
        check_subject_id(subject_id)
        with self._read("reading captures") as s:
            subj = self._subject_row(s, subject_id)
            rows = s.scalars(
                select(Capture)
                .where(Capture.subject_id == subj.id)
                .order_by(Capture.captured_at, Capture.id)
            ).all()
            return [self._capture_info(c, subject_id) for c in rows]

    def capture(self, capture_id: int) -> CaptureInfo:
        """One stored capture; :class:`NotFoundError` when there is none."""
        with self._read("reading a capture") as s:
            c = s.get(Capture, capture_id)
            if c is None:
                raise NotFoundError(f"no capture {capture_id} in the gallery")
            return self._capture_info(c, c.subject.external_id)

    def find_capture(self, content_hash: str) -> CaptureInfo | None:
        """The stored capture with ``content_hash``, or None."""
        check_text("content_hash", content_hash, max_len=128)
        with self._read("looking up a capture") as s:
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
        with self._read("reading templates") as s:
            if subject_ids is not None:
                wanted = [check_subject_id(i) for i in subject_ids]
                query = query.where(Subject.id.in_(self._subject_ids(s, wanted).values()))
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
        with self._read("reading templates") as s:
            if subject_id is not None:
                check_subject_id(subject_id)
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
        with self._read("listing template kinds") as s:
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
        check_subject_id(subject_id)

        def work(s: Session):
            # FOR UPDATE on PostgreSQL: a booth adding captures or naming the subject in
            # an event (FOR SHARE) waits for the erasure, or the erasure for it.
            subj = s.scalars(
                select(Subject).where(Subject.external_id == subject_id).with_for_update()
            ).one_or_none()
            if subj is None:
                raise UnknownSubjectError(f"no subject {subject_id!r} in the gallery")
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
            return n_captures, n_templates, paths, n_candidates, unlinked

        n_captures, n_templates, paths, n_candidates, unlinked = self._write(
            "deleting a subject", work
        )
        if self.backend == "sqlite":
            # Move the log into the (securely deleted) file and empty it: no old page of
            # the subject stays in the write-ahead log.
            with self._read("checkpointing after an erasure") as s:
                s.connection().exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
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
