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

from facebooth._command import add_json_flag, emit, progress
from facebooth._errors import UsageError
from facebooth.cli._context import add_booth_flags


def register(subparsers) -> None:
    p = subparsers.add_parser("enroll", help="enrol a subject from frame sets", description=__doc__)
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
    p.set_defaults(func=run)


def _enrol_one(ctx, subject, paths, *, name=None, sessions=None, add=False):
    from facebooth.booth import _services as _booth
    from facebooth.booth._cones import cone_template_data

    calibration, calibration_id = ctx.calibration
    if not add and ctx.gallery.has_subject(subject):
        raise ValueError(f"subject {subject!r} is already enrolled (use --add to add captures)")
    captures = []
    for i, path in enumerate(paths):
        frameset, recon, _details, vector, aligned = ctx.reconstruct(
            path, subject_id=subject, return_aligned=True
        )
        captures.append(
            _booth.capture_data(
                frameset,
                recon,
                vector,
                ctx.models,
                calibration_id=calibration_id,
                session=sessions[i] if sessions else None,
                booth_id=ctx.booth_id,
                source_path=path,
                extra_templates=(cone_template_data(aligned),),
            )
        )
    if add:
        result = ctx.gallery.add_captures(subject, captures)
    else:
        result = ctx.gallery.enroll(subject, captures, name=name)
    return {
        "subject": subject,
        "captures": list(result.capture_ids),
        "templates": len(result.template_ids),
    }


def run(args) -> int:
    from capture import read_manifest
    from facebooth.booth._walker import CaptureRejected
    from facebooth.cli._context import BoothContext

    if args.manifest is None:
        if not args.subject:
            raise UsageError("give --subject ID and FRAMESET folders, or --manifest FILE")
        if not args.framesets:
            raise UsageError("give at least one FRAMESET folder")
    elif args.subject or args.framesets:
        raise UsageError(
            "--manifest enrols the manifest's subjects: give no --subject or FRAMESET with it"
        )
    with BoothContext(args) as ctx:
        if args.manifest is None:
            try:
                result = _enrol_one(ctx, args.subject, args.framesets, name=args.name, add=args.add)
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
                done.append(
                    _enrol_one(
                        ctx,
                        subject,
                        [e.path for e in entries],
                        sessions=[e.session for e in entries],
                        add=args.add,
                    )
                )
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
