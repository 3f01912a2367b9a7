"""Prometheus metrics and the request-accounting middleware.

Each app owns its registry, so that several apps in one process (tests) do not collide.
Requests are labelled by route template (`/v1/noise/points`), never by raw path, so that
label cardinality stays bounded.
"""

from __future__ import annotations

import time

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "gabortex_requests",
            "HTTP requests by route, method and status.",
            ["route", "method", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "gabortex_request_seconds",
            "Request latency by route.",
            ["route"],
            buckets=(0.005, 0.01, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120),
            registry=self.registry,
        )
        self.samples = Counter(
            "gabortex_samples",
            "Noise samples evaluated, by endpoint.",
            ["endpoint"],
            registry=self.registry,
        )
        self.queue_depth = Gauge(
            "gabortex_queue_depth", "Requests admitted and not finished.", registry=self.registry
        )
        self.queue_limit = Gauge(
            "gabortex_queue_limit", "Admission limit of the queue.", registry=self.registry
        )
        self.device = Gauge(
            "gabortex_device_info",
            "The Warp device in use (value 1).",
            ["device"],
            registry=self.registry,
        )
        self.ready = Gauge(
            "gabortex_ready", "1 once kernels are loaded and warm.", registry=self.registry
        )


class RequestMetrics:
    """ASGI middleware: count and time every HTTP request by its route template."""

    def __init__(self, app, metrics: Metrics):
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        status = {"code": 500}
        t0 = time.perf_counter()

        async def send_wrapper(message):
            await send(message)
            # counted once the server took the start: one it refused (a header it cannot
            # write) left the client without an answer, and stays a 500
            if message["type"] == "http.response.start":
                status["code"] = message["status"]

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            name = getattr(route, "path", None) or "unmatched"
            self.metrics.requests.labels(name, scope.get("method", ""), str(status["code"])).inc()
            self.metrics.latency.labels(name).observe(time.perf_counter() - t0)
