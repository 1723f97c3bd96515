"""Alembic environment of the gallery.

Run programmatically by :func:`gallery_db._engine.upgrade`, which passes an open
connection in ``config.attributes["connection"]``. Run from the ``alembic`` command line
(``alembic -c gallery_db/alembic.ini upgrade head``), the database is ``sqlalchemy.url``
of the ini file, else ``FACEBOOTH_DB``, else ``./facebooth.sqlite``.
"""

from __future__ import annotations

from alembic import context

from gallery_db._engine import make_engine
from gallery_db._models import Base

target_metadata = Base.metadata


def _run(connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=connection.dialect.name == "sqlite",
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = context.config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    from gallery_db._engine import _run_hooks

    engine = make_engine(context.config.get_main_option("sqlalchemy.url") or None)
    try:
        try:
            with engine.connect() as connection:
                _run(connection)
                connection.commit()
        except BaseException:
            _run_hooks(context.config, "on_rollback")
            raise
        _run_hooks(context.config, "after_commit")
    finally:
        engine.dispose()


if context.is_offline_mode():
    raise RuntimeError("the gallery's migrations run online only (give a database)")
run_migrations_online()
