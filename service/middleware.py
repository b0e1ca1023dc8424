"""ASGI middlewares: :class:`ObserveMiddleware` (request id accepted / made and echoed in ``X-Request-ID``,
one JSON access-log line per request, request metrics) and :class:`ApiKeyMiddleware` (optional API key,
``Authorization: Bearer KEY`` or ``X-API-Key: KEY``, compared in constant time; decided from the headers,
then the upload is drained (bounded, discarded: service.limits.drain_body) and the 401 sent, so the client
is not reset before it reads it; the health and metrics routes stay open)."""

from __future__ import annotations

import hmac
import logging
import re
import time
import uuid

from service.limits import ASGIApp, Message, Receive, Scope, Send, _send_json, declared_length, drain_body
from service.metrics import Metrics

ACCESS = logging.getLogger("grip.access")
OPEN_PATHS = frozenset({"/healthz", "/readyz", "/metrics"})
_REQUEST_ID = re.compile(r"[A-Za-z0-9._:-]{1,128}")
# refusals counted here by status; the app counts its own (overloaded, timeout, not_ready)
REJECTED = {401: "unauthorized", 413: "too_large"}


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers") or []:
        if key.lower() == name:
            return value.decode("latin-1")
    return None


class ObserveMiddleware:
    def __init__(self, app: ASGIApp, metrics: Metrics, routes: frozenset[str]) -> None:
        self.app = app
        self.metrics = metrics
        self.routes = routes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        given = _header(scope, b"x-request-id")
        request_id = given if given and _REQUEST_ID.fullmatch(given) else uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = request_id
        start = time.perf_counter()
        status = 500

        async def tagged(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
                headers = [h for h in message.get("headers", []) if h[0].lower() != b"x-request-id"]
                message["headers"] = [*headers, (b"x-request-id", request_id.encode())]
            await send(message)

        try:
            await self.app(scope, receive, tagged)
        finally:
            seconds = time.perf_counter() - start
            path = scope.get("path", "")
            route = path if path in self.routes else "other"
            self.metrics.observe_request(route, scope.get("method", ""), status, seconds)
            if status in REJECTED:
                self.metrics.rejected.labels(REJECTED[status]).inc()
            client = scope.get("client")
            ACCESS.info("request", extra={"access": {
                "request_id": request_id, "method": scope.get("method"), "path": path, "status": status,
                "duration_ms": round(1000.0 * seconds, 2), "client": client[0] if client else None,
            }})  # fmt: skip


class ApiKeyMiddleware:
    """401 without the key. The refusal is decided from the headers; the body is then read and dropped (at
    most ``max_body_bytes``, for at most ``drain_timeout_s``) before the 401 goes out: closing with the upload
    unread would make the kernel reset the connection, and the client would often lose the answer. A body
    declared larger than ``max_body_bytes`` is not drained (it could not be, wholly): the 401 goes at once."""

    def __init__(self, app: ASGIApp, api_key: str, max_body_bytes: int = 64 << 20,
                 drain_timeout_s: float = 2.0) -> None:  # fmt: skip
        self.app = app
        self.key = api_key.encode()
        self.max_body_bytes = int(max_body_bytes)
        self.drain_timeout_s = float(drain_timeout_s)

    def _authorised(self, scope: Scope) -> bool:
        given = _header(scope, b"x-api-key")
        auth = _header(scope, b"authorization")
        if given is None and auth is not None and auth[:7].lower() == "bearer ":
            given = auth[7:].strip()
        return given is not None and hmac.compare_digest(given.encode("latin-1"), self.key)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("path") in OPEN_PATHS or self._authorised(scope):
            await self.app(scope, receive, send)
            return

        async def challenged(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), (b"www-authenticate", b"Bearer")]
            await send(message)

        declared = declared_length(scope)
        if declared is None or declared <= self.max_body_bytes:
            await drain_body(receive, self.max_body_bytes, self.drain_timeout_s)
        await _send_json(challenged, 401, "unauthorized", "missing or wrong API key (Authorization: Bearer "
                         "KEY or X-API-Key: KEY)")  # fmt: skip
