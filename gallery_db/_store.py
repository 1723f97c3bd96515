"""What every part of the gallery repository shares: the engine, sessions, small checks.

:class:`Store` opens the database; the concept classes (:mod:`gallery_db._subjects`,
:mod:`gallery_db._named_arrays`, :mod:`gallery_db._events`, :mod:`gallery_db._settings`)
derive from it and :class:`gallery_db.Gallery` combines them.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path
from typing import Self

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from gallery_db._engine import (
    check_schema,
    describe_url,
    is_empty,
    make_engine,
    resolve_url,
    sqlite_path,
    upgrade,
)
from gallery_db._errors import UnknownSubjectError
from gallery_db._models import Subject
from gallery_db._records import check_text


def now() -> dt.datetime:
    """The current time, timezone-aware (UTC)."""
    return dt.datetime.now(dt.UTC)


def check_subject_id(value) -> str:
    """Check a subject's external id (1 to 128 printable characters)."""
    return check_text("subject_id", value, max_len=128)


def check_json(name: str, value):
    """Return ``value`` when JSON can hold it (no NaN); ValueError naming ``name`` if not."""
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be JSON-serialisable without NaN; {exc}") from exc
    return value


class Store:
    """An open gallery database: engine, sessions, data folder (see :class:`gallery_db.Gallery`)."""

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

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.describe()!r})"

    def _session(self) -> Session:
        return self._sessions()

    @staticmethod
    def _begin_write(s: Session) -> None:
        """Start ``s``'s transaction as a writer (SQLite: ``BEGIN IMMEDIATE``, see _engine)."""
        s.connection(execution_options={"sqlite_immediate": True})

    @staticmethod
    def _subject_row(s: Session, subject_id: str) -> Subject:
        row = s.scalars(select(Subject).where(Subject.external_id == subject_id)).one_or_none()
        if row is None:
            raise UnknownSubjectError(f"no subject {subject_id!r} in the gallery")
        return row

    @staticmethod
    def _subject_ids(s: Session, subject_ids) -> dict[str, int]:
        """Row id of each external id; :class:`UnknownSubjectError` names the first unknown."""
        if not subject_ids:
            return {}
        ids = dict(
            s.execute(
                select(Subject.external_id, Subject.id).where(
                    Subject.external_id.in_(set(subject_ids))
                )
            ).all()
        )
        missing = [i for i in subject_ids if i not in ids]
        if missing:
            raise UnknownSubjectError(f"no subject {missing[0]!r} in the gallery")
        return ids
