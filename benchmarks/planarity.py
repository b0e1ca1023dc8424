"""How much of a benchmark's geometry is not a plane: the share of non-planar level-0 points of its fragments.

A point branch that sees only XYZ can tell places apart only where the surface is not flat. For every
fragment of the split, the cloud is voxelised to level 0 of the point pyramid (5 cm, the cpu-e16 base voxel);
a level-0 point is *non-planar* when a neighbour within 12.5 cm has a normal more than 30 deg from its own
(grip.data.planarity). Edges, corners, shelves and objects count; a wall, a floor or a table top does not.

    python benchmarks/planarity.py --bench data/synth-c1 --split train [--max-fragments 200] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from grip import io
from grip.data import benchmark
from grip.data.planarity import MAX_ANGLE, RADIUS, nonplanar_mask
from grip.runtime.pyramid import voxel_subsample

LEVEL0_VOXEL = 0.05


def fragment_share(cloud: np.ndarray) -> tuple[int, int]:
    """(non-planar, all) level-0 points of one fragment cloud (N,3)."""
    level0 = voxel_subsample(cloud, LEVEL0_VOXEL)
    return int(nonplanar_mask(level0).sum()), len(level0)


def benchmark_share(bench: str | Path, split: str, max_fragments: int | None = None) -> dict:
    """Non-planar share (%) over the distinct fragments of ``split`` (every k-th one to stay under
    ``max_fragments``), overall and per scene."""
    seen: dict[Path, str] = {}
    for pair in benchmark.load_pairs(bench, split):
        seen.setdefault(pair.cloud, pair.scene)
    clouds = sorted(seen)
    if max_fragments and len(clouds) > max_fragments:
        clouds = clouds[:: -(-len(clouds) // max_fragments)]
    per_scene: dict[str, list[int]] = {}
    for path in tqdm(clouds, desc="planarity", unit="fragment"):
        nonplanar, total = fragment_share(io.read_cloud(path))
        acc = per_scene.setdefault(seen[path], [0, 0])
        acc[0] += nonplanar
        acc[1] += total
    hits = sum(v[0] for v in per_scene.values())
    total = sum(v[1] for v in per_scene.values())
    return {
        "bench": str(bench),
        "split": split,
        "fragments": len(clouds),
        "level0_points": total,
        "nonplanar_pct": round(100.0 * hits / max(total, 1), 2),
        "per_scene_pct": {k: round(100.0 * v[0] / max(v[1], 1), 2) for k, v in sorted(per_scene.items())},
        "definition": {"voxel_m": LEVEL0_VOXEL, "radius_m": RADIUS, "max_normal_angle_deg": MAX_ANGLE},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bench", required=True, help="a benchmark folder (grip data prepare)")
    ap.add_argument("--split", default="train")
    ap.add_argument("--max-fragments", type=int, default=200, help="evaluate at most this many fragments")
    ap.add_argument("--json", help="write the result here")
    args = ap.parse_args(argv)
    out = benchmark_share(args.bench, args.split, args.max_fragments)
    print(
        f"{out['bench']} [{out['split']}]: {out['nonplanar_pct']:.1f} % of {out['level0_points']:,} level-0 "
        f"points non-planar ({out['fragments']} fragments)"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
