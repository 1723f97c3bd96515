"""``facebooth outbox list | replay``: results the gallery could not store, kept for later.

When ``identify`` or ``verify`` cannot store its event (the gallery is busy, read-only or
unreachable), it still prints the result, keeps it in the outbox (``--outbox DIR``,
default ``./facebooth-outbox``: one JSON file per result, readable by its owner only) and
exits 1. ``list`` shows what is kept; ``replay`` stores it once the gallery is back, each
result once (a stored file is removed), with the time of the original attempt. A result
the gallery refuses (e.g. a candidate erased meanwhile) stays, with its reason; ``replay``
then exits 1.
"""

from __future__ import annotations

import datetime as dt
import sys

from facebooth._command import emit
from facebooth.cli._db import add_action, open_gallery


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "outbox", help="list or store the results the gallery could not store", description=__doc__
    )
    sub = parser.add_subparsers(dest="outbox_command", metavar="ACTION", required=True)
    add_outbox_flag(add_action(sub, "list", help="list the kept results", func=run_list, db=False))
    add_outbox_flag(
        add_action(sub, "replay", help="store the kept results in the gallery", func=run_replay)
    )


def add_outbox_flag(parser) -> None:
    """Add ``--outbox DIR`` (default ``./facebooth-outbox``)."""
    from facebooth.booth._outbox import DEFAULT_OUTBOX

    parser.add_argument(
        "--outbox",
        metavar="DIR",
        default=DEFAULT_OUTBOX,
        help="folder keeping the results the gallery could not store, to replay with "
        f"'facebooth outbox replay' (default ./{DEFAULT_OUTBOX})",
    )


def report_not_stored(args, exc, summary: str) -> int:
    """Print a result whose event was not stored (``exc``, a ``ResultNotStored``); exit 1.

    The result goes to stdout as usual (with ``--json``: its JSON object, with ``error``,
    ``exit_code`` and ``outbox``, the file that keeps it); the error is one line on stderr.
    """
    payload = dict(
        exc.payload,
        outbox=None if exc.kept is None else str(exc.kept),
        error=str(exc),
        exit_code=1,
    )
    emit(args, payload, summary)
    print(f"facebooth {args.command}: error: {exc}", file=sys.stderr)
    return 1


def run_list(args) -> int:
    from facebooth.booth._outbox import read_outbox

    kept, unreadable = read_outbox(args.outbox)
    payload = {
        "outbox": str(args.outbox),
        "kept": [k.to_dict() for k in kept],
        "unreadable": unreadable,
    }
    lines = [f"{len(kept)} results kept in {args.outbox}"]
    lines += [
        f"  {k.occurred_at.astimezone(dt.UTC):%Y-%m-%d %H:%M:%SZ} {k.kind} {k.event['decision']} {k.path.name}"
        + (" (claimed by a replay that stopped)" if k.claimed else "")
        for k in kept
    ]
    lines += [f"  unreadable {u['file']}: {u['reason']}" for u in unreadable]
    emit(args, payload, "\n".join(lines))
    return 1 if unreadable else 0


def run_replay(args) -> int:
    from facebooth.booth._outbox import replay_outbox

    with open_gallery(args, migrate=True) as gallery:
        report = replay_outbox(gallery, args.outbox)
    payload = {"outbox": str(args.outbox), **report.to_dict()}
    text = f"stored {len(report.stored)} kept results in the gallery"
    if report.already_stored:
        text += f"; {len(report.already_stored)} were stored already (removed)"
    if report.left:
        text += f"; {len(report.left)} left for a later replay"
    lines = [text] + [f"  refused {r['file']}: {r['reason']}" for r in report.refused]
    emit(args, payload, "\n".join(lines))
    if report.error is not None:
        print(f"facebooth outbox: error: {report.error}", file=sys.stderr)
    return 1 if report.error is not None or report.refused else 0
