"""Gallery fixtures (used by tests/gallery_db and the command tests): every test runs against SQLite and against a real PostgreSQL server.

PostgreSQL comes from ``FACEBOOTH_TEST_POSTGRES_URL`` (``.ci/postgres.sh start`` makes
one); each test gets a fresh schema of its own, dropped afterwards. Without the variable
the PostgreSQL runs are skipped, unless ``FACEBOOTH_REQUIRE_POSTGRES=1`` (CI), where they
fail.
"""

from __future__ import annotations

import os
import uuid

import pytest
import sqlalchemy as sa

from gallery_db import Gallery

BACKENDS = ("sqlite", pytest.param("postgres", marks=pytest.mark.postgres))


@pytest.fixture(scope="session")
def _postgres_admin():
    url = os.environ.get("FACEBOOTH_TEST_POSTGRES_URL")
    if not url:
        if os.environ.get("FACEBOOTH_REQUIRE_POSTGRES") == "1":
            pytest.fail(
                "FACEBOOTH_REQUIRE_POSTGRES=1 but FACEBOOTH_TEST_POSTGRES_URL is not set "
                "(start a server with .ci/postgres.sh start)"
            )
        pytest.skip("no PostgreSQL server: set FACEBOOTH_TEST_POSTGRES_URL (.ci/postgres.sh start)")
    engine = sa.create_engine(url, isolation_level="AUTOCOMMIT")
    try:
        with engine.connect() as connection:
            connection.exec_driver_sql("SELECT 1")
    except sa.exc.OperationalError as exc:
        pytest.fail(f"FACEBOOTH_TEST_POSTGRES_URL={url} does not answer: {exc.orig}")
    yield engine
    engine.dispose()


@pytest.fixture(params=BACKENDS)
def db_url(request, tmp_path):
    """An empty database URL of each backend (a fresh SQLite file; a fresh PostgreSQL schema)."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'gallery.sqlite'}"
        return
    admin = request.getfixturevalue("_postgres_admin")
    schema = f"test_{uuid.uuid4().hex[:16]}"
    with admin.connect() as connection:
        connection.exec_driver_sql(f'CREATE SCHEMA "{schema}"')
    url = admin.url.update_query_dict({"options": f"-csearch_path={schema}"})
    yield url.render_as_string(hide_password=False)
    with admin.connect() as connection:
        connection.exec_driver_sql(f'DROP SCHEMA "{schema}" CASCADE')


@pytest.fixture
def gallery(db_url, tmp_path):
    """A gallery at the current schema on each backend, with a data folder in ``tmp_path``."""
    g = Gallery(db_url, create=True, data_dir=tmp_path / "files")
    yield g
    g.close()
