"""The booth as a service: a REST API (FastAPI) for booths, operators and auditors.

- :func:`create_app`: the ASGI app on one gallery (``facebooth serve`` runs it with
  uvicorn): ``POST /v1/captures`` (identify, or ``?subject=ID&mode=enrol``),
  ``POST /v1/verify``, ``POST /v1/identify-image``, ``/v1/subjects`` (list, search, enrol,
  show, erase; a capture's ``normals.png``, ``albedo.png``, ``height.png``, ``mesh.ply``),
  ``/v1/events`` (paged, and ``/v1/events/stream`` as server-sent events),
  ``/v1/audit``, ``/healthz``, ``/metrics``, ``/openapi.json``.
- :data:`ROUTE_ROLES`: which key role (``booth``, ``operator``, ``auditor``) each route
  admits.

Keys are the gallery's (:meth:`gallery_db.Gallery.create_api_key`, ``facebooth keys``);
every read of biometric data is written to the gallery's audit log first. Errors are
one JSON body ``{"error": {"code", "message", "field"}}``.

Importing this package imports neither FastAPI nor the pipeline; :func:`create_app` does.
"""

from __future__ import annotations


def create_app(db_url=None, **options):
    """The service's ASGI app; see :func:`facebooth.service._app.create_app`."""
    from facebooth.service._app import create_app as _create

    return _create(db_url, **options)


def __getattr__(name):
    if name == "ROUTE_ROLES":
        from facebooth.service._routes import ROUTE_ROLES

        return ROUTE_ROLES
    raise AttributeError(name)


__all__ = ["ROUTE_ROLES", "create_app"]
