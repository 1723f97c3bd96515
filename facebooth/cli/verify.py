"""``facebooth verify --subject ID FRAMESET``: 1:1 check of a claimed identity.

The score is the best match against the subject's enrolled templates; the decision uses
the gallery's stored threshold; the event is stored.
"""

from __future__ import annotations

from facebooth._command import emit
from facebooth.cli._context import add_walker_command, run_on_walker


def register(subparsers) -> None:
    p = add_walker_command(
        subparsers, "verify", help="verify a claimed identity (1:1)", description=__doc__, func=run
    )
    p.add_argument("--subject", required=True, help="the claimed subject's id")


def run(args) -> int:
    result = run_on_walker(args, lambda b: b.verify(args.subject, args.frameset))
    emit(
        args,
        result,
        f"{result['decision']}: {args.subject} score {result['score']:.4f} (threshold {result['threshold']:.4f})",
    )
    return 0
