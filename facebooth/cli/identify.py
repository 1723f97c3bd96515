"""``facebooth identify FRAMESET``: 1:N search of a walker against the gallery.

Prints the ranked candidates with scores and the decision (known / unknown at the
gallery's stored threshold); the event is stored.
"""

from __future__ import annotations

from facebooth._command import add_json_flag, emit, int_in
from facebooth.cli._context import add_booth_flags, booth_from_args


def register(subparsers) -> None:
    p = subparsers.add_parser("identify", help="identify a walker (1:N)", description=__doc__)
    p.add_argument("frameset", metavar="FRAMESET", help="frame-set folder of the walker")
    p.add_argument("--top", type=int_in(1), default=5, help="candidates to list (default 5)")
    add_booth_flags(p)
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from facebooth.booth import CaptureRejected

    with booth_from_args(args) as booth:
        try:
            payload = booth.identify(args.frameset, top_k=args.top).to_dict()
        except CaptureRejected as exc:
            raise ValueError(f"capture refused: {exc}") from None
    best = payload["candidates"][0]
    lines = [f"{payload['decision']} (threshold {payload['threshold']:.4f}); candidates:"]
    lines += [
        f"  {i + 1}. {c['subject']}  {c['score']:.4f}" for i, c in enumerate(payload["candidates"])
    ]
    emit(args, payload, "\n".join(lines) if best else payload["decision"])
    return 0
