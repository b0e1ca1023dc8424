"""``make demo``: the user's tour, end to end on this machine.

1. render a small synthetic indoor scene (7-Scenes layout) with ``grip.data.synth``; draw its contact sheet;
2. build image/fragment pairs with the benchmark builder;
3. start the HTTP service (``grip serve``, the shipped bundle grip.runtime.bundle.DEFAULT_BUNDLE or
   ``--bundle``) on 127.0.0.1 and wait for ``/readyz``;
4. register through HTTP (grip.client) a synthetic test pair and a real SUN3D pair (tests/fixtures/real: the
   image of frame 936 against the fused depth of frames 935 and 937); print the pose, its error against the
   ground truth and the latency; write the visualisation PNGs (matches: inliers green, outliers red; the
   cloud projected at the estimated pose);
5. stop the service by its PID.
Everything goes under ``runs/demo/`` (git-ignored). The shipped model is under-trained (README, "The shipped
bundle"): expect ``success: false`` with the reason on most pairs, and stage 1's pose error printed.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pose_error(T_gt: np.ndarray, pose: dict | None, cloud: np.ndarray) -> str:
    from grip.geometry import rotation_angle_deg
    from grip.metrics import registration_rmse

    if pose is None:
        return "no pose"
    T = np.asarray(pose["T_camera_from_cloud"])
    return (f"rotation error {rotation_angle_deg(T_gt[:3, :3].T @ T[:3, :3]):.2f} deg, translation error "
            f"{np.linalg.norm(T_gt[:3, 3] - T[:3, 3]) * 100:.1f} cm, RMSE "
            f"{registration_rmse(cloud, T_gt, T) * 100:.1f} cm")  # fmt: skip


def register_over_http(client, name: str, image: Path, cloud: np.ndarray, K: np.ndarray, T_gt: np.ndarray,
                       viz: Path) -> dict:  # fmt: skip
    """Register one pair through the service; print the answer, the errors and the latency; draw it."""
    from grip import io
    from grip.viz import draw_response

    t = time.perf_counter()
    response = client.register(image, cloud, K, seed=0)
    wall_ms = 1000.0 * (time.perf_counter() - t)
    model = response["model"]
    print(f"[demo] {name}: {image.name} against {len(cloud)} points ({model['name']} {model['version']}): "
          f"{response['num_correspondences']} correspondences, {response['num_inliers']} inliers, "
          f"success {response['success']}")  # fmt: skip
    if response["success"]:
        T = np.round(np.asarray(response["pose"]["T_camera_from_cloud"]), 4)
        print("       T_camera_from_cloud =\n" + "\n".join(f"         {row.tolist()}" for row in T))
        print(f"       {_pose_error(T_gt, response['pose'], cloud)}")
    else:
        print(f"       no pose: {response.get('reason')}")
    if response.get("stage1"):
        print(f"       stage 1's pose (T0): {_pose_error(T_gt, response['stage1']['pose'], cloud)}")
    server_ms = response["timings_ms"]["total"]
    steps = ", ".join(
        f"{k} {v:.0f}" for k, v in response["timings_ms"].items() if v is not None and k != "total"
    )
    print(f"       latency: {wall_ms:.0f} ms over HTTP (server: {server_ms:.0f} ms; {steps})")
    viz.parent.mkdir(parents=True, exist_ok=True)
    io.write_image(viz, draw_response(io.read_image(image), response, cloud, K))
    print(f"       picture -> {viz}")
    return response


def serve_and_register(bench: Path, bundle: Path, out: Path, port: int | None = None) -> list[dict]:
    """Steps 3-5: the service as a subprocess, two registrations over HTTP, the service stopped by PID."""
    from grip.client import Client
    from grip.data.benchmark import load_pairs
    from grip.data.samples import sun3d_pair

    port = port or _free_port()
    url = f"http://127.0.0.1:{port}"
    log = out / "service.log"
    cmd = [sys.executable, "-m", "grip", "serve", "--bundle", str(bundle), "--host", "127.0.0.1", "--port",
           str(port)]  # fmt: skip
    print(f"[demo] 3/5 starting the service: {' '.join(cmd[1:])} (JSON logs -> {log})")
    t = time.perf_counter()
    with open(log, "wb") as log_file:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log_file, stderr=subprocess.STDOUT)
    try:
        with Client(url, timeout=300) as client:
            deadline = time.monotonic() + 300
            while not client.ready():
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the service did not become ready; see {log}")
                time.sleep(0.2)
            took = time.perf_counter() - t
            print(f"       ready after {took:.1f} s (bundle loaded, one warm-up registration): {url}/docs")
            print("[demo] 4/5 registering through HTTP")
            pairs = load_pairs(bench, "test")
            responses = []
            if pairs:
                p = pairs[0]
                viz = out / "synth-registration.png"
                responses.append(
                    register_over_http(
                        client, "synthetic", p.image, p.read_cloud(), p.K, p.T_camera_from_cloud, viz
                    )
                )
            image, cloud, K, T = sun3d_pair()
            responses.append(register_over_http(client, "SUN3D (real)", image, cloud, K, T,
                                                out / "sun3d-registration.png"))  # fmt: skip
            return responses
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(15)
        print(f"[demo] 5/5 service (PID {proc.pid}) stopped")


def _register_first_pair(bench: Path, bundle: Path) -> None:
    """Without the serve extra: register the first test pair in-process with the engine ``grip register``
    uses (torch-free) and print the pose error against the ground truth."""
    from grip.data.benchmark import load_pairs
    from grip.runtime.engine import Registrar
    from grip.runtime.response import registration_json

    pairs = load_pairs(bench, "test")
    if not pairs:
        print("[demo] no test pairs to register")
        return
    pair = pairs[0]
    cloud = pair.read_cloud()
    response = registration_json(Registrar(bundle).register(pair.read_image(), cloud, pair.K))
    model = response["model"]
    print(f"[demo] registered {pair.image.name} against {pair.cloud.name} in-process ({model['name']} "
          f"{model['version']}, stage {model['stage']}): {response['num_correspondences']} correspondences, "
          f"{response['num_inliers']} inliers")  # fmt: skip
    print(f"       {_pose_error(pair.T_camera_from_cloud, response['pose'], cloud)}"
          + ("" if response["success"] else f" ({response.get('reason')})"))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m grip.cli.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "runs" / "demo"))
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--size", default="320x240")
    parser.add_argument("--bundle", default=None, help="ONNX bundle (default: the shipped one)")
    parser.add_argument("--port", type=int, default=None, help="service port (default: a free one)")
    args = parser.parse_args(argv)

    from grip import io
    from grip.data.benchmark import prepare_benchmark
    from grip.data.synth import generate
    from grip.data.synth.generate import parse_size
    from grip.data.synth.preview import contact_sheet
    from grip.runtime.bundle import DEFAULT_BUNDLE

    out = Path(args.out)
    data, bench = out / "synth", out / "bench"
    print(f"[demo] 1/5 rendering 1 scene x 2 sequences x {args.frames} frames at {args.size} -> {data}")
    generate(data, scenes=1, sequences=2, frames=args.frames, size=parse_size(args.size), seed=7)
    sheet = out / "preview.png"
    io.write_image(sheet, contact_sheet(data, frames=4, thumb=160))
    print(f"       contact sheet (colour, depth, trajectory) -> {sheet}")
    print(f"[demo] 2/5 building the benchmark -> {bench}")
    summary = prepare_benchmark("7scenes", data, bench, min_overlap=0.3, val=False, overwrite=True)
    print("       pairs per split: " + ", ".join(f"{k} {v['pairs']}" for k, v in summary["splits"].items()))
    bundle = Path(args.bundle) if args.bundle else DEFAULT_BUNDLE
    if not (bundle / "manifest.json").is_file():
        print(f"[demo] 3/5 no bundle at {bundle}: the service steps are skipped")
        return 0
    try:
        import fastapi  # noqa: F401
        import httpx  # noqa: F401
    except ModuleNotFoundError as exc:
        print(f"[demo] 3/5 the service needs the serve extra ({exc.name} missing: pip install -e "
              "'.[serve]'); registering in-process instead")  # fmt: skip
        _register_first_pair(bench, bundle)
        return 0
    serve_and_register(bench, bundle, out, args.port)
    return 0


if __name__ == "__main__":
    sys.exit(main())
