"""Subjects and their captures, templates and stored files; enrolment and erasure.

Part of :class:`gallery_db.Gallery` (see :mod:`gallery_db._repository`).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import re
import secrets
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
from sqlalchemy import delete, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from gallery_db import _keys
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
    DataKey,
    Event,
    EventCandidate,
    Model,
    ModelArray,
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
    stored_array,
    template_array,
    template_bytes,
)
from gallery_db._store import Store, check_subject_id, now


def _safe_folder(subject_id: str) -> str:
    if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}", subject_id):
        return subject_id
    return "s-" + hashlib.sha256(subject_id.encode()).hexdigest()[:24]


def _subject_info(subject: Subject, name: str | None, n_captures, n_templates) -> SubjectInfo:
    return SubjectInfo(
        subject.external_id,
        name,
        subject.consent_at,
        subject.created_at,
        int(n_captures),
        int(n_templates),
    )


@dataclass(frozen=True)
class _ErasedRows:
    """What the erasure's transaction removed (counts, the files to delete, models named)."""

    captures: int
    templates: int
    paths: list
    candidates: int
    unlinked: int
    keys: int
    paths_cleared: int
    models: list


class _Staged:
    """Stored files sealed into new 0600 files during a write, put in place after its commit.

    Each try of the write starts afresh (a retried transaction seals again); when the
    write fails the new files are removed and the plaintext ones stay as they were.
    """

    def __init__(self):
        self.pending: list[tuple[Path, Path]] = []

    def discard(self) -> None:
        for tmp, _ in self.pending:
            tmp.unlink(missing_ok=True)
        self.pending = []

    def seal(self, path: Path, dek: bytes, associated: bytes, role: str) -> None:
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise StoredFileError(
                f"cannot read the file to keep as {role!r} ({path}): {exc.strerror or exc}"
            ) from None
        if data.startswith(_keys.FILE_MAGIC):
            raise StoredFileError(f"the file to keep as {role!r} ({path}) is sealed already")
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.sealing")
        _keys.write_private(tmp, _keys.seal_file_bytes(dek, data, associated))
        self.pending.append((tmp, path))

    def run(self, store: Store, operation: str, work):
        def each_try(s: Session):
            self.discard()
            return work(s)

        try:
            result = store._write(operation, each_try)
        except BaseException:
            self.discard()
            raise
        for tmp, final in self.pending:
            os.replace(tmp, final)
        self.pending = []
        return result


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
        self.data_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        folder.mkdir(mode=0o700, exist_ok=True)
        return folder / name

    def read_file(self, capture_id: int, role: str) -> bytes:
        """The content of the file kept for capture ``capture_id`` under ``role``, unsealed.

        Stored files are sealed (AES-GCM under the subject's data key, bound to the
        capture and role) when the capture is stored; this opens them.
        """
        check_name("role", role)
        with self._read("reading a stored file") as s:
            capture = s.get(Capture, capture_id)
            if capture is None:
                raise NotFoundError(f"no capture {capture_id} in the gallery")
            row = s.scalars(
                select(CaptureFile).where(
                    CaptureFile.capture_id == capture_id, CaptureFile.role == role
                )
            ).one_or_none()
            if row is None:
                raise NotFoundError(f"capture {capture_id} keeps no file of role {role!r}")
            dek = self._subject_key(s, capture.subject_id)
            subject_pk = capture.subject_id
        path = Path(row.path)
        try:
            blob = path.read_bytes()
        except OSError as exc:
            raise StoredFileError(
                f"cannot read the stored file {path}: {exc.strerror or exc}"
            ) from None
        if not blob.startswith(_keys.FILE_MAGIC):
            raise StoredFileError(
                f"the stored file {path} is not sealed; run `facebooth db upgrade`"
            )
        return _keys.unseal(
            dek,
            blob[len(_keys.FILE_MAGIC) :],
            _keys.file_aad(self.gallery_id, subject_pk, capture_id, role),
            f"the stored file {path}",
        )

    def _open_name(self, subject: Subject, keys: dict) -> str | None:
        if subject.sealed_name is None:
            return None
        return _keys.unseal(
            keys[subject.id],
            subject.sealed_name,
            _keys.name_aad(self.gallery_id, subject.id),
            f"the name of subject {subject.external_id!r}",
        ).decode()

    def _name_keys(self, s: Session, subjects) -> dict:
        """Data keys of the subjects that have a (sealed) name."""
        return self._subject_keys(s, [x.id for x in subjects if x.sealed_name is not None])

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
                display_name=None,
                consent_at=consent_at or enrolled_at,
                created_at=enrolled_at,
            )
            s.add(subject)
            try:
                s.flush()
            except IntegrityError as exc:  # enrolled meanwhile by another booth
                raise DuplicateSubjectError(f"subject {subject_id!r} is already enrolled") from exc
            dek = self._new_subject_key(s, subject.id)
            if name is not None:
                subject.sealed_name = _keys.seal(
                    dek, name.encode(), _keys.name_aad(self.gallery_id, subject.id)
                )
            capture_ids, template_ids = self._insert_captures(s, subject, dek, captures, staged)
            return Enrolment(subject_id, capture_ids, template_ids)

        self._master_key()  # refuse at once, before any file is read
        staged = _Staged()
        return staged.run(self, "enrolling a subject", work)

    def add_captures(self, subject_id: str, captures: Iterable[CaptureData]) -> Enrolment:
        """Add captures (e.g. a later session) to an enrolled subject, in one transaction."""
        check_subject_id(subject_id)
        captures = self._check_captures(captures)

        def work(s: Session) -> Enrolment:
            subject = self._subject_row(s, subject_id, lock=True)
            dek = self._subject_key(s, subject.id)
            capture_ids, template_ids = self._insert_captures(s, subject, dek, captures, staged)
            return Enrolment(subject_id, capture_ids, template_ids)

        self._master_key()
        staged = _Staged()
        return staged.run(self, "adding captures to a subject", work)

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
            dek = self._subject_key(s, capture.subject_id)
            return tuple(self._insert_templates(s, capture, dek, templates))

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

    def _insert_captures(self, s: Session, subject: Subject, dek: bytes, captures, staged):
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
            token = self._token(s, c.content_hash)
            owner = s.scalar(
                select(Subject.external_id)
                .join(Capture, Capture.subject_id == Subject.id)
                .where(Capture.content_hash == token)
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
                source_path=None,
                content_hash=token,
            )
            s.add(capture)
            try:
                s.flush()
            except IntegrityError as exc:  # stored meanwhile by another booth
                raise DuplicateCaptureError(
                    f"a capture with content hash {c.content_hash} is already stored"
                ) from exc
            plain = json.dumps({"content_hash": c.content_hash, "source_path": c.source_path})
            capture.sealed = _keys.seal(
                dek, plain.encode(), _keys.capture_aad(self.gallery_id, subject.id, capture.id)
            )
            for role, path in c.files.items():
                associated = _keys.file_aad(self.gallery_id, subject.id, capture.id, role)
                staged.seal(Path(path), dek, associated, role)
                s.add(CaptureFile(capture_id=capture.id, role=role, path=path))
            capture_ids.append(capture.id)
            template_ids.extend(self._insert_templates(s, capture, dek, c.templates))
        return tuple(capture_ids), tuple(template_ids)

    def _insert_templates(self, s: Session, capture: Capture, dek: bytes, templates) -> list[int]:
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
                data=b"",  # sealed below, bound to the row's id
            )
            s.add(row)
            s.flush()
            row.data = _keys.seal(
                dek,
                template_bytes(t.data),
                _keys.template_aad(
                    self.gallery_id, capture.subject_id, row.id, t.kind, t.version, shape
                ),
            )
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
            rows = s.execute(query).all()
            keys = self._name_keys(s, [r[0] for r in rows])
            return [
                _subject_info(subj, self._open_name(subj, keys), nc, nt) for subj, nc, nt in rows
            ]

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
            return _subject_info(subj, self._open_name(subj, self._name_keys(s, [subj])), nc, nt)

    def count_subjects(self) -> int:
        """How many subjects are enrolled."""
        with self._read("counting subjects") as s:
            return int(s.scalar(select(func.count(Subject.id))))

    def _capture_info(self, capture: Capture, subject_id: str, dek: bytes) -> CaptureInfo:
        plain = json.loads(
            _keys.unseal(
                dek,
                capture.sealed,
                _keys.capture_aad(self.gallery_id, capture.subject_id, capture.id),
                f"capture {capture.id}",
            )
        )
        return CaptureInfo(
            id=capture.id,
            subject_id=subject_id,
            session=capture.session,
            booth_id=capture.booth_id,
            rig=capture.rig,
            calibration_id=capture.calibration_id,
            captured_at=capture.captured_at,
            quality=MappingProxyType(dict(capture.quality)),
            source_path=plain["source_path"],
            content_hash=plain["content_hash"],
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
            dek = self._subject_key(s, subj.id)
            return [self._capture_info(c, subject_id, dek) for c in rows]

    def capture(self, capture_id: int) -> CaptureInfo:
        """One stored capture; :class:`NotFoundError` when there is none."""
        with self._read("reading a capture") as s:
            c = s.get(Capture, capture_id)
            if c is None:
                raise NotFoundError(f"no capture {capture_id} in the gallery")
            return self._capture_info(c, c.subject.external_id, self._subject_key(s, c.subject_id))

    def find_capture(self, content_hash: str) -> CaptureInfo | None:
        """The stored capture with ``content_hash``, or None."""
        check_text("content_hash", content_hash, max_len=128)
        with self._read("looking up a capture") as s:
            token = self._token(s, content_hash)
            c = s.scalars(select(Capture).where(Capture.content_hash == token)).one_or_none()
            if c is None:
                return None
            return self._capture_info(c, c.subject.external_id, self._subject_key(s, c.subject_id))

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
            select(Subject.external_id, Template.capture_id, Template.id, Template.data, Subject.id)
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
            keys = self._subject_keys(s, {r[4] for r in rows})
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
        # Opened row by row into one float32 matrix: the same bits as were stored.
        matrix = np.empty((len(rows), shape[0]), np.float32)
        for i, (_, _, template_id, data, subject_pk) in enumerate(rows):
            plain = _keys.unseal(
                keys[subject_pk],
                data,
                _keys.template_aad(self.gallery_id, subject_pk, template_id, kind, version, shape),
                f"template {template_id}",
            )
            matrix[i] = np.frombuffer(plain, dtype="<f4")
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
            select(Template, Subject.external_id, Subject.id)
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
            rows = s.execute(query).all()
            keys = self._subject_keys(s, {pk for _, _, pk in rows})
            out = []
            for t, ext, pk in rows:
                plain = _keys.unseal(
                    keys[pk],
                    t.data,
                    _keys.template_aad(self.gallery_id, pk, t.id, t.kind, t.version, t.shape),
                    f"template {t.id}",
                )
                out.append(
                    StoredTemplate(
                        t.id, t.capture_id, ext, t.kind, t.version, template_array(plain, t.shape)
                    )
                )
            return out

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

    def delete_subject(self, subject_id: str, *, replace_master_key: bool = False) -> Erasure:
        """Erase a subject: its data key first, then captures, templates, files, candidate entries.

        Crypto-shredding: the subject's data key is deleted in the same transaction as its
        rows, so whatever still holds its sealed templates, name, capture hashes, source
        paths and files (a free page, a write-ahead-log segment, a PostgreSQL heap page or
        WAL segment after VACUUM, a backup, a replica, a copy of the file) can no longer be
        opened. Verify and failed-capture events that named the subject stay as anonymous
        records (their subject link, any capture hash of the erased captures and a failed
        capture's sealed reason and source path are cleared; such an event reads back as
        ``erased``). The transaction commits first; the files are deleted after
        it. On SQLite the deleted rows are overwritten (``secure_delete``) and the
        write-ahead log is checkpointed and truncated when no reader holds it
        (:attr:`Erasure.log_checkpointed`).

        Erasure needs no master key (destroying a key does not read it); without it, the
        capture hashes that events may still name cannot be matched and are reported as
        pending. A trained model whose ``classes`` array holds the subject's id is
        reported as pending too: retrain it (``facebooth train``) to remove the label.

        Parameters
        ----------
        subject_id : str
            The subject to erase.
        replace_master_key : bool
            Also replace the master key (a key file's; one from ``FACEBOOTH_MASTER_KEY``
            cannot be replaced here) in the same erasure, re-wrapping every other data
            key, so that no key left anywhere opens the deleted data key where it
            lingers. Other booths reading the gallery at that moment may fail one read
            (their snapshot names the old key), so by default the erasure reports the
            rotation as pending instead (``facebooth encryption rotate``).

        Raises
        ------
        UnknownSubjectError
            No such subject.
        StoredFileError
            The database is erased but some stored files could not be deleted (named).
        """
        check_subject_id(subject_id)
        pending: list[str] = []
        new_master, pending_file = self._next_master_key() if replace_master_key else (None, None)
        try:
            rows = self._write(
                "deleting a subject",
                lambda s: self._erase_rows(s, subject_id, new_master, pending),
            )
        except BaseException:
            if pending_file is not None:
                pending_file.unlink(missing_ok=True)
            raise
        if new_master is not None:
            os.replace(pending_file, _keys.key_file(self.gallery_id))
            self._master, self._key_source = new_master, new_master.source
            self.master_key_id, self._index_key = new_master.key_id, None
        checkpointed = self._checkpoint_log() if self.backend == "sqlite" else None
        deleted, missing = self._delete_stored_files(subject_id, rows.paths)
        return Erasure(
            subject_id,
            rows.captures,
            rows.templates,
            rows.candidates,
            rows.unlinked,
            tuple(deleted),
            tuple(missing),
            data_keys_destroyed=rows.keys,
            master_key_replaced=new_master is not None,
            event_paths_cleared=rows.paths_cleared,
            models_with_label=tuple(rows.models),
            pending=tuple(pending),
            log_checkpointed=checkpointed,
        )

    def _next_master_key(self):
        """The master key an erasure replaces the current one with, written beside it.

        The deleted rows (wrapped data key included) may linger in log and heap pages and
        in copies; with a key file, the erasure also replaces the master key, so that no
        key left anywhere unwraps what lingers. A key from the environment cannot be
        replaced here (``(None, None)``): that is reported as pending.
        """
        if self._master is None or self._key_source == _keys.MASTER_KEY_ENV:
            return None, None
        key_path = _keys.key_file(self.gallery_id)
        pending_file = _keys.pending_key_file(key_path)
        new_master = _keys.MasterKey.generate(str(key_path))
        _keys.write_key_file(pending_file, new_master, self.gallery_id, replace=True)
        return new_master, pending_file

    def _erase_rows(self, s: Session, subject_id, new_master, pending: list) -> _ErasedRows:
        """The erasure's one transaction: the data key, the rows, the events' links."""
        pending.clear()  # a retried transaction starts again
        # FOR UPDATE on PostgreSQL: a booth adding captures or naming the subject in an
        # event (FOR SHARE) waits for the erasure, or the erasure for it.
        subj = s.scalars(
            select(Subject).where(Subject.external_id == subject_id).with_for_update()
        ).one_or_none()
        if subj is None:
            raise UnknownSubjectError(f"no subject {subject_id!r} in the gallery")
        capture_ids = select(Capture.id).where(Capture.subject_id == subj.id)
        hashes = self._erased_capture_hashes(s, subj, subject_id, pending)
        n_templates = s.scalar(
            select(func.count(Template.id)).where(Template.capture_id.in_(capture_ids))
        )
        paths = list(
            s.scalars(select(CaptureFile.path).where(CaptureFile.capture_id.in_(capture_ids)))
        )
        keys = s.execute(delete(DataKey).where(DataKey.subject_id == subj.id)).rowcount
        n_candidates = s.execute(
            delete(EventCandidate).where(EventCandidate.subject_id == subj.id)
        ).rowcount
        # Its failed captures' reasons and paths were sealed under the data key just
        # deleted: the ciphertext goes too, and the events say they were erased.
        paths_cleared = s.execute(
            update(Event)
            .where(Event.subject_id == subj.id, Event.sealed_under == "subject")
            .values(sealed=None, sealed_under="erased")
        ).rowcount
        unlinked = s.execute(
            update(Event).where(Event.subject_id == subj.id).values(subject_id=None)
        ).rowcount
        if hashes:
            s.execute(update(Event).where(Event.capture_hash.in_(hashes)).values(capture_hash=None))
        n_captures = s.scalar(select(func.count(Capture.id)).where(Capture.subject_id == subj.id))
        # Explicit deletes (children first), so erasure does not rely on ON DELETE alone.
        s.execute(delete(Template).where(Template.capture_id.in_(capture_ids)))
        s.execute(delete(CaptureFile).where(CaptureFile.capture_id.in_(capture_ids)))
        s.execute(delete(Capture).where(Capture.subject_id == subj.id))
        s.execute(delete(Subject).where(Subject.id == subj.id))
        if new_master is not None:
            self._rewrap_all(s, new_master)
        elif self._master is not None:
            where = (
                f"the master key from {_keys.MASTER_KEY_ENV}"
                if self._key_source == _keys.MASTER_KEY_ENV
                else "the current master key"
            )
            pending.append(
                f"copies and old log pages still hold the subject's data key wrapped under "
                f"{where}: rotate it (`facebooth encryption rotate`) to make them unreadable"
            )
        models = self._models_with_label(s, subject_id)
        pending.extend(
            f"{m} keeps the label {subject_id!r} in its classes; retrain it "
            "(`facebooth train`) to remove it"
            for m in models
        )
        return _ErasedRows(
            int(n_captures),
            int(n_templates),
            paths,
            int(n_candidates),
            int(unlinked),
            int(keys),
            int(paths_cleared),
            models,
        )

    def _erased_capture_hashes(self, s: Session, subj, subject_id, pending: list) -> list:
        """The content hashes of the subject's captures, to clear from events naming them."""
        captures = s.scalars(select(Capture).where(Capture.subject_id == subj.id)).all()
        if captures and self._master is None:
            pending.append(
                "events naming the erased captures' hashes were not cleared (no master key "
                "to match them); the hashes themselves are sealed and now unreadable"
            )
            return []
        if not captures:
            return []
        dek = self._subject_key(s, subj.id)
        return [self._capture_info(c, subject_id, dek).content_hash for c in captures]

    def _checkpoint_log(self) -> bool:
        """Move SQLite's log into the (securely deleted) file and empty it; False if blocked.

        A reader that holds an older snapshot blocks this; what the log keeps then is
        sealed under the destroyed key.
        """
        with self._read("checkpointing after an erasure") as s:
            busy, _, _ = s.connection().exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)").one()
        return not busy

    def _delete_stored_files(self, subject_id, paths) -> tuple[list, list]:
        """Delete an erased subject's stored files: (deleted, already missing); raise on failure."""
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
                f"subject {subject_id!r} is erased from the database (its data key is destroyed, "
                f"so its files cannot be opened) but {len(failed)} stored file(s) could not be "
                f"deleted: {'; '.join(failed)}"
            )
        return deleted, missing

    @staticmethod
    def _models_with_label(s: Session, subject_id: str) -> list[str]:
        """Stored models whose ``classes`` array names ``subject_id`` (one array at a time)."""
        rows = s.execute(
            select(ModelArray.model_id, ModelArray.dtype, ModelArray.shape, ModelArray.data)
            .where(ModelArray.name == "classes")
            .order_by(ModelArray.model_id)
        ).all()
        out = []
        for model_id, dtype, shape, data in rows:
            try:
                classes = stored_array(dtype, shape, data)
            except (TypeError, ValueError):
                continue
            if classes.dtype.kind in "US" and subject_id in classes.astype(str).tolist():
                m = s.get(Model, model_id)
                out.append(f"{m.kind} model {m.id} ({m.name} {m.version})")
        return out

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
