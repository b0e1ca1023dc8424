"""Picture for docs/synth.md: the same rooms and camera poses without and with clutter
(grip.data.synth.clutter).

    .venv/bin/python benchmarks/clutter_picture.py --out docs/images/synth_clutter.jpg

For each scene (seed 0, ``--scenes`` indices) a few frames of sequence 1 of the cluttered room are rendered
in both rooms (``--clutter 0`` and ``1``; the base room is the same, so the poses fit both) with the
generator's own sensor model; each tile pairs the bare view (left) with the cluttered one (right).
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from grip.data.synth.generate import build_scene, render_sequence, sequence_poses


def views(seed: int, index: int, frames: list[int], size: tuple[int, int], level: int) -> list[np.ndarray]:
    """Colour images (H,W,3) uint8 of ``frames`` of sequence 1 of the cluttered room in ``level``."""
    poses = sequence_poses(build_scene(seed, index, clutter=1), seed, index, 1, max(frames) + 1)[frames]
    rng = np.random.default_rng([seed, index, 0xC0])
    return [c for c, _ in render_sequence(build_scene(seed, index, clutter=level), poses, size, rng)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", default="0,1,2,3", help="comma-separated scene indices")
    ap.add_argument("--frames", default="0,60,120", help="comma-separated frame indices of sequence 1")
    ap.add_argument("--size", default="320x240")
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.split("x"))
    frames = [int(v) for v in args.frames.split(",")]
    rows = []
    for index in (int(v) for v in args.scenes.split(",")):
        bare, full = (views(args.seed, index, frames, size, level) for level in (0, 1))
        tiles = [
            np.concatenate([a, np.full((size[1], 4, 3), 255, np.uint8), b], axis=1)
            for a, b in zip(bare, full)
        ]
        row = np.concatenate(
            [np.pad(t, ((4, 4), (6, 6), (0, 0)), constant_values=255) for t in tiles], axis=1
        )
        cv2.putText(row, f"synth-{index:03d}: clutter 0 | clutter 1", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 255), 2, cv2.LINE_AA)  # fmt: skip
        cv2.putText(row, f"synth-{index:03d}: clutter 0 | clutter 1", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
        rows.append(row)
    cv2.imwrite(
        args.out,
        cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR),
        [cv2.IMWRITE_JPEG_QUALITY, 80],
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
