"""The pass of schema revision 0005: seal the failed-capture events' reasons and source paths.

A failed capture's source path often names the person (``inbox/alice_2026.../``) and its
reason is free text. Revision 0005 gives the gallery an events key (a data key of no
subject, wrapped under the master key like the index key) and seals every stored reason
and source path, keyset-paged (bounded memory), inside the upgrade's transaction: under
the data key of the subject the event is linked to, so that erasing the subject shreds
them, else under the events key (see :mod:`gallery_db._keys`). The plain columns are set
to NULL. On SQLite the old row contents are overwritten (``secure_delete``) and, after
the commit, the write-ahead log is checkpointed and truncated when no reader holds it
(otherwise SQLite's own checkpoints move it later). On PostgreSQL the old row versions
stay in the table's dead tuples and in its WAL until the table is rewritten: run
``VACUUM FULL event`` after the upgrade (the tests check its heap pages after it).

Core SQL on table stubs, not the ORM models: a migration must keep working when the
models move on.
"""

from __future__ import annotations

import datetime as dt
import json

import sqlalchemy as sa

from gallery_db import _keys
from gallery_db._encryption_pass import Hooks, _data_key, tighten_sqlite_modes
from gallery_db._errors import KeyUnavailableError

_setting = sa.table("setting", sa.column("key", sa.String), sa.column("value", sa.JSON))
_event = sa.table(
    "event",
    sa.column("id", sa.Integer),
    sa.column("subject_id", sa.Integer),
    sa.column("reason", sa.Text),
    sa.column("source_path", sa.String),
    sa.column("sealed", sa.LargeBinary),
    sa.column("sealed_under", sa.String),
)

_CHUNK = 500


def _gallery_keys(connection, why: str) -> tuple[str, _keys.MasterKey]:
    """The gallery's id and master key; :class:`KeyUnavailableError` (one line) without it."""
    settings = dict(
        connection.execute(
            sa.select(_setting.c.key, _setting.c.value).where(
                _setting.c.key.in_([_keys.GALLERY_ID_SETTING, _keys.MASTER_KEY_ID_SETTING])
            )
        ).all()
    )
    gallery_id = settings[_keys.GALLERY_ID_SETTING]
    master, problem = _keys.resolve_master_key(
        gallery_id, settings.get(_keys.MASTER_KEY_ID_SETTING)
    )
    if master is None:
        raise KeyUnavailableError(f"cannot {why} without the gallery's master key: {problem}")
    return gallery_id, master


def _subject_key(connection, master, gallery_id: str, subject_pk: int) -> bytes:
    wrapped = connection.execute(
        sa.select(_data_key.c.wrapped).where(_data_key.c.subject_id == subject_pk)
    ).scalar_one()
    return _keys.unseal(
        master.key, wrapped, _keys.wrap_aad(gallery_id, "subject", subject_pk), "a data key"
    )


def _pages(connection, columns, condition):
    """Rows of ``event`` matching ``condition``, by id, ``_CHUNK`` at a time."""
    last = 0
    while True:
        rows = connection.execute(
            sa.select(_event.c.id, *columns)
            .where(condition, _event.c.id > last)
            .order_by(_event.c.id)
            .limit(_CHUNK)
        ).all()
        if not rows:
            return
        yield rows
        last = rows[-1][0]


def seal_events(connection, hooks: Hooks) -> int:
    """Create the events key and seal every plain reason and source path; how many events."""
    gallery_id, master = _gallery_keys(
        connection, "seal the failed-capture events' reasons and source paths"
    )
    events_key = _keys.new_data_key()
    connection.execute(
        sa.insert(_data_key).values(
            subject_id=None,
            purpose=_keys.EVENTS_PURPOSE,
            master_key_id=master.key_id,
            wrapped=_keys.seal(
                master.key, events_key, _keys.wrap_aad(gallery_id, _keys.EVENTS_PURPOSE, None)
            ),
            created_at=dt.datetime.now(dt.UTC),
        )
    )
    plain = sa.or_(_event.c.reason.is_not(None), _event.c.source_path.is_not(None))
    columns = (_event.c.subject_id, _event.c.reason, _event.c.source_path)
    n = 0
    for rows in _pages(connection, columns, plain):
        subject_keys = {
            pk: _subject_key(connection, master, gallery_id, pk)
            for pk in {r.subject_id for r in rows if r.subject_id is not None}
        }
        for event_id, subject_pk, reason, source_path in rows:
            if subject_pk is not None:
                key, owner, under = subject_keys[subject_pk], subject_pk, "subject"
            else:
                key, owner, under = events_key, _keys.EVENTS_PURPOSE, _keys.EVENTS_PURPOSE
            text = json.dumps({"reason": reason, "source_path": source_path})
            connection.execute(
                sa.update(_event)
                .where(_event.c.id == event_id)
                .values(
                    reason=None,
                    source_path=None,
                    sealed=_keys.seal(
                        key, text.encode(), _keys.event_aad(gallery_id, owner, event_id)
                    ),
                    sealed_under=under,
                )
            )
            n += 1
    tighten_sqlite_modes(connection)
    if connection.dialect.name == "sqlite" and n:
        hooks.after_commit.append(_checkpointer(connection.engine))
    return n


def _checkpointer(engine):
    """After the commit: move the log into the file and empty it, when no reader holds it."""

    def checkpoint() -> None:
        try:
            with engine.connect() as c:
                c.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)").all()
        except sa.exc.DBAPIError:
            pass  # busy: SQLite's automatic checkpoints move the log later (see module doc)

    return checkpoint


def open_events(connection) -> None:
    """Undo :func:`seal_events` (downgrade below 0005): needs the master key when any is sealed.

    Events of erased subjects stay without reason and source path.
    """
    sealed = sa.and_(
        _event.c.sealed.is_not(None),
        _event.c.sealed_under.in_(["subject", _keys.EVENTS_PURPOSE]),
    )
    if connection.execute(sa.select(_event.c.id).where(sealed).limit(1)).first() is not None:
        gallery_id, master = _gallery_keys(connection, "open the sealed events to downgrade")
        wrapped = connection.execute(
            sa.select(_data_key.c.wrapped).where(
                _data_key.c.purpose == _keys.EVENTS_PURPOSE, _data_key.c.subject_id.is_(None)
            )
        ).scalar_one()
        events_key = _keys.unseal(
            master.key,
            wrapped,
            _keys.wrap_aad(gallery_id, _keys.EVENTS_PURPOSE, None),
            "the events key",
        )
        columns = (_event.c.subject_id, _event.c.sealed, _event.c.sealed_under)
        for rows in _pages(connection, columns, sealed):
            for event_id, subject_pk, blob, under in rows:
                if under == "subject":
                    key, owner = (
                        _subject_key(connection, master, gallery_id, subject_pk),
                        subject_pk,
                    )
                else:
                    key, owner = events_key, _keys.EVENTS_PURPOSE
                plain = json.loads(
                    _keys.unseal(
                        key, blob, _keys.event_aad(gallery_id, owner, event_id), "an event"
                    )
                )
                connection.execute(
                    sa.update(_event)
                    .where(_event.c.id == event_id)
                    .values(reason=plain["reason"], source_path=plain["source_path"])
                )
    connection.execute(sa.delete(_data_key).where(_data_key.c.purpose == _keys.EVENTS_PURPOSE))
