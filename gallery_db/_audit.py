"""The audit log: who read which biometric data, or erased whom, and when.

Part of :class:`gallery_db.Gallery` (see :mod:`gallery_db._repository`).

A row names the API key (its public key id), the subject by its external id and, where
one is concerned, the capture; ``what`` says what was read (``"normals.png"``,
``"mesh.ply"``, ``"template"``) or done (``"erase"``). The subject is kept as text, not as
a link to its row, so that the record of who saw a person's data outlives the person's
erasure; the external id is the operator's pseudonymous label, not biometric data.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from gallery_db._models import AuditEntry
from gallery_db._records import check_name, check_time
from gallery_db._store import Store, check_subject_id, now


@dataclass(frozen=True)
class AuditRecord:
    """One audit row (see :mod:`gallery_db._audit`)."""

    id: int
    occurred_at: dt.datetime
    key_id: str | None
    subject_id: str | None
    capture_id: int | None
    what: str


def _record(row: AuditEntry) -> AuditRecord:
    return AuditRecord(
        row.id, row.occurred_at, row.key_id, row.subject_id, row.capture_id, row.what
    )


class Audit(Store):
    """Write and read the audit log."""

    def record_audit(
        self,
        what: str,
        *,
        key_id: str | None,
        subject_id: str | None = None,
        capture_id: int | None = None,
        occurred_at: dt.datetime | None = None,
    ) -> int:
        """Store one audit row; its id.

        Parameters
        ----------
        what : str
            What was read or done (letters, digits and ``._:+-``, at most 64).
        key_id : str or None
            The API key's id (None: done from the command line on the gallery's host).
        subject_id : str, optional
            The subject concerned, by external id.
        capture_id : int, optional
            The capture concerned.
        """
        check_name("what", what)
        if key_id is not None:
            check_name("key_id", key_id, max_len=32)
        if subject_id is not None:
            check_subject_id(subject_id)
        if capture_id is not None and (
            isinstance(capture_id, bool) or not isinstance(capture_id, int)
        ):
            raise ValueError(f"capture_id must be an int or None; got {capture_id!r}")
        when = check_time("occurred_at", occurred_at) or now()

        def work(s: Session) -> int:
            row = AuditEntry(
                occurred_at=when,
                key_id=key_id,
                subject_id=subject_id,
                capture_id=capture_id,
                what=what,
            )
            s.add(row)
            s.flush()
            return row.id

        return self._write("recording an audit entry", work)

    def audit_log(
        self,
        *,
        subject_id: str | None = None,
        key_id: str | None = None,
        since: dt.datetime | None = None,
        offset: int = 0,
        limit: int | None = 100,
    ) -> list[AuditRecord]:
        """Audit rows, newest first, optionally of one subject, one key, or since a time."""
        query = select(AuditEntry).order_by(AuditEntry.occurred_at.desc(), AuditEntry.id.desc())
        if subject_id is not None:
            query = query.where(AuditEntry.subject_id == check_subject_id(subject_id))
        if key_id is not None:
            query = query.where(AuditEntry.key_id == check_name("key_id", key_id, max_len=32))
        since = check_time("since", since)
        if since is not None:
            query = query.where(AuditEntry.occurred_at >= since)
        if isinstance(offset, bool) or not isinstance(offset, int) or offset < 0:
            raise ValueError(f"offset must be an int >= 0; got {offset!r}")
        query = query.offset(offset)
        if limit is not None:
            query = query.limit(int(limit))
        with self._read("reading the audit log") as s:
            return [_record(r) for r in s.scalars(query)]
