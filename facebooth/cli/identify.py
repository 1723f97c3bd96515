"""``facebooth identify FRAMESET``: 1:N search of a walker against the gallery.

Prints the ranked candidates with scores and the decision (known / unknown at the
gallery's stored threshold); the event is stored. When the gallery cannot store it (busy,
read-only, unreachable), the result is still printed and kept in the outbox
(``--outbox DIR``; ``facebooth outbox replay`` stores it later), and the exit code is 1.
The exit code says the decision (below), so that a door or a script need not parse the
output.
"""

from __future__ import annotations

from facebooth._command import int_in
from facebooth._errors import decision_exit_codes_text
from facebooth.cli._context import add_walker_command, run_and_report
from facebooth.cli.outbox import add_outbox_flag


def register(subparsers) -> None:
    p = add_walker_command(
        subparsers,
        "identify",
        help="identify a walker (1:N)",
        description=__doc__,
        func=run,
        epilog=decision_exit_codes_text("known (the walker is enrolled)", "unknown (a stranger)"),
    )
    p.add_argument("--top", type=int_in(1), default=5, help="candidates to list (default 5)")
    add_outbox_flag(p)


def run(args) -> int:
    return run_and_report(
        args,
        lambda booth: booth.identify(args.frameset, top_k=args.top, outbox=args.outbox).to_dict(),
        _summary,
    )


def _summary(payload: dict) -> str:
    if not payload["candidates"]:
        return payload["decision"]
    lines = [f"{payload['decision']} (threshold {payload['threshold']:.4f}); candidates:"]
    lines += [
        f"  {i + 1}. {c['subject']}  {c['score']:.4f}" for i, c in enumerate(payload["candidates"])
    ]
    return "\n".join(lines)
