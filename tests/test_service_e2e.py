"""The service end to end: a real ``grip serve`` (uvicorn) process on 127.0.0.1 in a Python where ``import
torch`` fails, with the tiny exported bundle: the schema of a 200, the same seed -> the same answer, PLY and
.npy uploads of the same points agree, the ``initial_pose`` path, the Python client (sync and async) and
``grip register --url`` with ``--viz``, request ids echoed and logged as JSON lines, metrics, a huge declared
body refused before it is sent, and overload: with 1 worker and a queue of 1, a burst gets 503 + Retry-After
at once, the accepted ones succeed and the service stays healthy."""

from __future__ import annotations

import asyncio
import json
import socket
import time

import httpx
import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("torch")
pytest.importorskip("onnxscript")

from test_service_support import Server, assert_error, npy_bytes, ply_bytes, request_parts  # noqa: E402

from grip import geometry, io  # noqa: E402
from grip.cli import main  # noqa: E402

pytestmark = [pytest.mark.torch]
RESPONSE_KEYS = {"success", "pose", "num_correspondences", "num_inliers", "inlier_ratio", "correspondences",
                 "stage1", "stage2", "timings_ms", "model"}  # fmt: skip
HTTP_TIMINGS = {"decode", "preprocess", "stage1", "splat", "stage2", "pose", "total"}


@pytest.fixture(scope="module")
def server(bundle, tmp_path_factory):
    with Server(bundle, tmp_path_factory.mktemp("server") / "server.log") as s:
        yield s


def _post(server, pair, timeout=60.0, headers=None, **kw):
    files, data = request_parts(pair, **kw)
    return httpx.post(server.url + "/register", files=files, data=data, timeout=timeout, headers=headers)


def _without_timings(body):
    return {k: v for k, v in body.items() if k != "timings_ms"}


def test_register_200_has_the_schema(server, pair):
    r = _post(server, pair, headers={"X-Request-ID": "e2e-schema-1"})
    assert r.status_code == 200, r.text
    assert r.headers["x-request-id"] == "e2e-schema-1"
    body = r.json()
    assert set(body) - {"reason"} == RESPONSE_KEYS
    assert (
        set(body["timings_ms"]) >= HTTP_TIMINGS
        and body["timings_ms"]["total"] >= body["timings_ms"]["decode"]
    )
    assert body["timings_ms"]["decode"] > 0 and body["timings_ms"]["stage1"] > 0
    assert body["model"]["name"] == "tiny" and len(body["model"]["sha256"]) == 64
    c, n = body["correspondences"], body["num_correspondences"]
    assert n > 0 and np.shape(c["pixels"]) == (n, 2) and np.shape(c["points"]) == (n, 3)
    assert len(c["scores"]) == len(c["inlier"]) == n and sum(c["inlier"]) == body["num_inliers"]
    assert set(body["stage1"]) == {"pose", "num_correspondences", "num_inliers"}
    if body["success"]:
        T = np.asarray(body["pose"]["T_camera_from_cloud"])
        assert geometry.is_rotation(T[:3, :3], atol=1e-6)
        np.testing.assert_allclose(geometry.quaternion_to_matrix(body["pose"]["quaternion_wxyz"]), T[:3, :3],
                                   atol=1e-6)  # fmt: skip
    else:
        assert body["pose"] is None and body["reason"]
    lines = []
    for _ in range(50):  # the access line is written just after the response went out
        text = server.log.read_text().splitlines()
        lines = [json.loads(x) for x in text if x.startswith("{") and "e2e-schema-1" in x]
        if lines:
            break
        time.sleep(0.05)
    assert lines and lines[-1]["path"] == "/register" and lines[-1]["status"] == 200
    assert lines[-1]["duration_ms"] > 0 and lines[-1]["level"] == "info"


def test_same_seed_same_answer_and_options(server, pair):
    opts = json.dumps({"seed": 3, "solver": "ransac"})
    a, b = (_post(server, pair, options=opts).json() for _ in range(2))
    assert _without_timings(a) == _without_timings(b)
    short = _post(server, pair, options=json.dumps({"seed": 3, "max_correspondences": 5})).json()
    assert len(short["correspondences"]["scores"]) == min(5, a["num_correspondences"])
    assert short["correspondences"]["scores"] == a["correspondences"]["scores"][:5]
    none = _post(server, pair, options=json.dumps({"return_correspondences": False})).json()
    assert "correspondences" not in none and none["num_correspondences"] == a["num_correspondences"]


def test_ply_and_npy_uploads_of_the_same_points_agree(server, pair):
    points = pair.read_cloud().astype(np.float32)
    ref = _post(server, pair, cloud=npy_bytes(points)).json()
    ply = _post(server, pair, cloud=ply_bytes(points, binary=True)).json()
    assert _without_timings(ply) == _without_timings(ref)
    ascii_ = _post(server, pair, cloud=ply_bytes(points[:3000], binary=False))
    assert ascii_.status_code == 200 and ascii_.json()["num_correspondences"] >= 0


def test_initial_pose_path(server, pair):
    T = pair.T_camera_from_cloud
    for solver in ("ransac", "weighted"):
        r = _post(server, pair, initial_pose=json.dumps(T.tolist()), options=json.dumps({"solver": solver}))
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["stage1"] is None  # stage 1's matching and PnP skipped: stage 2 refined the given pose
        assert body["timings_ms"]["splat"] > 0 and body["timings_ms"]["stage2"] > 0
    again = _post(
        server, pair, initial_pose=json.dumps(T.tolist()), options=json.dumps({"solver": "weighted"})
    )
    assert _without_timings(again.json()) == _without_timings(body)


def test_python_client_sync_and_async(server, pair):
    from grip.client import AsyncClient, Client, ServiceError

    ref = _post(server, pair, options=json.dumps({"seed": 1})).json()
    with Client(server.url) as c:
        c.wait_ready(5)
        got = c.register(pair.image, pair.cloud, pair.K, seed=1)
        assert c.version()["model"]["name"] == "tiny"
        T = pair.T_camera_from_cloud
        refined = c.register(pair.image, pair.cloud, pair.K, initial_pose=T, solver="weighted", seed=2)
        raw = _post(
            server, pair, initial_pose=json.dumps(T.tolist()), options='{"solver": "weighted", "seed": 2}'
        )
        assert refined["stage1"] is None and _without_timings(refined) == _without_timings(raw.json())
        with pytest.raises(ServiceError) as err:
            c.register(pair.image, pair.cloud, {"fx": -1, "fy": 1, "cx": 1, "cy": 1})
        assert err.value.status == 422 and err.value.code == "invalid_input"
    assert _without_timings(got) == _without_timings(ref)

    async def run():
        async with AsyncClient(server.url) as c:
            await c.wait_ready(5)
            return await asyncio.gather(*(c.register(pair.read_image(), pair.read_cloud(), pair.K, seed=1)
                                          for _ in range(2)))  # fmt: skip

    for body in asyncio.run(run()):  # the image re-encoded as PNG is lossless: the same answer
        assert _without_timings(body) == _without_timings(ref)


def test_cli_register_url_with_viz(server, pair, tmp_path, capsys):
    out, viz = tmp_path / "r.json", tmp_path / "r.png"
    K = pair.K
    args = ["register", "--url", server.url, "--image", str(pair.image), "--cloud", str(pair.cloud),
            "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "--seed", "1", "--json", str(out),
            "--viz", str(viz)]  # fmt: skip
    capsys.readouterr()
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    full = json.loads(out.read_text())
    assert "correspondences" not in printed and full["correspondences"]["pixels"]
    ref = _post(server, pair, options=json.dumps({"seed": 1})).json()
    assert _without_timings(full) == _without_timings(ref)
    picture = io.read_image(viz)
    assert picture.shape == pair.read_image().shape and not np.array_equal(picture, pair.read_image())
    assert main(["register", "--url", "http://127.0.0.1:1", *args[3:-4]]) == 2
    assert "unreachable" in capsys.readouterr().err


def test_health_version_metrics(server, pair):
    assert httpx.get(server.url + "/healthz").json() == {"status": "ok", "detail": None}
    v = httpx.get(server.url + "/version").json()
    assert v["model"]["name"] == "tiny" and v["package"]["name"] == "grip-i2p"
    api = httpx.get(server.url + "/openapi.json").json()
    form = api["paths"]["/register"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    assert form["required"] == ["image", "cloud", "intrinsics"] and "example" in form["properties"]["options"]
    assert api["components"]["schemas"]["RegisterResponse"]["example"]["pose"]
    assert httpx.get(server.url + "/docs").status_code == 200
    _post(server, pair)
    text = httpx.get(server.url + "/metrics").text
    assert 'grip_http_requests_total{method="POST",route="/register",status="200"}' in text
    assert 'grip_stage_duration_seconds_bucket{le="+Inf",stage="stage1"}' in text
    assert "grip_queue_depth 0.0" in text and "grip_in_flight 0.0" in text


def test_huge_declared_body_is_refused_before_it_is_sent(server):
    """Headers claiming 1 TB and no body: 413 at once (the server never waits for the bytes)."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        s.sendall(b"POST /register HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
                  b"Content-Length: 1000000000000\r\n\r\n")  # fmt: skip
        t = time.monotonic()
        chunks = []
        while chunk := s.recv(65536):  # the server closes the connection after its answer
            chunks.append(chunk)
        assert time.monotonic() - t < 2.0
        reply = b"".join(chunks).decode()
    head, _, body = reply.partition("\r\n\r\n")
    assert head.startswith("HTTP/1.1 413") and json.loads(body)["error"]["code"] == "body_too_large"


def test_overload_gets_503_with_retry_after_at_once(bundle, pair, tmp_path):
    """1 worker, a queue of 1, a burst of 6 requests with a large cloud: the ones over capacity are answered
    503 + Retry-After in under a second and before the queue drains, the accepted ones succeed, and the
    service is healthy after."""
    big = np.concatenate([pair.read_cloud()] * 8) + np.random.default_rng(0).normal(0, 1e-3, (1, 3))
    files, data = request_parts(pair, cloud=npy_bytes(big.astype(np.float32)))

    async def one(client):
        t = time.monotonic()
        r = await client.post("/register", files=files, data=data)
        return r, time.monotonic() - t

    async def burst(url):
        async with httpx.AsyncClient(base_url=url, timeout=60) as client:
            return await asyncio.gather(*(one(client) for _ in range(6)))

    with Server(bundle, tmp_path / "log", concurrency=1, queue_size=1) as s:
        results = asyncio.run(burst(s.url))
        codes = sorted(r.status_code for r, _ in results)
        refused = [(r, dt) for r, dt in results if r.status_code == 503]
        assert set(codes) <= {200, 503} and 1 <= codes.count(200) <= 4 and refused, codes
        for r, dt in refused:
            assert_error(r, 503, "overloaded")
            assert r.headers["retry-after"] == "1" and dt < 1.0, dt
        served = [dt for r, dt in results if r.status_code == 200]
        assert max(dt for _, dt in refused) < max(served)  # nobody refused waited for the queue to drain
        assert httpx.get(s.url + "/readyz").status_code == 200
        assert httpx.post(s.url + "/register", files=files, data=data, timeout=60).status_code == 200
        metrics = httpx.get(s.url + "/metrics").text
        assert f'grip_rejected_total{{reason="overloaded"}} {float(len(refused))}' in metrics


def test_draw_response_projects_the_cloud_at_the_pose(pair):
    """--viz of any backend: inliers green, outliers red, the cloud drawn only where a pose was accepted."""
    from grip.runtime.response import pose_json
    from grip.viz import draw_response

    rgb, cloud = pair.read_image(), pair.read_cloud()
    matches = {"pixels": [[20.0, 20.0], [60.0, 40.0]], "points": [[0, 0, 1]] * 2, "scores": [1, 0.5],
               "inlier": [True, False]}  # fmt: skip
    failed = {
        "success": False,
        "pose": None,
        "num_correspondences": 2,
        "num_inliers": 1,
        "correspondences": matches,
    }
    found = {**failed, "success": True, "pose": pose_json(pair.T_camera_from_cloud)}
    a, b = draw_response(rgb, failed, cloud, pair.K), draw_response(rgb, found, cloud, pair.K)
    assert tuple(a[20, 20]) == (40, 220, 40) and tuple(a[40, 60]) == (230, 40, 40)
    changed = lambda img: np.any(img != rgb, axis=2)[30:, :]  # below the caption
    assert changed(b).sum() > 5 * changed(a).sum()  # the projected cloud covers much of the image


def test_api_key_through_the_client_and_the_cli(bundle, pair, tmp_path, capsys, monkeypatch):
    from grip.client import Client, ServiceError

    K = pair.K
    args = ["register", "--image", str(pair.image), "--cloud", str(pair.cloud), "--intrinsics",
            f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"]  # fmt: skip
    with Server(bundle, tmp_path / "log", api_key="k3y") as s:
        with Client(s.url) as c, pytest.raises(ServiceError) as err:
            c.version()
        assert err.value.status == 401 and err.value.code == "unauthorized"
        with Client(s.url, api_key="k3y") as c:
            assert c.version()["model"]["name"] == "tiny"
        capsys.readouterr()
        assert main([*args, "--url", s.url]) == 2 and "HTTP 401 unauthorized" in capsys.readouterr().err
        assert main([*args, "--url", s.url, "--api-key", "k3y"]) == 0
        assert json.loads(capsys.readouterr().out)["model"]["name"] == "tiny"
        monkeypatch.setenv("GRIP_API_KEY", "k3y")  # the CLI's default key
        assert main([*args, "--url", s.url]) == 0
        assert json.loads(capsys.readouterr().out)["model"]["name"] == "tiny"
