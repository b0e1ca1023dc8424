"""``make demo``: the data pipeline end to end on a small synthetic scene, then a registration.

1. render a small synthetic indoor scene (7-Scenes layout) with ``grip.synth``;
2. draw its contact sheet;
3. build image/fragment pairs with the benchmark builder;
4. register one test pair with the shipped ONNX bundle (grip.bundle.DEFAULT_BUNDLE, or ``--bundle``) through
   the torch-free engine ``grip register`` uses, and print the pose error against the ground truth.
Everything goes under ``runs/demo/`` (git-ignored).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _register_first_pair(bench: Path, bundle: Path) -> None:
    """Register the first test pair with an ONNX bundle as ``grip register`` does (torch-free)."""
    from grip.benchmark import load_pairs
    from grip.engine import Registrar
    from grip.geometry import rotation_angle_deg
    from grip.metrics import registration_rmse
    from grip.response import registration_json

    pairs = load_pairs(bench, "test")
    if not pairs:
        print("[demo] no test pairs to register")
        return
    pair = pairs[0]
    cloud = pair.read_cloud()
    response = registration_json(Registrar(bundle).register(pair.read_image(), cloud, pair.K))
    model = response["model"]
    print(f"[demo] registered {pair.image.name} against {pair.cloud.name} ({model['name']} "
          f"{model['version']}, stage {model['stage']}): {response['num_correspondences']} correspondences, "
          f"{response['num_inliers']} inliers")  # fmt: skip
    if not response["success"]:
        print(f"       no pose: {response.get('reason')}")
        return
    T_gt, T = pair.T_camera_from_cloud, np.asarray(response["pose"]["T_camera_from_cloud"])
    print(
        f"       rotation error {rotation_angle_deg(T_gt[:3, :3].T @ T[:3, :3]):.2f} deg, "
        f"translation error {np.linalg.norm(T_gt[:3, 3] - T[:3, 3]) * 100:.1f} cm, "
        f"RMSE {registration_rmse(cloud, T_gt, T) * 100:.1f} cm"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m grip.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "runs" / "demo"))
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--size", default="320x240")
    parser.add_argument("--bundle", default=None, help="ONNX bundle (default: the shipped one)")
    args = parser.parse_args(argv)

    from grip import io
    from grip.benchmark import prepare_benchmark
    from grip.synth import generate
    from grip.synth.generate import parse_size
    from grip.synth.preview import contact_sheet

    out = Path(args.out)
    data, bench = out / "synth", out / "bench"
    print(f"[demo] 1/4 rendering 1 scene x 2 sequences x {args.frames} frames at {args.size} -> {data}")
    generate(data, scenes=1, sequences=2, frames=args.frames, size=parse_size(args.size), seed=7)
    sheet = out / "preview.png"
    io.write_image(sheet, contact_sheet(data, frames=4, thumb=160))
    print(f"[demo] 2/4 contact sheet (colour, depth, trajectory) -> {sheet}")
    print(f"[demo] 3/4 building the benchmark -> {bench}")
    summary = prepare_benchmark("7scenes", data, bench, min_overlap=0.3, val=False, overwrite=True)
    print("       pairs per split: " + ", ".join(f"{k} {v['pairs']}" for k, v in summary["splits"].items()))
    from grip.bundle import DEFAULT_BUNDLE

    bundle = Path(args.bundle) if args.bundle else DEFAULT_BUNDLE
    if (bundle / "manifest.json").is_file():
        print(f"[demo] 4/4 registering a test pair with the bundle {bundle}")
        _register_first_pair(bench, bundle)
    else:
        print(f"[demo] 4/4 no bundle at {bundle}: registration step skipped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
