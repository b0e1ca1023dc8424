"""How one registration's time grows with the cloud (issue 27 part 4): the SUN3D fixture pair's image against
its cloud resampled to N points, through the bundle engine, median of R runs per size and step.

    python benchmarks/cloud_scaling.py [--bundle DIR] [--points 50000,150000,500000,2000000] [--runs 5]
        [--threads 1] [--json OUT]

Fewer points than the pair has: a seeded random subset. More: the cloud repeated with a seeded Gaussian
jitter of 5 mm (as a denser scan of the same surfaces would be), so the voxel grid sees the same scene.
Prints per size the median ms of preprocess / stage 1 / matching / pose / total and the total's ratio to
the smallest size's, beside the ratio of the point counts (linear growth: equal ratios).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

STEPS = ("preprocess", "stage1", "stage1_matching", "stage1_pose", "stage2", "total")


def resample(cloud: np.ndarray, n: int, rng: np.random.Generator, jitter: float = 0.005) -> np.ndarray:
    """cloud (M, 3) -> (n, 3) float32: a random subset when n <= M, else jittered repeats."""
    if n <= len(cloud):
        return cloud[np.sort(rng.choice(len(cloud), size=n, replace=False))].astype(np.float32)
    reps = cloud[rng.integers(0, len(cloud), size=n - len(cloud))]
    extra = reps + rng.normal(scale=jitter, size=reps.shape)
    return np.concatenate([cloud, extra]).astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, default=None, help="default: the shipped bundle")
    parser.add_argument("--points", default="50000,150000,500000,2000000")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    from grip import io
    from grip.data.samples import sun3d_pair
    from grip.runtime.engine import Registrar

    image, cloud, K, _ = sun3d_pair()
    rgb = io.read_image(image)
    registrar = Registrar(args.bundle, intra_op_threads=args.threads)
    registrar.register(rgb, cloud, K)  # warm-up
    rows = []
    for n in (int(x) for x in args.points.split(",")):
        pts = resample(cloud, n, np.random.default_rng(n))
        times: dict[str, list[float]] = {k: [] for k in STEPS}
        for _ in range(args.runs):
            t0 = time.perf_counter()
            reg = registrar.register(rgb, pts, K)
            wall = (time.perf_counter() - t0) * 1e3
            for k in STEPS:
                value = wall if k == "total" else reg.timings_ms.get(k)
                if value is not None:
                    times[k].append(float(value))
        rows.append({"points": n, **{k: float(np.median(v)) for k, v in times.items() if v}})
    base = rows[0]
    print(f"{'points':>10} " + " ".join(f"{k:>15}" for k in STEPS) + "   total ratio / points ratio")
    for r in rows:
        cells = " ".join(f"{r[k]:15.1f}" if k in r else f"{'-':>15}" for k in STEPS)
        ratios = f"{r['total'] / base['total']:.2f} / {r['points'] / base['points']:.1f}"
        print(f"{r['points']:>10} {cells}   {ratios}")
    if args.json:
        args.json.write_text(json.dumps({"bundle": str(registrar.bundle.path), "runs": args.runs,
                                         "threads": args.threads, "rows": rows}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
