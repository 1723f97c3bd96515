"""The ``--db`` option and opening the gallery, shared by the commands that use it."""

from __future__ import annotations

import dataclasses
import datetime as dt
from collections.abc import Mapping

import numpy as np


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
    """Open the gallery named by ``args.db``.

    ``create=True`` gives a new (empty) database the current schema; a database at an
    older schema is refused with a message to run ``facebooth db upgrade``.
    """
    from gallery_db import Gallery

    return Gallery(getattr(args, "db", None), create=create)


def plain(value):
    """Dataclasses, mappings, datetimes and arrays as JSON-able values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, dt.datetime):
        return value.isoformat()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
