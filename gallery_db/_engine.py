"""Engines from URLs, and the schema revision: Alembic run from the installed package.

The gallery is a SQLite file by default (``--db`` or ``FACEBOOTH_DB``, else
``./facebooth.sqlite``) or a PostgreSQL database (``postgresql+psycopg://user@host/db``).
A plain path without ``://`` names a SQLite file. Code refuses a database whose schema is
not the revision it was written for, and says to run ``facebooth db upgrade``.
"""

from __future__ import annotations

import ast
import contextlib
import functools
import math
import os
import re
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import URL, Engine, make_url
from sqlalchemy.pool import StaticPool

from gallery_db._errors import GalleryError, GalleryUnavailableError, SchemaVersionError

DEFAULT_DB = "facebooth.sqlite"
"""The SQLite file used when neither ``--db`` nor ``FACEBOOTH_DB`` names a database."""

_MIGRATIONS = Path(__file__).resolve().parent / "migrations"


def resolve_url(url: str | os.PathLike | URL | None = None) -> URL:
    """The database URL to use: ``url``, else ``FACEBOOTH_DB``, else ``./facebooth.sqlite``.

    A string without ``://`` is taken as the path of a SQLite file; ``postgresql://`` and
    ``postgres://`` URLs without a driver use psycopg (version 3).
    """
    if url is None:
        url = os.environ.get("FACEBOOTH_DB") or DEFAULT_DB
    if isinstance(url, os.PathLike):
        url = os.fspath(url)
    if isinstance(url, str):
        _check_url_text(url)
    if isinstance(url, URL):
        parsed = url
    elif not isinstance(url, str):
        raise ValueError(f"db must be a URL, a path or None; got {type(url).__name__}")
    elif "://" not in url:
        parsed = URL.create("sqlite", database=str(Path(url).expanduser()))
    else:
        try:
            parsed = make_url(url)
        except (sa.exc.ArgumentError, ValueError):  # ValueError: a port that is no number
            raise ValueError(
                f"db must be a database URL or a SQLite file path; got {redact(url)!r}"
            ) from None  # the parser's message repeats the URL with its password
        if parsed.host is not None and "@" in parsed.host:
            raise ValueError(
                "db: a '@' in the password must be written %40 (percent-encoded); "
                f"got {describe_url(parsed)!r}"
            )
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    backend = parsed.get_backend_name()
    if backend not in ("sqlite", "postgresql"):
        raise ValueError(
            f"db must be a SQLite or PostgreSQL URL (sqlite:///PATH, postgresql+psycopg://...); "
            f"got {describe_url(parsed)!r}"
        )
    return parsed


MAX_URL_LENGTH = 4096
"""Longest database URL or path read: Linux's PATH_MAX (a longer SQLite path cannot be
opened), far more than any PostgreSQL URL needs; a longer one is refused before it is
parsed, resolved or echoed."""


def _check_url_text(url: str) -> None:
    """Refuse a given URL that is empty, holds a NUL or is too long, in one line.

    An empty ``--db ""`` (an unset shell variable) is not taken as "the default": that
    would create ``./facebooth.sqlite`` wherever the command runs.
    """
    if not url.strip():
        raise ValueError(
            f"db must be a SQLite file path or a database URL; got {url!r} (leave it out to "
            f"use $FACEBOOTH_DB, else ./{DEFAULT_DB})"
        )
    if "\x00" in url:
        raise ValueError(
            "db must be a SQLite file path or a database URL; it holds a NUL character"
        )
    if len(url) > MAX_URL_LENGTH:
        raise ValueError(
            f"db must be at most {MAX_URL_LENGTH} characters; got {len(url)} "
            f"(starting {redact(url[:40])!r})"
        )


CONNECT_TIMEOUT_S = 3
"""PostgreSQL: seconds to establish a connection unless the URL sets ``connect_timeout``.
A server on the booth's network answers in milliseconds; without a bound, libpq waits for
a server that accepted the connection but never answers for ever. (libpq advises no
less than 2 s.)"""


# ``user:password@`` wherever it stands in a text (a URL, a mistyped URL taken as a SQLite
# path, a driver's message): the password runs to the last ``@`` before a ``/``, a quote or
# a space, so an unescaped ``@`` inside it is hidden too.
_USER_PASSWORD = re.compile(
    r"(?P<user>(?:^|(?<=[/\s'\"(]))[^/\s:@'\"(]*):(?P<password>[^\s/'\"]*)@"
)
# ``password=...`` in a query string or a libpq connection string.
_PASSWORD_PARAMETER = re.compile(r"(?i)(?P<key>\b(?:ssl)?password\s*=\s*)(?P<value>[^&\s'\"]*)")
_SECRET_QUERY_KEYS = ("password", "sslpassword")


def redact(text: str, url: URL | None = None) -> str:
    """``text`` with every password it may hold replaced by ``***``, for messages.

    Hides ``user:password@`` and ``password=...`` wherever they stand (also in a mistyped
    URL that was taken as a file path, or in a driver's message), and every occurrence of
    the password and secret query values of ``url`` (of three characters or more: a
    shorter one would blank out letters of the text, and is no secret anyway).
    """
    text = _USER_PASSWORD.sub(lambda m: f"{m['user']}:***@", str(text))
    text = _PASSWORD_PARAMETER.sub(lambda m: f"{m['key']}***", text)
    if url is not None:
        secrets = [url.password] if url.password else []
        for key in _SECRET_QUERY_KEYS:
            value = url.query.get(key)
            secrets += [value] if isinstance(value, str) else list(value or ())
        for secret in sorted({str(s) for s in secrets if len(str(s)) >= 3}, key=len, reverse=True):
            text = text.replace(secret, "***")
    return text


def describe_url(url: str | URL) -> str:
    """The URL as text with any password hidden (also in its query), for messages.

    A SQLite URL is shown with its path as it is (not percent-encoded), so that the text
    can be passed back as ``--db``.
    """
    if isinstance(url, str):
        try:
            url = make_url(url)
        except (sa.exc.ArgumentError, ValueError):
            return redact(url)
    if url.get_backend_name() == "sqlite":
        return redact(f"{url.drivername}:///{url.database or ''}")
    query = {k: ("***" if k in _SECRET_QUERY_KEYS else v) for k, v in url.query.items()}
    shown = url.set(query=query).render_as_string(hide_password=True)
    return redact(shown.replace("%2A%2A%2A", "***"))


def sqlite_path(url: URL) -> Path | None:
    """The file of a SQLite URL, or None for an in-memory database or another backend."""
    if url.get_backend_name() != "sqlite" or url.database in (None, "", ":memory:"):
        return None
    return Path(url.database)


BUSY_TIMEOUT_S = 30.0
"""How long a SQLite write waits for another connection's write lock, per try."""


def make_engine(
    url: str | URL | None = None, *, must_exist: bool = False, busy_timeout: float = BUSY_TIMEOUT_S
) -> Engine:
    """Create an engine for ``url`` (see :func:`resolve_url`).

    SQLite engines switch foreign keys on for every connection and let SQLAlchemy emit
    ``BEGIN`` itself, so that schema changes and enrolments are real transactions; a
    connection with the execution option ``sqlite_immediate`` begins as a writer.

    Parameters
    ----------
    url : str or sqlalchemy.engine.URL, optional
        The database; default ``FACEBOOTH_DB`` or ``./facebooth.sqlite``.
    must_exist : bool
        Refuse a SQLite URL whose file does not exist (instead of creating an empty one).
    busy_timeout : float
        SQLite: seconds a transaction waits for the database lock held by another
        connection before it fails as busy (default 30). :class:`gallery_db.Gallery`
        retries a busy write within this time, not beyond it.
    """
    if (
        isinstance(busy_timeout, bool)
        or not isinstance(busy_timeout, int | float)
        or not math.isfinite(busy_timeout)
        or busy_timeout <= 0
    ):
        raise ValueError(f"busy_timeout must be a positive number of seconds; got {busy_timeout!r}")
    url = resolve_url(url)
    if url.get_backend_name() == "sqlite":
        path = sqlite_path(url)
        if path is not None:
            shown = redact(str(path))
            if must_exist and not path.exists():
                raise SchemaVersionError(
                    f"no gallery database at {shown}; create it with "
                    f"`facebooth db upgrade --db {describe_url(url)}`"
                )
            if not path.parent.exists():
                raise GalleryError(
                    f"cannot create the gallery database {shown}: no folder "
                    f"{redact(str(path.parent))}"
                )
            if not path.exists():
                _create_private(path)
            engine = sa.create_engine(url, connect_args={"timeout": float(busy_timeout)})
        else:
            engine = sa.create_engine(url, poolclass=StaticPool)
        sa.event.listen(engine, "connect", _sqlite_on_connect)
        sa.event.listen(engine, "begin", functools.partial(_sqlite_on_begin, busy_timeout))
        return engine
    connect_args = {} if "connect_timeout" in url.query else {"connect_timeout": CONNECT_TIMEOUT_S}
    return sa.create_engine(url, pool_pre_ping=True, connect_args=connect_args)


def _create_private(path: Path) -> None:
    """Create an empty SQLite file 0600 before SQLite opens it.

    SQLite gives the write-ahead log and shared-memory files the main file's mode, so
    this keeps all three private to the owner. Another process creating it at the same
    moment is fine (an empty file is a valid empty database).
    """
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return
    except OSError as exc:
        raise GalleryError(
            f"cannot create the gallery database {redact(str(path))}: {exc.strerror or exc}"
        ) from None
    os.fchmod(fd, 0o600)  # whatever the umask
    os.close(fd)


def driver_message(exc: BaseException, url: URL | None = None) -> str:
    """The first line of the database driver's message in ``exc``, passwords hidden.

    The driver's own text (``database is locked``, ``connection refused``) without the
    SQL statement and parameters that SQLAlchemy appends to its exceptions.
    """
    orig = getattr(exc, "orig", None) or exc
    lines = str(orig).strip().splitlines()
    return redact(lines[0], url) if lines else type(orig).__name__


@contextlib.contextmanager
def connection_errors(url):
    """Turn a failure to reach or read the database into a one-line :class:`GalleryError`.

    Any driver error (cannot connect, not a database file, a bad connection option) gives
    :class:`GalleryUnavailableError` naming the database (password hidden) and the
    driver's first line, never the SQL.
    """
    try:
        yield
    except sa.exc.DBAPIError as exc:
        parsed = url if isinstance(url, URL) else None
        raise GalleryUnavailableError(
            f"cannot use the gallery database at {describe_url(url)}: {driver_message(exc, parsed)}"
        ) from exc


def _sqlite_on_connect(dbapi_connection, connection_record):
    dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN (see _sqlite_on_begin)
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA foreign_keys=ON")
    # Write-ahead log: readers (identify at one booth) do not block a writer (enrol at
    # another), and a commit costs one sync instead of two. Kept in the file.
    cursor.execute("PRAGMA journal_mode=WAL")
    # Deleted rows are overwritten with zeros, so an erased subject does not linger in
    # free pages of the file (see Gallery.delete_subject, which also checkpoints the log).
    cursor.execute("PRAGMA secure_delete=ON")
    cursor.close()


def _sqlite_on_begin(busy_timeout, connection):
    # With the execution option ``sqlite_immediate`` the transaction takes the write lock
    # at once (waiting up to the busy timeout), so one that reads before it writes cannot
    # fail with "database is locked" when another writer commits in between. The option
    # ``sqlite_busy_timeout`` (seconds) shortens the wait of this transaction: a retried
    # write waits only for what remains of its time (see Store._write).
    options = connection.get_execution_options()
    timeout = options.get("sqlite_busy_timeout", busy_timeout)
    connection.exec_driver_sql(f"PRAGMA busy_timeout = {max(1, round(1000 * timeout))}")
    connection.exec_driver_sql("BEGIN IMMEDIATE" if options.get("sqlite_immediate") else "BEGIN")


@contextlib.contextmanager
def _migration(engine: Engine):
    """A transaction for a schema change, begun as the only writer.

    SQLite: ``BEGIN IMMEDIATE`` (two booths creating one gallery at once take turns, the
    second finds the schema done). PostgreSQL: a transaction-level advisory lock, so two
    concurrent upgrades do not both create the tables.
    """
    with engine.connect().execution_options(sqlite_immediate=True) as connection:
        with connection.begin():
            if connection.dialect.name == "postgresql":
                connection.execute(
                    sa.text("SELECT pg_advisory_xact_lock(:key)"), {"key": _MIGRATION_LOCK}
                )
            yield connection


_MIGRATION_LOCK = int.from_bytes(b"fbschema", "big", signed=True)


def _alembic_config(connection=None):
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(_MIGRATIONS))
    if connection is not None:
        config.attributes["connection"] = connection
    return config


def _script():
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(_alembic_config())


def head_revision() -> str:
    """The schema revision this code reads and writes."""
    return _script().get_current_head()


def revision_history() -> list[tuple[str, str]]:
    """``(revision, message)`` of every migration, oldest first."""
    revisions = list(_script().walk_revisions())
    return [(r.revision, r.doc or "") for r in reversed(revisions)]


def current_revision(engine: Engine) -> str | None:
    """The schema revision of the database, or None when it has none (empty database)."""
    from alembic.runtime.migration import MigrationContext

    with connection_errors(engine.url), engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def upgrade(engine: Engine, revision: str = "head") -> tuple[str | None, str | None]:
    """Migrate the database's schema to ``revision``; return ``(before, after)``.

    The whole upgrade runs in one transaction on both backends (SQLite and PostgreSQL
    have transactional DDL), so a failed migration leaves the database as it was.
    """
    from alembic import command
    from alembic.runtime.migration import MigrationContext

    before = current_revision(engine)
    known = {r for r, _ in revision_history()}
    if before is not None and before not in known:
        raise SchemaVersionError(
            f"the database at {describe_url(engine.url)} is at schema revision {before!r}, "
            "which this version of facebooth does not know (is it newer?)"
        )
    from alembic.util import CommandError

    if revision != "head" and revision not in known:
        raise ValueError(
            f"revision must be 'head' or one of {', '.join(repr(r) for r in sorted(known))}; "
            f"got {revision!r}"
        )
    config = None
    try:
        with connection_errors(engine.url), _migration(engine) as connection:
            # read again under the lock: another process may have upgraded meanwhile
            before = MigrationContext.configure(connection).get_current_revision()
            config = _alembic_config(connection)
            try:
                command.upgrade(config, revision)
            except CommandError as exc:  # e.g. a target below the current revision
                raise SchemaVersionError(f"cannot upgrade to {revision!r}: {exc}") from exc
    except BaseException:
        _run_hooks(config, "on_rollback")
        raise
    _run_hooks(config, "after_commit")
    return before, current_revision(engine)


def _run_hooks(config, which: str) -> None:
    """Run what a migration left to do after its transaction (see :mod:`gallery_db._encryption_pass`).

    ``after_commit``: stored files sealed into new files replace the plaintext ones, and
    each notice (a key file created) is issued as a :class:`KeyFileCreatedWarning`.
    ``on_rollback``: those new files and any key file created are removed again.
    """
    if config is None or "facebooth_hooks" not in config.attributes:
        return
    import warnings

    from gallery_db._keys import KeyFileCreatedWarning

    hooks = config.attributes["facebooth_hooks"]
    errors = []
    for action in getattr(hooks, which):
        try:
            action()
        except OSError as exc:
            errors.append(exc)
    if which == "after_commit":
        for notice in hooks.warnings:
            warnings.warn(KeyFileCreatedWarning(notice), stacklevel=3)
        if errors:
            raise GalleryError(
                f"the schema is upgraded but {len(errors)} sealed stored file(s) could not "
                f"replace their plaintext ones: {errors[0]}"
            )


def downgrade(engine: Engine, revision: str) -> tuple[str | None, str | None]:
    """Migrate the database's schema down to ``revision`` (``"base"`` drops every table)."""
    from alembic import command

    before = current_revision(engine)
    config = None
    try:
        with connection_errors(engine.url), _migration(engine) as connection:
            config = _alembic_config(connection)
            command.downgrade(config, revision)
    except BaseException:
        _run_hooks(config, "on_rollback")
        raise
    _run_hooks(config, "after_commit")
    return before, current_revision(engine)


def is_empty(engine: Engine) -> bool:
    """True when the database holds no tables at all."""
    with connection_errors(engine.url):
        return not sa.inspect(engine).get_table_names()


def _scripts_head() -> str | None:
    """The head revision named by the migration scripts, read without importing alembic.

    Alembic takes a script's ``revision`` and ``down_revision`` from its module; these
    are literal assignments in ours, read here from the source. Importing alembic costs
    every command that opens a gallery a tenth of a second or more; a gallery at the
    code's head (the usual case) needs none of it. None when the scripts do not name
    exactly one head (alembic then says what is wrong).
    """
    revisions, parents = set(), set()
    for path in (_MIGRATIONS / "versions").glob("*.py"):
        found = {}
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            target = (
                node.targets[0] if isinstance(node, ast.Assign) else getattr(node, "target", None)
            )
            if isinstance(target, ast.Name) and target.id in ("revision", "down_revision"):
                found[target.id] = ast.literal_eval(node.value)
        if not isinstance(found.get("revision"), str):
            return None
        revisions.add(found["revision"])
        down = found.get("down_revision")
        parents.update(down if isinstance(down, tuple | list) else [down])
    heads = revisions - parents
    return heads.pop() if len(heads) == 1 else None


def _stored_revision(engine: Engine) -> str | None:
    """The revision in alembic's version table, by one query (None: no single one)."""
    with connection_errors(engine.url), engine.connect() as connection:
        if not sa.inspect(connection).has_table("alembic_version"):
            return None
        rows = connection.execute(sa.text("SELECT version_num FROM alembic_version")).all()
    return rows[0][0] if len(rows) == 1 else None


def check_schema(engine: Engine) -> str:
    """Return the database's revision when it is the code's; raise :class:`SchemaVersionError` otherwise."""
    head = _scripts_head()
    if head is not None and _stored_revision(engine) == head:
        return head
    current = current_revision(engine)
    head = head_revision()
    where = describe_url(engine.url)
    if current == head:
        return current
    if current is None:
        raise SchemaVersionError(
            f"the database at {where} has no facebooth schema; "
            f"run `facebooth db upgrade --db {where}`"
        )
    known = [r for r, _ in revision_history()]
    if current in known:
        raise SchemaVersionError(
            f"the database at {where} is at schema revision {current!r} but this version of "
            f"facebooth needs {head!r}; run `facebooth db upgrade --db {where}`"
        )
    raise SchemaVersionError(
        f"the database at {where} is at schema revision {current!r}, which this version of "
        f"facebooth (schema {head!r}) does not know (is it newer?)"
    )


class SchemaUpgradedWarning(UserWarning):
    """A gallery's schema was upgraded when it was opened (see :func:`open_schema`).

    Library code does not print: the command line shows this warning's message as one
    line on stderr; other callers see it as a normal Python warning.
    """


def open_schema(engine: Engine, *, create: bool = False, migrate: bool = False) -> str:
    """Bring the database to the code's schema where that is allowed; return its revision.

    Parameters
    ----------
    engine : Engine
    create : bool
        Give an empty database the current schema.
    migrate : bool
        Upgrade a SQLite gallery at an older revision to the code's, under the database's write lock, and warn
        (:class:`SchemaUpgradedWarning`) once it is done. A read-only SQLite file and a
        PostgreSQL gallery are refused instead, with the command that upgrades them.

    Raises
    ------
    SchemaVersionError
        The database is not at the code's revision and may not be brought there: one
        line naming ``facebooth db upgrade --db URL`` (and why it was not done here).
    """
    current = current_revision(engine)
    head = head_revision()
    if current == head:
        return current
    if current is None:
        if create and is_empty(engine):
            upgrade(engine)
        return check_schema(engine)
    if migrate and current in {r for r, _ in revision_history()}:
        refusal = _why_not_migrated(engine)
        if refusal is not None:
            try:
                check_schema(engine)
            except SchemaVersionError as exc:
                raise SchemaVersionError(f"{exc} ({refusal})") from None
        before, after = upgrade(engine)
        if before != after:
            import warnings

            warnings.warn(
                SchemaUpgradedWarning(
                    f"gallery {describe_url(engine.url)}: schema upgraded from revision "
                    f"{before} to {after} (as `facebooth db upgrade` does)"
                ),
                stacklevel=2,
            )
    return check_schema(engine)


def _why_not_migrated(engine: Engine) -> str | None:
    """Why an older schema is not upgraded on opening (one clause), or None when it may be.

    A SQLite gallery lives on one machine (SQLite's locks and write-ahead log do not work
    over a network share), so the booths that use it run this facebooth and take turns at
    its write lock: upgrading it on first use, under that lock, is what its operator would
    do by hand, and the notice says it was done. A PostgreSQL gallery is shared by booths
    on several machines, which may still run the facebooth that wrote it: an unattended
    booth upgrading it behind their backs would lock them all out (an older facebooth
    refuses a newer schema) in the middle of the day. Its operator upgrades it, once,
    after updating the booths.
    """
    if engine.dialect.name != "sqlite":
        return (
            "a PostgreSQL gallery is shared by several booths and is never upgraded "
            "automatically: update every booth's facebooth, then upgrade it once"
        )
    path = sqlite_path(engine.url)
    if engine.url.query.get("mode") == "ro":
        return "it is opened read-only"
    if path is not None and not (os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)):
        return f"{redact(str(path))} or its folder is read-only for this user"
    return None
