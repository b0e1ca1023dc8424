"""What one replica needs: CPU seconds and wall time per registration, memory after N registrations.

    python docker/replica_usage.py --url http://127.0.0.1:PORT --container ID [--requests 10]

Sends the SUN3D fixture pair (grip.data.samples.sun3d_pair) N times in a row (seeds 0..N-1) to a running
container and prints: wall-clock p50 / max, the server process's CPU seconds per registration (the delta of
/metrics process_cpu_seconds_total), its RSS (/metrics process_resident_memory_bytes), `docker stats
--no-stream`'s memory, and the container cgroup's peak memory (cgroup v2 memory.peak or v1
memory.max_usage_in_bytes). docs/deploy.md's sizing comes from this. Needs the serve extra (.venv/bin/python).
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import time

import httpx


def metric(url: str, name: str) -> float:
    m = re.search(rf"^{name} (\S+)$", httpx.get(f"{url}/metrics", timeout=10).text, re.M)
    if m is None:
        raise SystemExit(f"/metrics has no {name}")
    return float(m.group(1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", required=True)
    parser.add_argument("--container", required=True)
    parser.add_argument("--requests", type=int, default=10)
    parser.add_argument("--docker", default="/usr/bin/docker")
    args = parser.parse_args()

    from grip.client import Client
    from grip.data.samples import sun3d_pair

    image, cloud, K, _ = sun3d_pair()
    with Client(args.url, timeout=120) as client:
        client.wait_ready(timeout=90)
        cpu0 = metric(args.url, "process_cpu_seconds_total")
        walls = []
        for seed in range(args.requests):
            t = time.monotonic()
            client.register(image, cloud, K, seed=seed)
            walls.append(1000 * (time.monotonic() - t))
        cpu = (metric(args.url, "process_cpu_seconds_total") - cpu0) / args.requests
    rss = metric(args.url, "process_resident_memory_bytes")
    stats = subprocess.run([args.docker, "stats", "--no-stream", "--format", "{{.MemUsage}}", args.container],
                           capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    peak = subprocess.run([args.docker, "exec", args.container, "sh", "-c",
                           "cat /sys/fs/cgroup/memory.peak 2>/dev/null"
                           " || cat /sys/fs/cgroup/memory/memory.max_usage_in_bytes"],
                          capture_output=True, text=True).stdout.strip()  # fmt: skip
    print(f"{args.requests} registrations of the SUN3D pair ({len(cloud)} points, 640x480)")
    print(f"wall ms: p50 {statistics.median(walls):.0f}, max {max(walls):.0f}")
    print(f"server CPU per registration: {cpu:.2f} s")
    print(f"RSS (process_resident_memory_bytes): {rss / 2**20:.0f} MiB")
    print(f"docker stats memory: {stats}")
    if peak.isdigit():
        print(f"cgroup peak memory: {int(peak) / 2**20:.0f} MiB")


if __name__ == "__main__":
    main()
