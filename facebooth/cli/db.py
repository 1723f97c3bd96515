"""``facebooth db upgrade | current | history``: the gallery database's schema.

``upgrade`` creates the schema of a new database (a SQLite file is created, 0600) or
migrates an older one to this version's revision, in one transaction. Migrating a
gallery from before revision 0004 encrypts it: it gets a master key (from
``FACEBOOTH_MASTER_KEY``, else a new key file, named on stderr) and every template,
name, capture hash, source path and stored file is sealed. ``current`` says at which
revision a database is, without changing it.
"""

from __future__ import annotations

from facebooth._command import emit
from facebooth.cli._db import add_action


def register(subparsers) -> None:
    parser = subparsers.add_parser("db", help="gallery database schema (upgrade, current)")
    sub = parser.add_subparsers(dest="db_command", metavar="ACTION", required=True)

    up = add_action(
        sub,
        "upgrade",
        help="create or migrate the schema to this version's revision",
        func=run_upgrade,
    )
    up.add_argument(
        "--revision", default="head", help="target revision (default: head, the newest)"
    )
    add_action(sub, "current", help="show the database's schema revision", func=run_current)
    add_action(
        sub,
        "history",
        help="list the schema revisions this version knows",
        func=run_history,
        db=False,
    )


def run_upgrade(args):
    from facebooth.cli._db import key_notices
    from gallery_db import describe_url, make_engine, upgrade

    engine = make_engine(args.db)
    try:
        with key_notices():  # a key file created for the gallery: where, back it up
            before, after = upgrade(engine, args.revision)
    finally:
        engine.dispose()
    where = describe_url(engine.url)
    if before == after:
        summary = f"{where}: already at schema revision {after}"
    else:
        summary = f"{where}: upgraded from {before or 'an empty database'} to revision {after}"
    emit(args, {"url": where, "from": before, "to": after, "changed": before != after}, summary)


def run_current(args):
    from gallery_db import current_revision, describe_url, head_revision, make_engine

    engine = make_engine(args.db, must_exist=True)
    try:
        current = current_revision(engine)
    finally:
        engine.dispose()
    head = head_revision()
    where = describe_url(engine.url)
    if current == head:
        state = "up to date"
    elif current is None:
        state = "no schema; run `facebooth db upgrade`"
    else:
        state = f"this version needs {head}; run `facebooth db upgrade`"
    payload = {"url": where, "revision": current, "head": head, "up_to_date": current == head}
    emit(args, payload, f"{where}: revision {current or 'none'} ({state})")


def run_history(args):
    from gallery_db import head_revision, revision_history

    history = revision_history()
    head = head_revision()
    lines = [
        f"{rev}{' (head)' if rev == head else ''}  {doc.splitlines()[0] if doc else ''}"
        for rev, doc in history
    ]
    emit(
        args,
        {"head": head, "revisions": [{"revision": r, "message": d} for r, d in history]},
        "\n".join(lines),
    )
