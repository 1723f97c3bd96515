"""Who is calling: the ``X-API-Key`` header checked against the gallery's keys, and roles.

:func:`caller` is a FastAPI dependency that returns the :class:`Caller` or refuses with
401; :func:`allow` makes one that also refuses other roles with 403. Which route lets
which role in is written once, in :data:`facebooth.service._routes.ROUTE_ROLES`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import APIKeyHeader

from facebooth.service._errors import ApiError

HEADER = "X-API-Key"

_scheme = APIKeyHeader(name=HEADER, auto_error=False, description="fbk_<key id>_<secret>")


@dataclass(frozen=True)
class Caller:
    """The key of a request: its public id, its holder's name (a booth's id) and role."""

    key_id: str
    name: str
    role: str


def caller(request: Request, key: Annotated[str | None, Depends(_scheme)]) -> Caller:
    """The caller of ``request``; 401 without a valid, unrevoked key."""
    from gallery_db import ApiKeyError

    if not key:
        raise ApiError(401, "unauthorized", f"this needs an API key in the {HEADER} header", HEADER)
    try:
        info = request.app.state.service.gallery.authenticate_api_key(key)
    except ApiKeyError as exc:
        raise ApiError(401, "unauthorized", str(exc), HEADER) from None
    return Caller(info.key_id, info.name, info.role)


def allow(*roles: str):
    """A dependency that admits keys of ``roles`` only (403 for the others)."""

    def check(who: Annotated[Caller, Depends(caller)]) -> Caller:
        if who.role not in roles:
            raise ApiError(
                403,
                "forbidden",
                f"a {who.role} key may not do this (it needs a key of role {' or '.join(roles)})",
                HEADER,
            )
        return who

    check.roles = roles
    return check
