"""The API's routes: captures, verify, identify-image, subjects, renderings, events, audit.

Which role may call which route is :data:`ROUTE_ROLES`, the one table the routes'
dependencies are made from (and the tests read). Routes that only read the gallery are
plain functions (FastAPI runs them in its thread pool); the pipeline's work goes to
:class:`facebooth.service._work.Workers`.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
from enum import Enum
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, File, Form, Header, Query, Request, UploadFile
from fastapi import Path as PathParam
from fastapi.responses import Response, StreamingResponse

from facebooth.service import _schemas as sc
from facebooth.service import _uploads
from facebooth.service._auth import Caller, allow
from facebooth.service._errors import ERROR_RESPONSES, ApiError
from facebooth.service._work import RECONSTRUCTION_ROLE, RENDERINGS

BOOTH, OPERATOR, AUDITOR = "booth", "operator", "auditor"

ROUTE_ROLES = {
    ("POST", "/v1/captures"): (BOOTH, OPERATOR),  # enrolment modes: operator only
    ("POST", "/v1/verify"): (BOOTH, OPERATOR),
    ("POST", "/v1/identify-image"): (BOOTH, OPERATOR),
    ("GET", "/v1/subjects"): (OPERATOR,),
    ("POST", "/v1/subjects"): (OPERATOR,),
    ("GET", "/v1/subjects/{subject_id}"): (OPERATOR,),
    ("DELETE", "/v1/subjects/{subject_id}"): (OPERATOR,),
    ("GET", "/v1/subjects/{subject_id}/captures/{capture_id}/{rendering}"): (OPERATOR,),
    ("GET", "/v1/events"): (BOOTH, OPERATOR, AUDITOR),  # a booth: its own events only
    ("GET", "/v1/events/stream"): (BOOTH, OPERATOR, AUDITOR),
    ("GET", "/v1/audit"): (AUDITOR,),
}
"""The roles each route admits (others get 403, no key 401)."""

MAX_PAGE = 500
STREAM_POLL_S = 0.25
STREAM_HEARTBEAT_S = 15.0

router = APIRouter(responses=ERROR_RESPONSES)


def _roles(method: str, path: str):
    return Depends(allow(*ROUTE_ROLES[method, path]))


Rendering = Enum("Rendering", {r.replace(".", "_"): r for r in RENDERINGS}, type=str)

Offset = Annotated[int, Query(ge=0, le=10**9, description="skip this many first")]
Limit = Annotated[int, Query(ge=1, le=MAX_PAGE, description="at most this many")]
Top = Annotated[int, Query(ge=1, le=50, description="candidates to return")]
SubjectId = Annotated[str, Query(min_length=1, max_length=128, description="external id")]
Frameset = Annotated[
    UploadFile | None, File(description="the frame set's frameset.json (with frames)")
]
Frames = Annotated[list[UploadFile] | None, File(description="one part per frame image")]
Archive = Annotated[UploadFile | None, File(description="a zip of frameset.json and its images")]


def _service(request: Request):
    return request.app.state.service


def _check_subject(value: str, field: str = "subject", *, lookup: bool = False) -> str:
    """A subject id checked as the gallery does: 422 when it is an argument, 404 when it is
    looked up (``lookup``: an id the gallery would refuse names no subject)."""
    from gallery_db._store import check_subject_id

    try:
        return check_subject_id(value)
    except ValueError as exc:
        if lookup:
            raise ApiError(404, "unknown_subject", f"no subject {value!r} in the gallery") from None
        raise ApiError(422, "invalid", str(exc), field) from None


def _frameset_folder(service, folder, frameset, frames, archive):
    if archive is not None:
        if frameset is not None or frames:
            raise ApiError(
                400, "bad_request", "send one archive or frameset + frames, not both", "archive"
            )
        return _uploads.write_archive(folder, archive, service.rig)
    return _uploads.write_parts(folder, frameset, frames, service.rig)


async def _job(service, name, *args):
    from facebooth.booth import CaptureRejected

    try:
        result = await service.workers.run(name, *args)
    except (ApiError, CaptureRejected) as exc:
        if isinstance(exc, CaptureRejected) or exc.code == "capture_rejected":
            service.metrics.failures.labels(
                exc.stage if isinstance(exc, CaptureRejected) else exc.field or "unknown"
            ).inc()
        raise
    return result


# -- captures ------------------------------------------------------------------------------
@router.post(
    "/v1/captures",
    response_model=sc.Identification | sc.Enrolment,
    summary="identify a walker's frame set, or enrol it (?subject=ID&mode=enrol)",
)
async def post_capture(
    request: Request,
    who: Annotated[Caller, _roles("POST", "/v1/captures")],
    frameset: Frameset = None,
    frames: Frames = None,
    archive: Archive = None,
    mode: Annotated[Literal["identify", "enrol", "add"], Query()] = "identify",
    subject: Annotated[str | None, Query(min_length=1, max_length=128)] = None,
    name: Annotated[str | None, Query(min_length=1, max_length=256)] = None,
    top: Top = 5,
):
    service = _service(request)
    if mode != "identify":
        if who.role != OPERATOR:
            raise ApiError(403, "forbidden", f"a {who.role} key may not enrol", "mode")
        if subject is None:
            raise ApiError(422, "invalid", f"mode={mode} needs ?subject=ID", "subject")
        _check_subject(subject)
    booth_id = who.name if who.role == BOOTH else None
    with _uploads.private_folder() as folder:
        _frameset_folder(service, folder, frameset, frames, archive)
        if mode == "identify":
            result = await _job(service, "identify", str(folder), booth_id, top)
            service.metrics.observe_stages(result["timings_s"])
            return result
        result = await _job(service, "enrol", subject, [str(folder)], name, mode == "add", booth_id)
    for c in result["captures"]:
        service.metrics.observe_stages(c["timings_s"])
    return result


@router.post(
    "/v1/verify", response_model=sc.Verification, summary="1:1 check of a claimed identity"
)
async def post_verify(
    request: Request,
    who: Annotated[Caller, _roles("POST", "/v1/verify")],
    subject: SubjectId,
    frameset: Frameset = None,
    frames: Frames = None,
    archive: Archive = None,
):
    service = _service(request)
    _check_subject(subject)
    with _uploads.private_folder() as folder:
        _frameset_folder(service, folder, frameset, frames, archive)
        return await _job(
            service, "verify", subject, str(folder), who.name if who.role == BOOTH else None
        )


@router.post(
    "/v1/identify-image",
    response_model=sc.ImageIdentification,
    summary="identify one grey photo by the gallery's illumination cones",
)
async def post_identify_image(
    request: Request,
    who: Annotated[Caller, _roles("POST", "/v1/identify-image")],
    image: Annotated[UploadFile, File(description="grey PNG, PGM or TIFF")],
    top: Top = 5,
    encoding: Annotated[Literal["linear", "srgb"], Query()] = "linear",
):
    service = _service(request)
    with _uploads.private_folder() as folder:
        path = _uploads.write_image(folder, image)
        return await _job(
            service,
            "identify_image",
            str(path),
            who.name if who.role == BOOTH else None,
            top,
            encoding,
        )


# -- subjects ------------------------------------------------------------------------------
def _subject_json(info) -> dict:
    return {
        "subject_id": info.subject_id,
        "name": info.name,
        "consent_at": info.consent_at,
        "created_at": info.created_at,
        "n_captures": info.n_captures,
        "n_templates": info.n_templates,
    }


@router.get("/v1/subjects", response_model=sc.SubjectPage, summary="enrolled subjects, paged")
def list_subjects(
    request: Request,
    who: Annotated[Caller, _roles("GET", "/v1/subjects")],
    q: Annotated[str | None, Query(max_length=128, description="part of the id or name")] = None,
    offset: Offset = 0,
    limit: Limit = 50,
):
    gallery = _service(request).gallery
    if q:
        needle = q.casefold()
        found = [
            s
            for s in gallery.subjects()
            if needle in s.subject_id.casefold() or needle in (s.name or "").casefold()
        ]
        total, page = len(found), found[offset : offset + limit]
    else:
        total, page = gallery.count_subjects(), gallery.subjects(limit=limit, offset=offset)
    return {
        "total": total,
        "offset": offset,
        "limit": limit,
        "subjects": [_subject_json(s) for s in page],
    }


@router.post(
    "/v1/subjects",
    response_model=sc.Enrolment,
    status_code=201,
    summary="enrol a subject from frame-set zips (one per capture)",
)
async def create_subject(
    request: Request,
    who: Annotated[Caller, _roles("POST", "/v1/subjects")],
    subject: Annotated[str, Form(min_length=1, max_length=128)],
    archives: Annotated[list[UploadFile], File(description="frame-set zips, one per capture")],
    name: Annotated[str | None, Form(min_length=1, max_length=256)] = None,
):
    service = _service(request)
    _check_subject(subject)
    if len(archives) > 16:
        raise ApiError(413, "too_large", "at most 16 archives per enrolment", "archives")
    with _uploads.private_folder() as root:
        folders = []
        for i, archive in enumerate(archives):
            folder = root / f"capture-{i}"
            folder.mkdir(mode=0o700)
            folders.append(str(_uploads.write_archive(folder, archive, service.rig)))
        result = await _job(service, "enrol", subject, folders, name, False, None)
    for c in result["captures"]:
        service.metrics.observe_stages(c["timings_s"])
    return result


@router.get(
    "/v1/subjects/{subject_id}",
    response_model=sc.SubjectDetail,
    summary="a subject and its captures (no biometric data)",
)
def get_subject(
    request: Request,
    subject_id: str,
    who: Annotated[Caller, _roles("GET", "/v1/subjects/{subject_id}")],
):
    gallery = _service(request).gallery
    _check_subject(subject_id, "subject_id", lookup=True)
    info = gallery.subject(subject_id)
    captures = [
        {
            "id": c.id,
            "session": c.session,
            "booth_id": c.booth_id,
            "rig": c.rig,
            "captured_at": c.captured_at,
            "quality": dict(c.quality),
            "templates": [f"{t.kind}:{t.version}" for t in c.templates],
            "renderings": list(RENDERINGS) if RECONSTRUCTION_ROLE in c.files else [],
        }
        for c in gallery.captures(subject_id)
    ]
    return {"subject": _subject_json(info), "captures": captures}


@router.delete(
    "/v1/subjects/{subject_id}",
    response_model=sc.Erasure,
    summary="erase a subject completely; the erasure report",
)
def delete_subject(
    request: Request,
    subject_id: str,
    who: Annotated[Caller, _roles("DELETE", "/v1/subjects/{subject_id}")],
):
    from facebooth._command import jsonable

    gallery = _service(request).gallery
    _check_subject(subject_id, "subject_id", lookup=True)
    report = gallery.delete_subject(subject_id)
    gallery.record_audit("erase", key_id=who.key_id, subject_id=subject_id)
    return jsonable(report)


@router.get(
    "/v1/subjects/{subject_id}/captures/{capture_id}/{rendering}",
    summary="a stored capture's normal map, albedo, height (PNG) or mesh (PLY); audited",
    response_class=Response,
    responses={200: {"content": {"image/png": {}, "application/octet-stream": {}}}},
)
async def get_rendering(
    request: Request,
    subject_id: str,
    capture_id: Annotated[int, PathParam(ge=1, le=2**62)],
    rendering: Rendering,
    who: Annotated[
        Caller, _roles("GET", "/v1/subjects/{subject_id}/captures/{capture_id}/{rendering}")
    ],
):
    service = _service(request)
    _check_subject(subject_id, "subject_id", lookup=True)
    gallery = service.gallery
    loop = asyncio.get_running_loop()
    info = await loop.run_in_executor(None, gallery.capture, capture_id)
    if info.subject_id != subject_id:
        raise ApiError(404, "not_found", f"subject {subject_id!r} has no capture {capture_id}")
    if RECONSTRUCTION_ROLE not in info.files:
        raise ApiError(
            404,
            "not_found",
            f"capture {capture_id} keeps no reconstruction (it was not enrolled through the service)",
        )
    # The read is recorded before the data leaves: no audit row, no data.
    await loop.run_in_executor(
        None,
        lambda: gallery.record_audit(
            rendering.value, key_id=who.key_id, subject_id=subject_id, capture_id=capture_id
        ),
    )
    data = await _job(service, "render", capture_id, rendering.value)
    media = "image/png" if rendering.value.endswith(".png") else "application/octet-stream"
    return Response(data, media_type=media, headers={"Cache-Control": "no-store"})


# -- events and audit ------------------------------------------------------------------------
def _event_json(e) -> dict:
    return {
        "id": e.id,
        "kind": e.kind,
        "occurred_at": e.occurred_at,
        "decision": e.decision,
        "booth_id": e.booth_id,
        "rig": e.rig,
        "threshold": e.threshold,
        "score": e.score,
        "subject_id": e.subject_id,
        "stage": e.stage,
        "reason": e.reason,
        "candidates": [
            {"rank": c.rank, "subject": c.subject, "score": c.score} for c in e.candidates
        ],
    }


def _booth_filter(who: Caller, booth: str | None) -> str | None:
    if who.role != BOOTH:
        return booth
    if booth is not None and booth != who.name:
        raise ApiError(403, "forbidden", "a booth key reads its own booth's events only", "booth")
    return who.name


Kind = Annotated[Literal["identify", "verify", "failed_capture"] | None, Query()]
BoothQ = Annotated[str | None, Query(min_length=1, max_length=64, description="booth id")]


def _events(gallery, kind, booth, since, after_id=None, limit=None):
    # gallery.events filters by kind only; booth and time are filtered here, newest first
    out = []
    for e in gallery.events(kind=kind, limit=limit):
        if since is not None and e.occurred_at < since:
            break
        if after_id is not None and e.id <= after_id:
            continue
        if booth is None or e.booth_id == booth:
            out.append(e)
    return out


def _aware(since):
    if since is not None and since.tzinfo is None:
        raise ApiError(422, "invalid", "since must carry a time zone (e.g. ...Z)", "since")
    return since


@router.get("/v1/events", response_model=sc.EventPage, summary="stored events, newest first")
def list_events(
    request: Request,
    who: Annotated[Caller, _roles("GET", "/v1/events")],
    since: Annotated[dt.datetime | None, Query(description="ISO 8601 time with zone")] = None,
    kind: Kind = None,
    booth: BoothQ = None,
    offset: Offset = 0,
    limit: Limit = 50,
):
    booth = _booth_filter(who, booth)
    # without a booth or time filter the page is the newest offset + limit of the kind
    enough = offset + limit if booth is None and since is None else None
    found = _events(_service(request).gallery, kind, booth, _aware(since), limit=enough)
    return {
        "offset": offset,
        "limit": limit,
        "events": [_event_json(e) for e in found[offset : offset + limit]],
    }


@router.get(
    "/v1/events/stream",
    summary="new events as server-sent events (id: the event id; Last-Event-ID resumes)",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
)
async def stream_events(
    request: Request,
    who: Annotated[Caller, _roles("GET", "/v1/events/stream")],
    kind: Kind = None,
    booth: BoothQ = None,
    max_events: Annotated[int | None, Query(ge=1, le=10**6)] = None,
    timeout_s: Annotated[float | None, Query(gt=0, le=86400)] = None,
    last_event_id: Annotated[int | None, Header(ge=0, le=2**62)] = None,
):
    service = _service(request)
    booth = _booth_filter(who, booth)
    gallery = service.gallery
    loop = asyncio.get_running_loop()
    if last_event_id is None:
        newest = await loop.run_in_executor(None, lambda: gallery.events(limit=1))
        last_event_id = newest[0].id if newest else 0

    async def events():
        nonlocal last_event_id
        sent, started, quiet = 0, loop.time(), loop.time()
        yield ": stream of facebooth events\n\n"
        while not service.closing:
            if timeout_s is not None and loop.time() - started >= timeout_s:
                return
            if await request.is_disconnected():
                return
            found = await loop.run_in_executor(
                None, _events, gallery, kind, booth, None, last_event_id, 200
            )
            for e in reversed(found):  # oldest first
                last_event_id = max(last_event_id, e.id)
                data = json.dumps(_event_json(e), default=str)
                yield f"id: {e.id}\nevent: {e.kind}\ndata: {data}\n\n"
                sent += 1
                quiet = loop.time()
                if max_events is not None and sent >= max_events:
                    return
            if loop.time() - quiet >= STREAM_HEARTBEAT_S:
                yield ": keep-alive\n\n"
                quiet = loop.time()
            await asyncio.sleep(STREAM_POLL_S)

    return StreamingResponse(
        events(), media_type="text/event-stream", headers={"Cache-Control": "no-store"}
    )


@router.get("/v1/audit", response_model=sc.AuditPage, summary="the audit log, newest first")
def list_audit(
    request: Request,
    who: Annotated[Caller, _roles("GET", "/v1/audit")],
    subject: Annotated[str | None, Query(min_length=1, max_length=128)] = None,
    key: Annotated[str | None, Query(pattern="^[0-9a-f]{12}$")] = None,
    since: Annotated[dt.datetime | None, Query()] = None,
    offset: Offset = 0,
    limit: Limit = 50,
):
    if subject is not None:
        _check_subject(subject, lookup=True)
    rows = _service(request).gallery.audit_log(
        subject_id=subject, key_id=key, since=_aware(since), offset=offset, limit=limit
    )
    return {
        "offset": offset,
        "limit": limit,
        "entries": [
            {
                "id": r.id,
                "occurred_at": r.occurred_at,
                "key_id": r.key_id,
                "subject_id": r.subject_id,
                "capture_id": r.capture_id,
                "what": r.what,
            }
            for r in rows
        ],
    }
