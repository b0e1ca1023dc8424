"""Early refusals drain the upload: a 401 (API key) or a 503 (``not_ready``, ``overloaded``) is decided before
the body is read, and closing the connection with a 2 MB upload unread makes the kernel reset it (TCP RST):
the client then sees a ReadError instead of the answer. These tests run a real uvicorn server on a free
loopback port (in a thread of the test process, the shipped torch-free bundle or a broken one) and send 40 big
uploads, 4 at a time over pooled connections (as grip loadtest does): every one must get its JSON refusal,
quickly, and none may be reset. Without the drain, runs reset 29-36 of the 40 401s and, with ``Connection:
close``, 24-25 of 40 ``not_ready`` and 14-22 of 40 ``overloaded`` 503s (keep-alive 503s were not reset).
Also the drain itself (service.limits.drain_body): bounded by bytes and time, stops on a disconnect, never
keeps the body."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

pytest.importorskip("fastapi")
uvicorn = pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")

from test_service_support import assert_error, free_port  # noqa: E402

from grip.runtime.bundle import DEFAULT_BUNDLE  # noqa: E402
from service.app import create_app  # noqa: E402
from service.limits import BodyTooLarge, drain_body  # noqa: E402
from service.settings import Settings  # noqa: E402

N_REQUESTS, CONCURRENCY = 40, 4
UPLOAD = os.urandom(2 * 1024 * 1024)  # ~2 MB: far more than the socket buffers hold


@contextmanager
def serving(settings: Settings) -> Iterator[tuple[str, object]]:
    """uvicorn with ``create_app(settings)`` on 127.0.0.1:<free port> in a thread; yields (url, app)."""
    app = create_app(settings)
    port = free_port()
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_config=None, access_log=False,
                            log_level="warning", lifespan="on")  # fmt: skip
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}", app
    finally:
        server.should_exit = True
        thread.join(15)


def _wait_model(url: str, status: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = httpx.get(url + "/readyz", timeout=5).text
        if (status == "ready" and '"ok"' in body) or (status == "failed" and "loading" not in body):
            return
        time.sleep(0.05)
    raise AssertionError(f"model not {status} after {timeout} s")


def _burst(url: str, headers: dict[str, str] | None = None) -> list[tuple[object, float]]:
    """N_REQUESTS 2-MB multipart uploads to /register, CONCURRENCY at a time over one pooled httpx.AsyncClient
    (as grip loadtest sends them): (the response or the exception raised, seconds) of each."""
    files = {"image": ("image.png", UPLOAD, "image/png"), "cloud": ("cloud.npy", UPLOAD[:1024])}
    data = {"intrinsics": '{"fx": 100, "fy": 100, "cx": 50, "cy": 50}'}
    request = httpx.Request("POST", url + "/register", files=files, data=data)
    body, kind = request.read(), request.headers["content-type"]

    async def run() -> list[tuple[object, float]]:
        limits = httpx.Limits(max_connections=CONCURRENCY, max_keepalive_connections=CONCURRENCY)
        async with httpx.AsyncClient(timeout=30, limits=limits) as client:
            gate = asyncio.Semaphore(CONCURRENCY)

            async def one() -> tuple[object, float]:
                async with gate:
                    t = time.monotonic()
                    try:
                        r = await client.post(url + "/register", content=body,
                                              headers={"Content-Type": kind, **(headers or {})})  # fmt: skip
                        return r, time.monotonic() - t
                    except httpx.HTTPError as exc:
                        return exc, time.monotonic() - t

            return list(await asyncio.gather(*(one() for _ in range(N_REQUESTS))))

    return asyncio.run(run())


def _tally(results: list[tuple[object, float]]) -> Counter:
    return Counter(r.status_code if isinstance(r, httpx.Response) else type(r).__name__ for r, _ in results)


def _broken_bundle(tmp_path):
    (tmp_path / "manifest.json").write_text("{not json")  # loads, fails: alive and never ready
    return tmp_path


@pytest.mark.slow
def test_401_reaches_the_client_of_a_big_upload(tmp_path):
    settings = Settings(bundle=_broken_bundle(tmp_path), api_key="k3y", warmup=False)
    with serving(settings) as (url, _):
        results = _burst(url)
        assert _tally(results) == {401: N_REQUESTS}, _tally(results)
        for r, dt in results:
            assert_error(r, 401, "unauthorized")
            assert r.headers["www-authenticate"] == "Bearer" and dt < 2.0, dt
        metrics = httpx.get(url + "/metrics").text
        assert f'grip_rejected_total{{reason="unauthorized"}} {float(N_REQUESTS)}' in metrics
        # a body declared over the limit is not drained (it could not be): the 401 comes at once
        with socket.create_connection(("127.0.0.1", int(url.rsplit(":", 1)[1])), timeout=5) as s:
            s.sendall(b"POST /register HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; "
                      b"boundary=b\r\nContent-Length: 1000000000000\r\n\r\n")  # fmt: skip
            t, chunks = time.monotonic(), []
            while chunk := s.recv(65536):
                chunks.append(chunk)
            assert time.monotonic() - t < settings.drain_timeout_s / 2
        head, _, body = b"".join(chunks).decode().partition("\r\n\r\n")
        assert head.startswith("HTTP/1.1 401") and json.loads(body)["error"]["code"] == "unauthorized"


CONNECTION = pytest.mark.parametrize("connection", ["keep-alive", "close"])


@pytest.mark.slow
@CONNECTION
def test_not_ready_503_reaches_the_client_of_a_big_upload(tmp_path, connection):
    with serving(Settings(bundle=_broken_bundle(tmp_path), warmup=False)) as (url, _):
        _wait_model(url, "failed")
        results = _burst(url, {"Connection": connection})
        assert _tally(results) == {503: N_REQUESTS}, _tally(results)
        for r, dt in results:
            assert_error(r, 503, "not_ready")
            assert r.headers["retry-after"] == "1" and dt < 1.0, dt


@pytest.mark.slow
@CONNECTION
def test_overloaded_503_reaches_the_client_of_a_big_upload(connection):
    """1 worker, no queue, the worker held by a job that waits on a gate: every upload is refused with 503 +
    Retry-After in well under a second, none reset; once the gate opens the service is ready again."""
    settings = Settings(bundle=DEFAULT_BUNDLE, concurrency=1, queue_size=0, warmup=False, ort_threads=1)
    with serving(settings) as (url, app):
        _wait_model(url, "ready")
        pool, gate = app.state.pool, threading.Event()
        holder = threading.Thread(target=lambda: asyncio.run(pool.run(lambda: gate.wait(60), 60)))
        holder.start()
        try:
            deadline = time.monotonic() + 10
            while not pool.full:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            results = _burst(url, {"Connection": connection})
        finally:
            gate.set()
            holder.join(10)
        assert _tally(results) == {503: N_REQUESTS}, _tally(results)
        for r, dt in results:
            assert_error(r, 503, "overloaded")
            assert r.headers["retry-after"] == "1" and dt < 1.0, dt
        assert httpx.get(url + "/readyz").status_code == 200 and not pool.full
        metrics = httpx.get(url + "/metrics").text
        assert f'grip_rejected_total{{reason="overloaded"}} {float(N_REQUESTS)}' in metrics


# ----------------------------------------------------------------------------- drain_body itself
def _receiver(messages, delay: float = 0.0):
    it = iter(messages)

    async def receive():
        if delay:
            await asyncio.sleep(delay)
        item = next(it)
        if isinstance(item, BaseException):
            raise item
        return item

    return receive


def _chunk(n: int, more: bool = True) -> dict:
    return {"type": "http.request", "body": b"x" * n, "more_body": more}


def test_drain_body_reads_to_the_end_and_stops_at_its_bounds():
    run = asyncio.run
    assert run(drain_body(_receiver([_chunk(10), _chunk(10), _chunk(5, False)]), 100, 1.0)) == (25, True)
    # max_bytes: stops once that much was read, the rest never asked for
    assert run(drain_body(_receiver([_chunk(60), _chunk(60), AssertionError("read on")]), 100, 1.0)) == (
        120,
        False,
    )
    # a disconnect ends it
    assert run(drain_body(_receiver([_chunk(10), {"type": "http.disconnect"}]), 100, 1.0)) == (10, False)
    # the counting wrapper's 413 ends it quietly
    assert run(drain_body(_receiver([_chunk(10), BodyTooLarge(15)]), 100, 1.0)) == (10, False)
    # a client that stops sending: the timeout ends it
    t = time.monotonic()
    assert run(drain_body(_receiver([_chunk(1)] * 1000, delay=0.05), 10**9, 0.3))[1] is False
    assert time.monotonic() - t < 1.0
