"""Error responses: every failure is ``{"error": {"code", "message"}}`` with the status codes of DESIGN §5,
never a stack trace or a path of the server's file system."""

from __future__ import annotations

import re

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from grip.errors import GripInputError

# GripInputError.code -> HTTP status
STATUS_OF_CODE = {
    "undecodable": 400,
    "not_found": 400,
    "unsupported_format": 415,
    "invalid_input": 422,
}
_PATH = re.compile(r"(?<![\w.])/(?:[\w.+-]+/)+[\w.+-]*")


class ApiError(Exception):
    """An error the service answers with: status, machine-readable code, human message, extra headers."""

    def __init__(self, status: int, code: str, message: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.headers = headers or {}


def scrub(message: str) -> str:
    """``message`` without absolute file-system paths (replaced by ``<path>``), at most 500 characters."""
    return _PATH.sub("<path>", message)[:500]


def from_input_error(exc: GripInputError) -> ApiError:
    """A GripInputError (a reader's or the engine's) -> its ApiError."""
    status = STATUS_OF_CODE.get(exc.code, 422)
    code = {400: "undecodable", 415: "unsupported_format", 422: "invalid_input"}[status]
    if exc.field == "count" and status == 422:
        code = "too_few_points"
    return ApiError(status, code, scrub(str(exc)))


def error_body(code: str, message: str) -> dict[str, dict[str, str]]:
    return {"error": {"code": code, "message": message}}


def error_response(err: ApiError) -> JSONResponse:
    return JSONResponse(error_body(err.code, err.message), status_code=err.status, headers=err.headers)


async def api_error_handler(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ApiError)
    return error_response(exc)


async def http_error_handler(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    codes = {401: "unauthorized", 404: "not_found", 405: "method_not_allowed", 413: "too_large"}
    code = codes.get(exc.status_code, "bad_request" if exc.status_code < 500 else "internal_error")
    message = exc.detail if isinstance(exc.detail, str) else "request rejected"
    return error_response(ApiError(exc.status_code, code, scrub(message), dict(exc.headers or {})))


async def validation_error_handler(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    parts = []
    for e in exc.errors()[:5]:
        where = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
        parts.append(f"{where}: {e.get('msg', 'invalid')}")
    return error_response(ApiError(422, "invalid_input", scrub("; ".join(parts) or "invalid request")))
