"""What the booth commands share: the booth's options, and the booth built from them."""

from __future__ import annotations

from typing import TYPE_CHECKING

from capture import DEFAULT_RIG_NAME
from facebooth._command import add_command, add_json_flag, float_in
from facebooth.cli._db import add_db_flag

if TYPE_CHECKING:  # the booth loads the whole pipeline: imported when a command runs
    from facebooth.booth._booth import Booth
    from facebooth.booth._walker import CaptureRejected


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
    """The :class:`~facebooth.booth.Booth` that the options of :func:`add_booth_flags` name.

    Every booth command writes (events at least), so an older SQLite gallery is upgraded
    on first use (see :func:`gallery_db.open_schema` for why a PostgreSQL one is not).
    """
    from facebooth.booth._booth import Booth

    return Booth(
        getattr(args, "db", None),
        rig=getattr(args, "rig", DEFAULT_RIG_NAME),
        booth_id=getattr(args, "booth_id", None),
        need_models=need_models,
        create=create,
        migrate=True,
        threshold=getattr(args, "threshold", None),
        threshold_fmr=getattr(args, "threshold_fmr", None),
    )


def add_threshold_flags(parser) -> None:
    """``--threshold-fmr RATE`` or ``--threshold SCORE``: decide at another operating point."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--threshold-fmr",
        type=float_in(0, 1, lo_open=True, hi_open=True),
        default=None,
        metavar="RATE",
        help="decide at the threshold for this false-match rate, from the models' score "
        "calibration (refused below what their non-mated comparisons support)",
    )
    group.add_argument(
        "--threshold",
        type=float,
        default=None,
        metavar="SCORE",
        help="decide at this score (default: the models' stored threshold)",
    )


def add_walker_command(
    subparsers, name: str, *, help: str, description: str, func, epilog: str | None = None
):
    """A command on one walker's frame set (``FRAMESET``) with the booth's options and ``--json``."""
    p = add_command(subparsers, name, func, help, description)
    p.epilog = epilog
    p.add_argument("frameset", metavar="FRAMESET", help="frame-set folder of the walker")
    add_booth_flags(p)
    add_threshold_flags(p)
    add_json_flag(p)
    return p


def run_on_walker(args, service):
    """``service(booth)`` on the booth the options name.

    Raises
    ------
    CaptureRejected
        The pipeline refused the walker's capture (a failure to acquire).
    ValueError
        The frame set is not of this booth's rig or calibration: the booth is set up
        wrongly, and another pass of the walker would not help.
    """
    from facebooth.booth._walker import CaptureRejected

    with booth_from_args(args) as booth:
        try:
            return service(booth)
        except CaptureRejected as exc:
            if exc.stage == "calibration":
                raise ValueError(f"capture refused: {exc}{_kept_note(exc)}") from None
            raise


def _kept_note(exc: CaptureRejected) -> str:
    """Where a refusal the gallery could not store was kept (empty when it was stored)."""
    if exc.kept is None:
        return ""
    return (
        f" (the gallery could not store the refusal: kept in {exc.kept}, store it later "
        "with 'facebooth outbox replay')"
    )


def run_and_report(args, service, summary) -> int:
    """Run ``service(booth)`` (see :func:`run_on_walker`), print its result; the exit code.

    The exit code is the decision's (:data:`facebooth._errors.DECISION_EXIT_CODES`), also
    in the JSON object as ``exit_code``. A refused capture prints its reason (with
    ``--json``: ``decision`` ``"failure_to_acquire"``, ``stage``, ``reason``) and exits
    :data:`~facebooth._errors.EXIT_FAILURE_TO_ACQUIRE`. A result the gallery refused to
    store is still printed, and kept in the outbox (:class:`ResultNotStored`): exit 1
    with the gallery's one-line error, as for any failure, since the booth's record of the
    decision is missing.
    """
    import sys

    from facebooth._command import emit
    from facebooth._errors import (
        DECISION_EXIT_CODES,
        EXIT_FAILURE_TO_ACQUIRE,
        FAILURE_TO_ACQUIRE,
    )
    from facebooth.booth._outbox import ResultNotStored
    from facebooth.booth._walker import CaptureRejected
    from facebooth.cli.outbox import report_not_stored

    try:
        payload = run_on_walker(args, service)
    except ResultNotStored as exc:
        return report_not_stored(args, exc, summary(exc.payload))
    except CaptureRejected as exc:
        line = f"capture refused: {exc}{_kept_note(exc)}"
        payload = {
            "frameset": str(args.frameset),
            "decision": FAILURE_TO_ACQUIRE,
            "stage": exc.stage,
            "reason": exc.reason,
            "error": line,
            "exit_code": EXIT_FAILURE_TO_ACQUIRE,
        }
        if getattr(args, "json", False):
            emit(args, payload)
        print(f"facebooth {args.command}: {line}", file=sys.stderr)
        return EXIT_FAILURE_TO_ACQUIRE
    code = DECISION_EXIT_CODES[payload["decision"]]
    emit(args, {**payload, "exit_code": code}, summary(payload))
    return code
