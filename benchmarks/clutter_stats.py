"""What the clutter of grip.data.synth.clutter adds to the rooms: primitives per room and the share of pixels
that still see the bare room box (walls, floor, ceiling), at --clutter 0 and 1, along the same camera paths.

    .venv/bin/python benchmarks/clutter_stats.py [--seed 0] [--scenes 8] [--frames 100]

The paths are those of sequence 1 of the cluttered rooms (they fit the bare rooms too: the base room is the
same at every level); every 10th frame is cast at 64x48.
"""

from __future__ import annotations

import argparse

import numpy as np

from grip.data.synth.generate import build_scene, camera_matrix, sequence_poses
from grip.data.synth.render import Renderer, cast


def room_box_share(scene, poses: np.ndarray, size: tuple[int, int] = (64, 48)) -> float:
    """Mean share of pixels whose nearest hit is the room box (primitive id 0) over ``poses`` (M,4,4)."""
    r = Renderer(scene, camera_matrix(size), *size, shadows=False)
    return float(
        np.mean([np.mean(cast(r.scene, r.prims, T[:3, :3], T[:3, 3], r.rays)[1] == 0) for T in poses])
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args(argv)
    prims: dict[int, list[int]] = {0: [], 1: []}
    share: dict[int, list[float]] = {0: [], 1: []}
    for i in range(args.scenes):
        poses = sequence_poses(build_scene(args.seed, i, clutter=1), args.seed, i, 1, args.frames)[::10]
        for level in (0, 1):
            scene = build_scene(args.seed, i, clutter=level)
            prims[level].append(len(scene.boxes) + len(scene.cylinders))
            share[level].append(room_box_share(scene, poses))
    for level in (0, 1):
        p = np.array(prims[level])
        print(
            f"clutter {level}: primitives per room {p.min()}-{p.max()} (median {int(np.median(p))}), "
            f"pixels on the bare room box {100 * np.mean(share[level]):.1f} %"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
