"""``facebooth gallery list | show ID | delete ID | stats | models | activate-model ID``.

What the gallery holds: subjects, counts, and the trained recognition models (descriptor,
matcher) the booths share; ``activate-model`` switches the active model of a kind (e.g.
back to an earlier descriptor).

``delete`` erases a subject (right to erasure): it destroys the subject's data key (so
every sealed copy of its data becomes unreadable), then deletes its captures, templates,
stored files and the candidate entries naming it in identify events; verify and
failed-capture events that claimed it stay as anonymous records without its paths. It
prints an erasure report: what was destroyed, and what is pending (a trained model that
keeps the subject's label until it is retrained). It asks nothing, but on an interactive terminal it needs
``--yes``.
"""

from __future__ import annotations

import sys

from facebooth._command import add_count, emit, jsonable
from facebooth._errors import UsageError
from facebooth.cli._db import add_action, open_gallery


def register(subparsers) -> None:
    parser = subparsers.add_parser("gallery", help="list, show, delete enrolled subjects; stats")
    sub = parser.add_subparsers(dest="gallery_command", metavar="ACTION", required=True)

    ls = add_action(sub, "list", help="list the enrolled subjects", func=run_list)
    add_count(ls, "--limit", None, "at most this many subjects", least=0)
    add_count(ls, "--offset", 0, "skip this many subjects first", least=0)

    show = add_action(
        sub, "show", help="show a subject's captures, templates and events", func=run_show
    )
    show.add_argument("subject", metavar="ID", help="the subject's external id")
    add_count(show, "--events", 10, "show the N newest events naming it", least=0, metavar="N")

    delete = add_action(
        sub, "delete", help="erase a subject and everything stored of it", func=run_delete
    )
    delete.add_argument("subject", metavar="ID", help="the subject's external id")
    delete.add_argument(
        "--yes", action="store_true", help="confirm the erasure (needed on an interactive terminal)"
    )
    delete.add_argument(
        "--rotate-key",
        action="store_true",
        help="also replace the master key file, so that no key opens what copies and old log "
        "pages still hold (other booths reading at that moment may fail one read; without it "
        "the report names `facebooth encryption rotate` as pending)",
    )

    add_action(sub, "stats", help="counts of subjects, captures, templates, events", func=run_stats)

    models = add_action(sub, "models", help="list the stored recognition models", func=run_models)
    models.add_argument("--kind", default=None, help="only models of this kind (e.g. descriptor)")

    activate = add_action(
        sub,
        "activate-model",
        help="make a stored model the active one of its kind",
        func=run_activate_model,
    )
    activate.add_argument("model_id", metavar="ID", type=int, help="the model's id")


def _when(t) -> str:
    return t.strftime("%Y-%m-%d %H:%M:%SZ")


def run_list(args):
    with open_gallery(args) as g:
        subjects = g.subjects(limit=args.limit, offset=args.offset)
        total = g.count_subjects()
    rows = [("subject", "name", "captures", "templates", "enrolled")]
    rows += [
        (s.subject_id, s.name or "", str(s.n_captures), str(s.n_templates), _when(s.created_at))
        for s in subjects
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.append(f"{len(subjects)} of {total} subjects")
    emit(args, {"total": total, "subjects": jsonable(subjects)}, "\n".join(lines))


def run_show(args):
    with open_gallery(args) as g:
        subject = g.subject(args.subject)
        captures = g.captures(args.subject)
        events = g.events(subject_id=args.subject, limit=args.events) if args.events else []
    lines = [
        f"subject {subject.subject_id}" + (f" ({subject.name})" if subject.name else ""),
        f"  consent {_when(subject.consent_at)}, enrolled {_when(subject.created_at)}",
        f"  {subject.n_captures} captures, {subject.n_templates} templates",
    ]
    for c in captures:
        kinds = ", ".join(
            f"{t.kind}:{t.version} {'x'.join(map(str, t.shape))}" for t in c.templates
        )
        lines.append(
            f"  capture {c.id}: session {c.session or '-'}, rig {c.rig}, booth {c.booth_id or '-'}, "
            f"{_when(c.captured_at)}, hash {c.content_hash[:12]}, templates [{kinds}]"
            + (f", {len(c.files)} files" if c.files else "")
        )
    for e in events:
        if e.kind == "verify":
            what = f"verify {e.decision} score {e.score:.4g}"
        elif e.kind == "identify":
            mine = [c for c in e.candidates if c.subject == subject.subject_id]
            what = (
                f"identify {e.decision}, candidate rank {mine[0].rank} score {mine[0].score:.4g}"
                if mine
                else "identify"
            )
        else:
            what = f"failed capture: {e.reason}"
        lines.append(f"  event {e.id} {_when(e.occurred_at)}: {what}")
    payload = {
        "subject": jsonable(subject),
        "captures": jsonable(captures),
        "events": [_event_json(e) for e in events],
    }
    emit(args, payload, "\n".join(lines))


def _event_json(event) -> dict:
    """An event as JSON; its candidates (recognition.Candidate) keep the keys rank, subject_id, score."""
    out = jsonable(event)
    out["candidates"] = [
        {"rank": c.rank, "subject_id": c.subject, "score": c.score} for c in event.candidates
    ]
    return out


def run_delete(args):
    if not args.yes and sys.stdin is not None and sys.stdin.isatty():
        raise UsageError(f"erasing subject {args.subject!r} cannot be undone; add --yes to confirm")
    with open_gallery(args, migrate=True) as g:
        report = g.delete_subject(args.subject, replace_master_key=args.rotate_key)
    emit(args, jsonable(report), _erasure_report(report))


def _erasure_report(report) -> str:
    """The erasure report: what was destroyed, then what is still pending."""
    lines = [
        f"erased subject {report.subject_id}:",
        f"  destroyed its data key ({report.data_keys_destroyed}): its sealed templates, name, "
        "capture hashes, source paths and files can no longer be opened anywhere (log pages, "
        "backups, replicas, copies)",
        f"  deleted {report.captures} captures, {report.templates} templates, "
        f"{len(report.files_deleted)} stored files, {report.candidate_entries} candidate entries",
        f"  unlinked {report.events_unlinked} events; cleared {report.event_paths_cleared} "
        "source paths of its failed captures",
    ]
    if report.master_key_replaced:
        lines.append(
            "  replaced the master key (key file) and re-wrapped the other subjects' keys: no "
            "key left opens what old pages or copies keep of it (back up the new key file)"
        )
    if report.files_missing:
        lines.append(f"  {len(report.files_missing)} stored files were already missing")
    if report.log_checkpointed is False:
        lines.append(
            "  the write-ahead log is still held by another reader: it keeps only sealed bytes "
            "of the subject, which its destroyed key no longer opens"
        )
    lines += [f"  pending: {p}" for p in report.pending]
    if not report.pending:
        lines.append("  pending: nothing")
    return "\n".join(lines)


def run_stats(args):
    with open_gallery(args) as g:
        stats = g.stats()
    lines = [
        f"gallery {stats.url} (schema {stats.schema_revision})",
        f"  subjects {stats.subjects}, captures {stats.captures}, calibrations {stats.calibrations}",
    ]
    for key, t in stats.templates.items():
        lines.append(f"  templates {key}: {t['count']} of shape {'x'.join(map(str, t['shape']))}")
    for rig, cid in stats.active_calibrations.items():
        lines.append(f"  rig {rig}: active calibration {cid}")
    active = ", ".join(f"{k} {i}" for k, i in stats.active_models.items()) or "none"
    lines.append(f"  models {stats.models}, active: {active}")
    events = ", ".join(f"{k} {n}" for k, n in stats.events.items()) or "none"
    lines.append(f"  events: {events}")
    emit(args, jsonable(stats), "\n".join(lines))


def _size(nbytes: int) -> str:
    if nbytes < 1000:
        return f"{nbytes} B"
    return f"{nbytes / 1e3:.1f} kB" if nbytes < 1e6 else f"{nbytes / 1e6:.1f} MB"


def run_models(args):
    with open_gallery(args) as g:
        models = g.models(args.kind)
    rows = [("id", "kind", "name", "version", "arrays", "size", "created", "active")]
    rows += [
        (
            str(m.id),
            m.kind,
            m.name,
            m.version,
            str(len(m.array_shapes)),
            _size(m.nbytes),
            _when(m.created_at),
            "*" if m.active else "",
        )
        for m in models
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.append(f"{len(models)} models" + (f" of kind {args.kind}" if args.kind else ""))
    emit(args, {"models": jsonable(models)}, "\n".join(lines))


def run_activate_model(args):
    with open_gallery(args, migrate=True) as g:
        g.activate_model(args.model_id)
        model = next(m for m in g.models() if m.id == args.model_id)
    emit(
        args,
        jsonable(model),
        f"model {model.id} ({model.name} {model.version}) is the active {model.kind} model",
    )
