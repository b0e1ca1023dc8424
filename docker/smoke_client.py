"""The HTTP half of the container smoke test (docker/smoke_test.sh runs it against a running container).

    python docker/smoke_client.py --url http://127.0.0.1:PORT --container ID [--docker /usr/bin/docker]

Checks, each failing with a message that names it (exit 1):
1. /readyz turns 200; /version names the shipped bundle's model sha256;
2. a real registration (the SUN3D fixture pair of grip.data.samples.sun3d_pair: frame 936's image against
   the fused depth of frames 935 and 937) is a 200 with the response schema's fields, finite 4x4 rigid poses,
   the model sha256 of the bundle; the same request again gives the same pose (seeded, deterministic);
3. /metrics counts the registrations; prints the container's RSS (/metrics process_resident_memory_bytes);
4. SIGTERM (docker kill -s TERM) while a registration is running: that request still completes with a 200
   and a valid body, and the container then exits 0 by itself.
Needs the project installed with the serve extra (grip.client, httpx): .venv/bin/python.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BUNDLE = ROOT / "weights" / "default.bundle"
FIELDS = (
    "success",
    "pose",
    "num_correspondences",
    "num_inliers",
    "inlier_ratio",
    "stage1",
    "timings_ms",
    "model",
)


class SmokeFailure(Exception):
    pass


def check(condition: bool, what: str) -> None:
    if not condition:
        raise SmokeFailure(what)


def check_pose(T: object, what: str) -> None:
    M = np.asarray(T, dtype=float)
    check(M.shape == (4, 4), f"{what}: not 4x4 but {M.shape}")
    check(bool(np.isfinite(M).all()), f"{what}: not finite")
    R = M[:3, :3]
    check(
        np.allclose(R.T @ R, np.eye(3), atol=1e-4) and abs(np.linalg.det(R) - 1) < 1e-4,
        f"{what}: not a rotation",
    )
    check(np.allclose(M[3], [0, 0, 0, 1]), f"{what}: last row is not 0 0 0 1")


def check_registration(out: dict, sha256: str, what: str) -> None:
    missing = [k for k in FIELDS if k not in out]
    check(not missing, f"{what}: response lacks {missing}")
    check(isinstance(out["success"], bool), f"{what}: success is not a bool")
    if out["success"]:
        check_pose(out["pose"]["T_camera_from_cloud"], f"{what}: pose")
    else:  # the shipped model is under-trained (README): a refused pose must say why
        check(
            out["pose"] is None and bool(out.get("reason")),
            f"{what}: success false without pose null + reason",
        )
    check(out["stage1"] is not None, f"{what}: stage1 is null without an initial_pose")
    check_pose(out["stage1"]["pose"]["T_camera_from_cloud"], f"{what}: stage1 pose")
    check(out["num_correspondences"] > 0, f"{what}: no correspondences")
    check(0 <= out["num_inliers"] <= out["num_correspondences"], f"{what}: inlier count out of range")
    check(math.isfinite(out["timings_ms"]["total"]), f"{what}: timings_ms.total not finite")
    check(
        out["model"]["sha256"] == sha256,
        f"{what}: model sha256 {out['model']['sha256']} != bundle's {sha256}",
    )


def metric(text: str, name: str) -> float | None:
    m = re.search(rf"^{re.escape(name)}(?:{{[^}}]*}})? ([0-9.eE+-]+)$", text, re.M)
    return float(m.group(1)) if m else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", required=True)
    parser.add_argument("--container", required=True, help="container id (for docker kill / wait)")
    parser.add_argument("--docker", default="/usr/bin/docker")
    parser.add_argument("--ready-timeout", type=float, default=90.0)
    args = parser.parse_args()

    from grip.client import Client
    from grip.data.samples import sun3d_pair

    sha256 = json.loads((BUNDLE / "manifest.json").read_text())["model"]["sha256"]
    image, cloud, K, _ = sun3d_pair()
    request = dict(image=image, cloud=cloud, intrinsics=K, seed=0, max_correspondences=200)

    with Client(args.url, timeout=120.0) as client:
        t = time.monotonic()
        client.wait_ready(timeout=args.ready_timeout)
        print(f"ready: /readyz 200 after {time.monotonic() - t:.1f} s of polling")
        version = client.version()
        check(
            version["model"]["sha256"] == sha256,
            f"/version model sha256 {version['model']['sha256']} != bundle's",
        )

        t = time.monotonic()
        first = client.register(**request)  # a non-200 raises ServiceError with the status and code
        wall = time.monotonic() - t
        check_registration(first, sha256, "registration 1")
        inliers = f"{first['num_inliers']}/{first['num_correspondences']}"
        print(f"registration 1: 200 in {wall * 1000:.0f} ms, success={first['success']}, "
              f"{inliers} inliers, {len(cloud)} points")  # fmt: skip
        second = client.register(**request)
        check_registration(second, sha256, "registration 2")
        check(
            second["stage1"]["pose"] == first["stage1"]["pose"], "the same seeded request gave another pose"
        )
        print("registration 2: the same answer (stage 1 pose, seed 0)")

        text = httpx.get(f"{args.url}/metrics", timeout=10).text
        total = sum(
            float(v) for v in re.findall(r"^grip_registrations_total\{[^}]*\} ([0-9.]+)$", text, re.M)
        )
        check(total >= 2, f"/metrics counts {total} registrations, expected >= 2")
        rss = metric(text, "process_resident_memory_bytes")
        rss_text = f"{rss / 2**20:.0f} MiB" if rss else "absent"
        print(f"metrics: {total:.0f} registrations counted; process_resident_memory_bytes {rss_text}")

        # SIGTERM while a registration runs: it must complete (uvicorn's graceful shutdown), then exit 0.
        result: dict = {}

        def in_flight_request() -> None:
            try:
                result["out"] = client.register(**request)
            except Exception as exc:  # reported below as the failure
                result["error"] = exc
            result["t_done"] = time.monotonic()

        worker = threading.Thread(target=in_flight_request)
        worker.start()
        deadline = time.monotonic() + 30
        while True:
            check(time.monotonic() < deadline, "the registration never showed in grip_in_flight")
            if (metric(httpx.get(f"{args.url}/metrics", timeout=5).text, "grip_in_flight") or 0) >= 1:
                break
            time.sleep(0.02)
        t_kill = time.monotonic()
        subprocess.run([args.docker, "kill", "-s", "TERM", args.container], check=True, capture_output=True)
        worker.join(timeout=60)
        check(not worker.is_alive(), "the in-flight request did not finish within 60 s of SIGTERM")
        check("error" not in result, f"the in-flight request failed after SIGTERM: {result.get('error')!r}")
        check_registration(result["out"], sha256, "registration during SIGTERM")
        after = result["t_done"] - t_kill
        print(f"SIGTERM during a registration: it completed with 200, {after:.2f} s after the signal")

    try:
        wait = subprocess.run(
            [args.docker, "wait", args.container], capture_output=True, text=True, timeout=60
        )
    except subprocess.TimeoutExpired:
        raise SmokeFailure("the container was still running 60 s after SIGTERM") from None
    code = wait.stdout.strip()
    check(
        wait.returncode == 0 and code == "0",
        f"the container exited {code or wait.stderr.strip()!r} after SIGTERM, not 0",
    )
    print("container exited 0 after SIGTERM")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except SmokeFailure as exc:
        print(f"SMOKE TEST FAILED: {exc}", file=sys.stderr)
        sys.exit(1)
