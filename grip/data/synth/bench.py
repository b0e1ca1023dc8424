"""``grip bench synth``: how fast the synthetic generator renders and writes frames, on ONE core.

The process pins itself to a single CPU (``os.sched_setaffinity`` where available) and sets OpenCV to one
thread, so the number is a one-core number however many cores the machine has. It renders ``--frames``
frames of one sequence exactly as ``grip data synth`` does (same scene, trajectory, sensor model and PNG
writer) into a temporary folder and reports frames/s (wall clock and process CPU time) with the time split
per part: ray casting, surfaces + textures, lighting, sensor simulation (colour, depth), PNG/pose writing.
The one-off setup (scene, textures, shadow maps, trajectory search) is reported separately.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from grip.data.synth import sensor
from grip.data.synth.generate import (
    _format_matrix,
    _seed_of,
    build_scene,
    camera_matrix,
    parse_size,
    sequence_poses,
)
from grip.data.synth.render import Renderer
from grip.io import write_depth, write_image


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=30, help="frames to render (default 30)")
    parser.add_argument("--size", default="640x480", help="image size WxH (default 640x480)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scene", type=int, default=0, help="scene index (default 0)")
    parser.add_argument("--all-cores", action="store_true", help="do not pin to one core (default: one core)")
    parser.add_argument("--json", help="also write the result as JSON to this file")


def _idlest_cpu(cpus: list[int], window: float = 0.3) -> int:
    """The CPU among ``cpus`` with the most idle time over ``window`` seconds (Linux /proc/stat)."""

    def idle() -> dict[int, int]:
        out = {}
        for line in Path("/proc/stat").read_text().splitlines():
            name, *vals = line.split()
            if name.startswith("cpu") and name[3:].isdigit():
                out[int(name[3:])] = int(vals[3]) + int(vals[4])
        return out

    try:
        a = idle()
        time.sleep(window)
        b = idle()
        return max(cpus, key=lambda c: b.get(c, 0) - a.get(c, 0))
    except (OSError, ValueError, IndexError):
        return cpus[-1]


def pin_one_core() -> str:
    """Restrict this process to one CPU (the idlest one) and OpenCV to one thread; returns a description."""
    cv2.setNumThreads(1)
    if hasattr(os, "sched_getaffinity"):
        cpu = _idlest_cpu(sorted(os.sched_getaffinity(0)))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu} (sched_setaffinity), cv2.setNumThreads(1)"
    return "cv2.setNumThreads(1) (CPU pinning unavailable on this OS)"  # pragma: no cover


def measure(
    frames: int = 30,
    size: tuple[int, int] = (640, 480),
    seed: int = 0,
    scene_index: int = 0,
    out_dir: str | None = None,
) -> dict:
    """Render and write ``frames`` frames; returns a dict with frames/s and seconds per part."""
    W, H = size
    t0 = time.perf_counter()
    scene = build_scene(seed, scene_index)
    poses = sequence_poses(scene, seed, scene_index, 1, frames)
    t1 = time.perf_counter()
    renderer = Renderer(scene, camera_matrix(size), W, H)
    renderer.timings = {}
    rng = np.random.default_rng(_seed_of(seed, scene_index, 1, 0xC0))
    bank = sensor.NoiseBank.make(rng, H, W)
    params = sensor.ColorParams()
    vig = sensor.vignette_map(H, W, params.vignette)
    t2 = time.perf_counter()
    parts = {"sensor colour": 0.0, "sensor depth": 0.0, "write png+pose": 0.0}
    log_e = None
    tmp = tempfile.TemporaryDirectory() if out_dir is None else None
    folder = Path(out_dir or tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    c0, w0 = time.process_time(), time.perf_counter()
    for k, T in enumerate(poses):
        fr = renderer.render(T)
        a = time.process_time()
        ae = math.log(sensor.auto_exposure(fr.color))
        log_e = ae if log_e is None else 0.85 * log_e + 0.15 * ae
        color = sensor.expose(fr.color, math.exp(log_e), vig, bank, rng, params)
        b = time.process_time()
        depth = sensor.simulate_depth(fr.depth, fr.cos, fr.no_depth, bank, rng)
        c = time.process_time()
        stem = folder / f"frame-{k:06d}"
        write_image(f"{stem}.color.png", color)
        write_depth(f"{stem}.depth.png", depth)
        Path(f"{stem}.pose.txt").write_text(_format_matrix(T))
        d = time.process_time()
        parts["sensor colour"] += b - a
        parts["sensor depth"] += c - b
        parts["write png+pose"] += d - c
    wall = time.perf_counter() - w0
    cpu = time.process_time() - c0
    if tmp is not None:
        tmp.cleanup()
    split = {**renderer.timings, **parts}
    return {
        "frames": frames,
        "size": [W, H],
        "fps_wall": frames / wall,
        "fps_cpu": frames / cpu,
        "seconds_per_frame_wall": wall / frames,
        "seconds_per_frame_cpu": cpu / frames,
        "split_cpu_ms_per_frame": {k: 1000.0 * v / frames for k, v in split.items()},
        "setup_s": {"scene+trajectory": t1 - t0, "renderer (textures, shadow maps)": t2 - t1},
        "primitives": len(renderer.prims),
    }


def run(args: argparse.Namespace) -> int:
    how = "all cores" if args.all_cores else pin_one_core()
    res = measure(args.frames, parse_size(args.size), args.seed, args.scene)
    res["threads"] = how
    print(f"grip bench synth: {res['frames']} frames at {res['size'][0]}x{res['size'][1]}, {how}")
    print(
        f"  {res['fps_wall']:.2f} frames/s wall clock ({1000 * res['seconds_per_frame_wall']:.0f} ms/frame), "
        f"{res['fps_cpu']:.2f} frames/s of process CPU time "
        f"({1000 * res['seconds_per_frame_cpu']:.0f} ms/frame)"
    )
    print("  CPU time per part:")
    for k, v in res["split_cpu_ms_per_frame"].items():
        print(f"    {k:<20} {v:7.1f} ms/frame")
    for k, v in res["setup_s"].items():
        print(f"  setup: {k:<32} {v:6.2f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0
