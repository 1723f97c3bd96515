"""Failed-capture events keep their reason and source path sealed: in the file, after erasure, migrated."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from gallery_db import (
    Gallery,
    KeyUnavailableError,
    _keys,
    downgrade,
    head_revision,
    make_engine,
    upgrade,
)
from tests.gallery_db._helpers import capture

ALICE = "alice-5c1e"
LINKED_PATH = "inbox/alice_2026-12-24T09-15-02/"
LINKED_REASON = "too dark near the chin of alice_2026"
UNLINKED_PATH = "inbox/bob_walkin_2026-12-24T09-16-40/"
UNLINKED_REASON = "no face found for bob_walkin"
BOOTH = "booth-plain-7d2e"  # stays plain: shows that the raw bytes are read at all
SECRETS = (LINKED_PATH, LINKED_REASON, UNLINKED_PATH, UNLINKED_REASON)


def _record_both(g) -> tuple[int, int]:
    linked = g.record_failed_capture(
        LINKED_REASON, stage="ambient", source_path=LINKED_PATH, subject_id=ALICE, booth_id=BOOTH
    )
    unlinked = g.record_failed_capture(
        UNLINKED_REASON, stage="face", source_path=UNLINKED_PATH, subject_id="bob-not-enrolled"
    )
    return linked, unlinked


def _sqlite_bytes(path: Path) -> bytes:
    """The database file and its log, after the log was checkpointed into the file."""
    engine = sa.create_engine(f"sqlite:///{path}")
    with engine.connect() as c:
        c.exec_driver_sql("PRAGMA wal_checkpoint(FULL)").all()  # FULL keeps the -wal file
    engine.dispose()
    return b"".join(p.read_bytes() for p in sorted(path.parent.glob(path.name + "*")))


def _postgres_bytes(g) -> bytes:
    """Every row of every table and, where pageinspect is available, the raw heap pages."""
    dump = b""
    with g.engine.connect() as c:
        tables = c.execute(
            sa.text("SELECT tablename FROM pg_tables WHERE schemaname = current_schema()")
        ).scalars()
        tables = list(tables)
        for t in tables:
            for row in c.execute(sa.text(f'SELECT * FROM "{t}"')):
                dump += repr(tuple(row)).encode()
        try:
            c.execute(sa.text("CREATE EXTENSION IF NOT EXISTS pageinspect"))
            for t in tables:
                n = c.execute(sa.text(f"SELECT pg_relation_size('\"{t}\"') / 8192")).scalar()
                for page in range(int(n)):
                    dump += bytes(
                        c.execute(sa.text(f"SELECT get_raw_page('\"{t}\"', {page})")).scalar()
                    )
        except sa.exc.DBAPIError:
            pass
    return dump


def _stored_bytes(g, db_url: str) -> bytes:
    if db_url.startswith("sqlite"):
        return _sqlite_bytes(Path(sa.engine.make_url(db_url).database))
    return _postgres_bytes(g)


def test_reason_and_path_are_sealed_and_read_back(db_url, tmp_path):
    with Gallery(db_url, create=True, data_dir=tmp_path / "files") as g:
        g.enroll(ALICE, [capture(np.random.default_rng(0), "a")])
        linked, unlinked = _record_both(g)
        data = _stored_bytes(g, db_url)
        assert BOOTH.encode() in data  # the bytes searched are the stored ones
        for secret in SECRETS:
            assert secret.encode() not in data, secret
        a, b = g.event(linked), g.event(unlinked)
        assert (a.reason, a.source_path, a.subject_id, a.erased) == (
            LINKED_REASON,
            LINKED_PATH,
            ALICE,
            False,
        )
        assert (b.reason, b.source_path, b.subject_id, b.erased) == (
            UNLINKED_REASON,
            UNLINKED_PATH,
            None,
            False,
        )
        listed = {e.id: e for e in g.events(kind="failed_capture", limit=None)}
        assert listed[linked] == a and listed[unlinked] == b
        with g.engine.connect() as c:
            plain = c.execute(sa.text("SELECT reason, source_path, sealed_under FROM event")).all()
        assert sorted(tuple(r) for r in plain) == [(None, None, "events"), (None, None, "subject")]


def test_erasure_shreds_the_linked_event_and_keeps_the_unlinked_one(db_url, tmp_path):
    with Gallery(db_url, create=True, data_dir=tmp_path / "files") as g:
        rng = np.random.default_rng(1)
        g.enroll(ALICE, [capture(rng, "a")])
        g.enroll("keeper-1", [capture(rng, "k")])
        linked, unlinked = _record_both(g)
        with g.engine.connect() as c:
            alice_pk = c.execute(
                sa.text("SELECT id FROM subject WHERE external_id = :e"), {"e": ALICE}
            ).scalar_one()
            blob = bytes(
                c.execute(sa.text("SELECT sealed FROM event WHERE id = :i"), {"i": linked}).scalar()
            )
        report = g.delete_subject(ALICE)
        assert report.event_paths_cleared == 1
        a = g.event(linked)
        assert (a.reason, a.source_path, a.subject_id, a.erased) == (None, None, None, True)
        assert g.event(unlinked).source_path == UNLINKED_PATH
        # What a copy made before the erasure holds opens under no key the gallery keeps.
        with g._read("test") as s:
            keys = [g._events_key(s), g._index(s)]
            keys += list(g._subject_keys(s, [pk for pk in _subject_pks(s)]).values())
        for owner in (alice_pk, _keys.EVENTS_PURPOSE):
            for key in keys:
                with pytest.raises(KeyUnavailableError):
                    _keys.unseal(key, blob, _keys.event_aad(g.gallery_id, owner, linked), "e")


def _subject_pks(s):
    return s.execute(
        sa.text("SELECT subject_id FROM data_key WHERE subject_id IS NOT NULL")
    ).scalars()


def test_a_failed_capture_needs_the_master_key(tmp_path):
    path = tmp_path / "g.sqlite"
    with Gallery(path, create=True) as g:
        event_id = g.record_failed_capture(UNLINKED_REASON, source_path=UNLINKED_PATH)
        g.record_identification([], decision="unknown", threshold=0.5, capture_hash="ab12")
        kf = _keys.key_file(g.gallery_id)
    kf.rename(tmp_path / "elsewhere.key")
    with Gallery(path) as g:
        assert [e.kind for e in g.events(kind="identify")] == ["identify"]  # nothing sealed
        for call in (lambda: g.event(event_id), lambda: g.record_failed_capture("x")):
            with pytest.raises(KeyUnavailableError, match="no key file") as info:
                call()
            assert "\n" not in str(info.value)


def test_upgrade_seals_the_plain_events_of_revision_0004(db_url, tmp_path):
    """Downgrade to 0004 opens the events (plain columns again); upgrade seals them anew."""
    with Gallery(db_url, create=True, data_dir=tmp_path / "files") as g:
        g.enroll(ALICE, [capture(np.random.default_rng(2), "a")])
        linked, unlinked = _record_both(g)
        erased_later = g.record_failed_capture("x", subject_id=ALICE, source_path="p")
    engine = make_engine(db_url)
    try:
        assert downgrade(engine, "0004") == (head_revision(), "0004")
        with engine.connect() as c:
            rows = dict(
                (r[0], tuple(r[1:]))
                for r in c.execute(sa.text("SELECT id, reason, source_path FROM event"))
            )
            purposes = sorted(c.execute(sa.text("SELECT purpose FROM data_key")).scalars())
        assert rows[linked] == (LINKED_REASON, LINKED_PATH)
        assert rows[unlinked] == (UNLINKED_REASON, UNLINKED_PATH)
        assert purposes == ["index", "subject"]
        if db_url.startswith("sqlite"):
            assert LINKED_PATH.encode() in _sqlite_bytes(Path(engine.url.database))
        assert upgrade(engine) == ("0004", head_revision())
    finally:
        engine.dispose()
    with Gallery(db_url, data_dir=tmp_path / "files") as g:
        if not db_url.startswith("sqlite"):
            # The rows of before the upgrade stay in PostgreSQL's dead tuples (and its WAL)
            # until the table is rewritten: what the migration's notes tell the operator.
            with g.engine.connect().execution_options(isolation_level="AUTOCOMMIT") as c:
                c.exec_driver_sql("VACUUM FULL event")
        data = _stored_bytes(g, db_url)
        for secret in SECRETS:
            assert secret.encode() not in data, secret
        assert g.event(linked).source_path == LINKED_PATH
        assert g.event(unlinked).reason == UNLINKED_REASON
        g.delete_subject(ALICE)  # sealed by the migration under alice's key: shredded
        assert g.event(linked).erased and g.event(erased_later).source_path is None
        assert g.event(unlinked).source_path == UNLINKED_PATH
