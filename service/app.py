"""The FastAPI application (DESIGN §5): ``create_app(settings)``.

``POST /register`` reads the multipart upload (the body counted against ``max_body_bytes`` as it streams,
service.limits), checks the fields and headers (service.inputs), then decodes and registers on the bounded
worker pool (service.pool): 503 + Retry-After when full, 504 past ``request_timeout_s``. ``/healthz`` is 200
while the process lives, ``/readyz`` only once the bundle is loaded and warmed up (service.model)."""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.formparsers import MultiPartException
from starlette.requests import ClientDisconnect

import grip
from grip.errors import GripInputError
from grip.runtime.bundle import FORMAT_VERSION
from grip.runtime.response import registration_json
from service import inputs
from service.errors import (
    ApiError,
    api_error_handler,
    from_input_error,
    http_error_handler,
    validation_error_handler,
)
from service.limits import BodyLimitMiddleware, BodyTooLarge, declared_length, drain_body
from service.metrics import Metrics
from service.middleware import ApiKeyMiddleware, ObserveMiddleware
from service.model import ModelState
from service.pool import Overloaded, TimedOut, WorkerPool
from service.schemas import ErrorResponse, Health, RegisterResponse, VersionResponse
from service.settings import Settings

LOG = logging.getLogger("grip.service")
ROUTES = frozenset({"/register", "/healthz", "/readyz", "/metrics", "/version", "/docs", "/openapi.json"})

MULTIPART_SCHEMA = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["image", "cloud", "intrinsics"],
                    "properties": {
                        "image": {"type": "string", "format": "binary", "description": "PNG or JPEG, RGB"},
                        "cloud": {
                            "type": "string",
                            "format": "binary",
                            "description": ".ply (ASCII / binary) or .npy float (N, 3)",
                        },  # fmt: skip
                        "intrinsics": {
                            "type": "string",
                            "description": 'JSON {"fx", "fy", "cx", "cy"}',
                            "example": '{"fx": 570.3, "fy": 570.3, "cx": 320, "cy": 240}',
                        },  # fmt: skip
                        "initial_pose": {
                            "type": "string",
                            "description": "JSON 4x4 T_camera_from_cloud: "
                            "stage 1 is skipped and stage 2 refines it",  # fmt: skip
                            "example": "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]",
                        },
                        "options": {
                            "type": "string",
                            "description": "JSON {solver: ransac|weighted, seed, "
                            "return_correspondences, max_correspondences, hypotheses: 1..8, cloud_up: "
                            "the cloud frame's up axis (e.g. -y) when it is not +z, or auto}",  # fmt: skip
                            "example": '{"solver": "ransac", "seed": 0, "max_correspondences": 500, '
                            '"hypotheses": 1}',
                        },
                    },
                }
            }
        },
    }
}


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    what = {
        400: "undecodable image or cloud, bad multipart",
        401: "API key missing or wrong",
        413: "body, points or pixels over the limits",
        415: "unsupported format or content type",
        422: "well-formed but invalid (NaN, focal length, principal point, field types)",
        503: "not ready, or workers and queue full (Retry-After)",
        504: "registration timed out",
    }
    return {c: {"model": ErrorResponse, "description": what[c]} for c in codes}


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    model = ModelState(
        settings.bundle, settings.ort_threads, settings.warmup, settings.guided_starts, settings.guided_screen
    )
    pool = WorkerPool(settings.concurrency, settings.queue_size)
    metrics = Metrics(lambda: pool.in_flight, lambda: pool.queue_depth)
    retry = {"Retry-After": str(settings.retry_after_s)}

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        loading = asyncio.create_task(asyncio.to_thread(model.load))
        try:
            yield
        finally:
            pool.shutdown()
            if not loading.done():
                loading.cancel()

    app = FastAPI(
        title="GRIP registration service",
        version=grip.__version__,
        lifespan=lifespan,
        description="Image-to-point-cloud registration: POST an image, a point cloud and the camera "
        "intrinsics, get T_camera_from_cloud and the 2D-3D correspondences behind it.",
    )
    app.state.settings, app.state.model, app.state.pool, app.state.metrics = settings, model, pool, metrics
    app.add_exception_handler(ApiError, api_error_handler)
    app.add_exception_handler(StarletteHTTPException, http_error_handler)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    if settings.api_key is not None and settings.api_key.get_secret_value():
        app.add_middleware(ApiKeyMiddleware, api_key=settings.api_key.get_secret_value(),
                           max_body_bytes=settings.max_body_bytes,
                           drain_timeout_s=settings.drain_timeout_s)  # fmt: skip
    app.add_middleware(ObserveMiddleware, metrics=metrics, routes=ROUTES)

    def overloaded() -> ApiError:
        return ApiError(503, "overloaded", "all workers are busy and the queue is full; retry later", retry)

    def not_ready() -> ApiError:
        message = model.detail or "the model is loading" if model.status == "loading" else model.detail
        return ApiError(503, "not_ready", message or "the model is not ready", retry)

    async def refuse_early(request: Request, err: ApiError) -> ApiError:
        """``err`` (a 503 decided before the upload was read) after draining the upload (bounded by the body
        limit and ``drain_timeout_s``, each chunk dropped): closing with it unread would reset the
        connection, and the client would often lose the 503. A body the drain could not finish closes."""
        declared = declared_length(request.scope)
        done = False
        if declared is None or declared <= settings.max_body_bytes:
            _, done = await drain_body(request.receive, settings.max_body_bytes, settings.drain_timeout_s)
        if not done:
            err.headers = {**err.headers, "Connection": "close"}
        return err

    @app.post("/register", response_model=RegisterResponse, openapi_extra=MULTIPART_SCHEMA,
              responses=_errors(400, 401, 413, 415, 422, 503, 504),
              summary="Register an image with a point cloud")  # fmt: skip
    async def register(request: Request) -> Response:
        """Multipart: ``image``, ``cloud``, ``intrinsics``, optional ``initial_pose`` and ``options``.
        A failed registration is still 200, with ``success`` false and a ``reason``."""
        if not model.ready or model.registrar is None:
            metrics.rejected.labels("not_ready").inc()
            raise await refuse_early(request, not_ready())
        if pool.full:  # refuse before parsing the upload (only drained); admission proper comes after parsing
            metrics.rejected.labels("overloaded").inc()
            raise await refuse_early(request, overloaded())
        content_type = request.headers.get("content-type", "")
        if not content_type.lower().startswith("multipart/form-data"):
            given = content_type or "no content type"
            message = (
                f"send multipart/form-data (image, cloud, intrinsics[, initial_pose, options]), not {given!r}"
            )
            raise ApiError(415, "unsupported_media_type", message)
        try:
            form = await request.form(max_files=4, max_fields=8, max_part_size=1 << 20)
        except BodyTooLarge:
            raise
        except (MultiPartException, StarletteHTTPException, ValueError, ClientDisconnect) as exc:
            detail = getattr(exc, "detail", None) or getattr(exc, "message", None) or "malformed"
            raise ApiError(400, "bad_multipart", f"cannot parse the multipart body: {detail}") from None
        try:
            job = await inputs.parse(form, settings)
        finally:
            await form.close()
        registrar = model.registrar

        def work() -> tuple[dict[str, Any], bytes]:
            """Decode, register and serialise (off the event loop: thousands of correspondences)."""
            t = time.perf_counter()
            rgb, cloud = inputs.decode(job, settings)
            decode_ms = 1000.0 * (time.perf_counter() - t)
            o = job.options
            reg = registrar.register(rgb, cloud, job.K, job.initial_pose, solver=o.solver, seed=o.seed,
                                     hypotheses=o.hypotheses, cloud_up=o.cloud_up)  # fmt: skip
            total = 1000.0 * (time.perf_counter() - t)
            out = registration_json(reg, return_correspondences=o.return_correspondences,
                                    max_correspondences=o.max_correspondences,
                                    extra_timings={"decode": decode_ms, "total": total})  # fmt: skip
            return out, json.dumps(out, allow_nan=False, separators=(",", ":")).encode()  # NaN: a bug, a 500

        try:
            body, payload = await pool.run(work, settings.request_timeout_s)
        except Overloaded:
            metrics.rejected.labels("overloaded").inc()
            raise overloaded() from None
        except TimedOut:
            metrics.rejected.labels("timeout").inc()
            raise ApiError(
                504, "timeout", f"registration took longer than {settings.request_timeout_s} s"
            ) from None
        except GripInputError as exc:
            raise from_input_error(exc) from None
        except ApiError:
            raise
        except Exception:  # noqa: BLE001 - a server bug: log it, never show it
            LOG.exception("registration failed", extra={"access": {"request_id": request.state.request_id}})
            raise ApiError(
                500, "internal_error", f"internal error (request id {request.state.request_id})"
            ) from None
        metrics.observe_registration(body["success"], body["timings_ms"])
        return Response(payload, media_type="application/json")

    @app.get("/healthz", response_model=Health, summary="Liveness")
    async def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get(
        "/readyz", response_model=Health, responses=_errors(503), summary="Readiness: model loaded and warm"
    )
    async def readyz() -> dict[str, str]:
        if not model.ready:
            raise not_ready()
        return {"status": "ok"}

    @app.get("/metrics", summary="Prometheus metrics", response_class=Response)
    async def metrics_route() -> Response:
        return Response(metrics.render(), media_type=metrics.content_type)

    @app.get(
        "/version", response_model=VersionResponse, responses=_errors(401, 503), summary="Model and package"
    )
    async def version() -> dict[str, Any]:
        if model.registrar is None:
            raise not_ready()
        return {"model": model.registrar.model, "package": {"name": "grip-i2p", "version": grip.__version__},
                "bundle_format_version": FORMAT_VERSION}  # fmt: skip

    return app
