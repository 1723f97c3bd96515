"""``facebooth verify --subject ID FRAMESET``: 1:1 check of a claimed identity.

The score is the best match against the subject's enrolled templates; the decision uses
the gallery's stored threshold; the event is stored.
"""

from __future__ import annotations

from facebooth._command import add_json_flag, emit
from facebooth.cli._context import add_booth_flags, booth_from_args


def register(subparsers) -> None:
    p = subparsers.add_parser("verify", help="verify a claimed identity (1:1)", description=__doc__)
    p.add_argument("frameset", metavar="FRAMESET", help="frame-set folder of the walker")
    p.add_argument("--subject", required=True, help="the claimed subject's id")
    add_booth_flags(p)
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from facebooth.booth import CaptureRejected

    with booth_from_args(args) as booth:
        try:
            result = booth.verify(args.subject, args.frameset)
        except CaptureRejected as exc:
            raise ValueError(f"capture refused: {exc}") from None
    emit(
        args,
        result,
        f"{result['decision']}: {args.subject} score {result['score']:.4f} (threshold {result['threshold']:.4f})",
    )
    return 0
