"""Which way is up in a benchmark's cloud frames? Per split, the mean and spread of the cameras' down
direction (the camera's +y axis) expressed in the cloud frame, from the ground-truth poses: an upright
camera's down is the gravity, so the result names the frame's up axis (the synthetic rooms: z up). The
models are tied to the up axis they were trained with (docs/stage1.md, "The cloud's up axis"); a benchmark
whose clouds stand otherwise is evaluated with ``grip eval --cloud-up``.

    python benchmarks/cloud_frames.py data/synth-c1 data/sun3d-bench data/tum-bench data/tum-rpy
"""

from __future__ import annotations

import argparse

import numpy as np

from grip.data.benchmark import load_pairs


def camera_down(T_camera_from_cloud: np.ndarray) -> np.ndarray:
    """(4, 4) pose -> (3,) the camera's +y axis (image down) in the cloud frame: R^T e_y."""
    return np.asarray(T_camera_from_cloud, np.float64)[:3, :3].T @ np.array([0.0, 1.0, 0.0])


def up_axis(down_mean: np.ndarray) -> str:
    """The signed cloud axis closest to -down_mean, e.g. '+z'."""
    i = int(np.argmax(np.abs(down_mean)))
    return ("-" if down_mean[i] > 0 else "+") + "xyz"[i]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("benches", nargs="+")
    args = ap.parse_args()
    print(f"{'benchmark':<24} {'split':<6} {'pairs':>6}  {'camera down in the cloud frame (mean)':<40} up")
    for bench in args.benches:
        for split in ("train", "val", "test"):
            pairs = load_pairs(bench, split)
            if not pairs:
                continue
            downs = np.stack([camera_down(p.T_camera_from_cloud) for p in pairs])
            mean, std = downs.mean(axis=0), downs.std(axis=0)
            cells = " ".join(f"{m:+.2f}±{s:.2f}" for m, s in zip(mean, std))
            print(f"{bench:<24} {split:<6} {len(pairs):>6}  {cells:<40} {up_axis(mean)}")


if __name__ == "__main__":
    main()
