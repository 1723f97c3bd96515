"""``facebooth identify FRAMESET``: 1:N search of a walker against the gallery.

Prints the ranked candidates with scores and the decision (known / unknown at the
gallery's stored threshold); the event is stored.
"""

from __future__ import annotations

from facebooth._command import emit, int_in
from facebooth.cli._context import add_walker_command, run_on_walker


def register(subparsers) -> None:
    p = add_walker_command(
        subparsers, "identify", help="identify a walker (1:N)", description=__doc__, func=run
    )
    p.add_argument("--top", type=int_in(1), default=5, help="candidates to list (default 5)")


def run(args) -> int:
    payload = run_on_walker(args, lambda b: b.identify(args.frameset, top_k=args.top).to_dict())
    best = payload["candidates"][0]
    lines = [f"{payload['decision']} (threshold {payload['threshold']:.4f}); candidates:"]
    lines += [
        f"  {i + 1}. {c['subject']}  {c['score']:.4f}" for i, c in enumerate(payload["candidates"])
    ]
    emit(args, payload, "\n".join(lines) if best else payload["decision"])
    return 0
