"""Python client of the GRIP HTTP service (DESIGN §5), sync and async (httpx; the ``serve`` extra).

    from grip.client import Client
    with Client("http://127.0.0.1:8000", api_key=None) as c:
        c.wait_ready()
        out = c.register("frame.png", "fragment.npy", {"fx": 570.3, "fy": 570.3, "cx": 320, "cy": 240},
                         options={"seed": 0})
    out["success"], out["pose"], out["num_inliers"]

``image``: a path, PNG / JPEG bytes or an (H, W, 3) uint8 RGB array (sent as PNG); ``cloud``: a path, .ply /
.npy bytes or an (N, 3) float array (sent as .npy); ``intrinsics``: ``{"fx", "fy", "cx", "cy"}``, a 3x3 K or
``(fx, fy, cx, cy)``; ``initial_pose``: 4x4 ``T_camera_from_cloud``. A non-200 answer raises
:class:`ServiceError` with the service's status, error code and message (``retry_after`` on 503)."""

from __future__ import annotations

import asyncio
import io
import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np

from grip.errors import GripError

ImageInput = str | os.PathLike | bytes | np.ndarray
CloudInput = str | os.PathLike | bytes | np.ndarray
IntrinsicsInput = Mapping[str, float] | Sequence[float] | np.ndarray


class ServiceError(GripError):
    """The service answered an error (``status`` None: it could not be reached)."""

    def __init__(self, status: int | None, code: str, message: str, retry_after: float | None = None) -> None:
        self.status, self.code, self.message, self.retry_after = status, code, message, retry_after
        super().__init__(f"{code}: {message}" if status is None else f"HTTP {status} {code}: {message}")


def intrinsics_json(intrinsics: IntrinsicsInput) -> str:
    """``{"fx", "fy", "cx", "cy"}`` JSON from a mapping, a 3x3 K or four numbers."""
    if isinstance(intrinsics, Mapping):
        return json.dumps({k: float(intrinsics[k]) for k in ("fx", "fy", "cx", "cy")})
    a = np.asarray(intrinsics, np.float64)
    if a.shape == (3, 3):
        a = np.array([a[0, 0], a[1, 1], a[0, 2], a[1, 2]])
    if a.shape != (4,):
        raise ValueError(f"intrinsics must be {{fx, fy, cx, cy}}, a 3x3 K or 4 numbers, got shape {a.shape}")
    return json.dumps(dict(zip(("fx", "fy", "cx", "cy"), a.tolist())))


def _image_part(image: ImageInput) -> tuple[str, bytes, str]:
    if isinstance(image, np.ndarray):
        ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(image, np.uint8), cv2.COLOR_RGB2BGR))
        if not ok:
            raise ValueError("could not encode the image as PNG")
        return "image.png", buf.tobytes(), "image/png"
    if isinstance(image, bytes):
        return "image", image, "application/octet-stream"
    path = Path(image)
    kind = "image/jpeg" if path.suffix.lower() in (".jpg", ".jpeg") else "image/png"
    return path.name, path.read_bytes(), kind


def _cloud_part(cloud: CloudInput) -> tuple[str, bytes, str]:
    if isinstance(cloud, np.ndarray):
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(cloud, np.float32), allow_pickle=False)
        return "cloud.npy", buf.getvalue(), "application/octet-stream"
    if isinstance(cloud, bytes):
        return "cloud", cloud, "application/octet-stream"
    path = Path(cloud)
    return path.name, path.read_bytes(), "application/octet-stream"


def register_request(
    image: ImageInput,
    cloud: CloudInput,
    intrinsics: IntrinsicsInput,
    initial_pose: np.ndarray | Sequence[Sequence[float]] | None = None,
    options: Mapping[str, Any] | None = None,
) -> tuple[dict[str, tuple[str, bytes, str]], dict[str, str]]:
    """The multipart ``files`` and ``data`` of ``POST /register``."""
    data = {"intrinsics": intrinsics_json(intrinsics)}
    if initial_pose is not None:
        data["initial_pose"] = json.dumps(np.asarray(initial_pose, np.float64).tolist())
    if options:
        data["options"] = json.dumps(dict(options))
    return {"image": _image_part(image), "cloud": _cloud_part(cloud)}, data


def _headers(api_key: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {api_key}"} if api_key else {}


def _result(response: httpx.Response) -> dict[str, Any]:
    if response.status_code == 200:
        return response.json()
    try:
        err = response.json()["error"]
        code, message = str(err["code"]), str(err["message"])
    except (ValueError, KeyError, TypeError):
        code, message = "http_error", response.text[:200]
    retry = response.headers.get("retry-after")
    raise ServiceError(response.status_code, code, message, float(retry) if retry else None)


class Client:
    """Synchronous client (module doc)."""

    def __init__(self, url: str, *, api_key: str | None = None, timeout: float = 120.0, **httpx_args: Any):
        self._http = httpx.Client(base_url=url.rstrip("/"), headers=_headers(api_key), timeout=timeout,
                                  **httpx_args)  # fmt: skip

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _send(self, method: str, path: str, **kw: Any) -> httpx.Response:
        try:
            return self._http.request(method, path, **kw)
        except httpx.HTTPError as exc:
            raise ServiceError(None, "unreachable", f"{type(exc).__name__}: {exc}") from None

    def register(self, image: ImageInput, cloud: CloudInput, intrinsics: IntrinsicsInput,
                 initial_pose: Any = None, **options: Any) -> dict[str, Any]:  # fmt: skip
        """``POST /register`` -> the response JSON; ``options``: solver, seed, return_correspondences,
        max_correspondences, hypotheses, cloud_up."""
        files, data = register_request(image, cloud, intrinsics, initial_pose, options)
        return _result(self._send("POST", "/register", files=files, data=data))

    def ready(self) -> bool:
        try:
            return self._http.get("/readyz").status_code == 200
        except httpx.HTTPError:
            return False

    def wait_ready(self, timeout: float = 60.0, interval: float = 0.1) -> None:
        """Poll ``/readyz`` until 200 (ServiceError after ``timeout`` seconds)."""
        deadline = time.monotonic() + timeout
        while not self.ready():
            if time.monotonic() > deadline:
                raise ServiceError(None, "not_ready", f"not ready after {timeout} s")
            time.sleep(interval)

    def version(self) -> dict[str, Any]:
        return _result(self._send("GET", "/version"))


class AsyncClient:
    """Asynchronous client: the same methods as :class:`Client`, awaited."""

    def __init__(self, url: str, *, api_key: str | None = None, timeout: float = 120.0, **httpx_args: Any):
        self._http = httpx.AsyncClient(base_url=url.rstrip("/"), headers=_headers(api_key), timeout=timeout,
                                       **httpx_args)  # fmt: skip

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *_: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _send(self, method: str, path: str, **kw: Any) -> httpx.Response:
        try:
            return await self._http.request(method, path, **kw)
        except httpx.HTTPError as exc:
            raise ServiceError(None, "unreachable", f"{type(exc).__name__}: {exc}") from None

    async def register(self, image: ImageInput, cloud: CloudInput, intrinsics: IntrinsicsInput,
                       initial_pose: Any = None, **options: Any) -> dict[str, Any]:  # fmt: skip
        files, data = register_request(image, cloud, intrinsics, initial_pose, options)
        return _result(await self._send("POST", "/register", files=files, data=data))

    async def ready(self) -> bool:
        try:
            return (await self._http.get("/readyz")).status_code == 200
        except httpx.HTTPError:
            return False

    async def wait_ready(self, timeout: float = 60.0, interval: float = 0.1) -> None:
        deadline = time.monotonic() + timeout
        while not await self.ready():
            if time.monotonic() > deadline:
                raise ServiceError(None, "not_ready", f"not ready after {timeout} s")
            await asyncio.sleep(interval)

    async def version(self) -> dict[str, Any]:
        return _result(await self._send("GET", "/version"))
