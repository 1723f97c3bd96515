"""The ``--db`` option and opening the gallery it names, shared by the commands that use it."""

from __future__ import annotations

import contextlib
import sys
import warnings

from facebooth._command import add_command, add_json_flag


def add_db_flag(parser) -> None:
    """Add ``--db URL`` (default: ``FACEBOOTH_DB``, else ``./facebooth.sqlite``)."""
    parser.add_argument(
        "--db",
        metavar="URL",
        default=None,
        help="gallery database: a SQLite file or sqlite:///PATH, or postgresql+psycopg://... "
        "(default: $FACEBOOTH_DB, else ./facebooth.sqlite)",
    )


def add_action(subparsers, name: str, *, help: str, func, db: bool = True):
    """An action of a command group (``gallery``, ``db``) with ``--db`` and ``--json``."""
    p = add_command(subparsers, name, func, help)
    if db:
        add_db_flag(p)
    add_json_flag(p)
    return p


def open_gallery(args, *, create: bool = False, migrate: bool = False):
    """The gallery named by ``args.db`` (see :func:`facebooth.booth.open_gallery`).

    ``migrate``: the command writes, and may upgrade an older SQLite gallery first.
    """
    from facebooth.booth import open_gallery as open_url

    return open_url(getattr(args, "db", None), create=create, migrate=migrate)


@contextlib.contextmanager
def key_notices():
    """Print each notice of the gallery raised inside as one line on stderr.

    The notices are :class:`gallery_db.KeyFileCreatedWarning` (where a new key file is)
    and :class:`gallery_db.SchemaUpgradedWarning` (a gallery upgraded on first use).
    """
    from gallery_db import KeyFileCreatedWarning, SchemaUpgradedWarning

    notices = (KeyFileCreatedWarning, SchemaUpgradedWarning)
    with warnings.catch_warnings(record=True) as caught:
        for notice in notices:
            warnings.simplefilter("always", notice)
        try:
            yield
        finally:
            for w in caught:
                if issubclass(w.category, notices):
                    print(f"facebooth: {w.message}", file=sys.stderr)
                else:  # not ours: show it as Python would have
                    warnings.showwarning(w.message, w.category, w.filename, w.lineno)
