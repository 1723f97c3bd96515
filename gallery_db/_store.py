"""What every part of the gallery repository shares: the engine, sessions, small checks.

:class:`Store` opens the database; the concept classes (:mod:`gallery_db._subjects`,
:mod:`gallery_db._named_arrays`, :mod:`gallery_db._events`, :mod:`gallery_db._settings`)
derive from it and :class:`gallery_db.Gallery` combines them.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import random
import sqlite3
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Self, TypeVar

import sqlalchemy as sa
from sqlalchemy import event, select
from sqlalchemy.orm import Session, sessionmaker

from gallery_db import _keys
from gallery_db._engine import (
    BUSY_TIMEOUT_S,
    describe_url,
    driver_message,
    make_engine,
    open_schema,
    resolve_url,
    sqlite_path,
)
from gallery_db._errors import (
    GalleryBusyError,
    GalleryUnavailableError,
    KeyUnavailableError,
    UnknownSubjectError,
)
from gallery_db._models import DataKey, Setting, Subject
from gallery_db._records import check_text

T = TypeVar("T")

WRITE_TRIES = 5
"""How many times a write transaction is tried when the database stays busy."""

REWRAP_BATCH = 500
"""Data keys re-wrapped per batch by a master-key rotation (see :meth:`Store._rewrap_all`)."""

_FIRST_BACKOFF_S = 0.05
_MAX_BACKOFF_S = 2.0

# PostgreSQL SQLSTATEs of a transaction that lost a race and may simply be run again:
# serialization failure, deadlock detected, lock not available.
_PG_RETRY_STATES = frozenset({"40001", "40P01", "55P03"})
# SQLite result codes (low byte of the extended code): SQLITE_BUSY, SQLITE_LOCKED.
_SQLITE_BUSY_CODES = frozenset({5, 6})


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


def _transient(exc: sa.exc.DBAPIError) -> str | None:
    """``"busy"``, ``"unreachable"`` or None: may the transaction that raised ``exc`` be rerun?

    Busy: SQLite's ``database is locked`` (another connection holds the lock past the busy
    timeout) and PostgreSQL's serialization failures, deadlocks and lock timeouts; the
    database rolled the transaction back. Unreachable: the connection was lost or refused.
    """
    orig = getattr(exc, "orig", None)
    if isinstance(orig, sqlite3.OperationalError):
        code = getattr(orig, "sqlite_errorcode", None)
        if code is not None and code & 0xFF in _SQLITE_BUSY_CODES:
            return "busy"
        text = str(orig).lower()
        return (
            "busy" if "database is locked" in text or "database table is locked" in text else None
        )
    state = getattr(orig, "sqlstate", None) or ""
    if state in _PG_RETRY_STATES:
        return "busy"
    if exc.connection_invalidated or state.startswith("08") or state in ("57P01", "57P03"):
        return "unreachable"
    return None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class _ReadSession(Session):
    """A session that refuses to write: reads go through :meth:`Store._read`.

    Every write must go through :meth:`Store._write` (which begins as a writer and
    retries); a method that forgot would write in a read session, and this raises.
    """


@event.listens_for(_ReadSession, "before_flush")
def _refuse_flush(session, flush_context, instances):
    if session.new or session.dirty or session.deleted:
        raise RuntimeError("gallery_db bug: a write in a read session (use Store._write)")


@event.listens_for(_ReadSession, "do_orm_execute")
def _refuse_dml(state):
    if state.is_insert or state.is_update or state.is_delete:
        raise RuntimeError("gallery_db bug: a write in a read session (use Store._write)")


class Store:
    """An open gallery database: engine, sessions, data folder (see :class:`gallery_db.Gallery`).

    Every read runs in :meth:`_read`, every write transaction in :meth:`_write`: the one
    place that begins writes as writers, retries them and turns database failures into
    one-line errors.
    """

    def __init__(
        self,
        url=None,
        *,
        create: bool = False,
        migrate: bool = False,
        data_dir=None,
        busy_timeout: float = BUSY_TIMEOUT_S,
        write_tries: int = WRITE_TRIES,
    ):
        if isinstance(write_tries, bool) or not isinstance(write_tries, int) or write_tries < 1:
            raise ValueError(f"write_tries must be an int >= 1; got {write_tries!r}")
        self.url = resolve_url(url)
        self.write_tries = write_tries
        self.busy_timeout = busy_timeout
        self.engine = make_engine(self.url, must_exist=not create, busy_timeout=busy_timeout)
        try:
            self.schema_revision = open_schema(self.engine, create=create, migrate=migrate)
        except BaseException:
            self.engine.dispose()
            raise
        # A read sees one snapshot from its first statement to its last: on PostgreSQL's
        # default READ COMMITTED each statement would see other booths' commits, e.g. a
        # subject read by one statement and its data key erased before the next one.
        # (SQLite's read transactions are snapshots already; a read-only transaction
        # never fails to serialise.)
        reader = (
            self.engine.execution_options(isolation_level="REPEATABLE READ")
            if self.engine.dialect.name == "postgresql"
            else self.engine
        )
        self._read_sessions = sessionmaker(reader, class_=_ReadSession, expire_on_commit=False)
        self._write_sessions = sessionmaker(self.engine, expire_on_commit=False)
        try:
            self._load_master_key()
        except BaseException:
            self.engine.dispose()
            raise
        if data_dir is None:
            env = os.environ.get("FACEBOOTH_GALLERY_DIR")
            path = sqlite_path(self.url)
            if env:
                data_dir = env
            elif path is not None:
                data_dir = path.with_name(path.stem + "_files")
        self.data_dir = None if data_dir is None else Path(data_dir).expanduser().resolve()

    # -- keys ------------------------------------------------------------------------------------

    def _load_master_key(self) -> None:
        """Find the gallery's id and master key (see :mod:`gallery_db._keys`); keep why not."""
        with self._read("reading the gallery's key id") as s:
            rows = dict(
                s.execute(
                    select(Setting.key, Setting.value).where(
                        Setting.key.in_([_keys.GALLERY_ID_SETTING, _keys.MASTER_KEY_ID_SETTING])
                    )
                ).all()
            )
        self.gallery_id: str = rows[_keys.GALLERY_ID_SETTING]
        self.master_key_id: str = rows[_keys.MASTER_KEY_ID_SETTING]
        self._master, self._key_source = _keys.resolve_master_key(
            self.gallery_id, self.master_key_id
        )
        self._index_key: bytes | None = None

    @property
    def key_source(self) -> str | None:
        """Where the master key came from (``FACEBOOTH_MASTER_KEY`` or a key file), or None."""
        return self._key_source if self._master is not None else None

    @property
    def key_problem(self) -> str | None:
        """Why the master key is not available (one line), or None when it is."""
        return None if self._master is not None else self._key_source

    def _master_key(self) -> _keys.MasterKey:
        if self._master is None:
            raise KeyUnavailableError(
                f"gallery {self.describe()}: its biometric data cannot be read or written "
                f"without its master key: {self._key_source}"
            )
        return self._master

    def _rewrap_all(self, s: Session, new: _keys.MasterKey) -> int:
        """Re-wrap every data key under ``new`` and record its id (inside a write); how many.

        In batches of :data:`REWRAP_BATCH` keys by id (bounded memory, whatever the number
        of subjects), each stored by one executemany: the statement is built once, not
        once per key. Measured on SQLite, 10,000 subjects: 0.3 s of CPU (0.8 s wall, on a
        loaded machine) and 0.7 MiB peak Python memory, 100,000: 2.5 s and the same 0.7
        MiB; an ORM update per key took 2.9 s of CPU and 4.5 MiB at 10,000 (growing with
        the subjects), all the while holding the gallery's write lock.
        Still one transaction: it commits whole or not at all.
        """
        table = DataKey.__table__
        rewrap = (
            sa.update(table)
            .where(table.c.id == sa.bindparam("key_pk"))
            .values(master_key_id=new.key_id, wrapped=sa.bindparam("new_wrapped"))
        )
        connection = s.connection()
        n, last = 0, 0
        while True:
            rows = connection.execute(
                select(
                    table.c.id,
                    table.c.subject_id,
                    table.c.purpose,
                    table.c.wrapped,
                    table.c.master_key_id,
                )
                .where(table.c.id > last)
                .order_by(table.c.id)
                .limit(REWRAP_BATCH)
            ).all()
            if not rows:
                break
            params = []
            for key_pk, subject_pk, purpose, wrapped, key_id in rows:
                dek = self._unwrap(wrapped, key_id, purpose, subject_pk)
                associated = _keys.wrap_aad(self.gallery_id, purpose, subject_pk)
                params.append(
                    {"key_pk": key_pk, "new_wrapped": _keys.seal(new.key, dek, associated)}
                )
            connection.execute(rewrap, params)
            n += len(rows)
            last = rows[-1][0]
        s.execute(
            sa.update(Setting)
            .where(Setting.key == _keys.MASTER_KEY_ID_SETTING)
            .values(value=new.key_id, updated_at=now())
        )
        return n

    def _unwrap(self, wrapped: bytes, key_id: str, purpose: str, subject_pk) -> bytes:
        master = self._master_key()
        if key_id != master.key_id:
            # another process rotated the master key (an erasure does): find the new one
            found, source = _keys.resolve_master_key(self.gallery_id, key_id)
            if found is not None:
                self._master, self._key_source, self.master_key_id = found, source, key_id
                self._index_key = None
                master = found
        if key_id != master.key_id:
            raise KeyUnavailableError(
                f"gallery {self.describe()}: a data key is wrapped under master key {key_id}, "
                f"not under the current one ({master.key_id}); finish `facebooth encryption rotate`"
            )
        return _keys.unseal(
            master.key,
            wrapped,
            _keys.wrap_aad(self.gallery_id, purpose, subject_pk),
            f"gallery {self.describe()}: a data key",
        )

    def _new_subject_key(self, s: Session, subject_pk: int) -> bytes:
        """Create, wrap and store a data key for the subject row ``subject_pk``."""
        master = self._master_key()
        dek = _keys.new_data_key()
        s.add(
            DataKey(
                subject_id=subject_pk,
                purpose="subject",
                master_key_id=master.key_id,
                wrapped=_keys.seal(
                    master.key, dek, _keys.wrap_aad(self.gallery_id, "subject", subject_pk)
                ),
                created_at=now(),
            )
        )
        return dek

    def _subject_key(self, s: Session, subject_pk: int) -> bytes:
        """The data key of the subject row ``subject_pk``, unwrapped."""
        row = s.scalars(select(DataKey).where(DataKey.subject_id == subject_pk)).one_or_none()
        if row is None:
            raise KeyUnavailableError(
                f"gallery {self.describe()}: a subject has no data key (it was erased)"
            )
        return self._unwrap(row.wrapped, row.master_key_id, "subject", subject_pk)

    def _subject_keys(self, s: Session, subject_pks) -> dict[int, bytes]:
        """Data keys of the subject rows ``subject_pks`` (one query), unwrapped."""
        wanted = set(subject_pks)
        keys = {}
        if not wanted:
            return keys
        rows = s.execute(
            select(DataKey.subject_id, DataKey.wrapped, DataKey.master_key_id).where(
                DataKey.subject_id.in_(wanted)
            )
        ).all()
        for pk, wrapped, key_id in rows:
            keys[pk] = self._unwrap(wrapped, key_id, "subject", pk)
        if len(keys) != len(wanted):
            raise KeyUnavailableError(
                f"gallery {self.describe()}: {len(wanted) - len(keys)} subject(s) have no data key"
            )
        return keys

    def _index(self, s: Session) -> bytes:
        """The gallery's index key (keyed tokens of content hashes), unwrapped once."""
        if self._index_key is None:
            row = s.scalars(select(DataKey).where(DataKey.purpose == "index")).one()
            self._index_key = self._unwrap(row.wrapped, row.master_key_id, "index", None)
        return self._index_key

    def _token(self, s: Session, content_hash: str) -> str:
        return _keys.content_token(self._index(s), content_hash)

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

    # -- transactions --------------------------------------------------------------------------

    @contextlib.contextmanager
    def _read(self, operation: str) -> Iterator[Session]:
        """A session for reads only; a database failure becomes one line naming ``operation``.

        Writes in it raise (see :class:`_ReadSession`): they belong in :meth:`_write`.
        """
        try:
            with self._read_sessions() as s:
                yield s
        except sa.exc.DBAPIError as exc:
            raise self._failure(operation, exc, tries=1, seconds=None) from exc

    def _write(self, operation: str, work: Callable[[Session], T]) -> T:
        """Run ``work(session)`` as one write transaction; return what it returns.

        The transaction begins as a writer (SQLite: ``BEGIN IMMEDIATE``, waiting for
        another booth's lock). When the database stays busy or the connection is lost
        before the commit, the whole transaction (``work`` included, from its first read)
        is rolled back and run again with exponential backoff, up to :attr:`write_tries`
        times and within :attr:`busy_timeout` seconds in all (each SQLite try waits only
        for what remains of it); it is atomic, so a rerun cannot store anything twice. A connection lost during the commit itself is not retried (the commit may
        have happened). The final failure is :class:`GalleryBusyError` or
        :class:`GalleryUnavailableError`: one line naming the gallery and ``operation``,
        without SQL or parameters; the driver's exception is its ``__cause__``.

        Errors that ``work`` raises itself (unknown subject, duplicate) pass unchanged.
        """
        started = time.monotonic()
        delay = _FIRST_BACKOFF_S
        for attempt in range(1, self.write_tries + 1):
            committing = False
            remaining = max(0.001, self.busy_timeout - (time.monotonic() - started))
            options = {"sqlite_immediate": True, "sqlite_busy_timeout": remaining}
            try:
                with self._write_sessions() as s:
                    s.begin()
                    connection = s.connection(execution_options=options)
                    if connection.dialect.name == "postgresql":  # the same bound on lock waits
                        connection.execute(
                            sa.text("SELECT set_config('lock_timeout', :ms, true)"),
                            {"ms": f"{max(1, round(1000 * remaining))}ms"},
                        )
                    result = work(s)
                    committing = True
                    s.commit()
                    return result
            except sa.exc.DBAPIError as exc:
                kind = _transient(exc)
                ambiguous = committing and kind == "unreachable"
                late = time.monotonic() - started + delay > self.busy_timeout
                if kind is None or ambiguous or late or attempt == self.write_tries:
                    seconds = time.monotonic() - started
                    error = self._failure(
                        operation, exc, tries=attempt, seconds=seconds, ambiguous=ambiguous
                    )
                    raise error from exc
            time.sleep(delay * random.uniform(0.5, 1.5))
            delay = min(2 * delay, _MAX_BACKOFF_S)
        raise AssertionError("unreachable")  # pragma: no cover

    def _failure(
        self, operation: str, exc, *, tries: int, seconds: float | None, ambiguous: bool = False
    ) -> GalleryUnavailableError:
        """The one-line error of a failed ``operation``: the gallery, what failed, no SQL."""
        where = f"gallery {self.describe()}"
        kind = _transient(exc)
        driver = driver_message(exc, self.url)
        if ambiguous:
            text = (
                f"{where}: the connection was lost while committing {operation}; it may or "
                f"may not be stored ({driver})"
            )
            return GalleryUnavailableError(_one_line(text))
        after = "" if seconds is None else f" after {tries} {'try' if tries == 1 else 'tries'}"
        after += "" if seconds is None else f" over {seconds:.0f} s"
        if kind == "busy":
            text = (
                f"{where} is busy: {operation} failed{after} (other booths held the database; "
                "nothing of it is stored, try again)"
            )
            return GalleryBusyError(_one_line(text))
        if kind == "unreachable":
            text = f"{where} cannot be reached: {operation} failed{after}: {driver}"
            return GalleryUnavailableError(_one_line(text))
        return GalleryUnavailableError(_one_line(f"{where}: {operation} failed: {driver}"))

    # -- shared reads -----------------------------------------------------------------------------

    @staticmethod
    def _subject_row(s: Session, subject_id: str, *, lock: bool = False) -> Subject:
        """The subject's row; ``lock`` (in a write) keeps it from being erased meanwhile.

        On PostgreSQL ``lock`` reads it ``FOR SHARE``, so a concurrent erasure waits for
        this transaction (SQLite's writers are serialised already).
        """
        query = select(Subject).where(Subject.external_id == subject_id)
        if lock:
            query = query.with_for_update(read=True)
        row = s.scalars(query).one_or_none()
        if row is None:
            raise UnknownSubjectError(f"no subject {subject_id!r} in the gallery")
        return row

    @staticmethod
    def _subject_ids(s: Session, subject_ids, *, lock: bool = False) -> dict[str, int]:
        """Row id of each external id; :class:`UnknownSubjectError` names the first unknown.

        ``lock`` as in :meth:`_subject_row`.
        """
        if not subject_ids:
            return {}
        query = select(Subject.external_id, Subject.id).where(
            Subject.external_id.in_(set(subject_ids))
        )
        if lock:
            query = query.with_for_update(read=True)
        ids = dict(s.execute(query).all())
        missing = [i for i in subject_ids if i not in ids]
        if missing:
            raise UnknownSubjectError(f"no subject {missing[0]!r} in the gallery")
        return ids
