"""``facebooth verify --subject ID FRAMESET``: 1:1 check of a claimed identity.

The score is the best match against the subject's enrolled templates; the decision uses
the gallery's stored threshold; the event is stored. When the gallery cannot store it,
the result is still printed and kept in the outbox (``--outbox DIR``; ``facebooth outbox
replay`` stores it later), and the exit code is 1. The exit code says the decision
(below), so that a door or a script need not parse the output.
"""

from __future__ import annotations

from facebooth._errors import decision_exit_codes_text
from facebooth.cli._context import add_walker_command, run_and_report
from facebooth.cli.outbox import add_outbox_flag


def register(subparsers) -> None:
    p = add_walker_command(
        subparsers,
        "verify",
        help="verify a claimed identity (1:1)",
        description=__doc__,
        func=run,
        epilog=decision_exit_codes_text("accept (the claim holds)", "reject (an impostor)"),
    )
    p.add_argument("--subject", required=True, help="the claimed subject's id")
    add_outbox_flag(p)


def run(args) -> int:
    return run_and_report(
        args, lambda booth: booth.verify(args.subject, args.frameset, outbox=args.outbox), _summary
    )


def _summary(result: dict) -> str:
    return (
        f"{result['decision']}: {result['subject']} score {result['score']:.4f} "
        f"(threshold {result['threshold']:.4f})"
    )
