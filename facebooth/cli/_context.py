"""What the booth commands share: the booth's options, and the booth built from them."""

from __future__ import annotations

from typing import TYPE_CHECKING

from capture import DEFAULT_RIG_NAME
from facebooth._command import add_command, add_json_flag
from facebooth.cli._db import add_db_flag

if TYPE_CHECKING:  # the booth loads the whole pipeline: imported when a command runs
    from facebooth.booth._booth import Booth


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
    from facebooth.booth._booth import Booth

    return Booth(
        getattr(args, "db", None),
        rig=getattr(args, "rig", DEFAULT_RIG_NAME),
        booth_id=getattr(args, "booth_id", None),
        need_models=need_models,
        create=create,
    )


def add_walker_command(subparsers, name: str, *, help: str, description: str, func):
    """A command on one walker's frame set (``FRAMESET``) with the booth's options and ``--json``."""
    p = add_command(subparsers, name, func, help, description)
    p.add_argument("frameset", metavar="FRAMESET", help="frame-set folder of the walker")
    add_booth_flags(p)
    add_json_flag(p)
    return p


def run_on_walker(args, service):
    """``service(booth)`` on the booth the options name; a refused capture is an error."""
    from facebooth.booth._walker import CaptureRejected

    with booth_from_args(args) as booth:
        try:
            return service(booth)
        except CaptureRejected as exc:
            raise ValueError(f"capture refused: {exc}") from None


def run_and_report(args, service, summary) -> int:
    """Run ``service(booth)`` (see :func:`run_on_walker`), print its result; exit code.

    A result the gallery refused to store is still printed, and kept in the outbox
    (:class:`ResultNotStored`): exit 1 with the gallery's one-line error.
    """
    from facebooth._command import emit
    from facebooth.booth._outbox import ResultNotStored
    from facebooth.cli.outbox import report_not_stored

    try:
        payload = run_on_walker(args, service)
    except ResultNotStored as exc:
        return report_not_stored(args, exc, summary(exc.payload))
    emit(args, payload, summary(payload))
    return 0
