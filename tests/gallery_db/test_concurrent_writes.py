"""Several booths writing to one gallery at once; busy, read-only and foreign databases; redaction.

Writes begin as writers (SQLite ``BEGIN IMMEDIATE``) and are retried when the database
stays busy, so booths that read before they write lose nothing. When a write finally
fails, the error is one line naming the gallery and the operation, never the SQL or its
parameters. No message shows a database password.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import multiprocessing
import os
import re
import sqlite3
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from gallery_db import (
    CaptureData,
    Gallery,
    GalleryBusyError,
    GalleryError,
    GalleryUnavailableError,
    TemplateData,
    describe_url,
    make_engine,
    redact,
    resolve_url,
)
from gallery_db._models import Setting
from tests.gallery_db import _writers
from tests.gallery_db._helpers import capture

BOOTHS, ROUNDS = 4, 6


def _check_stored(url: str, booths: int, rounds: int) -> None:
    with Gallery(url) as g:
        assert g.count_subjects() == booths * rounds
        stats = g.stats()
        assert stats.events == {"failed_capture": booths * rounds, "identify": booths * rounds}
        assert g.settings() == {f"booth{b}": rounds - 1 for b in range(booths)}
        identified = [e.capture_hash for e in g.events(kind="identify", limit=None)]
        assert len(set(identified)) == len(identified)  # none stored twice


def test_booths_in_threads_lose_no_write(db_url):
    Gallery(db_url, create=True).close()
    start = time.time() + 0.5
    with concurrent.futures.ThreadPoolExecutor(BOOTHS) as pool:
        futures = [pool.submit(_writers.run_booth, db_url, b, ROUNDS, start) for b in range(BOOTHS)]
        errors = [e for f in futures for e in f.result(timeout=120)]
    assert errors == []
    _check_stored(db_url, BOOTHS, ROUNDS)


def test_booths_in_processes_lose_no_write(db_url):
    Gallery(db_url, create=True).close()
    start = time.time() + 5.0  # after every process has imported what it needs
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(BOOTHS, mp_context=context) as pool:
        futures = [pool.submit(_writers.run_booth, db_url, b, ROUNDS, start) for b in range(BOOTHS)]
        errors = [e for f in futures for e in f.result(timeout=180)]
    assert errors == []
    _check_stored(db_url, BOOTHS, ROUNDS)


# -- a busy database ------------------------------------------------------------------------------


def _hold_write_lock(path: Path) -> sqlite3.Connection:
    """Another booth's connection holding the database's write lock."""
    holder = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    holder.execute("BEGIN IMMEDIATE")
    return holder


@pytest.fixture
def busy_gallery(tmp_path):
    path = tmp_path / "busy.sqlite"
    with Gallery(path, create=True, data_dir=tmp_path / "files") as g:
        g.enroll("alice-1970", [capture(np.random.default_rng(0), "alice")])
        g.store_calibration("rig-a", 2, {"coefficients": np.ones((4, 6))})
    g = Gallery(path, data_dir=tmp_path / "files", busy_timeout=0.2, write_tries=3)
    holder = _hold_write_lock(path)
    yield g, path
    holder.close()
    g.close()


SECRET_HASH = hashlib.sha256(b"bob's capture").hexdigest()

WRITES = {
    "enrolling a subject": lambda g: g.enroll(
        "bob-1980",
        [CaptureData(SECRET_HASH, "rig-a", [TemplateData("normals", "v1", np.ones(16, "f4"))])],
    ),
    "adding captures to a subject": lambda g: g.add_captures(
        "alice-1970",
        [CaptureData(SECRET_HASH, "rig-a", [TemplateData("normals", "v1", np.ones(16, "f4"))])],
    ),
    "recording an identification": lambda g: g.record_identification(
        [("alice-1970", 0.9)], decision="known", threshold=0.5, capture_hash=SECRET_HASH
    ),
    "recording a verification": lambda g: g.record_verification(
        "alice-1970", 0.9, decision="accept", threshold=0.5, capture_hash=SECRET_HASH
    ),
    "recording a failed capture": lambda g: g.record_failed_capture(
        "too dark", subject_id="alice-1970", capture_hash=SECRET_HASH
    ),
    "storing a setting": lambda g: g.set_setting("alice-1970", SECRET_HASH),
    "deleting a subject": lambda g: g.delete_subject("alice-1970"),
    "storing a calibration": lambda g: g.store_calibration(
        "rig-a", 2, {"coefficients": np.ones((4, 6))}
    ),
    "activating a calibration": lambda g: g.activate_calibration(1),
    "storing a model": lambda g: g.store_model("matcher", "cosine", "v1", {}),
    "deleting templates": lambda g: g.delete_templates("normals", "v1"),
}


@pytest.mark.parametrize("operation", sorted(WRITES))
def test_busy_write_fails_in_one_line_naming_the_operation(busy_gallery, operation):
    g, path = busy_gallery
    t0 = time.monotonic()
    with pytest.raises(GalleryBusyError) as info:
        WRITES[operation](g)
    assert time.monotonic() - t0 < 10
    message = str(info.value)
    assert re.fullmatch(
        re.escape(f"gallery sqlite:///{path} is busy: {operation} failed after ")
        + r"(1 try|[23] tries) over 0 s"
        + re.escape(" (other booths held the database; nothing of it is stored, try again)"),
        message,
    ), message
    for leak in ("SQL", "INSERT", "SELECT", "UPDATE", "DELETE", "parameters", "alice", "bob"):
        assert leak not in message
    assert SECRET_HASH not in message
    assert isinstance(info.value.__cause__, sa.exc.OperationalError)  # for --debug


def test_write_waits_for_a_lock_released_meanwhile(tmp_path):
    path = tmp_path / "g.sqlite"
    Gallery(path, create=True).close()
    holder = _hold_write_lock(path)
    releaser = threading.Timer(0.5, holder.rollback)
    releaser.start()
    try:
        with Gallery(path, busy_timeout=5.0) as g:
            t0 = time.monotonic()
            g.set_setting("k", 1)  # waits for the lock
            assert time.monotonic() - t0 >= 0.4
            assert g.setting("k") == 1
    finally:
        releaser.join()
        holder.close()


def _lost_race(gallery):
    """An error the database raises when a transaction lost a race (rolled back)."""
    if gallery.backend == "sqlite":
        orig = sqlite3.OperationalError("database is locked")
    else:
        import psycopg

        orig = psycopg.errors.DeadlockDetected("deadlock detected")
    return sa.exc.OperationalError("INSERT INTO capture ...", {"content_hash": "x"}, orig)


def test_retried_enrolment_is_stored_once(gallery, monkeypatch):
    original = type(gallery)._insert_captures
    calls = []

    def fail_once(self, s, subject, *rest):
        calls.append(subject.external_id)
        result = original(self, s, subject, *rest)  # rows flushed, then the race is lost
        if len(calls) == 1:
            raise _lost_race(gallery)
        return result

    monkeypatch.setattr(type(gallery), "_insert_captures", fail_once)
    rng = np.random.default_rng(1)
    enrolment = gallery.enroll("carol-1990", [capture(rng, "c1"), capture(rng, "c2")])
    assert calls == ["carol-1990", "carol-1990"]
    assert [s.subject_id for s in gallery.subjects()] == ["carol-1990"]
    assert gallery.stats().captures == 2 and len(enrolment.capture_ids) == 2
    assert len(gallery.templates("normals", "pca-lda-1")) == 2


def test_a_race_lost_every_time_fails_after_every_try_in_one_line(gallery, monkeypatch):
    def always_lose(self, s, subject, *rest):
        raise _lost_race(gallery)

    monkeypatch.setattr(type(gallery), "_insert_captures", always_lose)
    with pytest.raises(GalleryBusyError) as info:
        gallery.enroll("carol-1990", [capture(np.random.default_rng(1), "c1")])
    assert re.fullmatch(
        re.escape(f"gallery {gallery.describe()} is busy: enrolling a subject failed after 5 ")
        + r"tries over \d+ s \(other booths held the database; nothing of it is stored, try again\)",
        str(info.value),
    ), str(info.value)
    assert "INSERT" not in str(info.value) and "carol" not in str(info.value)
    assert gallery.count_subjects() == 0


def test_a_held_lock_fails_within_the_busy_timeout(db_url):
    """Another booth holds the subject (SQLite: the database lock; PostgreSQL: its row)."""
    with Gallery(db_url, create=True) as g:
        g.enroll("alice-1970", [capture(np.random.default_rng(0), "alice")])
    holder = sa.create_engine(db_url)
    with holder.connect() as connection, Gallery(db_url, busy_timeout=0.5) as g:
        if g.backend == "sqlite":
            connection.exec_driver_sql("BEGIN IMMEDIATE")
        else:
            connection.execute(sa.text("SELECT id FROM subject FOR UPDATE"))
        t0 = time.monotonic()
        with pytest.raises(GalleryBusyError, match="is busy: adding captures to a subject"):
            g.add_captures("alice-1970", [capture(np.random.default_rng(1), "alice-2")])
        assert 0.4 < time.monotonic() - t0 < 5
        connection.rollback()
        g.add_captures("alice-1970", [capture(np.random.default_rng(1), "alice-2")])
        assert len(g.captures("alice-1970")) == 2
    holder.dispose()


def test_a_write_in_a_read_session_is_refused(gallery):
    with pytest.raises(RuntimeError, match="write in a read session"):
        with gallery._read("reading") as s:
            s.add(Setting(key="k", value=1, updated_at=None))
            s.flush()
    with pytest.raises(RuntimeError, match="write in a read session"):
        with gallery._read("reading") as s:
            s.execute(sa.delete(Setting))


# -- read-only and foreign files --------------------------------------------------------------------


def _as_other_user(func):
    """Run ``func()`` where the gallery file is not writable: as 'nobody' when we are root.

    Root writes any file whatever its mode, so as root ``func`` runs in a forked child
    that has given up root; it returns ``func``'s result (a string) through a pipe.
    """
    if os.geteuid() != 0:
        return func()
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        try:
            os.setgid(65534)
            os.setuid(65534)
            out = func()
        except BaseException as exc:
            out = f"child raised {type(exc).__name__}: {exc}"
        os.write(write, out.encode())
        os._exit(0)
    os.close(write)
    with os.fdopen(read) as pipe:
        out = pipe.read()
    os.waitpid(pid, 0)
    return out


def test_read_only_gallery_file_gives_one_line(monkeypatch):
    # the other user has no key file of ours: the master key comes from the environment
    monkeypatch.setenv("FACEBOOTH_MASTER_KEY", "A" * 43 + "=")
    folder = Path(tempfile.mkdtemp(prefix="facebooth-ro-"))
    try:
        folder.chmod(0o777)  # the folder writable (the WAL index can be made), the file not
        path = folder / "g.sqlite"
        with Gallery(path, create=True) as g:
            g.enroll("alice-1970", [capture(np.random.default_rng(0), "alice")])
        path.chmod(0o444)

        def write():
            try:
                with Gallery(path) as g:
                    assert g.count_subjects() == 1  # it reads
                    WRITES["enrolling a subject"](g)
            except Exception as exc:
                return f"{type(exc).__name__}: {exc}"
            return "stored"

        out = _as_other_user(write)
        assert out == (
            f"GalleryUnavailableError: gallery sqlite:///{path}: enrolling a subject failed: "
            "attempt to write a readonly database"
        )
    finally:
        for p in folder.iterdir():
            p.unlink()
        folder.rmdir()


@pytest.mark.parametrize("create", [False, True])
@pytest.mark.parametrize("content", [b"not a database\n" * 10, b"\x89PNG\r\n\x1a\n" + bytes(200)])
def test_a_file_that_is_no_database_gives_one_line(tmp_path, content, create):
    path = tmp_path / "photo.sqlite"
    path.write_bytes(content)
    with pytest.raises(GalleryError) as info:
        Gallery(path, create=create)
    assert str(info.value) == (
        f"cannot use the gallery database at sqlite:///{path}: file is not a database"
    )
    assert path.read_bytes() == content


# -- passwords in messages --------------------------------------------------------------------------

PASSWORD = "Tr0ub4dor-x9"
MISTYPED = [
    f"postgresql://bob:{PASSWORD}@[::1/gallery",  # unclosed IPv6 bracket
    f"postgresql://bob:{PASSWORD}@127.0.0.1:54x2/gallery",  # port not a number
    f"postgresql:/bob:{PASSWORD}@127.0.0.1/gallery",  # one slash: taken as a file path
    f"postgresql//bob:{PASSWORD}@127.0.0.1/gallery",  # no colon: a file path
    f"bob:{PASSWORD}@127.0.0.1/gallery",  # no scheme: a file path
    f"postgresq://bob:{PASSWORD}@127.0.0.1/gallery",  # unknown backend
    f" postgresql://bob:{PASSWORD}@127.0.0.1/gallery",  # leading space
    f"postgresql://bob@127.0.0.1:1/gallery?password={PASSWORD}",  # in the query, refused
    f"postgresql://bob:p@{PASSWORD}@127.0.0.1:1/gallery",  # '@' in the password not %40
    f"postgresql://bob:{PASSWORD}@127.0.0.1:1/gallery",  # nothing listens (loopback)
    f"postgresql://bob:{PASSWORD}@127.0.0.1:1/gallery?connect_timeout=soon",  # bad option
    f"postgresql://bob:{PASSWORD}@127.0.0.1:1/gallery?sslmode=maybe",  # bad option
]


@pytest.mark.parametrize("url", MISTYPED)
def test_mistyped_url_is_never_echoed_with_its_password(url):
    with pytest.raises((ValueError, GalleryError)) as info:
        Gallery(url)
    message = str(info.value)
    assert PASSWORD not in message and PASSWORD[:8] not in message
    assert "\n" not in message
    assert "***" in message or "bob" not in message


def test_described_urls_hide_passwords():
    assert describe_url(f"postgresql://bob:{PASSWORD}@db.local:5432/g") == (
        "postgresql://bob:***@db.local:5432/g"
    )
    assert describe_url(f"postgresql://bob@db.local/g?sslmode=require&password={PASSWORD}") == (
        "postgresql://bob@db.local/g?password=***&sslmode=require"
    )
    assert redact(f"host=db password={PASSWORD} user=bob") == "host=db password=*** user=bob"
    shown = describe_url(resolve_url(f"bob:{PASSWORD}@db/g"))
    assert PASSWORD not in shown and shown.endswith("bob:***@db/g")
    engine = make_engine(f"postgresql://bob:{PASSWORD}@127.0.0.1:1/g")
    try:
        with pytest.raises(GalleryUnavailableError) as info:
            Gallery(engine.url)
        assert PASSWORD not in str(info.value) and PASSWORD not in repr(info.value)
    finally:
        engine.dispose()
