"""The asyncio side of ``grip loadtest`` (grip.loadtest.stats has the pure report functions): the
payloads, encoded once, and the runner, one ``httpx.AsyncClient`` per run (the ``serve`` extra).

Payload sources (``--pairs``):

- ``sun3d``: the three real SUN3D frames of tests/fixtures/real, each frame's 640x480 image against the depth
  of the other two fused in the world frame (every 2nd pixel; ~136k points, grip.data.samples.sun3d_pair):
  3 pairs;
- ``synth``: one synthetic room (grip.data.synth, seed 7) at 320x240, frames 1 and 2 of a 4-frame path each
  against frames k - 1 and k + 1 fused (~37k points): 2 pairs, rendered in a few seconds;
- ``--bench BENCH[:SPLIT[:N]]``: the first N pairs of a benchmark split (grip.data.benchmark.load_pairs).

Each payload is the complete multipart body of ``POST /register`` (image PNG as stored or encoded once, cloud
``.npy``, intrinsics, options ``{"seed": 0}``), built once before the run; requests rotate through them.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as _dt
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from tqdm import tqdm

from grip import __version__
from grip.client import register_request
from grip.errors import GripError, GripInputError
from grip.loadtest.stats import (
    RSS_METRIC,
    Outcome,
    Samples,
    latency_windows,
    level_report,
    metric_value,
    parse_prometheus,
    rss_summary,
    stage_means,
)

SCRAPE_TIMEOUT_S = 10.0  # /metrics, /readyz, /version: not bound by --timeout, which is for registrations


@dataclass(frozen=True)
class Payload:
    """One encoded ``POST /register`` body: ``name``, ``body`` (multipart bytes), ``content_type`` (with the
    boundary), ``image_hw`` (H, W pixels) and ``points`` (N of the cloud)."""

    name: str
    body: bytes
    content_type: str
    image_hw: tuple[int, int]
    points: int

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "bytes": len(self.body),
            "image_hw": list(self.image_hw),
            "points": self.points,
        }


# ----------------------------------------------------------------------------- payloads
def encode_payload(name: str, image: Path | np.ndarray, cloud: np.ndarray, K: np.ndarray,
                   options: dict[str, Any]) -> Payload:  # fmt: skip
    """The multipart body of one registration (grip.client.register_request: a path is sent as stored, an
    (H, W, 3) uint8 array as PNG; ``cloud`` (N, 3) as float32 ``.npy``; ``K`` 3x3)."""
    from grip import io

    files, data = register_request(image, cloud, K, None, options)
    request = httpx.Request("POST", "http://loopback/register", files=files, data=data)
    hw = image.shape[:2] if isinstance(image, np.ndarray) else io.read_image(image).shape[:2]
    return Payload(
        name, request.read(), request.headers["content-type"], (int(hw[0]), int(hw[1])), len(cloud)
    )


def sun3d_pairs() -> list[tuple[str, Path, np.ndarray, np.ndarray]]:
    """(name, image path, cloud (N, 3) float32, K 3x3) of the three SUN3D fixture pairs."""
    from grip.data.samples import SUN3D, sun3d_pair

    if not (SUN3D / "seq-01").is_dir():
        raise GripInputError(str(SUN3D), "the SUN3D fixture is missing (a checkout of the repository has "
                             "it); use --pairs synth or --bench")  # fmt: skip
    out = []
    for frames in ((935, 936, 937), (936, 935, 937), (935, 937, 936)):
        image, cloud, K, _ = sun3d_pair(frames)
        out.append((f"sun3d-{frames[1]}", image, cloud, K))
    return out


def synth_pairs(
    size: tuple[int, int] = (320, 240), seed: int = 7
) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, image (H, W, 3) uint8, cloud (N, 3) float32 world frame, K 3x3) of two rendered pairs."""
    from grip import geometry
    from grip.data.synth.generate import build_scene, camera_matrix, render_sequence, sequence_poses

    # clutter 0: the generator-1.0.0 room of the published load tests' payloads
    scene = build_scene(seed, 0, clutter=0)
    poses = sequence_poses(scene, seed, 0, 1, 4)  # T_world_from_camera (4, 4, 4)
    frames = list(render_sequence(scene, poses, size, np.random.default_rng(seed)))
    K = camera_matrix(size)
    half = geometry.scale_intrinsics(K, 2)

    def world_points(k: int) -> np.ndarray:
        pts, _ = geometry.backproject_depth(frames[k][1][::2, ::2], half)
        return geometry.transform_points(poses[k], pts)

    out = []
    for k in (1, 2):
        cloud = np.concatenate([world_points(k - 1), world_points(k + 1)]).astype(np.float32)
        out.append((f"synth-{k}", np.ascontiguousarray(frames[k][0], np.uint8), cloud, K))
    return out


def bench_pairs(spec: str) -> list[tuple[str, Path, np.ndarray, np.ndarray]]:
    """``BENCH[:SPLIT[:N]]`` (default split test, N 4) -> the first N pairs of that split."""
    from grip.data.benchmark import load_pairs

    parts = spec.split(":")
    root, split = parts[0], parts[1] if len(parts) > 1 and parts[1] else "test"
    try:
        n = int(parts[2]) if len(parts) > 2 else 4
    except ValueError:
        raise GripInputError("--bench", f"N must be an integer in {spec!r}") from None
    if len(parts) > 3 or n < 1:
        raise GripInputError("--bench", f"expected BENCH[:SPLIT[:N]] with N >= 1, got {spec!r}")
    pairs = load_pairs(root, split)[:n]
    if not pairs:
        raise GripInputError("--bench", f"no pairs in the {split} split of {root}")
    return [(f"{Path(root).name}:{p.image.stem}", p.image, p.read_cloud(), p.K) for p in pairs]


def build_payloads(
    sources: Sequence[str], benches: Sequence[str], correspondences: bool = True
) -> list[Payload]:
    """Every pair of ``sources`` (``sun3d`` / ``synth``) and ``benches`` encoded once, in that order."""
    options: dict[str, Any] = {"seed": 0}
    if not correspondences:
        options["return_correspondences"] = False
    pairs: list[tuple[str, Any, np.ndarray, np.ndarray]] = []
    if "sun3d" in sources:
        pairs += sun3d_pairs()
    if "synth" in sources:
        pairs += synth_pairs()
    for spec in benches:
        pairs += bench_pairs(spec)
    return [encode_payload(name, image, cloud, K, options) for name, image, cloud, K in pairs]


# ----------------------------------------------------------------------------- requests
async def send_one(client: httpx.AsyncClient, payload: Payload, timeout_s: float, t0: float) -> Outcome:
    """POST one payload; the round trip is cut after ``timeout_s`` (``TimeoutError``). A 200's body gives
    ``success`` and ``timings_ms.total``; no answer gives the exception's type name."""
    start = time.perf_counter()
    try:
        response = await asyncio.wait_for(
            client.post("/register", content=payload.body, headers={"Content-Type": payload.content_type}),
            timeout_s,
        )
    except (httpx.HTTPError, OSError, asyncio.TimeoutError) as exc:
        end = time.perf_counter()
        return Outcome(start - t0, end - start, None, error=type(exc).__name__)
    end = time.perf_counter()
    success = server_ms = None
    if response.status_code == 200:
        try:
            body = response.json()
            success = bool(body.get("success"))
            server_ms = body.get("timings_ms", {}).get("total")
        except (ValueError, AttributeError):
            return Outcome(start - t0, end - start, None, error="InvalidJSON")
    return Outcome(start - t0, end - start, response.status_code, success=success, server_ms=server_ms)


async def run_level(client: httpx.AsyncClient, payloads: Sequence[Payload], concurrency: int,
                    max_requests: int | None, duration_s: float, timeout_s: float,
                    bar: tqdm) -> tuple[list[Outcome], float, str]:  # fmt: skip
    """``concurrency`` workers launch requests (payloads in rotation) until ``max_requests`` were launched
    (None: no bound) or ``duration_s`` seconds passed; each waits for its answer before the next. Returns
    (outcomes in completion order, wall seconds from the start to the last completion, what stopped the
    launching: ``"requests"`` or ``"duration"``)."""
    t0 = time.perf_counter()
    launched, outcomes, stop = [0], [], ["duration"]

    async def worker() -> None:
        while True:
            if max_requests is not None and launched[0] >= max_requests:
                stop[0] = "requests"
                return
            if time.perf_counter() - t0 >= duration_s:
                return
            i = launched[0]
            launched[0] += 1
            outcomes.append(await send_one(client, payloads[i % len(payloads)], timeout_s, t0))
            bar.update(1)

    await asyncio.gather(*(worker() for _ in range(concurrency)))
    return outcomes, time.perf_counter() - t0, stop[0]


async def scrape(client: httpx.AsyncClient) -> Samples | None:
    """``/metrics`` parsed (grip.loadtest.stats.parse_prometheus), or None when it cannot be had."""
    try:
        response = await client.get("/metrics", timeout=SCRAPE_TIMEOUT_S)
        return parse_prometheus(response.text) if response.status_code == 200 else None
    except (httpx.HTTPError, ValueError):
        return None


async def wait_idle(client: httpx.AsyncClient, limit_s: float) -> Samples | None:
    """Scrape until the server has nothing in flight or queued (at most ``limit_s``), so that the stage
    histograms hold every registration of the level; the last scrape."""
    deadline = time.monotonic() + limit_s
    while True:
        samples = await scrape(client)
        if samples is None:
            return None
        busy = (metric_value(samples, "grip_in_flight") or 0.0) + (
            metric_value(samples, "grip_queue_depth") or 0.0
        )
        if busy <= 0 or time.monotonic() > deadline:
            return samples
        await asyncio.sleep(0.1)


async def wait_ready(client: httpx.AsyncClient, url: str, limit_s: float) -> None:
    """Poll ``/readyz`` until 200 (``limit_s`` at most). A server that does not answer at all is an error at
    once (``/healthz`` and ``/readyz`` answer as soon as its port is open)."""
    deadline = time.monotonic() + limit_s
    while True:
        try:
            response = await client.get("/readyz", timeout=SCRAPE_TIMEOUT_S)
        except httpx.HTTPError as exc:
            raise GripError(
                f"cannot reach {url} ({type(exc).__name__}: {exc or 'no answer'}); is grip serve running?"
            ) from None
        if response.status_code == 200:
            return
        if time.monotonic() > deadline:
            raise GripError(f"{url}/readyz still answers {response.status_code} after {limit_s:.0f} s")
        await asyncio.sleep(0.25)


def _bar(args: argparse.Namespace, total: int | None, desc: str) -> tqdm:
    return tqdm(total=total, desc=desc, unit="req", leave=False, disable=True if args.no_progress else None)


async def _levels(client: httpx.AsyncClient, payloads: Sequence[Payload], levels: Sequence[int],
                  args: argparse.Namespace) -> list[dict[str, Any]]:  # fmt: skip
    out = []
    for c in levels:
        before = await wait_idle(client, args.timeout)
        with _bar(args, args.requests, f"concurrency {c}") as bar:
            outcomes, wall, stop = await run_level(
                client, payloads, c, args.requests, args.duration, args.timeout, bar
            )
        after = await wait_idle(client, args.timeout)
        out.append(level_report(c, outcomes, wall, stop, stage_means(before, after)))
    return out


def sample_interval(soak_s: float, given: float | None) -> float:
    """Seconds between RSS samples: ``given``, else soak / 60 clipped to [0.5, 10]."""
    return float(given) if given is not None else min(10.0, max(0.5, soak_s / 60.0))


async def _soak(client: httpx.AsyncClient, payloads: Sequence[Payload], concurrency: int,
                args: argparse.Namespace) -> dict[str, Any]:  # fmt: skip
    before = await wait_idle(client, args.timeout)
    if before is None or metric_value(before, RSS_METRIC) is None:
        raise GripError(f"the server's /metrics has no {RSS_METRIC} (a non-Linux server or an older grip "
                        "serve): no RSS to sample")  # fmt: skip
    interval = sample_interval(args.soak, args.sample_interval)
    rss: list[tuple[float, float]] = []
    done = asyncio.Event()
    t0 = time.perf_counter()

    with _bar(args, None, f"soak at concurrency {concurrency}") as bar:

        async def sampler() -> None:
            while True:
                samples = await scrape(client)
                value = metric_value(samples, RSS_METRIC) if samples else None
                if value is not None:
                    rss.append((time.perf_counter() - t0, value))
                    bar.set_postfix_str(f"RSS {value / 1e6:.0f} MB", refresh=False)
                try:
                    await asyncio.wait_for(done.wait(), interval)
                    return
                except asyncio.TimeoutError:
                    pass

        task = asyncio.create_task(sampler())
        outcomes, wall, stop = await run_level(
            client, payloads, concurrency, None, args.soak, args.timeout, bar
        )
        done.set()
        await task
    after = await wait_idle(client, args.timeout)
    value = metric_value(after, RSS_METRIC) if after else None
    if value is not None:
        rss.append((time.perf_counter() - t0, value))
    return {
        "seconds": args.soak,
        "sample_interval_s": interval,
        "level": level_report(concurrency, outcomes, wall, stop, stage_means(before, after)),
        "windows": latency_windows(outcomes, args.soak),
        "rss": rss_summary(rss, args.warmup_fraction),
        "rss_samples": [[round(t, 3), int(v)] for t, v in rss],
    }


async def _main(base_url: str, levels: Sequence[int], args: argparse.Namespace) -> dict[str, Any]:
    n = max(levels) + 2  # the workers plus the /metrics scrapes
    headers = {"Authorization": f"Bearer {args.api_key}"} if args.api_key else {}
    async with httpx.AsyncClient(base_url=base_url, headers=headers, timeout=httpx.Timeout(args.timeout),
                                 limits=httpx.Limits(max_connections=n, max_keepalive_connections=n),
                                 trust_env=False) as client:  # fmt: skip  # trust_env: no proxy in between
        await wait_ready(
            client, base_url, args.wait_ready
        )  # before the payloads: an absent server fails fast
        payloads = build_payloads(args.pair_sources, args.bench, not args.no_correspondences)
        version = None
        try:
            r = await client.get("/version", timeout=SCRAPE_TIMEOUT_S)
            version = r.json() if r.status_code == 200 else None
        except (httpx.HTTPError, ValueError):
            pass
        out: dict[str, Any] = {"payloads": [p.describe() for p in payloads], "server": version}
        if args.soak is not None:
            out["soak"] = await _soak(client, payloads, levels[0], args)
        else:
            out["levels"] = await _levels(client, payloads, levels, args)
        return out


def load_test(base_url: str, levels: Sequence[int], args: argparse.Namespace) -> dict[str, Any]:
    """The whole run (grip.loadtest.command.run's ``args``) -> the report: ``tool``, ``started`` (UTC ISO
    8601), ``url``, ``config``, ``payloads`` (name, bytes, image_hw, points), ``server`` (``/version``, None
    without the key), and ``levels`` (grip.loadtest.stats.level_report each) or ``soak`` (``level``,
    ``windows``, ``rss``, ``rss_samples``)."""
    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    body = asyncio.run(_main(base_url, levels, args))
    config = {"concurrency": list(levels), "requests": args.requests, "duration_s": args.duration,
              "timeout_s": args.timeout, "pairs": list(args.pair_sources), "bench": list(args.bench),
              "correspondences": not args.no_correspondences, "soak_s": args.soak,
              "warmup_fraction": args.warmup_fraction, "api_key": bool(args.api_key)}  # fmt: skip
    return {
        "tool": f"grip loadtest {__version__}",
        "started": started,
        "url": base_url,
        "config": config,
        **body,
    }
