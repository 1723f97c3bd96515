"""``facebooth enroll``: reconstruct a person's frame sets, build templates, store them.

Each capture gets the normal-map descriptor of the active models and an illumination-cone
template (kind ``"cone"``, for ``facebooth identify-image``).

One subject is one transaction: a frame set that cannot be reconstructed refuses the
whole enrolment (the failure is stored as a failed-capture event, nothing is enrolled).
With ``--manifest`` every subject of a labelled manifest is enrolled (each in its own
transaction), with a progress bar on a terminal: every subject is tried, a summary lists
the enrolled ones and the refused ones with their reasons, and the exit code is 1 when
any was refused. The manifest's rows must point inside its folder (or inside
``--allow-outside DIR``); a manifest with a row outside them is refused before anything
is enrolled.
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
    p.add_argument(
        "--allow-outside",
        metavar="DIR",
        default=None,
        help="with --manifest: a folder outside the manifest's where its rows may point too",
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
        if args.allow_outside is not None:
            raise UsageError("--allow-outside goes with --manifest")
    elif args.subject or args.framesets:
        raise UsageError(
            "--manifest enrols the manifest's subjects: give no --subject or FRAMESET with it"
        )
    groups = defaultdict(list)
    if args.manifest is not None:  # read and checked whole before anything is enrolled
        wanted = set(args.sessions.split(",")) if args.sessions else None
        for e in read_manifest(args.manifest, allow_outside=args.allow_outside):
            if wanted is None or e.session in wanted:
                groups[e.subject].append(e)
        if not groups:
            raise ValueError(f"manifest {args.manifest} has no entries for the sessions asked")
    with booth_from_args(args) as booth:
        if args.manifest is not None:
            return _enrol_manifest(args, booth, groups)
        try:
            result = booth.enrol(args.subject, args.framesets, name=args.name, add=args.add)
        except CaptureRejected as exc:
            raise ValueError(
                f"enrolment of {args.subject!r} refused, nothing stored: {exc}"
            ) from None
        result = result.to_dict()
        emit(args, result, f"enrolled {result['subject']}: {len(result['captures'])} captures")
        return 0


def _enrol_manifest(args, booth, groups) -> int:
    """Enrol each subject of ``groups`` in its own transaction; the summary; exit code."""
    from facebooth.booth import CaptureRejected

    done, refused = [], []
    for subject, entries in progress(list(groups.items()), desc="enrolling"):
        try:
            enrolment = booth.enrol(
                subject,
                [e.path for e in entries],
                sessions=[e.session for e in entries],
                add=args.add,
            )
            done.append(enrolment.to_dict())
        except CaptureRejected as exc:
            refused.append({"subject": subject, "reason": f"capture refused: {exc}"})
        except (ValueError, OSError, RuntimeError) as exc:  # unreadable frame set, duplicate, busy
            refused.append({"subject": subject, "reason": str(exc) or type(exc).__name__})
    payload = {
        "manifest": str(args.manifest),
        "enrolled": done,
        "refused": refused,
        "n_enrolled": len(done),
        "n_refused": len(refused),
    }
    text = f"enrolled {len(done)} of {len(groups)} subjects"
    if refused:
        text += f"; {len(refused)} refused (nothing stored of them):\n" + "\n".join(
            f"  {f['subject']}: {f['reason']}" for f in refused
        )
    emit(args, payload, text)
    return 1 if refused else 0
