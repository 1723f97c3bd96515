"""The gallery's encryption: what is protected, and rotating the master key.

Part of :class:`gallery_db.Gallery` (see :mod:`gallery_db._repository`; the keys and
sealing are :mod:`gallery_db._keys`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from gallery_db import _keys
from gallery_db._models import Capture, CaptureFile, DataKey, Subject, Template
from gallery_db._store import Store

PROTECTED = (
    "templates",
    "subject names",
    "capture content hashes and source paths",
    "stored files (reconstructions, images)",
    "failed-capture reasons and source paths (under the subject's or the events key)",
)
"""What is sealed under each subject's data key."""

NOT_PROTECTED = (
    "subject external ids (the operator's look-up key)",
    "capture times, sessions, booths, rigs and quality figures",
    "events' probe hashes, scores, decisions and failure stages",
    "calibrations and trained models (a descriptor model's classes name its training labels)",
)
"""What stays plain in the database."""


@dataclass(frozen=True)
class EncryptionStatus:
    """What :meth:`Gallery.encryption_status` reports (no key material, ever)."""

    gallery_id: str
    master_key_id: str
    key_source: str | None
    key_problem: str | None
    key_file: str
    subjects: int
    data_keys: int
    templates_sealed: int
    names_sealed: int
    captures_sealed: int
    files_sealed: int
    files_plain: int
    files_missing: int
    protected: tuple[str, ...] = PROTECTED
    not_protected: tuple[str, ...] = NOT_PROTECTED


class Encryption(Store):
    """Report on and rotate the gallery's keys."""

    def encryption_status(self) -> EncryptionStatus:
        """Which key protects the gallery, where it is, and how much is sealed.

        Stored files are checked by their first bytes (one small read each).
        """
        with self._read("reading the encryption status") as s:
            subjects = s.scalar(select(func.count(Subject.id)))
            data_keys = s.scalar(
                select(func.count(DataKey.id)).where(DataKey.subject_id.is_not(None))
            )
            templates = s.scalar(select(func.count(Template.id)))
            names = s.scalar(select(func.count(Subject.id)).where(Subject.sealed_name.is_not(None)))
            captures = s.scalar(select(func.count(Capture.id)).where(Capture.sealed.is_not(None)))
            paths = list(s.scalars(select(CaptureFile.path)))
        sealed = plain = missing = 0
        for path in paths:
            try:
                if _keys.is_sealed_file(Path(path)):
                    sealed += 1
                else:
                    plain += 1
            except OSError:
                missing += 1
        return EncryptionStatus(
            gallery_id=self.gallery_id,
            master_key_id=self.master_key_id,
            key_source=self.key_source,
            key_problem=self.key_problem,
            key_file=str(_keys.key_file(self.gallery_id)),
            subjects=int(subjects),
            data_keys=int(data_keys),
            templates_sealed=int(templates),
            names_sealed=int(names),
            captures_sealed=int(captures),
            files_sealed=sealed,
            files_plain=plain,
            files_missing=missing,
        )

    def rotate_master_key(self, new: _keys.MasterKey) -> int:
        """Re-wrap every data key under ``new``, in one transaction; return how many.

        Afterwards the old master key opens nothing of the gallery (its wrapped keys are
        replaced); keep ``new`` where the gallery will find it (the caller writes the
        key file, see ``facebooth encryption rotate``). Needs the current master key.
        """
        if not isinstance(new, _keys.MasterKey):
            raise ValueError(f"new must be a MasterKey; got {type(new).__name__}")
        old = self._master_key()
        if new.key_id == old.key_id:
            raise ValueError("new must be another master key than the current one; got the same")

        def work(s: Session) -> int:
            return self._rewrap_all(s, new)

        n = self._write("re-wrapping the data keys", work)
        self._master, self._key_source, self.master_key_id = new, new.source, new.key_id
        return n
