"""The ``--db`` option and opening the gallery it names, shared by the commands that use it."""

from __future__ import annotations


def add_db_flag(parser) -> None:
    """Add ``--db URL`` (default: ``FACEBOOTH_DB``, else ``./facebooth.sqlite``)."""
    parser.add_argument(
        "--db",
        metavar="URL",
        default=None,
        help="gallery database: a SQLite file or sqlite:///PATH, or postgresql+psycopg://... "
        "(default: $FACEBOOTH_DB, else ./facebooth.sqlite)",
    )


def open_gallery(args, *, create: bool = False):
    """The gallery named by ``args.db`` (see :func:`facebooth.booth.open_gallery`)."""
    from facebooth.booth import open_gallery as open_url

    return open_url(getattr(args, "db", None), create=create)
