"""One JSON error body for every failure: ``{"error": {"code", "message", "field"}}``.

Every exception a request can raise becomes that body with the status that fits (400
malformed request, 401 no or bad key, 403 role, 404 unknown, 409 conflict, 413 too large,
422 invalid content, 503 gallery busy or unreachable); an unexpected one becomes a 500
whose body says only that, while the traceback goes to the server's log. No response
ever carries a traceback.
"""

from __future__ import annotations

import logging

from pydantic import BaseModel

log = logging.getLogger("facebooth.service")


class ErrorDetail(BaseModel):
    code: str
    message: str
    field: str | None = None


class ErrorBody(BaseModel):
    """What every error response holds."""

    error: ErrorDetail


class ApiError(Exception):
    """A request refused with ``status``: a short ``code``, a one-line ``message``, the
    request ``field`` concerned (a parameter, a form field, a header) or None."""

    def __init__(self, status: int, code: str, message: str, field: str | None = None):
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.field = field

    def __reduce__(self):  # crosses process boundaries (the worker pool) intact
        return (type(self), (self.status, self.code, self.message, self.field))


ERROR_STATUSES = (400, 401, 403, 404, 409, 413, 422, 503)
"""The error statuses the API declares (500 is a bug, never declared)."""

ERROR_RESPONSES = {
    status: {"model": ErrorBody, "description": description}
    for status, description in (
        (400, "malformed request"),
        (401, "no API key, or an invalid one"),
        (403, "the key's role may not do this"),
        (404, "not found"),
        (409, "conflict with the gallery's state"),
        (413, "request or image too large"),
        (422, "invalid content"),
        (503, "the gallery is busy or cannot be reached; try again"),
    )
}


def body(code: str, message: str, field: str | None = None) -> dict:
    return {"error": {"code": code, "message": " ".join(str(message).split()), "field": field}}


def classify(exc: BaseException) -> ApiError:
    """The :class:`ApiError` an exception of the booth, the gallery or a check becomes."""
    import gallery_db as g
    from facebooth.booth import CaptureRejected

    if isinstance(exc, ApiError):
        return exc
    if isinstance(exc, CaptureRejected):
        return ApiError(422, "capture_rejected", str(exc), exc.stage)
    table = (
        (g.ApiKeyError, 401, "unauthorized"),
        (g.UnknownSubjectError, 404, "unknown_subject"),
        (g.NotFoundError, 404, "not_found"),
        (g.DuplicateSubjectError, 409, "duplicate_subject"),
        (g.DuplicateCaptureError, 409, "duplicate_capture"),
        (g.TemplateShapeError, 409, "template_shape"),
        (g.GalleryUnavailableError, 503, "gallery_unavailable"),  # and GalleryBusyError
        (g.KeyUnavailableError, 503, "key_unavailable"),
        (g.SchemaVersionError, 503, "schema_version"),
    )
    for cls, status, code in table:
        if isinstance(exc, cls):
            return ApiError(status, code, str(exc))
    if isinstance(exc, FileNotFoundError):  # a file the frame set names is not in the upload
        return ApiError(422, "missing_file", str(exc), "frameset")
    if isinstance(exc, ValueError):  # the library's checks: bad input, one line naming it
        return ApiError(422, "invalid", str(exc))
    return ApiError(500, "internal", "internal error (the server's log has the details)")


def install(app) -> None:
    """Exception handlers for everything: API errors, validation, HTTP errors, the rest."""
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse
    from starlette.exceptions import HTTPException

    def respond(error: ApiError, headers=None):
        return JSONResponse(
            body(error.code, error.message, error.field), status_code=error.status, headers=headers
        )

    async def on_validation(request, exc: RequestValidationError):
        first = exc.errors()[0] if exc.errors() else {}
        loc = [str(p) for p in first.get("loc", ()) if p not in ("body", "query", "path", "header")]
        field = ".".join(loc) or None
        message = first.get("msg", "invalid request")
        return respond(ApiError(422, "invalid", f"{field}: {message}" if field else message, field))

    async def on_http(request, exc: HTTPException):
        codes = {404: "not_found", 405: "method_not_allowed", 401: "unauthorized"}
        status = exc.status_code
        code = codes.get(status, "bad_request" if status < 500 else "internal")
        detail = exc.detail if isinstance(exc.detail, str) else "request refused"
        return respond(ApiError(status, code, detail), getattr(exc, "headers", None))

    async def on_any(request, exc: Exception):
        error = classify(exc)
        if error.status == 500:
            log.error("unexpected error on %s %s", request.method, request.url.path, exc_info=exc)
        headers = {"Retry-After": "1"} if error.status == 503 else None
        return respond(error, headers)

    import gallery_db

    app.add_exception_handler(RequestValidationError, on_validation)
    app.add_exception_handler(HTTPException, on_http)
    # The known kinds are handled inside the app (Starlette's exception middleware); a
    # handler for Exception alone runs in the outermost middleware, which answers and
    # then re-raises for the server to log.
    for cls in (ApiError, gallery_db.GalleryError, ValueError, OSError, Exception):
        app.add_exception_handler(cls, on_any)
