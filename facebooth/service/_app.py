"""The service's app: the gallery opened once, the worker pool, routes, errors, metrics."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

DEFAULT_MAX_UPLOAD_BYTES = 64 * 1024 * 1024
"""Largest request body read: 64 MiB (a booth's frame set of five 640x480 16-bit PNGs is
about 3 MB; an enrolment of several zips stays far below)."""


@dataclass
class Service:
    """What the routes share: the gallery for reads, the rig, the pool, the metrics."""

    gallery: object
    rig: object
    workers: object
    metrics: object
    closing: bool = False
    extra: dict = field(default_factory=dict)

    def booth_state(self) -> str:
        """``"ready"``, or why the booth's work is refused (no calibration, no models)."""
        stats = self.gallery.stats()
        if self.rig.name not in stats.active_calibrations:
            return f"no active calibration for rig {self.rig.name!r}"
        missing = {"descriptor", "matcher"} - set(stats.active_models)
        if missing:
            return f"no trained {' and '.join(sorted(missing))} model"
        return "ready"


def create_app(
    db_url=None,
    *,
    rig=None,
    workers: int | None = None,
    executor: str = "process",
    max_upload_bytes: int = DEFAULT_MAX_UPLOAD_BYTES,
):
    """The booth service as an ASGI app (FastAPI).

    Parameters
    ----------
    db_url : str, optional
        The gallery (see :func:`facebooth.booth.open_gallery`); it must exist at the
        current schema.
    rig : str or capture.Rig, optional
        The booths' rig (default: the default rig).
    workers : int, optional
        Size of the pool that runs the pipeline (default: the machine's cores).
    executor : {"process", "thread"}
        Pool of processes (each loads the booth once) or of threads (one booth shared).
    max_upload_bytes : int
        Largest request body; larger ones get 413 before they are read.

    The gallery is opened, the rig loaded and the pool started when the app starts
    (its lifespan), and closed when it stops.
    """
    from fastapi import FastAPI
    from fastapi.responses import Response

    from capture import DEFAULT_RIG_NAME, Rig, load_rig
    from facebooth import __version__
    from facebooth.booth import open_gallery
    from facebooth.service import _errors, _routes
    from facebooth.service import _schemas as sc
    from facebooth.service._metrics import CountRequests, Metrics
    from facebooth.service._uploads import BodyLimit
    from facebooth.service._work import Workers

    if (
        isinstance(max_upload_bytes, bool)
        or not isinstance(max_upload_bytes, int)
        or max_upload_bytes < 1
    ):
        raise ValueError(f"max_upload_bytes must be an int >= 1; got {max_upload_bytes!r}")
    rig = rig if isinstance(rig, Rig) else load_rig(rig or DEFAULT_RIG_NAME)
    pools = []  # the pool of the running app (started by its lifespan)
    metrics = Metrics(lambda: pools[-1].pending if pools else 0)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        gallery = open_gallery(db_url)
        try:
            pool = Workers(db_url, rig, workers=workers, executor=executor)
        except BaseException:
            gallery.close()
            raise
        try:
            await pool.start()
        except BaseException:
            pool.close()
            gallery.close()
            raise
        pools.append(pool)
        metrics.workers.set(pool.size)
        app.state.service = Service(gallery, rig, pool, metrics)
        try:
            yield
        finally:
            app.state.service.closing = True
            pool.close()
            gallery.close()

    app = FastAPI(
        title="facebooth",
        version=__version__,
        description="The booth as a service: captures, identification, subjects, events, audit. "
        "Every /v1 route needs an API key in the X-API-Key header (`facebooth keys create`).",
        lifespan=lifespan,
    )
    _errors.install(app)
    app.include_router(_routes.router)

    @app.get("/healthz", response_model=sc.Health, summary="liveness and the booth's readiness")
    def healthz():
        service = app.state.service
        gallery = service.gallery
        return {
            "status": "ok",
            "booth": service.booth_state(),
            "gallery": gallery.describe(),
            "schema_revision": gallery.schema_revision,
            "executor": service.workers.kind,
            "workers": service.workers.size,
            "queue_depth": service.workers.pending,
        }

    @app.get(
        "/metrics",
        summary="Prometheus metrics (text format)",
        response_class=Response,
        responses={200: {"content": {"text/plain": {}}}},
    )
    def prometheus_metrics():
        m = app.state.service.metrics
        return Response(m.render(), media_type=m.content_type)

    # Outermost first: the body limit refuses before anything reads; every answer counted.
    app.add_middleware(BodyLimit, max_bytes=max_upload_bytes)
    app.add_middleware(CountRequests, metrics=metrics)
    return app
