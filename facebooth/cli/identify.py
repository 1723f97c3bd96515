"""``facebooth identify FRAMESET``: 1:N search of a walker against the gallery.

Prints the ranked candidates with scores and the decision (known / unknown at the
gallery's stored threshold); the event is stored.
"""

from __future__ import annotations

from facebooth._command import add_json_flag, emit
from facebooth._errors import UsageError
from facebooth.cli._context import add_booth_flags


def register(subparsers) -> None:
    p = subparsers.add_parser("identify", help="identify a walker (1:N)", description=__doc__)
    p.add_argument("frameset", metavar="FRAMESET", help="frame-set folder of the walker")
    p.add_argument("--top", type=int, default=5, help="candidates to list (default 5)")
    add_booth_flags(p)
    add_json_flag(p)
    p.set_defaults(func=run)


def identify_path(ctx, path, top: int) -> dict:
    from facebooth.booth import _services as _booth

    frameset, recon, details, vector = ctx.reconstruct(path)
    result = _booth.identify(
        ctx.gallery, frameset, vector, ctx.models, top_k=top, booth_id=ctx.booth_id
    )
    return {
        "frameset": str(path),
        "decision": result.decision,
        "threshold": result.threshold,
        "candidates": [{"subject": s, "score": sc} for s, sc in result.candidates],
        "event_id": result.event_id,
        "timings_s": recon.timings,
        "crop_method": details["crop"]["method"],
    }


def run(args) -> int:
    from facebooth.booth._walker import CaptureRejected
    from facebooth.cli._context import BoothContext

    if args.top < 1:
        raise UsageError(f"--top must be at least 1; got {args.top}")
    with BoothContext(args) as ctx:
        try:
            payload = identify_path(ctx, args.frameset, args.top)
        except CaptureRejected as exc:
            raise ValueError(f"capture refused: {exc}") from None
    best = payload["candidates"][0]
    lines = [f"{payload['decision']} (threshold {payload['threshold']:.4f}); candidates:"]
    lines += [
        f"  {i + 1}. {c['subject']}  {c['score']:.4f}" for i, c in enumerate(payload["candidates"])
    ]
    emit(args, payload, "\n".join(lines) if best else payload["decision"])
    return 0
