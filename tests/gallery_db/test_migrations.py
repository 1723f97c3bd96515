"""Schema migrations: upgrade from empty, revisions, refusing old or unknown schemas."""

from __future__ import annotations

import os

import numpy as np
import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from gallery_db import (
    Gallery,
    SchemaVersionError,
    current_revision,
    downgrade,
    head_revision,
    make_engine,
    resolve_url,
    revision_history,
    upgrade,
)
from gallery_db._models import Base
from tests.gallery_db._helpers import capture


def test_upgrade_from_empty_matches_the_models(db_url):
    engine = make_engine(db_url)
    try:
        assert current_revision(engine) is None
        before, after = upgrade(engine)
        assert (before, after) == (None, head_revision())
        with engine.connect() as connection:
            diff = compare_metadata(
                MigrationContext.configure(connection, opts={"compare_type": True}), Base.metadata
            )
        assert diff == []
        assert upgrade(engine) == (head_revision(), head_revision())  # idempotent
        assert downgrade(engine, "base")[1] is None
        assert "subject" not in sa.inspect(engine).get_table_names()
    finally:
        engine.dispose()


def test_history_is_linear():
    history = revision_history()
    assert [r for r, _ in history][-1] == head_revision()
    assert len({r for r, _ in history}) == len(history) >= 2


def test_the_scripts_head_read_without_alembic_is_alembics(tmp_path, monkeypatch):
    from gallery_db import _engine

    assert _engine._scripts_head() == head_revision()
    # two scripts on one parent are two heads: not read as one
    versions = tmp_path / "versions"
    versions.mkdir()
    for name, rev in (("a.py", "0001"), ("b.py", "0002"), ("c.py", "0003")):
        parent = "None" if rev == "0001" else '"0001"'
        (versions / name).write_text(f'revision: str = "{rev}"\ndown_revision = {parent}\n')
    monkeypatch.setattr(_engine, "_MIGRATIONS", tmp_path)
    assert _engine._scripts_head() is None
    (versions / "c.py").write_text('revision = "0003"\ndown_revision = "0002"\n')
    assert _engine._scripts_head() == "0003"


def test_old_schema_is_refused_then_upgraded_keeping_data(db_url, tmp_path):
    engine = make_engine(db_url)
    first = revision_history()[0][0]
    try:
        upgrade(engine, first)
        with engine.begin() as connection:
            connection.execute(
                sa.text(
                    "INSERT INTO subject (external_id, consent_at, created_at) "
                    "VALUES ('old-timer', :t, :t)"
                ),
                {"t": "2026-01-01 00:00:00"},
            )
    finally:
        engine.dispose()
    for create in (False, True):  # create= never migrates an existing schema
        with pytest.raises(
            SchemaVersionError,
            match=f"at schema revision '{first}' but this version of facebooth needs "
            f"'{head_revision()}'; run `facebooth db upgrade --db ",
        ):
            Gallery(db_url, create=create)
    engine = make_engine(db_url)
    try:
        assert upgrade(engine) == (first, head_revision())
    finally:
        engine.dispose()
    with Gallery(db_url, data_dir=tmp_path) as g:
        assert g.has_subject("old-timer")
        g.add_captures("old-timer", [capture(np.random.default_rng(0), "later", files={})])


def test_unknown_and_missing_schemas_are_refused(db_url):
    with pytest.raises(
        SchemaVersionError, match="has no facebooth schema; run `facebooth db upgrade"
    ):
        Gallery(db_url) if not db_url.startswith("sqlite") else _empty_sqlite_gallery(db_url)
    engine = make_engine(db_url)
    try:
        upgrade(engine)
        with engine.begin() as connection:
            connection.execute(sa.text("UPDATE alembic_version SET version_num = 'ffff9999'"))
        with pytest.raises(
            SchemaVersionError, match="'ffff9999', which this version .* does not know"
        ):
            Gallery(db_url)
        with pytest.raises(SchemaVersionError, match="does not know"):
            upgrade(engine)
    finally:
        engine.dispose()


def _empty_sqlite_gallery(db_url):
    # an existing SQLite file without tables (a missing file is tested separately)
    make_engine(db_url).dispose()
    engine = make_engine(db_url)
    with engine.begin() as connection:
        connection.execute(sa.text("CREATE TABLE unrelated (x INTEGER)"))
    engine.dispose()
    return Gallery(db_url)


def test_missing_sqlite_file_is_not_created(tmp_path):
    path = tmp_path / "none.sqlite"
    with pytest.raises(SchemaVersionError, match=f"no gallery database at {path}"):
        Gallery(str(path))
    assert not path.exists()
    with Gallery(str(path), create=True) as g:
        assert g.schema_revision == head_revision()
        assert g.data_dir == tmp_path / "none_files"
    assert path.exists()


def test_resolve_url(monkeypatch, tmp_path):
    monkeypatch.delenv("FACEBOOTH_DB", raising=False)
    assert resolve_url().database == "facebooth.sqlite"
    monkeypatch.setenv("FACEBOOTH_DB", str(tmp_path / "env.sqlite"))
    assert resolve_url().database == str(tmp_path / "env.sqlite")
    assert resolve_url("sqlite:///x.db").database == "x.db"
    assert resolve_url("postgresql://u:secret@h/db").drivername == "postgresql+psycopg"
    with pytest.raises(
        ValueError, match=r"db must be a SQLite or PostgreSQL URL .*got 'mysql://u:\*\*\*@h/db'"
    ):
        resolve_url("mysql://u:pw@h/db")


def test_sqlite_pragmas_and_real_transactions(tmp_path):
    with Gallery(tmp_path / "fk.sqlite", create=True) as g, g.engine.connect() as connection:
        assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        connection.rollback()
        with pytest.raises(sa.exc.IntegrityError, match="FOREIGN KEY"):
            with connection.begin():
                connection.exec_driver_sql(
                    "INSERT INTO template (capture_id, kind, version, dims, shape, data) "
                    "VALUES (999, 'k', 'v', 1, '[1]', x'00000000')"
                )
        # DDL is transactional too (SQLAlchemy emits BEGIN itself): rolled back here
        transaction = connection.begin()
        connection.exec_driver_sql("CREATE TABLE scratch (x INTEGER)")
        transaction.rollback()
        assert "scratch" not in sa.inspect(g.engine).get_table_names()


def test_unreachable_database_and_bad_revision(tmp_path):
    from gallery_db import GalleryError

    with pytest.raises(
        GalleryError, match=r"cannot use the gallery database at postgresql\+psycopg"
    ):
        Gallery("postgresql://nobody@127.0.0.1:1/none")
    engine = make_engine(tmp_path / "r.sqlite")
    try:
        with pytest.raises(ValueError, match="revision must be 'head' or one of '0001'"):
            upgrade(engine, "nonsense")
    finally:
        engine.dispose()


def _old_gallery(db_url) -> str:
    """The gallery at the revision before the head, with one subject; that revision."""
    previous = revision_history()[-2][0]
    engine = make_engine(db_url)
    try:
        upgrade(engine, previous)
        with engine.begin() as connection:
            connection.execute(
                sa.text(
                    "INSERT INTO subject (external_id, consent_at, created_at) "
                    "VALUES ('old-timer', :t, :t)"
                ),
                {"t": "2026-01-01 00:00:00"},
            )
    finally:
        engine.dispose()
    return previous


def _revision(db_url):
    engine = make_engine(db_url)
    try:
        return current_revision(engine)
    finally:
        engine.dispose()


def test_an_older_sqlite_gallery_is_upgraded_on_first_use_with_a_notice(tmp_path):
    import warnings

    from gallery_db import SchemaUpgradedWarning

    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    previous = _old_gallery(url)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with Gallery(url, migrate=True, data_dir=tmp_path / "files") as g:
            assert g.schema_revision == head_revision()
            assert g.has_subject("old-timer")
    notices = [w for w in caught if issubclass(w.category, SchemaUpgradedWarning)]
    assert len(notices) == 1
    text = str(notices[0].message)
    assert f"from revision {previous} to {head_revision()}" in text and "\n" not in text
    with warnings.catch_warnings(record=True) as caught:  # once only: now it is current
        warnings.simplefilter("always")
        Gallery(url, migrate=True).close()
    assert not [w for w in caught if issubclass(w.category, SchemaUpgradedWarning)]


def test_an_older_gallery_is_not_upgraded_when_read_only_or_shared(db_url, monkeypatch):
    previous = _old_gallery(db_url)
    if db_url.startswith("sqlite"):
        path = str(resolve_url(db_url).database)
        real_access = os.access
        monkeypatch.setattr(
            os, "access", lambda p, mode: False if str(p) == path else real_access(p, mode)
        )
        why = "read-only for this user"
    else:
        why = "PostgreSQL gallery is shared by several booths and is never upgraded"
    with pytest.raises(SchemaVersionError) as refused:
        Gallery(db_url, migrate=True)
    message = str(refused.value)
    assert "\n" not in message and why in message
    assert "run `facebooth db upgrade --db " in message
    assert _revision(db_url) == previous  # untouched
