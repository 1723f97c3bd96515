"""What the booth commands share: the booth's options, and the booth built from them."""

from __future__ import annotations

from capture import DEFAULT_RIG_NAME
from facebooth.booth._booth import Booth
from facebooth.cli._db import add_db_flag


def add_booth_flags(parser, *, rig: bool = True) -> None:
    """Add ``--db``, ``--rig`` (unless ``rig=False``) and ``--booth-id``."""
    add_db_flag(parser)
    if rig:
        parser.add_argument(
            "--rig",
            default=DEFAULT_RIG_NAME,
            help=f"rig name or rig file (default {DEFAULT_RIG_NAME})",
        )
    parser.add_argument("--booth-id", default=None, help="name of this booth (recorded in events)")


def booth_from_args(args, *, need_models: bool = True, create: bool = False) -> Booth:
    """The :class:`~facebooth.booth.Booth` that the options of :func:`add_booth_flags` name."""
    return Booth(
        getattr(args, "db", None),
        rig=getattr(args, "rig", DEFAULT_RIG_NAME),
        booth_id=getattr(args, "booth_id", None),
        need_models=need_models,
        create=create,
    )
