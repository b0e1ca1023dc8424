"""``grip data synth``: render synthetic indoor RGB-D sequences in the 7-Scenes layout."""

from __future__ import annotations

import argparse

from grip.data.synth.clutter import LEVELS
from grip.data.synth.generate import DEFAULT_CLUTTER, generate, parse_size
from grip.errors import GripInputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder (one sub-folder per scene)")
    parser.add_argument("--scenes", type=int, default=10, help="number of rooms (default 10)")
    parser.add_argument("--sequences", type=int, default=4, help="sequences per room (default 4)")
    parser.add_argument("--frames", type=int, default=300, help="frames per sequence (default 300)")
    parser.add_argument("--size", default="640x480", help="image size WxH (default 640x480; K is scaled)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed -> identical files)")
    parser.add_argument(
        "--test-every",
        type=int,
        default=5,
        help="every N-th scene is a test scene using the reserved test textures (0: none)",
    )
    parser.add_argument(
        "--clutter",
        type=int,
        default=DEFAULT_CLUTTER,
        choices=LEVELS,
        help="0: bare rooms (generator 1.0.0); 1: shelves, wall relief and floor objects (default 1)",
    )
    parser.add_argument("--motion-blur", type=float, default=0.0, metavar="SHUTTER",
                        help="colour integrated along the camera path over this fraction of the frame "
                             "interval (0 = off, e.g. 0.5; ~4x the render time)")  # fmt: skip
    parser.add_argument("--dark-holes", type=float, default=0.0, metavar="P",
                        help="blotches of missing depth on dark surfaces: P = the chance for a black "
                             "surface's pixel, falling to 0 at linear albedo 0.08 (0 = off, e.g. 0.6)")  # fmt: skip
    parser.add_argument("--only", default=None, metavar="I,J,...",
                        help="render only these scene indices (identical files)")  # fmt: skip
    parser.add_argument("--extra-textures", type=int, default=0, metavar="N", help="N more procedural "
                        "variants of every texture kind for the training rooms (0 = off; test rooms keep "
                        "the test textures)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=1, help="parallel processes (output is identical)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def parse_only(text: str | None) -> list[int] | None:
    """``--only 4,9`` -> [4, 9] (None: every scene)."""
    if text is None:
        return None
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise GripInputError("--only", f"expected comma-separated scene indices, got {text!r}") from None


def run(args: argparse.Namespace) -> int:
    size = parse_size(args.size)
    dirs = generate(
        args.out,
        scenes=args.scenes,
        sequences=args.sequences,
        frames=args.frames,
        size=size,
        seed=args.seed,
        test_every=args.test_every,
        workers=args.workers,
        clutter=args.clutter,
        progress=not args.quiet,
        only=parse_only(args.only),
        motion_blur=args.motion_blur,
        dark_holes=args.dark_holes,
        extra_textures=args.extra_textures,
    )
    print(f"wrote {len(dirs)} scene(s) x {args.sequences} sequence(s) x {args.frames} frame(s) to {args.out}")
    return 0
