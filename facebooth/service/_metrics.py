"""The service's Prometheus metrics, in a registry of its own (one per app).

- ``facebooth_requests_total{route, method, status}``: requests answered.
- ``facebooth_request_seconds{route}``: their latency.
- ``facebooth_stage_seconds{stage}``: the capture pipeline's stages (register, ambient,
  crop, normals, mask, integrate, total) and the gallery search, per walker.
- ``facebooth_queue_depth``: jobs waiting for or running in the worker pool.
- ``facebooth_failures_to_acquire_total{stage}``: frame sets the pipeline refused.
- ``facebooth_workers``: the pool's size.
"""

from __future__ import annotations

import time

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

# Seconds: a request answered from the gallery takes milliseconds, a walker's pipeline
# about 0.3 to 1 s on one core, a cold worker several seconds.
_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)


class Metrics:
    """The app's metrics and the middleware that counts its requests."""

    content_type = CONTENT_TYPE_LATEST

    def __init__(self, queue_depth):
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "facebooth_requests",
            "Requests answered",
            ("route", "method", "status"),
            registry=self.registry,
        )
        self.latency = Histogram(
            "facebooth_request_seconds",
            "Request latency",
            ("route",),
            buckets=_BUCKETS,
            registry=self.registry,
        )
        self.stages = Histogram(
            "facebooth_stage_seconds",
            "Seconds per pipeline stage and search, per walker",
            ("stage",),
            buckets=_BUCKETS,
            registry=self.registry,
        )
        self.failures = Counter(
            "facebooth_failures_to_acquire",
            "Frame sets the capture pipeline refused",
            ("stage",),
            registry=self.registry,
        )
        self.queue = Gauge(
            "facebooth_queue_depth", "Jobs waiting or running in the pool", registry=self.registry
        )
        self.queue.set_function(queue_depth)
        self.workers = Gauge("facebooth_workers", "Worker pool size", registry=self.registry)

    def observe_stages(self, timings: dict) -> None:
        for stage, seconds in timings.items():
            if isinstance(seconds, int | float):
                self.stages.labels(stage).observe(float(seconds))

    def render(self) -> bytes:
        return generate_latest(self.registry)


class CountRequests:
    """ASGI middleware counting every HTTP request by its route's path template."""

    def __init__(self, app, metrics: Metrics):
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        started = time.perf_counter()
        status = [500]

        async def sending(message):
            if message["type"] == "http.response.start":
                status[0] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, sending)
        finally:
            route = scope.get("route")
            name = getattr(route, "path", None) or "unmatched"
            self.metrics.requests.labels(name, scope["method"], str(status[0])).inc()
            self.metrics.latency.labels(name).observe(time.perf_counter() - started)
