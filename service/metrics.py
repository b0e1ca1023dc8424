"""Prometheus metrics of one app (its own registry, so several apps in one process do not collide):
requests by route / method / status, request latency by route, per-stage latency from each registration's
``timings_ms``, registrations in flight, queue depth, rejected requests by reason, and the process's own
``process_*`` metrics (resident memory, CPU seconds, open fds; Linux only, empty elsewhere), which the
default registry would have but a custom one needs added: ``grip loadtest --soak`` samples the RSS."""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    ProcessCollector,
    generate_latest,
)

STAGE_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)


class Metrics:
    content_type = CONTENT_TYPE_LATEST

    def __init__(self, in_flight: Callable[[], float], queue_depth: Callable[[], float]) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter("grip_http_requests_total", "HTTP requests by route, method and status",
                                ["route", "method", "status"], registry=r)  # fmt: skip
        self.latency = Histogram("grip_http_request_duration_seconds", "HTTP request latency by route",
                                 ["route"], buckets=STAGE_BUCKETS, registry=r)  # fmt: skip
        self.stage = Histogram("grip_stage_duration_seconds", "registration time per stage (timings_ms)",
                               ["stage"], buckets=STAGE_BUCKETS, registry=r)  # fmt: skip
        self.rejected = Counter("grip_rejected_total", "requests refused: overload, timeout, auth, limits",
                                ["reason"], registry=r)  # fmt: skip
        self.registrations = Counter("grip_registrations_total", "registrations by outcome",
                                     ["success"], registry=r)  # fmt: skip
        Gauge("grip_in_flight", "registrations running now", registry=r).set_function(in_flight)
        Gauge("grip_queue_depth", "registrations waiting for a worker", registry=r).set_function(queue_depth)
        ProcessCollector(registry=r)  # process_resident_memory_bytes, process_cpu_seconds_total, ...

    def observe_request(self, route: str, method: str, status: int, seconds: float) -> None:
        self.requests.labels(route, method, str(status)).inc()
        self.latency.labels(route).observe(seconds)

    def observe_registration(self, success: bool, timings_ms: dict[str, float | None]) -> None:
        self.registrations.labels(str(bool(success)).lower()).inc()
        for stage, ms in timings_ms.items():
            if ms is not None:
                self.stage.labels(stage).observe(ms / 1000.0)

    def render(self) -> bytes:
        return generate_latest(self.registry)
