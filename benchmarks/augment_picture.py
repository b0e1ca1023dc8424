"""Picture for docs/stage1.md: one synthetic frame and each training-time image augmentation of model.augment
at the strengths of configs/cpu-e16-c1-real.yaml, plus all of them together.

    python benchmarks/augment_picture.py --bench data/synth-c1 [--out docs/images/augment.jpg]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

STRENGTHS = {"color": 0.5, "vignette": 0.3, "blur": 1.0, "noise": 3.0, "jpeg": 1.0}


def montage(tiles: list[tuple[str, np.ndarray]], columns: int = 3) -> np.ndarray:
    """Labelled RGB tiles (all one size) -> one RGB image, ``columns`` per row."""
    h, w = tiles[0][1].shape[:2]
    rows = -(-len(tiles) // columns)
    out = np.full((rows * (h + 24), columns * w, 3), 255, np.uint8)
    for i, (label, img) in enumerate(tiles):
        r, c = divmod(i, columns)
        out[r * (h + 24) + 24 : (r + 1) * (h + 24), c * w : (c + 1) * w] = img
        cv2.putText(out, label, (c * w + 4, r * (h + 24) + 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("docs/images/augment.jpg"))
    args = parser.parse_args(argv)
    from grip.data.benchmark import load_pairs
    from model.augment import augment_image

    rgb = load_pairs(args.bench, "test")[0].read_image()
    tiles = [("original", rgb)]
    for name, strength in STRENGTHS.items():
        tiles.append(
            (f"{name} {strength:g}", augment_image(rgb, np.random.default_rng(1), **{name: strength}))
        )
    together = {**STRENGTHS, "blur": 0.3, "jpeg": 0.3}
    tiles.append(("all (p = 0.3 blur / jpeg)", augment_image(rgb, np.random.default_rng(2), **together)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), montage(tiles)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
