"""The service's bad-input suite (in-process TestClient, the tiny exported bundle): every malformed, oversized
or invalid request gets its documented 4xx (DESIGN §5) with the JSON error body, no traceback and no server
path; a decompression bomb is refused from its header before any decode; an image and a cloud that cannot
overlap are a 200 with ``success`` false; a seeded mutation fuzz of valid requests finds no 500. Also the
API key (401 without / with a wrong key, open health and metrics), the 504 of a per-request timeout, the
body limit on chunked uploads, and the header parsers (service.limits)."""

from __future__ import annotations

import json
import struct
import time
import zlib

import cv2
import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("torch")
pytest.importorskip("onnxscript")

from fastapi.testclient import TestClient  # noqa: E402
from test_service_support import (  # noqa: E402
    assert_error,
    jpeg_bytes,
    npy_bytes,
    ply_bytes,
    png_bytes,
    request_parts,
)

from grip import io  # noqa: E402
from service.app import create_app  # noqa: E402
from service.limits import declared_points, image_size  # noqa: E402
from service.settings import Settings  # noqa: E402

pytestmark = [pytest.mark.torch]
LIMITS = {"max_points": 25_000, "max_image_pixels": 1_000_000, "max_body_bytes": 2_000_000}


def _client(bundle, **settings):
    app = create_app(Settings(bundle=bundle, ort_threads=1, **{**LIMITS, **settings}))
    client = TestClient(app, raise_server_exceptions=False)
    client.__enter__()
    deadline = time.monotonic() + 60
    while client.get("/readyz").status_code != 200:
        assert time.monotonic() < deadline, client.get("/readyz").json()
        time.sleep(0.05)
    return client


@pytest.fixture(scope="module")
def client(bundle):
    c = _client(bundle)
    yield c
    c.__exit__(None, None, None)


def _post(client, pair, **kw):
    files, data = request_parts(pair, **{k: v for k, v in kw.items() if k in ("image", "cloud")})
    data.update({k: v for k, v in kw.items() if k not in ("image", "cloud")})
    return client.post("/register", files=files, data={k: v for k, v in data.items() if v is not None})


def _png_header_only(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk))


def _pickled_npy() -> bytes:
    import io as _io

    buf = _io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    return buf.getvalue()


def test_the_valid_request_is_200(client, pair):
    r = _post(client, pair)
    assert r.status_code == 200, r.text
    assert r.json()["model"]["name"] == "tiny"


def test_bad_images(client, pair):
    png = png_bytes(pair.read_image())
    jpg = jpeg_bytes(pair.read_image())
    gif = b"GIF89a" + bytes(100)
    cases = [
        (b"", 400, "undecodable"),
        (np.random.default_rng(0).bytes(5000), 415, "unsupported_format"),
        (gif, 415, "unsupported_format"),
        (png[:12], 400, "undecodable"),  # truncated inside the header
        (png[: len(png) // 3], 400, "undecodable"),  # header fine, pixels cut
        (jpg[:40], 400, "undecodable"),
        (jpg[: len(jpg) // 2], 400, "undecodable"),
        (_png_header_only(0, 10), 400, "undecodable"),
    ]
    for data, status, code in cases:
        assert_error(_post(client, pair, image=data), status, code)


def test_decompression_bombs_are_refused_from_the_header(client, pair, monkeypatch):
    """A 4000x4000 PNG of 48 MB pixels in a few tens of KB, a JPEG likewise, and a header-only PNG claiming
    65535x65535: 413 without the decoder ever running."""
    decoded = []
    monkeypatch.setattr(io, "decode_image", lambda *a, **k: decoded.append(1))
    big = np.zeros((4000, 4000, 3), np.uint8)
    bombs = [png_bytes(big), jpeg_bytes(big), _png_header_only(65535, 65535)]
    assert max(len(b) for b in bombs[:2]) < 500_000 < big.nbytes
    for bomb in bombs:
        err = assert_error(_post(client, pair, image=bomb), 413, "image_too_large")
        assert "limit is 1000000" in err["message"]
    assert not decoded


def test_bad_clouds(client, pair):
    cloud = pair.read_cloud().astype(np.float32)
    nan, inf = cloud.copy(), cloud.copy()
    nan[5, 1] = np.nan
    inf[7, 2] = np.inf
    ply = ply_bytes(cloud)
    ascii_bad = (
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
    )
    ascii_bad += b"end_header\n1 2 3\n4 five 6\n"
    cases = [
        (b"", 400, "undecodable"),
        (b"hello world, not a cloud", 415, "unsupported_format"),
        (npy_bytes(cloud)[:60], 400, "undecodable"),  # truncated header
        (npy_bytes(cloud)[:-100], 400, "undecodable"),  # truncated data
        (ply[:-100], 400, "undecodable"),
        (ply[:30], 400, "undecodable"),
        (ascii_bad, 400, "undecodable"),
        (_pickled_npy(), 400, "undecodable"),  # a pickle inside: never loaded
        (npy_bytes(cloud.astype(np.int32)), 422, "invalid_input"),
        (npy_bytes(cloud[:, :2]), 422, "invalid_input"),
        (npy_bytes(nan), 422, "invalid_input"),
        (npy_bytes(inf), 422, "invalid_input"),
        (npy_bytes(cloud * 1e30), 422, "invalid_input"),  # finite, but past any voxel grid
        (ply_bytes(nan), 422, "invalid_input"),
        (npy_bytes(cloud[:3]), 422, "too_few_points"),
        (npy_bytes(np.zeros((30_000, 3), np.float32)), 413, "too_many_points"),
        (ply_bytes(np.zeros((30_000, 3), np.float32)), 413, "too_many_points"),
    ]
    for data, status, code in cases:
        err = assert_error(_post(client, pair, cloud=data), status, code)
        if (
            code == "invalid_input"
            and status == 422
            and data[:6] == b"\x93NUMPY"
            and b"<i4" not in data[:100]
        ):
            assert any(w in err["message"] for w in ("NaN", "shape", "within")), err


def test_bad_intrinsics(client, pair):
    K = pair.K
    good = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    cases = [
        {**good, "fx": 0},
        {**good, "fy": -5},
        {**good, "fx": 1e308},  # positive, but no camera's
        {**good, "cx": 10_000},  # principal point outside the 160x128 image
        {**good, "cy": -3},
        {**good, "fx": "500"},  # wrong JSON type
        {**good, "fx": True},
        {k: v for k, v in good.items() if k != "cy"},
        {**good, "skew": 0},
    ]
    for intr in cases:
        assert_error(_post(client, pair, intrinsics=json.dumps(intr)), 422, "invalid_input")
    for text in ("not json", '{"fx": NaN, "fy": 1, "cx": 1, "cy": 1}', "[1, 2, 3, 4]", "", "{" * 5000):
        assert_error(_post(client, pair, intrinsics=text), 422, "invalid_input")
    assert_error(_post(client, pair, intrinsics=None), 422, "invalid_input")  # missing


def _spy_on_register(client, monkeypatch, keyword: str) -> list:
    """The values of ``keyword`` that Registrar.register receives from now on, one per call."""
    registrar = client.app.state.model.registrar
    seen: list = []
    real = registrar.register

    def spy(*args, **kwargs):
        seen.append(kwargs.get(keyword))
        return real(*args, **kwargs)

    monkeypatch.setattr(registrar, "register", spy)
    return seen


def test_hypotheses_option_reaches_the_engine(client, pair, monkeypatch):
    """options.hypotheses (1..8, default 1) is passed to Registrar.register; the response's stage2 says how
    many ran; the OpenAPI form documents it."""
    seen = _spy_on_register(client, monkeypatch, "hypotheses")
    r = _post(client, pair, options='{"hypotheses": 3, "seed": 1}')
    assert r.status_code == 200, r.text
    stage2 = r.json()["stage2"]
    assert stage2 is None or 1 <= stage2["hypotheses"] <= 3
    assert _post(client, pair).status_code == 200
    assert seen == [3, 1]  # the default is one hypothesis
    form = client.get("/openapi.json").json()["paths"]["/register"]["post"]["requestBody"]["content"]
    options = form["multipart/form-data"]["schema"]["properties"]["options"]
    assert "hypotheses" in options["description"] and "hypotheses" in options["example"]


def test_cloud_up_option_reaches_the_engine(client, pair, monkeypatch):
    """options.cloud_up (an axis, three numbers or "auto") is passed to Registrar.register (default None) and
    the response names the up it ran with (absent without the option); a bad one is a 422 naming the field;
    the OpenAPI form documents it."""
    seen = _spy_on_register(client, monkeypatch, "cloud_up")
    r = _post(client, pair, options='{"cloud_up": "-y"}')
    assert r.status_code == 200 and r.json()["cloud_up"] == [0.0, -1.0, 0.0]
    assert _post(client, pair, options='{"cloud_up": [0, 1, 0]}').status_code == 200
    r = _post(client, pair)
    assert r.status_code == 200 and "cloud_up" not in r.json()
    r = _post(client, pair, options='{"cloud_up": "auto"}')
    assert r.status_code == 200 and sorted(np.abs(r.json()["cloud_up"])) == [0.0, 0.0, 1.0]
    assert seen == ["-y", [0.0, 1.0, 0.0], None, "auto"]
    for bad in ('{"cloud_up": "up"}', '{"cloud_up": [0, 0, 0]}', '{"cloud_up": [1, 2]}', '{"cloud_up": 3}'):
        r = _post(client, pair, options=bad)
        assert_error(r, 422, "invalid_input")
        assert "cloud_up" in r.text
    form = client.get("/openapi.json").json()["paths"]["/register"]["post"]["requestBody"]["content"]
    assert "cloud_up" in form["multipart/form-data"]["schema"]["properties"]["options"]["description"]


def test_bad_options_and_initial_pose(client, pair):
    bad_options = ['{"solver": "magic"}', '{"seed": "3"}', '{"seed": -1}', '{"seed": 1.5}', '{"x": 1}',
                   '{"max_correspondences": -2}', '{"return_correspondences": 1}', "nope", "[]",
                   '{"hypotheses": 0}', '{"hypotheses": 9}', '{"hypotheses": "2"}', '{"hypotheses": 1.5}',
                   '{"hypotheses": true}', '{"hypotheses": null}']  # fmt: skip
    for options in bad_options:
        assert_error(_post(client, pair, options=options), 422, "invalid_input")
    rot = np.eye(4)
    rot[0, 0] = 2.0
    nan = np.eye(4).tolist()
    nan[0][3] = float("nan")
    for pose in (json.dumps(np.eye(3).tolist()), json.dumps(rot.tolist()), json.dumps(nan), "identity",
                 json.dumps([[1, 0, 0, 0]] * 4), json.dumps({"T": np.eye(4).tolist()})):  # fmt: skip
        assert_error(_post(client, pair, initial_pose=pose), 422, "invalid_input")


def test_malformed_requests(client, pair):
    files, data = request_parts(pair)
    assert_error(client.post("/register", files={"cloud": files["cloud"]}, data=data), 422, "invalid_input")
    assert_error(client.post("/register", files={"image": files["image"]}, data=data), 422, "invalid_input")
    as_text = {**data, "image": "not a file"}
    assert_error(
        client.post("/register", files={"cloud": files["cloud"]}, data=as_text), 422, "invalid_input"
    )
    intr_file = {**files, "intrinsics": ("k.json", data["intrinsics"].encode(), "application/json")}
    assert_error(client.post("/register", files=intr_file), 422, "invalid_input")
    assert_error(client.post("/register", files=files, data={**data, "extra": "1"}), 422, "invalid_input")
    assert_error(client.post("/register", json={"image": "x"}), 415, "unsupported_media_type")
    assert_error(client.post("/register", content=b"abc"), 415, "unsupported_media_type")
    garbage = client.post(
        "/register", content=b"--x\r\ngarbage", headers={"content-type": "multipart/form-data"}
    )
    assert_error(garbage, 400, "bad_multipart")
    many = {f"f{i}": ("a", b"1", "text/plain") for i in range(5)}
    assert_error(client.post("/register", files=many), 400, "bad_multipart")  # more file parts than allowed
    assert_error(client.get("/register"), 405, "method_not_allowed")
    assert_error(client.get("/nowhere"), 404, "not_found")


def test_body_limits(client, pair):
    """An oversized body with a true Content-Length, one that claims 1 TB, and a chunked upload without a
    Content-Length that passes the limit mid-stream: 413 each."""
    files, data = request_parts(pair, cloud=npy_bytes(np.zeros((200_000, 3), np.float32)))  # 2.4 MB
    assert_error(client.post("/register", files=files, data=data), 413, "body_too_large")
    huge = {"content-type": "multipart/form-data; boundary=x", "content-length": str(10**12)}
    assert_error(client.post("/register", content=b"--x--", headers=huge), 413, "body_too_large")

    def chunks():
        yield b'--x\r\nContent-Disposition: form-data; name="image"; filename="a.png"\r\n\r\n'
        for _ in range(40):
            yield bytes(100_000)

    chunked = client.post(
        "/register", content=chunks(), headers={"content-type": "multipart/form-data; boundary=x"}
    )
    assert_error(chunked, 413, "body_too_large")
    assert_error(client.post("/register", content=b"x", headers={**huge, "content-length": "12a"}), 400)


def test_no_overlap_is_200_with_success_false(client, pair):
    """A cloud entirely behind the camera at the identity pose: nothing can be seen, no pose is reported."""
    behind = pair.read_cloud().astype(np.float32)
    behind[:, 2] = -np.abs(behind[:, 2]) - 1.0
    r = _post(client, pair, cloud=npy_bytes(behind), initial_pose=json.dumps(np.eye(4).tolist()))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["success"] is False and body["pose"] is None and body["reason"]


@pytest.mark.filterwarnings("error::RuntimeWarning")  # numeric garbage inside the engine fails the test
def test_mutation_fuzz_finds_no_500(client, pair):
    """300 seeded mutations of a valid request (bytes flipped, cut, repeated, swapped between parts, JSON
    fields replaced by random values): every answer is 200 or a 4xx with the JSON error body."""
    rng = np.random.default_rng(14)
    files, data = request_parts(pair)
    parts = {"image": files["image"][1], "cloud": files["cloud"][1]}
    values = [None, 0, -1, 1e308, "x", [], {}, [1, 2], True, "NaN", [[0] * 4] * 4]
    statuses = []
    for case in range(300):
        blob = dict(parts)
        fields = dict(data)
        kind = case % 6
        name = ("image", "cloud")[rng.integers(2)]
        raw = bytearray(blob[name])
        if kind == 0:  # flip bytes
            for i in rng.integers(0, len(raw), rng.integers(1, 20)):
                raw[i] = rng.integers(256)
        elif kind == 1:  # cut
            raw = raw[: rng.integers(0, len(raw))]
        elif kind == 2:  # header of one, body of the other
            other = parts["cloud" if name == "image" else "image"]
            raw = raw[:64] + bytearray(other[64:])
        elif kind == 3:  # repeated tail
            raw = raw + raw[-rng.integers(1, 2000) :]
        blob[name] = bytes(raw)
        if kind == 4:
            key = ("fx", "fy", "cx", "cy")[rng.integers(4)]
            intr = json.loads(fields["intrinsics"])
            intr[key] = values[rng.integers(len(values))]
            fields["intrinsics"] = json.dumps(intr)
        if kind == 5:
            key = ("seed", "solver", "max_correspondences", "return_correspondences")[rng.integers(4)]
            fields["options"] = json.dumps({key: values[rng.integers(len(values))]})
            fields["initial_pose"] = json.dumps(values[rng.integers(len(values))])
        files_ = {"image": ("i.png", blob["image"], "image/png"), "cloud": ("c.npy", blob["cloud"], "x/y")}
        r = client.post("/register", files=files_, data=fields)
        statuses.append(r.status_code)
        if r.status_code != 200:
            assert_error(r, r.status_code)
            assert 400 <= r.status_code < 500, (case, r.text)
    assert len(statuses) == 300 and statuses.count(200) > 0 and len(set(statuses)) >= 3


def test_api_key(bundle, pair):
    c = _client(bundle, api_key="s3cret-key")
    try:
        files, data = request_parts(pair)
        for path in ("/healthz", "/readyz", "/metrics"):  # open
            assert c.get(path).status_code == 200
        err = assert_error(c.get("/version"), 401, "unauthorized")
        assert "API key" in err["message"] and c.get("/version").headers["www-authenticate"] == "Bearer"
        assert_error(c.get("/version", headers={"X-API-Key": "wrong"}), 401, "unauthorized")
        assert_error(c.get("/version", headers={"Authorization": "Bearer s3cret-ke"}), 401, "unauthorized")
        assert_error(c.post("/register", files=files, data=data), 401, "unauthorized")
        huge = {"content-type": "multipart/form-data; boundary=x", "content-length": str(10**12)}
        assert_error(c.post("/register", content=b"", headers=huge), 401)  # refused before the body
        assert c.get("/version", headers={"X-API-Key": "s3cret-key"}).status_code == 200
        ok = c.post("/register", files=files, data=data, headers={"Authorization": "Bearer s3cret-key"})
        assert ok.status_code == 200 and ok.json()["model"]["name"] == "tiny"
        assert 'grip_rejected_total{reason="unauthorized"} 6.0' in c.get("/metrics").text
    finally:
        c.__exit__(None, None, None)


def test_timeout_is_504(bundle, pair):
    c = _client(bundle, request_timeout_s=0.001)
    try:
        assert_error(_post(c, pair), 504, "timeout")
        assert c.get("/readyz").status_code == 200
    finally:
        c.__exit__(None, None, None)


def test_header_parsers():
    rgb = np.zeros((37, 53, 3), np.uint8)
    assert image_size(png_bytes(rgb)) == (53, 37)
    assert image_size(jpeg_bytes(rgb)) == (53, 37)
    ok, prog = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert image_size(prog.tobytes()) == (53, 37)  # SOF2
    pts = np.zeros((17, 3), np.float32)
    assert declared_points(npy_bytes(pts)) == 17
    assert declared_points(ply_bytes(pts)) == declared_points(ply_bytes(pts, binary=False)) == 17
    assert declared_points(b"garbage") is None


def test_a_broken_bundle_is_never_ready(tmp_path, monkeypatch, capsys):
    """Alive but not ready, and the reason without the server's paths; `grip serve` refuses the folder."""
    from grip.cli import main

    (tmp_path / "manifest.json").write_text("{not json")
    with TestClient(create_app(Settings(bundle=tmp_path)), raise_server_exceptions=False) as c:
        deadline = time.monotonic() + 10
        while "loading" in c.get("/readyz").text and time.monotonic() < deadline:
            time.sleep(0.02)
        assert c.get("/healthz").status_code == 200
        err = assert_error(c.get("/readyz"), 503, "not_ready")
        assert "not valid JSON" in err["message"] and c.get("/readyz").headers["retry-after"] == "1"
        assert_error(c.post("/register", files={"image": ("a", b"x")}), 503, "not_ready")
        assert_error(c.get("/version"), 503, "not_ready")
    assert main(["serve", "--bundle", str(tmp_path / "nowhere"), "--port", "1"]) == 2
    monkeypatch.setenv("GRIP_PORT", "not-a-port")
    assert main(["serve", "--bundle", str(tmp_path)]) == 2
    assert "GRIP_PORT" in capsys.readouterr().err
