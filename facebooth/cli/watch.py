"""``facebooth watch INBOX_DIR``: identify walkers as the booth drops their frame sets.

A frame set is a folder ``INBOX_DIR/<name>/`` whose ``frameset.json`` names only files
that exist (the booth should write ``<name>.part`` and rename it when complete; names
starting with ``.`` are ignored). Each is claimed by moving it to ``processing/``,
identified, and moved to ``done/`` (with ``result.json``) or to ``failed/`` (with
``reason.txt``). One JSON line per walker goes to stdout; pauses go to stderr.

No item stops the watch: an unreadable or hostile frame set goes to ``failed/`` with its
reason, and one that stays incomplete longer than ``--incomplete-timeout`` seconds too. A
locked or unreachable gallery pauses it (with growing waits, at most a minute) and the
same walker is tried again.

Stopping and restarting loses and repeats nothing: a frame set left in ``processing/``
is finished from its ``result.json`` or from the event stored for its content hash since
its attempt started, and processed again only when neither exists. A frame set dropped
again later is identified afresh; the earlier result stays as ``done/<name>.1/`` (and
``.2``, ...).
"""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path

from facebooth._command import add_command, float_in
from facebooth._errors import UsageError
from facebooth.cli._context import add_booth_flags, booth_from_args


def register(subparsers) -> None:
    p = add_command(subparsers, "watch", run, "identify frame sets dropped into a folder", __doc__)
    p.add_argument("inbox", metavar="INBOX_DIR", help="folder the booth drops frame sets into")
    p.add_argument("--top", type=int, default=5, help="candidates per walker (default 5)")
    p.add_argument(
        "--poll",
        type=float_in(0, lo_open=True),
        default=1.0,
        help="seconds between looks at the inbox (default 1)",
    )
    p.add_argument(
        "--incomplete-timeout",
        type=float_in(0, lo_open=True),
        default=300.0,
        metavar="S",
        help="seconds a frame set may stay incomplete after its last change before it goes "
        "to failed/ (default 300)",
    )
    p.add_argument("--once", action="store_true", help="process what is there, then exit")
    add_booth_flags(p)


def _emit(payload) -> None:
    print(json.dumps(payload), flush=True)


def _notice(name: str, message: str) -> None:
    print(f"facebooth watch: {name}: {message}", file=sys.stderr, flush=True)


def run(args) -> int:
    from facebooth.booth import InboxWatcher

    if args.top < 1:
        raise UsageError(f"--top must be a positive integer; got {args.top}")
    root = Path(args.inbox)
    if not root.is_dir():
        raise UsageError(f"INBOX_DIR {root} is not a folder")
    stop = {"now": False}

    def _stop(signum, frame):  # finish the walker in hand, then leave
        stop["now"] = True

    previous = signal.signal(signal.SIGTERM, _stop)
    try:
        with booth_from_args(args) as booth:
            _ = booth.calibration  # no calibration for the rig: one clear error before watching
            watcher = InboxWatcher(
                booth,
                root,
                top_k=args.top,
                incomplete_timeout=args.incomplete_timeout,
                stop=lambda: stop["now"],
                on_notice=_notice,
            )
            for outcome in watcher.run(once=args.once, poll=args.poll):
                _emit(outcome)
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0
