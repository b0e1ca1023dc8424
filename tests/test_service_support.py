"""Helpers of the service tests (no tests here): the tiny stage-2 bundle (exported once per test process
from conftest's random tiny checkpoint), payload builders, and :class:`Server`, a real ``grip serve``
process on a free loopback port, started in a Python where ``import torch`` fails, killed by its PID."""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

httpx = pytest.importorskip("httpx")  # the serve extra: without it the service tests skip

ROOT = Path(__file__).resolve().parents[1]
_BUNDLE: list[Path] = []
# the server process must register without torch: make `import torch` fail there
NO_TORCH_SERVE = (
    "import sys; sys.modules['torch'] = None; from grip.cli import main; sys.exit(main(sys.argv[1:]))"
)


def tiny_bundle(checkpoint: Path, out: Path) -> Path:
    """The bundle of ``checkpoint`` (exported once per process; later calls return the first export: the
    conftest checkpoints are seeded, so every module's is the same network)."""
    if not _BUNDLE:
        import torch

        from export.bundle import export_bundle

        torch.set_num_threads(1)
        export_bundle(checkpoint, out / "tiny-bundle")
        _BUNDLE.append(out / "tiny-bundle")
    return _BUNDLE[0]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def png_bytes(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


def jpeg_bytes(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def ply_bytes(points: np.ndarray, binary: bool = True) -> bytes:
    points = np.asarray(points, np.float32)
    fmt = "binary_little_endian" if binary else "ascii"
    header = f"ply\nformat {fmt} 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\n"
    header += "property float z\nend_header\n"
    if binary:
        return header.encode() + points.astype("<f4").tobytes()
    return (header + "".join(f"{x:.7g} {y:.7g} {z:.7g}\n" for x, y, z in points)).encode()


def intrinsics_field(K: np.ndarray) -> str:
    return json.dumps({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]})


def request_parts(pair, *, image: bytes | None = None, cloud: bytes | None = None, **fields: str):
    """(files, data) of a valid /register request for a benchmark pair, with any part replaced."""
    files = {
        "image": ("image.png", png_bytes(pair.read_image()) if image is None else image, "image/png"),
        "cloud": (
            "cloud.npy",
            npy_bytes(pair.read_cloud()) if cloud is None else cloud,
            "application/octet-stream",
        ),
    }
    data = {"intrinsics": intrinsics_field(pair.K), **fields}
    return files, data


class Server:
    """``grip serve`` as a subprocess on 127.0.0.1:<free port> with ``GRIP_*`` settings ``env``; its stderr
    (the JSON logs) goes to ``log``. Use as a context manager: waits for /readyz, kills the PID after."""

    def __init__(self, bundle: Path | None, log: Path, **env: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.bundle, self.log, self.env = bundle, log, env
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> Server:
        env = {
            **os.environ,
            "GRIP_ORT_THREADS": "1",
            **{f"GRIP_{k.upper()}": str(v) for k, v in self.env.items()},
        }
        args = ["serve", "--host", "127.0.0.1", "--port", str(self.port)]
        if self.bundle is not None:
            args += ["--bundle", str(self.bundle)]
        self._err = open(self.log, "wb")  # noqa: SIM115 - closed in __exit__
        self.proc = subprocess.Popen([sys.executable, "-c", NO_TORCH_SERVE, *args], cwd=ROOT, env=env,
                                     stdout=self._err, stderr=subprocess.STDOUT)  # fmt: skip
        try:
            self.wait_ready(120.0)
        except BaseException:
            self.__exit__()
            raise
        return self

    def wait_ready(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.proc is not None
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"server exited with {self.proc.returncode}: {self.log.read_text()[-2000:]}"
                )
            try:
                if httpx.get(self.url + "/readyz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise RuntimeError(f"server not ready after {timeout} s: {self.log.read_text()[-2000:]}")

    def __exit__(self, *_: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        self._err.close()


def assert_error(response: httpx.Response, status: int, code: str | None = None) -> dict:
    """``status`` with the JSON error body, no traceback and no server path in it."""
    assert response.status_code == status, (response.status_code, response.text[:500])
    body = response.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message"}, body
    assert code is None or body["error"]["code"] == code, body
    text = response.text
    assert "Traceback" not in text and 'File "' not in text and str(ROOT) not in text and "/tmp" not in text
    return body["error"]
