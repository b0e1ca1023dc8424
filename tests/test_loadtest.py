"""``grip loadtest`` (grip.loadtest.command, grip.loadtest.runner, grip.loadtest.plot).

Pure functions: percentiles against NumPy, least squares against polyfit, the Prometheus text parser
against prometheus-client's own on the service's scrapes, the stage means of two scrapes, the per-level and
RSS reports and the table. The argument checks and the loopback guard (no HTTP client is even created for a
refused URL), the missing serve extra. End to end against a real ``grip serve`` (the shipped bundle, torch-
free, an API key): counts, the time bound, errors by status and by exception type, stage timings that match
the 200s, the JSON and the PNG, and a short soak with RSS samples."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from grip.cli import main
from grip.errors import GripInputError
from grip.loadtest import stats as loadtest
from grip.loadtest.stats import Outcome

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- statistics
@pytest.mark.parametrize("n", [1, 2, 3, 7, 100, 1001])
def test_percentile_matches_numpy(n):
    values = np.random.default_rng(n).lognormal(0.0, 1.0, n)
    for q in (0, 1, 33.3, 50, 90, 99, 99.9, 100):
        assert loadtest.percentile(values.tolist(), q) == pytest.approx(
            float(np.percentile(values, q)), rel=1e-12
        )


def test_percentile_edges():
    assert loadtest.percentile([], 50) is None
    assert loadtest.percentile([5.0, 1.0], 50) == 3.0  # unsorted input
    with pytest.raises(ValueError):
        loadtest.percentile([1.0], 101)
    summary = loadtest.latency_summary([0.1, 0.2, 0.3, 0.4])  # seconds in, milliseconds out
    assert summary["p50"] == pytest.approx(250.0) and summary["max"] == pytest.approx(400.0)
    assert summary["mean"] == pytest.approx(250.0)
    assert set(loadtest.latency_summary([]).values()) == {None}


def test_least_squares_slope_matches_polyfit():
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(0, 10, 50))
    y = 3.0 * x - 2.0 + rng.normal(0, 0.5, 50)
    assert loadtest.least_squares_slope(x.tolist(), y.tolist()) == pytest.approx(np.polyfit(x, y, 1)[0])
    assert loadtest.least_squares_slope([1.0], [2.0]) is None
    assert loadtest.least_squares_slope([1.0, 1.0], [2.0, 3.0]) is None
    with pytest.raises(ValueError):
        loadtest.least_squares_slope([1.0, 2.0], [1.0])


# ----------------------------------------------------------------------------- Prometheus text
def _metrics():
    pytest.importorskip("prometheus_client")
    from service.metrics import Metrics

    return Metrics(lambda: 1.0, lambda: 0.0)


def _prometheus_reference(text: str) -> dict:
    from prometheus_client.parser import text_string_to_metric_families

    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


def test_parse_prometheus_agrees_with_prometheus_client_on_the_service_metrics():
    m = _metrics()
    m.observe_request("/register", "POST", 200, 0.8)
    m.observe_request("/register", "POST", 401, 0.001)
    m.observe_registration(False, {"decode": 40.0, "stage1": 500.0, "total": 900.0, "splat": None})
    text = m.render().decode()
    got = loadtest.parse_prometheus(text)
    assert got == _prometheus_reference(text)
    assert (
        loadtest.metric_value(got, "grip_http_requests_total", route="/register", method="POST", status="401")
        == 1
    )
    assert loadtest.metric_value(got, "grip_stage_duration_seconds_count", stage="stage1") == 1.0
    assert loadtest.metric_value(got, "grip_stage_duration_seconds_bucket", stage="total", le="+Inf") == 1.0
    assert loadtest.metric_value(got, "grip_in_flight") == 1.0
    assert (
        loadtest.metric_value(got, "grip_stage_duration_seconds_count", stage="splat") is None
    )  # None: unobserved
    if sys.platform.startswith("linux"):  # the process collector the soak samples
        assert loadtest.metric_value(got, loadtest.RSS_METRIC) > 1e6


def test_parse_prometheus_labels_escapes_timestamps_and_errors():
    text = textwrap.dedent(
        """\
        # HELP x help text
        # TYPE x counter
        x_total{a="q\\"uote",b="back\\\\slash",c="new\\nline"} 2.5 1700000000000
        y NaN
        z{le="+Inf"} +Inf

        """
    )
    got = loadtest.parse_prometheus(text)
    assert got[("x_total", (("a", 'q"uote'), ("b", "back\\slash"), ("c", "new\nline")))] == 2.5
    assert np.isnan(got[("y", ())]) and got[("z", (("le", "+Inf"),))] == float("inf")
    with pytest.raises(ValueError, match="line 2"):
        loadtest.parse_prometheus("ok 1\nnot a sample line at all\n")
    with pytest.raises(ValueError, match="line 1"):
        loadtest.parse_prometheus('bad{a="1" b="2"} 3\n')


def test_stage_means_of_two_scrapes():
    m = _metrics()
    m.observe_registration(True, {"stage1": 100.0, "total": 300.0})
    before = loadtest.parse_prometheus(m.render().decode())
    for ms in (200.0, 400.0):
        m.observe_registration(True, {"stage1": ms, "pose": 5.0, "total": ms + 10.0})
    after = loadtest.parse_prometheus(m.render().decode())
    means = loadtest.stage_means(before, after)
    assert list(means) == ["total", "stage1", "pose"]  # slowest first
    assert means["stage1"] == {"count": 2, "mean_ms": pytest.approx(300.0)}
    assert means["total"]["mean_ms"] == pytest.approx(310.0) and means["pose"]["count"] == 2
    assert loadtest.stage_means(after, after) == {}
    assert loadtest.stage_means(None, after) is None


# ----------------------------------------------------------------------------- reports
def test_level_report_counts_throughput_and_errors():
    outcomes = [
        Outcome(0.0, 1.0, 200, success=True, server_ms=900.0),
        Outcome(0.1, 2.0, 200, success=False, server_ms=1900.0),
        Outcome(0.2, 3.0, 200, success=True, server_ms=2900.0),
        Outcome(0.3, 0.01, 401),
        Outcome(0.4, 0.01, 401),
        Outcome(0.5, 0.02, 503),
        Outcome(0.6, 0.5, None, error="ConnectError"),
        Outcome(0.7, 5.0, None, error="TimeoutError"),
    ]
    lv = loadtest.level_report(4, outcomes, 2.0, "requests", None)
    assert lv["requests"] == 8 and lv["ok"] == 3 and lv["concurrency"] == 4 and lv["stop"] == "requests"
    assert lv["throughput_rps"] == {"ok": 1.5, "all": 4.0}
    assert lv["errors"] == {"401": 2, "503": 1, "ConnectError": 1, "TimeoutError": 1}
    assert lv["success"] == 2 and lv["success_share"] == pytest.approx(2 / 3)
    assert lv["latency_ms"]["p50"] == pytest.approx(2000.0)  # the 200s only
    assert lv["latency_all_ms"]["max"] == pytest.approx(5000.0)
    assert lv["server_total_ms_p50"] == 1900.0
    table = loadtest.format_table([lv])
    assert "401: 2" in table and "TimeoutError: 1" in table and "67 %" in table and "2,000" in table
    empty = loadtest.level_report(1, [Outcome(0.0, 0.1, 401)], 1.0, "duration", None)
    assert empty["success_share"] is None and empty["latency_ms"]["p50"] is None
    assert "-" in loadtest.format_table([empty])


def test_latency_windows_split_by_launch_time():
    outcomes = [Outcome(t, 0.1 * (1 + t), 200) for t in np.arange(0.0, 10.0, 0.5)] + [Outcome(9.9, 1.0, 503)]
    windows = loadtest.latency_windows(outcomes, 10.0, windows=5)
    assert [w["requests"] for w in windows] == [4, 4, 4, 4, 5] and [w["ok"] for w in windows] == [4] * 5
    assert windows[0]["p50_ms"] == pytest.approx(1000.0 * 0.1 * (1 + 0.75))
    assert windows[-1]["t1_s"] == pytest.approx(10.0)


def test_rss_summary_growth_and_slope():
    t = np.arange(0.0, 601.0, 10.0)
    mb = 500.0 + 2.0 * t / 60.0  # 2 MB/min
    mb[:6] = [400.0, 450.0, 480.0, 490.0, 495.0, 499.0]  # the first minute: warming up
    rss = loadtest.rss_summary(list(zip(t.tolist(), (mb * 1e6).tolist())), 0.1)
    assert rss["samples"] == len(t) and rss["warmup_s"] == pytest.approx(60.0)
    assert rss["start_mb"] == pytest.approx(400.0) and rss["end_mb"] == pytest.approx(520.0)
    assert rss["max_mb"] == pytest.approx(520.0) and rss["after_warmup_mb"] == pytest.approx(502.0)
    assert rss["growth_after_warmup_mb"] == pytest.approx(18.0) and rss["growth_mb"] == pytest.approx(120.0)
    assert rss["slope_mb_per_min"] == pytest.approx(2.0)
    flat = loadtest.rss_summary([(0.0, 1e8), (5.0, 1e8)], 0.1)
    assert (
        flat["slope_mb_per_min"] is None and flat["growth_after_warmup_mb"] == 0.0
    )  # one sample after warm-up
    with pytest.raises(ValueError):
        loadtest.rss_summary([], 0.1)
    assert "+18.0 MB" in loadtest.format_soak(
        {"level": {"requests": 3, "concurrency": 2, "wall_s": 600}, "rss": rss}
    )


def test_rounded_keeps_structure():
    assert loadtest.rounded({"a": [1.23456, (2, 3.33333)], "b": "x", "c": None}, 2) == {
        "a": [1.23, [2, 3.33]],
        "b": "x",
        "c": None,
    }


# ----------------------------------------------------------------------------- arguments and the guard
def test_parse_concurrency():
    assert loadtest.parse_concurrency("1,2,4,8") == [1, 2, 4, 8]
    assert loadtest.parse_concurrency(" 3 ") == [3]
    for bad in ("", "1,,2", "a", "0", "-1", "2,2", "1.5", "1000"):
        with pytest.raises(GripInputError, match="--concurrency"):
            loadtest.parse_concurrency(bad)


def _resolver(table):
    calls = []

    def resolve(host, port, type=0):  # noqa: A002 - socket.getaddrinfo's keyword
        calls.append(host)
        family = {False: socket.AF_INET, True: socket.AF_INET6}
        return [(family[":" in a], type, 6, "", (a, port)) for a in table[host]]

    return resolve, calls


def test_loopback_guard_accepts_loopback_and_pins_the_address():
    assert loadtest.check_loopback("http://127.0.0.1:8000") == "http://127.0.0.1:8000"
    assert loadtest.check_loopback("http://127.9.8.7:8000/") == "http://127.9.8.7:8000"
    assert loadtest.check_loopback("http://[::1]:8000") == "http://[::1]:8000"
    assert loadtest.check_loopback("http://[::ffff:127.0.0.1]:8000") == "http://[::ffff:127.0.0.1]:8000"
    resolve, calls = _resolver({"localhost": ["127.0.0.1", "::1"]})
    assert loadtest.check_loopback("http://localhost:8123", resolve) == "http://127.0.0.1:8123"
    assert loadtest.check_loopback("https://localhost", resolve) == "https://127.0.0.1:443"
    assert calls == ["localhost", "localhost"]


def test_loopback_guard_refuses_other_hosts():
    with pytest.raises(GripInputError, match="8.8.8.8, not a loopback address"):
        loadtest.check_loopback("http://8.8.8.8:80")  # a numeric host: no DNS query
    resolve, calls = _resolver({"example.com": ["93.184.216.34"], "mixed.test": ["127.0.0.1", "10.0.0.5"]})
    with pytest.raises(GripInputError, match="93.184.216.34, not a loopback address"):
        loadtest.check_loopback("http://example.com", resolve)
    with pytest.raises(GripInputError, match="10.0.0.5"):  # every address must be loopback
        loadtest.check_loopback("http://mixed.test:8000", resolve)
    assert calls == ["example.com", "mixed.test"]

    def fails(*_, **__):
        raise socket.gaierror(-2, "Name or service not known")

    with pytest.raises(GripInputError, match="cannot resolve 'nowhere.invalid'"):
        loadtest.check_loopback("http://nowhere.invalid:80", fails)
    for bad in (
        "127.0.0.1:8000",
        "ftp://127.0.0.1",
        "http://127.0.0.1:8000/register",
        "http://127.0.0.1:99999",
    ):
        with pytest.raises(GripInputError, match="--url"):
            loadtest.check_loopback(bad)


def test_cli_refuses_a_remote_url_without_a_request(monkeypatch, capsys):
    httpx = pytest.importorskip("httpx")

    def no_client(*_, **__):
        raise AssertionError("an HTTP client was created for a refused URL")

    monkeypatch.setattr(httpx, "AsyncClient", no_client)
    monkeypatch.setattr(httpx, "Client", no_client)
    resolve, calls = _resolver({"example.com": ["93.184.216.34"], "8.8.8.8": ["8.8.8.8"]})
    monkeypatch.setattr(socket, "getaddrinfo", resolve)
    for url in ("http://8.8.8.8:80", "http://example.com"):
        capsys.readouterr()
        assert main(["loadtest", "--url", url]) == 2
        err = capsys.readouterr().err
        assert (
            "not a loopback address" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
        )
    assert calls == ["8.8.8.8", "example.com"]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--concurrency", "1,x"], "--concurrency: expected comma-separated positive integers"),
        (["--concurrency", "0"], "--concurrency: every level must be >= 1"),
        (["--requests", "0"], "--requests: must be >= 1"),
        (["--duration", "-1"], "--duration: must be a positive number"),
        (["--soak", "10", "--concurrency", "1,2"], "a soak runs at one concurrency"),
        (["--pairs", "sun3d,nope"], "--pairs: choose from sun3d, synth"),
    ],
)
def test_cli_bad_arguments_exit_2_with_one_line(extra, message, capsys):
    assert main(["loadtest", "--url", "http://127.0.0.1:1", *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_unreachable_server_exits_2(capsys):
    pytest.importorskip("httpx")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["loadtest", "--url", f"http://127.0.0.1:{port}", "--pairs", "sun3d"]) == 2
    err = capsys.readouterr().err
    assert f"cannot reach http://127.0.0.1:{port}" in err and "Traceback" not in err


def test_without_the_serve_extra_the_command_says_so(tmp_path):
    hide = textwrap.dedent(
        """
        import importlib.abc, sys

        class Hide(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "httpx" or name.startswith("httpx."):
                    raise ModuleNotFoundError(name + " is hidden in this process", name=name)
                return None

        sys.meta_path.insert(0, Hide())
        """
    )
    (tmp_path / "sitecustomize.py").write_text(hide)
    env = {"PYTHONPATH": f"{tmp_path}:{ROOT}", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    res = subprocess.run([sys.executable, "-m", "grip", "loadtest", "--url", "http://127.0.0.1:1"], cwd=ROOT,
                         capture_output=True, text=True, env=env)  # fmt: skip
    assert res.returncode == 2, res.stdout + res.stderr
    assert "needs the serve extra" in res.stderr and "'httpx'" in res.stderr and "Traceback" not in res.stderr


# ----------------------------------------------------------------------------- payloads
def test_payloads_are_complete_multipart_bodies(bench):
    pytest.importorskip("httpx")
    from grip.data.benchmark import load_pairs
    from grip.loadtest.runner import bench_pairs, build_payloads

    payloads = build_payloads(["synth"], [f"{bench}:test:1"], correspondences=False)
    first = load_pairs(bench, "test")[0]
    assert [p.name for p in payloads] == ["synth-1", "synth-2", f"{bench.name}:{first.image.stem}"]
    for p in payloads:
        assert p.content_type.startswith("multipart/form-data; boundary=")
        boundary = p.content_type.split("boundary=")[1].encode()
        assert p.body.count(b"--" + boundary) == 5  # image, cloud, intrinsics, options and the closing one
        assert (
            b"\x89PNG" in p.body and b"\x93NUMPY" in p.body and b'"return_correspondences": false' in p.body
        )
    synth = payloads[0]
    assert synth.image_hw == (240, 320) and 5000 < synth.points < 40000
    assert payloads[2].image_hw == (128, 160)
    assert len(bench_pairs(str(bench))) == 2  # the default split (test) and N (4): all the toy test pairs
    for bad in (f"{bench}:test:x", f"{bench}:test:0", f"{bench}:test:1:2"):
        with pytest.raises(GripInputError, match="--bench"):
            bench_pairs(bad)
    with pytest.raises(GripInputError, match="no such split"):
        bench_pairs(f"{bench}:nosplit")


# ----------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def server(tmp_path_factory):
    pytest.importorskip("fastapi")
    from test_service_support import Server

    from grip.runtime.bundle import DEFAULT_BUNDLE

    if not (DEFAULT_BUNDLE / "manifest.json").is_file():
        pytest.skip(f"no shipped bundle at {DEFAULT_BUNDLE}")
    with Server(DEFAULT_BUNDLE, tmp_path_factory.mktemp("loadtest") / "server.log", api_key="k3y") as s:
        yield s


def _is_png(path: Path) -> bool:
    import cv2

    image = cv2.imread(str(path))
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and image is not None and min(image.shape[:2]) > 200


@pytest.mark.slow
def test_load_test_end_to_end(server, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("GRIP_API_KEY", raising=False)  # --api-key's default
    out, png = tmp_path / "lt.json", tmp_path / "lt.png"
    args = ["loadtest", "--url", server.url, "--pairs", "sun3d", "--no-progress", "--api-key", "k3y"]
    assert main([*args, "--concurrency", "1,2", "--requests", "3", "--duration", "60", "--json", str(out),
                 "--plot", str(png)]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "p50 ms" in printed and "server, concurrency 2: total" in printed
    report = json.loads(out.read_text())
    assert report["url"] == server.url and report["config"]["concurrency"] == [1, 2]
    assert [p["name"] for p in report["payloads"]] == ["sun3d-936", "sun3d-935", "sun3d-937"]
    assert all(p["points"] > 100_000 and p["image_hw"] == [480, 640] for p in report["payloads"])
    from grip.runtime.bundle import DEFAULT_BUNDLE

    shipped = json.loads((DEFAULT_BUNDLE / "manifest.json").read_text())["model"]
    assert report["server"]["model"]["name"] == shipped["name"]
    for lv, c in zip(report["levels"], (1, 2), strict=True):
        assert lv["concurrency"] == c and lv["requests"] == lv["ok"] == 3 and lv["errors"] == {}
        assert lv["stop"] == "requests" and 0 <= lv["success"] <= 3
        assert lv["success_share"] == round(lv["success"] / 3, 3)  # the report rounds floats to 3 decimals
        assert lv["throughput_rps"]["ok"] == pytest.approx(3 / lv["wall_s"], rel=1e-3)
        lat = lv["latency_ms"]
        assert 0 < lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["max"] <= 1000 * lv["wall_s"]
        stages = lv["stages_ms"]  # exactly this level's registrations, by the /metrics difference
        assert (
            stages["total"]["count"] == 3
            and stages["stage1"]["count"] == 3
            and stages["decode"]["count"] == 3
        )
        assert 0 < stages["stage1"]["mean_ms"] < stages["total"]["mean_ms"] < lat["max"]
        assert 0 < lv["server_total_ms_p50"] <= lat["max"]
    assert _is_png(png)

    # without the key: every answer a 401, counted by status; bounded by time, not count (the service drains
    # the upload before it refuses, so no refusal reaches the client as a connection reset)
    assert (
        main(
            [*args[:-2], "--concurrency", "2", "--requests", "100000", "--duration", "1", "--json", str(out)]
        )
        == 1
    )
    lv = json.loads(out.read_text())["levels"][0]
    assert lv["stop"] == "duration" and 2 <= lv["requests"] < 100000 and lv["ok"] == 0
    errors = lv["errors"]
    assert errors == {"401": lv["requests"]}
    assert sum(errors.values()) == lv["requests"] and lv["success_share"] is None and lv["wall_s"] < 5
    assert "no request got a 200" in capsys.readouterr().err

    # a per-request timeout shorter than a registration: cut, counted by exception type
    assert (
        main([*args, "--concurrency", "1", "--requests", "2", "--timeout", "0.05", "--json", str(out)]) == 1
    )
    lv = json.loads(out.read_text())["levels"][0]
    assert lv["requests"] == 2 and lv["errors"] == {"TimeoutError": 2} and lv["latency_all_ms"]["max"] < 1000


@pytest.mark.slow
def test_soak_samples_the_server_rss(server, tmp_path, capsys):
    out, png = tmp_path / "soak.json", tmp_path / "soak.png"
    assert main(["loadtest", "--url", server.url, "--pairs", "sun3d", "--no-progress", "--api-key", "k3y",
                 "--soak", "3", "--concurrency", "1", "--sample-interval", "0.5", "--json", str(out),
                 "--plot", str(png)]) == 0  # fmt: skip
    assert "growth after warm-up" in capsys.readouterr().out
    soak = json.loads(out.read_text())["soak"]
    samples = soak["rss_samples"]
    assert len(samples) >= 5 and all(v > 50e6 for _, v in samples)
    assert [t for t, _ in samples] == sorted(t for t, _ in samples) and samples[-1][0] >= 3.0
    rss = soak["rss"]

    def mb(value):  # the written JSON keeps 3 decimals (grip.loadtest.stats.rounded)
        return pytest.approx(value / 1e6, abs=5.01e-4)

    assert rss["samples"] == len(samples) and rss["max_mb"] == mb(max(v for _, v in samples))
    assert rss["start_mb"] == mb(samples[0][1]) and rss["end_mb"] == mb(samples[-1][1])
    assert rss["slope_mb_per_min"] is not None and "growth_after_warmup_mb" in rss
    lv = soak["level"]
    assert lv["concurrency"] == 1 and lv["stop"] == "duration" and lv["ok"] == lv["requests"] >= 1
    assert sum(w["requests"] for w in soak["windows"]) == lv["requests"]
    assert _is_png(png)


@pytest.mark.slow
def test_a_real_scrape_parses_like_prometheus_client(server):
    """A scrape after a registration (the stage histograms filled)."""
    import httpx

    from grip.loadtest.runner import encode_payload, sun3d_pairs

    name, image, cloud, K = sun3d_pairs()[0]
    payload = encode_payload(name, image, cloud, K, {"seed": 0})
    headers = {"Content-Type": payload.content_type, "Authorization": "Bearer k3y"}
    assert (
        httpx.post(server.url + "/register", content=payload.body, headers=headers, timeout=120).status_code
        == 200
    )
    text = httpx.get(server.url + "/metrics").text
    got = loadtest.parse_prometheus(text)
    assert got == _prometheus_reference(text) and len(got) > 150
    assert loadtest.metric_value(got, "grip_stage_duration_seconds_bucket", stage="stage1", le="+Inf") >= 1
    assert (
        loadtest.metric_value(got, loadtest.RSS_METRIC) > 50e6
    )  # the process collector (service/metrics.py)
