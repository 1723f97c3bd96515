"""``facebooth enroll``: reconstruct a person's frame sets, build templates, store them.

Each capture gets the normal-map descriptor of the active models and an illumination-cone
template (kind ``"cone"``, for ``facebooth identify-image``).

One subject is one transaction: a frame set that cannot be reconstructed refuses the
whole enrolment (the failure is stored as a failed-capture event, nothing is enrolled).
With ``--manifest`` every subject of a labelled manifest is enrolled (each in its own
transaction), with a progress bar on a terminal.
"""

from __future__ import annotations

from collections import defaultdict

from facebooth._command import add_command, add_json_flag, emit, progress
from facebooth._errors import UsageError
from facebooth.cli._context import add_booth_flags, booth_from_args


def register(subparsers) -> None:
    p = add_command(subparsers, "enroll", run, "enrol a subject from frame sets", __doc__)
    p.add_argument(
        "framesets", nargs="*", metavar="FRAMESET", help="frame-set folders of the subject"
    )
    p.add_argument("--subject", help="the subject's external id")
    p.add_argument("--name", default=None, help="display name")
    p.add_argument(
        "--manifest", default=None, help="enrol every subject of a manifest (CSV or JSON)"
    )
    p.add_argument(
        "--sessions",
        default=None,
        help="with --manifest: comma-separated sessions to enrol (default all)",
    )
    p.add_argument("--add", action="store_true", help="add captures to an already enrolled subject")
    add_booth_flags(p)
    add_json_flag(p)


def run(args) -> int:
    from capture import read_manifest
    from facebooth.booth import CaptureRejected

    if args.manifest is None:
        if not args.subject:
            raise UsageError("give --subject ID and FRAMESET folders, or --manifest FILE")
        if not args.framesets:
            raise UsageError("give at least one FRAMESET folder")
    elif args.subject or args.framesets:
        raise UsageError(
            "--manifest enrols the manifest's subjects: give no --subject or FRAMESET with it"
        )
    with booth_from_args(args) as booth:
        if args.manifest is None:
            try:
                result = booth.enrol(
                    args.subject, args.framesets, name=args.name, add=args.add
                ).to_dict()
            except CaptureRejected as exc:
                raise ValueError(
                    f"enrolment of {args.subject!r} refused, nothing stored: {exc}"
                ) from None
            emit(args, result, f"enrolled {result['subject']}: {len(result['captures'])} captures")
            return 0
        wanted = set(args.sessions.split(",")) if args.sessions else None
        groups = defaultdict(list)
        for e in read_manifest(args.manifest):
            if wanted is None or e.session in wanted:
                groups[e.subject].append(e)
        if not groups:
            raise ValueError(f"manifest {args.manifest} has no entries for the sessions asked")
        done, failed = [], []
        for subject, entries in progress(list(groups.items()), desc="enrolling"):
            try:
                enrolment = booth.enrol(
                    subject,
                    [e.path for e in entries],
                    sessions=[e.session for e in entries],
                    add=args.add,
                )
                done.append(enrolment.to_dict())
            except (CaptureRejected, ValueError, RuntimeError) as exc:
                failed.append({"subject": subject, "reason": str(exc)})
        payload = {"enrolled": len(done), "failed": failed, "subjects": done}
        text = f"enrolled {len(done)} subjects" + (
            f"; {len(failed)} refused:\n"
            + "\n".join(f"  {f['subject']}: {f['reason']}" for f in failed)
            if failed
            else ""
        )
        emit(args, payload, text)
        return 1 if failed else 0
