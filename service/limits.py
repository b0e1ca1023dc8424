"""Limits checked before anything is decoded: the request body (streamed and counted, never read whole
before the check), the image's pixel count from its PNG / JPEG header (decompression bombs), the cloud's
point count from its PLY / .npy header."""

from __future__ import annotations

import asyncio
import io
import json
import re
import struct
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

import numpy as np

from grip.errors import GripInputError
from service.errors import ApiError, error_body

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic): they carry the frame size
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_PLY_VERTEX = re.compile(rb"^element\s+vertex\s+(\d+)\s*$", re.MULTILINE)


class BodyTooLarge(ApiError):
    def __init__(self, limit: int, what: str = "request body") -> None:
        super().__init__(413, "body_too_large", f"{what} exceeds the limit of {limit} bytes")


# ----------------------------------------------------------------------------- images
def image_size(data: bytes, source: str = "image") -> tuple[int, int]:
    """(width, height) from a PNG IHDR or a JPEG SOF header, without decoding the pixels."""
    if not data:
        raise GripInputError(source, "empty image data", code="undecodable")
    if data.startswith(PNG_MAGIC):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise GripInputError(source, "truncated PNG header", field="header", code="undecodable")
        width, height = struct.unpack(">II", data[16:24])
        return int(width), int(height)
    if data.startswith(b"\xff\xd8"):
        return _jpeg_size(data, source)
    raise GripInputError(source, "not a PNG or JPEG image", code="unsupported_format")


def _jpeg_size(data: bytes, source: str) -> tuple[int, int]:
    i, n = 2, len(data)
    while i < n:
        if data[i] != 0xFF:
            raise GripInputError(source, "corrupt JPEG marker stream", field="header", code="undecodable")
        while i < n and data[i] == 0xFF:  # fill bytes
            i += 1
        if i >= n:
            break
        marker = data[i]
        i += 1
        if marker in (0x01, *range(0xD0, 0xD9)):  # standalone markers
            continue
        if marker in (0xD9, 0xDA):  # end of image / start of scan before any frame header
            break
        if i + 2 > n:
            break
        length = struct.unpack(">H", data[i : i + 2])[0]
        if marker in _SOF:
            if i + 7 > n or length < 7:
                break
            height, width = struct.unpack(">HH", data[i + 3 : i + 7])
            return int(width), int(height)
        i += length
    raise GripInputError(source, "JPEG has no frame header (truncated or corrupt)", field="header",
                         code="undecodable")  # fmt: skip


def check_image_pixels(data: bytes, max_pixels: int) -> tuple[int, int]:
    """(width, height) of the header; 413 above ``max_pixels``, 400 for a zero-sized image."""
    width, height = image_size(data)
    if width == 0 or height == 0:
        raise GripInputError("image", f"image header says {width}x{height} pixels", field="header",
                             code="undecodable")  # fmt: skip
    if width * height > max_pixels:
        raise ApiError(413, "image_too_large", f"image is {width}x{height} = {width * height} pixels, "
                       f"the limit is {max_pixels}")  # fmt: skip
    return width, height


# ----------------------------------------------------------------------------- clouds
def declared_points(data: bytes) -> int | None:
    """The point count a PLY / .npy header declares (None: no such header; the decoder reports it)."""
    if data.startswith(b"ply"):
        end = data.find(b"end_header", 0, 1 << 16)
        match = _PLY_VERTEX.search(data[: end if end >= 0 else 1 << 16].replace(b"\r", b""))
        return int(match.group(1)) if match else None
    if data.startswith(b"\x93NUMPY"):
        f = io.BytesIO(data)
        try:
            version = np.lib.format.read_magic(f)
            read = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            shape, _, _ = read(f)
        except Exception:  # noqa: BLE001 - a bad header is the decoder's to report
            return None
        return int(shape[0]) if len(shape) >= 1 else None
    return None


def check_points(count: int | None, max_points: int) -> None:
    if count is not None and count > max_points:
        raise ApiError(413, "too_many_points", f"cloud has {count} points, the limit is {max_points}")


# ----------------------------------------------------------------------------- the body
def _content_length(scope: Scope) -> bytes | None:
    return dict(scope.get("headers") or []).get(b"content-length")


def declared_length(scope: Scope) -> int | None:
    """The request's ``Content-Length`` as a number (None: absent or not a number)."""
    value = _content_length(scope)
    return int(value) if value is not None and value.strip().isdigit() else None


class BodyLimitMiddleware:
    """ASGI middleware: 413 when ``Content-Length`` declares more than ``max_bytes`` (before reading
    anything) or when the bytes actually received pass it (chunked or lying clients)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = int(max_bytes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = _content_length(scope)
        if declared is not None:
            if not declared.strip().isdigit():
                await _send_json(send, 400, "bad_request", "Content-Length is not a number")
                return
            if int(declared) > self.max_bytes:
                message = f"request body of {int(declared)} bytes exceeds the limit of {self.max_bytes} bytes"
                await _send_json(send, 413, "body_too_large", message)
                return
        received = 0
        started = False

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes)
            return message

        async def tracked(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted, tracked)
        except BodyTooLarge as exc:
            if started:
                raise
            await _send_json(send, exc.status, exc.code, exc.message)


async def drain_body(receive: Receive, max_bytes: int, timeout_s: float) -> tuple[int, bool]:
    """Read and discard the rest of a request body before an early refusal (401 / 503), so that the
    connection is not closed with the upload unread (the kernel would reset it, and the client would often
    see the reset instead of the answer). Stops when the body ends, after ``max_bytes``, after ``timeout_s``,
    on a disconnect, or on a :class:`BodyTooLarge` of the counting wrapper; each chunk is dropped at once.
    Returns (bytes read, whether the whole body was read)."""
    read = 0
    deadline = time.monotonic() + timeout_s
    try:
        while read < max_bytes:
            left = deadline - time.monotonic()
            if left <= 0:
                return read, False
            message = await asyncio.wait_for(receive(), left)
            if message["type"] != "http.request":  # http.disconnect
                return read, False
            read += len(message.get("body", b""))
            if not message.get("more_body", False):
                return read, True
    except (asyncio.TimeoutError, BodyTooLarge):
        pass
    return read, False


async def _send_json(send: Send, status: int, code: str, message: str) -> None:
    body = json.dumps(error_body(code, message)).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
               (b"connection", b"close")]  # fmt: skip
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
